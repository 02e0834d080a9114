"""PettingZoo face (MASCSParallelEnv) on real SUMO: API test, PettingZooWrapper, agent removal, errors."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from drs_torchrl.contract import INFO_FIELDS, N_ACTIONS, NODE_FEATURES
from drs_torchrl.envs import SCENARIOS, MASCSParallelEnv, MaskedRandomPolicy

HORIZON = 12


# TorchRL warns that it was tested with PettingZoo 1.24.3; 1.27 works (FACTS.md).
pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")


@pytest.mark.parametrize("n_av", [2, 3])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api_test(scenario, n_av):
    env = MASCSParallelEnv(scenario, n_av=n_av, horizon=HORIZON)
    try:
        parallel_api_test(env, num_cycles=HORIZON + 5)
        assert env.agents == []  # every agent ended by the horizon at the latest
    finally:
        env.close()


def test_parallel_api_test_twice_in_one_process():
    """PettingZoo's own test does not close the env it gets: the dropped env must give libsumo back by itself
    (before issue 18 the second call raised LibsumoBusyError, the first env sitting in a reference cycle)."""
    import gc

    gc.disable()  # by reference count, not by the cyclic collector
    try:
        parallel_api_test(MASCSParallelEnv("lveb", n_av=2, horizon=HORIZON), num_cycles=HORIZON + 5)
        parallel_api_test(MASCSParallelEnv("lveb", n_av=2, horizon=HORIZON), num_cycles=HORIZON + 5)
    finally:
        gc.enable()


@pytest.mark.parametrize("scenario", ["lveb", "ij"])
def test_pettingzoo_wrapper_check_env_specs(scenario):
    env = MASCSParallelEnv(scenario, n_av=2, horizon=HORIZON)
    wrapped = PettingZooWrapper(env, group_map={"agents": env.possible_agents}, use_mask=True, done_on_any=False,
                                categorical_actions=True)
    try:
        check_env_specs(wrapped, seed=0)
        td = wrapped.rollout(HORIZON + 3, MaskedRandomPolicy(seed=0), break_when_any_done=False)
        ends = td["next", "done"].squeeze(-1).nonzero().flatten()
        assert len(ends) >= 1 and ends[0] < HORIZON  # the horizon ends the episode at the latest
        assert td["next", "agents", "done"][ends[0]].all()
        assert not td["next", "agents", "mask"][ends[0]].any()
        assert set(td["agents", "info"].keys()) == {*INFO_FIELDS, "safety_reward"}
    finally:
        wrapped.close()


def test_reset_step_contents_and_agent_removal():
    env = MASCSParallelEnv("lveb", n_av=2, horizon=30)
    try:
        obs, infos = env.reset(seed=4)
        assert env.agents == env.possible_agents == ["av_0", "av_1"]
        assert set(infos["av_0"]) == {*INFO_FIELDS, "safety_reward"}
        o = obs["av_1"]
        assert o["nodes"].shape == (env.sim.max_nodes, NODE_FEATURES) and o["nodes"].dtype == np.float32
        assert o["action_mask"].shape == (N_ACTIONS,) and o["action_mask"].dtype == np.int8
        assert o["node_mask"].dtype == np.bool_ and o["node_mask"][0]
        for agent in env.agents:
            assert env.observation_space(agent).contains(obs[agent])
        rng = np.random.default_rng(0)
        seen_lengths = {len(env.agents)}
        finished: set[str] = set()
        while env.agents:
            # actions for every possible agent, finished ones included (as PettingZooWrapper sends them)
            actions = {}
            for agent in env.possible_agents:
                legal = np.flatnonzero(obs[agent]["action_mask"]) if agent in obs else np.arange(N_ACTIONS)
                actions[agent] = int(rng.choice(legal))
            acting = list(env.agents)
            obs, rewards, terms, truncs, infos = env.step(actions)
            assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == set(acting)
            assert not finished & set(env.agents)
            finished |= {a for a in acting if terms[a] or truncs[a]}
            assert set(env.agents) == set(acting) - finished
            seen_lengths.add(len(env.agents))
            for agent in acting:
                assert isinstance(rewards[agent], float)
                assert np.isfinite(infos[agent]["safety_reward"]) and np.isfinite(rewards[agent])
        assert 0 in seen_lengths and finished == set(env.possible_agents)
    finally:
        env.close()


def test_missing_and_illegal_actions_raise():
    env = MASCSParallelEnv("lveb", n_av=2, horizon=10)
    try:
        obs, _ = env.reset(seed=0)
        with pytest.raises(ValueError, match="av_1"):
            env.step({"av_0": 0})
        with pytest.raises(ValueError):
            env.step({"av_0": N_ACTIONS, "av_1": 0})
        masked = np.flatnonzero(obs["av_0"]["action_mask"] == 0)
        if masked.size:
            with pytest.raises(ValueError):
                env.step({"av_0": int(masked[0]), "av_1": 0})
    finally:
        env.close()
    with pytest.raises(ValueError, match="render_mode"):
        MASCSParallelEnv("lveb", render_mode="human")
