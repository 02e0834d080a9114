"""Native TorchRL face (MASCSEnv / make_env / EnvFactory / MaskedRandomPolicy) on real SUMO."""

from __future__ import annotations

import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, StepCounter, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from drs_torchrl.contract import INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.envs import SCENARIOS, EnvFactory, MASCSEnv, MASCSParallelEnv, MaskedRandomPolicy, eval_seeds, make_env

HORIZON = 12


# TorchRL warns that it was tested with PettingZoo 1.24.3; 1.27 works (FACTS.md).
pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")


@pytest.fixture
def lveb_env():
    env = make_env("lveb", n_av=2, seed=3, horizon=40)
    yield env
    env.close()


def _legal(td) -> torch.Tensor:
    """Whether every action in a rollout was legal under the mask of its own time step."""
    action = td.get(Keys.action)
    mask = td.get(Keys.action_mask)
    return mask.gather(-1, action.unsqueeze(-1)).squeeze(-1)


@pytest.mark.parametrize("n_av", [2, 3])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_check_env_specs(scenario, n_av):
    env = MASCSEnv(scenario, n_av=n_av, horizon=HORIZON)
    try:
        assert env.reward_keys == [Keys.reward, Keys.safety_reward]
        assert env.full_action_spec[Keys.action].shape == (n_av,)
        assert env.observation_spec[Keys.nodes].shape == (n_av, env.max_nodes, NODE_FEATURES)
        assert env.observation_spec[Keys.kinematics].shape == (n_av, env.max_nodes, KIN_FEATURES)
        check_env_specs(env, seed=0)
    finally:
        env.close()


def test_local_observation_mode_specs():
    env = make_env("opi", n_av=2, obs_mode="local", horizon=HORIZON)
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(HORIZON, MaskedRandomPolicy(seed=0))
        assert _legal(td).all()
    finally:
        env.close()


