"""The algorithm registry, its recipe twins, and what recipes read from the config instead of a probe env."""

import pickle
import re
from pathlib import Path

import pytest
import torch
import yaml

from drs_torchrl.evaluation import env_step_length
from drs_torchrl.training import (
    ALGORITHMS,
    AlgorithmSpec,
    action_spec,
    build_policy,
    decision_dt,
    get_algorithm,
    make_env_factory,
    register_algorithm,
)

ROOT = Path(__file__).resolve().parents[1]
BUILT_IN = ("drs_ppo", "cppo", "ppo_lag", "cdqn", "cd3qn")
SMALL = {"model": {"gcn_hidden": [8], "mlp_hidden": [8]}}


def test_registry_holds_the_built_in_algorithms():
    assert set(BUILT_IN) <= set(ALGORITHMS)
    assert [ALGORITHMS[n].label for n in BUILT_IN] == ["DRS-PPO", "CPPO", "PPO-Lag", "CDQN", "CD3QN"]
    assert [n for n in BUILT_IN if get_algorithm(n).uses_alpha] == ["drs_ppo"]
    with pytest.raises(ValueError, match="unknown algorithm 'sac'; choose one of .*drs_ppo"):
        get_algorithm("sac")
    with pytest.raises(ValueError, match="already registered"):
        register_algorithm(get_algorithm("cppo"))


@pytest.mark.parametrize("name", BUILT_IN)
def test_each_spec_has_its_recipe_and_yaml_twin(name):
    """spec.config_name is recipes/<config_name>.py (whose hydra config it is) and recipes/config/<config_name>.yaml,
    whose algorithm default is one of the specs it trains; the yaml's loss section is what the loss builder takes."""
    spec = get_algorithm(name)
    script = (ROOT / "recipes" / f"{spec.config_name}.py").read_text()
    assert f'config_name="{spec.config_name}"' in script and f'recipe="{spec.config_name}"' in script
    cfg = yaml.safe_load((ROOT / "recipes" / "config" / f"{spec.config_name}.yaml").read_text())
    assert get_algorithm(cfg["algorithm"]).config_name == spec.config_name
    base = yaml.safe_load((ROOT / "recipes" / "config" / "base.yaml").read_text())
    cfg = {**base, **cfg, "algorithm": name}
    actor, modules = spec.build_policy({**cfg, **SMALL})
    loss = spec.build_loss(cfg, actor, modules)  # every loss.* key is accepted (cfg_kwargs passes them all)
    assert isinstance(loss, torch.nn.Module) and set(modules) <= {"task_actor", "safety_actor", "critic",
                                                                  "safety_critic", "cost_critic", "qnet"}


def test_a_recipe_refuses_another_recipes_algorithm(tmp_path):
    from drs_torchrl.training import Run

    cfg = {"algorithm": "cppo", "seed": 0, "collector": {"frames_per_batch": 10, "total_frames": 20}}
    with pytest.raises(ValueError, match=r"recipes/dqn.py trains algorithm=cdqn or algorithm=cd3qn, got "
                                         r"algorithm='cppo' \(trained by recipes/ppo.py\)"):
        Run.start(cfg, recipe="dqn", run_dir=tmp_path)


def test_a_registered_algorithm_is_built_by_name():
    from conftest import registered_algorithm

    from drs_torchrl.training import unregister_algorithm

    cppo = get_algorithm("cppo")
    spec = AlgorithmSpec("test_twin_ppo", "Twin", "ppo", cppo.build_policy, cppo.build_loss)
    with registered_algorithm(spec):
        _, modules = build_policy("test_twin_ppo", SMALL)
        assert sorted(modules) == ["critic", "task_actor"]
    assert "test_twin_ppo" not in ALGORITHMS
    with pytest.raises(ValueError, match="unknown algorithm 'test_twin_ppo'"):
        get_algorithm("test_twin_ppo")
    assert unregister_algorithm("test_twin_ppo") is None  # twice: a no-op


@pytest.mark.parametrize("decision_interval", [1, 5])
def test_decision_dt_and_action_spec_equal_the_envs(decision_interval):
    cfg = {"env": {"n_av": 3, "horizon": 10, "decision_interval": decision_interval}}
    env = make_env_factory(cfg, "drs_ppo", training=True)()
    try:
        assert decision_dt(cfg) == env_step_length(env) == pytest.approx(0.1 * decision_interval)
        assert action_spec(cfg) == env.full_action_spec
    finally:
        env.close()


def test_one_env_factory_with_deterministic_episodes_and_the_action_mask():
    factory = pickle.loads(pickle.dumps(make_env_factory({"env": {"horizon": 5}}, "cppo")))
    env = factory()
    try:
        assert type(env).__name__ == "DeterministicEpisodes"
        assert [type(t).__name__ for t in env.transform] == ["DCZRiskAnnotator", "ActionMask"]
        assert re.search(r"deterministic_episodes=True", repr(factory))
    finally:
        env.close()
    import drs_torchrl.training as training

    assert not hasattr(training, "SeededEnvFactory")  # the alias is gone: EnvFactory(deterministic_episodes=True)
