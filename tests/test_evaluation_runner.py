"""The evaluation runner on the real LVEB env: fixed seeds, full episodes, reproducible metrics."""

import pytest
import torch

from drs_torchrl.envs import MaskedRandomPolicy, eval_seeds, make_env
from drs_torchrl.evaluation import EpisodeMetrics, env_step_length, evaluate_policy, evaluation_seeds


@pytest.fixture(scope="module")
def env():
    e = make_env("lveb", n_av=2, horizon=25)
    yield e
    e.close()


def test_runner_on_real_env(env):
    res = evaluate_policy(env, MaskedRandomPolicy(seed=0), episodes=3, progress=False)
    assert res.seeds == list(eval_seeds("lveb", 3)) == evaluation_seeds("lveb", 3)
    assert res.episodes.batch_size == torch.Size([3])
    assert res.episodes["seed"].tolist() == res.seeds
    steps = res.episodes["steps"]
    assert (steps >= 1).all() and (steps <= 25).all() and res.frames == int(steps.sum())
    assert (res.episodes["tt"] <= 25 * env_step_length(env) + 1e-5).all()
    assert res.summary["episodes"] == 3 and 0 <= res.summary["cr"] <= 100
    # same seeds and the same policy stream: identical metrics
    again = evaluate_policy(env, MaskedRandomPolicy(seed=0), seeds=res.seeds, progress=False)
    for k in ("cr", "as", "tt", "ala", "alo", "reward"):
        assert torch.equal(res.episodes[k], again.episodes[k]), k


def test_runner_matches_metrics_on_a_manual_rollout(env):
    seed = eval_seeds("lveb", 1)[0]
    policy = MaskedRandomPolicy(seed=1)
    res = evaluate_policy(env, policy, seeds=[seed], progress=False)
    # the same episode played by hand with env.rollout (one AV may end early, so step until the root done)
    policy = MaskedRandomPolicy(seed=1)
    td, steps = env.reset(seed=seed), []
    from torchrl.envs.utils import step_mdp

    while True:
        td = env.step(policy(td))
        steps.append(td.clone())
        if td["next", "done"].all():
            break
        td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys, action_keys=env.action_keys)
    manual = EpisodeMetrics(env_step_length(env))(torch.stack(steps))
    for k in ("cr", "as", "tt", "ala", "alo", "reward", "steps"):
        assert res.episodes[k][0].item() == pytest.approx(manual[k].item()), k


def test_bad_seed_request():
    with pytest.raises(ValueError, match="n=0"):
        evaluation_seeds("lveb", 0)
    with pytest.raises(ValueError, match="evaluation set has 10000 seeds; asked for n=10001"):
        evaluation_seeds("lveb", 10_001)
    with pytest.raises(ValueError, match=r"n=2.5 must be an integer"):
        evaluation_seeds("lveb", 2.5)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        evaluation_seeds("nope", 3)


def test_an_outer_progress_bar_advances_per_episode_and_collisions_are_counted(env):
    import io

    from drs_torchrl.evaluation import progress_bar
    from drs_torchrl.evaluation.metrics import COLLISION_TYPES

    bar = progress_bar(5, "overall", file=io.StringIO())  # away from the test output
    res = evaluate_policy(env, MaskedRandomPolicy(seed=0), episodes=2, progress=bar)
    assert bar.n == 2 and bar.total == 5  # the caller's bar, one step per episode; no bar of its own
    assert set(res.collisions) >= set(COLLISION_TYPES)
    # a collision of an AV counts once, at its step: the counts of all types add up to the collided AVs (of 2)
    collided_avs = round(float(res.episodes["cr_av"].sum()) / 100 * 2)
    assert sum(res.collisions[t] for t in COLLISION_TYPES) == collided_avs