def test_rollout_keys_shapes_and_mask_semantics(lveb_env):
    env = lveb_env
    td = env.rollout(40, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    t, n_av, n_nodes = td.shape[0], env.n_av, env.max_nodes
    assert td.get(Keys.adjacency).shape == (t, n_av, n_nodes, n_nodes)
    assert td.get(Keys.action_mask).shape == (t, n_av, N_ACTIONS)
    assert td["next", "agents", "reward"].shape == (t, n_av, 1)
    assert td["next", "agents", "safety_reward"].shape == (t, n_av, 1)
    for name in INFO_FIELDS:
        assert td["next", "agents", "info", name].shape == (t, n_av)
    assert td["next", "agents", "info", "collided"].dtype == torch.bool
    assert td["next", "agents", "info", "collided_with"].dtype == torch.int64
    # mask at t+1 = alive after the step = not done; the time-t mask is the root entry
    done = td["next", "agents", "done"].squeeze(-1)
    assert torch.equal(td["next", "agents", "mask"], ~done)
    # within an episode the root mask at t+1 is the next mask of t; after an auto-reset every AV is alive again
    cont = ~td["next", "done"].squeeze(-1)[:-1]
    assert torch.equal(td["agents", "mask"][1:][cont], td["next", "agents", "mask"][:-1][cont])
    assert td["agents", "mask"][0].all() and td["agents", "mask"][1:][~cont].all()
    # root done == every AV done; done == terminated | truncated at both levels
    assert torch.equal(td["next", "done"].squeeze(-1), done.all(-1))
    assert torch.equal(td["next", "done"], td["next", "terminated"] | td["next", "truncated"])
    agents_done = td["next", "agents", "terminated"] | td["next", "agents", "truncated"]
    assert torch.equal(td["next", "agents", "done"], agents_done)
    assert _legal(td).all()
    # each step is a fresh tensor (no aliasing of the core's buffers into earlier steps)
    speeds = td["next", "agents", "info", "speed"]
    assert not torch.equal(speeds[0], speeds[-1]) or not torch.equal(td.get(Keys.kinematics)[0], td.get(Keys.kinematics)[-1])
    # the info speed is the ego speed of the kinematics
    kin = td["next"].get(Keys.kinematics)
    alive = td["next", "agents", "mask"]
    assert torch.allclose(speeds[alive], kin[..., 0, 3][alive], atol=1e-5)


def test_finished_av_gets_only_hold_and_zero_reward():
    """Keep speed (hold) into the braking lead: an AV crashes; afterwards its mask is hold-only and rewards are 0."""
    env = make_env("lveb", n_av=2, horizon=120)
    try:
        for seed in range(6):
            td = env.reset(seed=seed)
            steps = []
            while True:
                td.set(Keys.action, torch.zeros(2, dtype=torch.int64))
                td = env.step(td)
                steps.append(td.clone())
                if bool(td["next", "done"]):
                    break
                td = env.step_mdp(td)
            roll = torch.stack(steps)
            gone = ~roll["agents", "mask"]  # finished before the step
            if gone.any():
                break
        assert gone.any(), "no AV ended early in 6 LVEB episodes of keep-speed driving"
        assert roll["next", "agents", "terminated"][:-1].squeeze(-1).any()
        mask = roll.get(Keys.action_mask)[gone]
        assert mask[:, 0].all() and not mask[:, 1:].any()
        assert (roll["next", "agents", "reward"].squeeze(-1)[gone] == 0).all()
        assert (roll["next", "agents", "safety_reward"].squeeze(-1)[gone] == 0).all()
        assert (roll["next", "agents", "info", "speed"][gone] == 0).all()
        # an out-of-range action for a live AV is refused by the core
        td = env.reset(seed=0)
        td.set(Keys.action, torch.tensor([N_ACTIONS, 0]))
        with pytest.raises(ValueError, match=str(N_ACTIONS - 1)):
            env.step(td)
    finally:
        env.close()


def test_seed_determinism():
    env = make_env("lveb", n_av=2, horizon=25)
    try:
        runs = []
        for seed in (7, 7, 8):
            env.set_seed(seed)
            runs.append(env.rollout(25, MaskedRandomPolicy(seed=1), break_when_any_done=False))
        a, b, c = runs
        assert torch.equal(a.get(Keys.nodes), b.get(Keys.nodes))
        assert torch.equal(a["next", "agents", "reward"], b["next", "agents", "reward"])
        assert not torch.equal(a.get(Keys.kinematics)[0], c.get(Keys.kinematics)[0])
        # reset(seed=...) is the same as set_seed + reset
        r = env.reset(seed=7)
        assert torch.equal(r.get(Keys.kinematics), a.get(Keys.kinematics)[0])
    finally:
        env.close()


class _Hold:
    """Keep-speed policy: action 0 for every AV (drives into the hazard, so AVs end mid-episode)."""

    def __call__(self, td):
        td.set(Keys.action, torch.zeros(td.get(Keys.action_mask).shape[:-1], dtype=torch.int64))
        return td


@pytest.mark.parametrize(
    "scenario, policy, steps, seed",
    [(s, "random", 30, 11) for s in SCENARIOS] + [("lveb", "hold", 80, eval_seeds("lveb", 1)[0]),
                                                   ("ij", "hold", 110, eval_seeds("ij", 1)[0])],
)
def test_native_and_pettingzoo_faces_give_identical_trajectories(scenario, policy, steps, seed):
    native = make_env(scenario, n_av=2, horizon=steps)
    native_specs = native.full_observation_spec.clone(), native.full_reward_spec.clone(), native.full_done_spec.clone()
    try:
        ref = native.rollout(steps, MaskedRandomPolicy(seed=5) if policy == "random" else _Hold(),
                             break_when_any_done=False, auto_reset=False, tensordict=native.reset(seed=seed))
    finally:
        native.close()
    if policy == "hold":  # the comparison covers AVs that ended before the others
        assert (~ref["next", "agents", "mask"] & ~ref["next", "done"]).any()
    pz = MASCSParallelEnv(scenario, n_av=2, horizon=steps)
    wrapped = PettingZooWrapper(pz, group_map={"agents": pz.possible_agents}, use_mask=True, done_on_any=False,
                                categorical_actions=True)
    try:
        # both faces declare the same shapes and dtypes (info dtypes aside: the wrapper makes every info float32)
        obs_spec, rew_spec, done_spec = native_specs
        for key in [*(Keys.nodes[:-1] + (n,) for n in ("nodes", "adjacency", "node_mask", "kinematics")),
                    Keys.action_mask, Keys.mask]:
            assert (obs_spec[key].shape, obs_spec[key].dtype) == (wrapped.observation_spec[key].shape,
                                                                   wrapped.observation_spec[key].dtype), key
        assert rew_spec[Keys.reward] == wrapped.full_reward_spec[Keys.reward].to(rew_spec.device)
        for key in done_spec.keys(True, True):
            assert done_spec[key].shape == wrapped.full_done_spec[key].shape, key
        td = wrapped.reset(seed=seed)
        for name in ("nodes", "adjacency", "node_mask", "kinematics"):
            assert torch.equal(td["agents", "observation", name].to(ref.get(Keys.nodes[:-1] + (name,)).dtype),
                               ref.get(Keys.nodes[:-1] + (name,))[0]), name
        for t in range(ref.shape[0]):
            step_in = td.clone()
            step_in.set(Keys.action, ref.get(Keys.action)[t])
            out = wrapped.step(step_in)["next"]
            nxt = ref["next"][t]
            alive = nxt.get(Keys.mask)
            assert torch.equal(out.get(Keys.mask), alive), t
            for name in ("nodes", "adjacency", "node_mask", "kinematics"):
                key = Keys.nodes[:-1] + (name,)
                assert torch.equal(out.get(key).to(nxt.get(key).dtype), nxt.get(key)), (t, name)
            assert torch.equal(out.get(Keys.reward), nxt.get(Keys.reward)), t
            assert torch.equal(out["agents", "info", "safety_reward"].unsqueeze(-1), nxt.get(Keys.safety_reward)), t
            assert torch.equal(out.get(Keys.done), nxt.get(Keys.done)), t
            assert torch.equal(out.get(Keys.action_mask)[alive], nxt.get(Keys.action_mask)[alive]), t
            for name in INFO_FIELDS:
                assert torch.equal(out["agents", "info", name][alive].to(nxt["agents", "info", name].dtype),
                                   nxt["agents", "info", name][alive]), (t, name)
            td = out
            if bool(out["done"]):
                break
    finally:
        wrapped.close()


def test_make_env_transforms_and_bad_input():
    env = make_env("lveb", n_av=2, seed=0, horizon=10, transforms=[StepCounter()])
    try:
        assert isinstance(env, TransformedEnv) and isinstance(env.base_env, MASCSEnv)
        td = env.rollout(4, MaskedRandomPolicy(seed=0))
        assert td["next", "step_count"].flatten().tolist() == [1, 2, 3, 4]
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown scenario 'highway'"):
        make_env("highway")
    with pytest.raises(ValueError, match="n_av=0"):
        make_env("lveb", n_av=0)
    with pytest.raises(ValueError, match="n_av=99"):
        make_env("lveb", n_av=99)
    with pytest.raises(TypeError, match="n_av must be an int"):
        make_env("lveb", n_av=2.0)
    with pytest.raises(ValueError, match="obs_mode"):
        make_env("lveb", obs_mode="birdseye")
    with pytest.raises(ValueError, match="backend"):
        make_env("lveb", backend="carla")
    with pytest.raises(ValueError, match="unknown scenario"):
        EnvFactory("nope")


def test_masked_random_policy():
    mask = torch.zeros(500, 3, N_ACTIONS, dtype=torch.bool)
    mask[..., 4] = True
    mask[:, 1, 9] = True
    mask[:, 2, :] = True
    td = TensorDict({"agents": {"action_mask": mask}}, batch_size=[500])
    a1 = MaskedRandomPolicy(seed=0)(td.clone())[Keys.action]
    a2 = MaskedRandomPolicy(seed=0)(td.clone())[Keys.action]
    assert torch.equal(a1, a2)
    assert (a1[:, 0] == 4).all()
    assert set(a1[:, 1].tolist()) == {4, 9}
    assert len(set(a1[:, 2].tolist())) == N_ACTIONS  # uniform over all 23 when all are legal
    # pickled copies (collector workers) continue the same stream
    pol = MaskedRandomPolicy(seed=3)
    assert torch.equal(pickle.loads(pickle.dumps(pol))(td.clone())[Keys.action], pol(td.clone())[Keys.action])
    mask[0, 0] = False
    with pytest.raises(ValueError, match="no legal action"):
        MaskedRandomPolicy()(TensorDict({"agents": {"action_mask": mask}}, batch_size=[500]))
    with pytest.raises(KeyError, match="action mask"):
        MaskedRandomPolicy()(TensorDict({}, batch_size=[]))


def test_collector_with_masked_random_policy():
    from torchrl.collectors import Collector

    collector = Collector(EnvFactory("lveb", n_av=2, seed=0, horizon=20), MaskedRandomPolicy(seed=0),
                          frames_per_batch=30, total_frames=60, auto_register_policy_transforms=False)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch.shape == (30,)
        assert _legal(batch).all()
        assert batch["next", "agents", "reward"].shape == (30, 2, 1)
    # the horizon (20) was crossed inside the 60 frames: the collector reset the env
    assert batches[0]["next", "done"].any() or batches[1]["next", "done"].any()


def test_parallel_env_two_workers():
    factory = EnvFactory("lveb", n_av=2, horizon=20, transform_factories=[StepCounter])
    penv = ParallelEnv(2, factory, mp_start_method="spawn")
    try:
        penv.set_seed(0)
        td = penv.rollout(6, MaskedRandomPolicy(seed=0), break_when_any_done=False)
        assert td.shape == (2, 6)
        assert td["next", "step_count"][:, :, 0].tolist() == [list(range(1, 7))] * 2
        assert _legal(td).all()
        # the two workers got different seeds, hence different episodes
        assert not torch.equal(td.get(Keys.kinematics)[0, 0], td.get(Keys.kinematics)[1, 0])
    finally:
        penv.close()


def test_multi_sync_collector_with_seeded_policy():
    """Worker processes get the factory and a seeded policy (its generator must survive torch's pickler)."""
    from torchrl.collectors import MultiSyncCollector

    collector = MultiSyncCollector([EnvFactory("opi", n_av=2, horizon=30)] * 2, MaskedRandomPolicy(seed=0),
                                   frames_per_batch=40, total_frames=40, auto_register_policy_transforms=False)
    try:
        collector.set_seed(0)
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 1 and batches[0].shape == (2, 20)
    assert _legal(batches[0]).all()
    assert not torch.equal(batches[0].get(Keys.kinematics)[0, 0], batches[0].get(Keys.kinematics)[1, 0])


def test_transformed_env_random_actions_respect_the_final_mask():
    """``make_env(transforms=...)`` keeps the transformed action spec's mask current (TorchRL ``ActionMask``).

    Without it the ``TransformedEnv`` samples from a stale copy of the spec and ``rand_action`` picks masked actions.
    """
    from drs_torchrl.transforms import DCZRiskAnnotator

    torch.manual_seed(0)
    env = make_env("lveb", n_av=4, seed=3, horizon=40, transforms=[DCZRiskAnnotator(ttc_mask_threshold=1.2)])
    try:
        td = env.rollout(40, break_when_any_done=False)  # random actions drawn from the spec
    finally:
        env.close()
    mask, action = td[Keys.action_mask], td[Keys.action]
    alive = td[Keys.mask]
    legal = mask.gather(-1, action.unsqueeze(-1)).squeeze(-1)
    assert legal[alive].all()
    assert (~mask).any()  # the masks really forbid something in this episode
