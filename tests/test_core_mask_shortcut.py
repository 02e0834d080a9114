"""The sub-step shortcut of the action repeat (issue 17): checking only the held actions
(:func:`drs_torchrl.envs.masks.held_actions_legal`) instead of building the full mask gives the same play.

* Unit level, on states of random legal play: the shortcut never calls an illegal action legal (it may answer
  "unsure" for a legal one, then the full mask decides), and it answers "legal" for most legal actions (else it
  would save nothing).
* End to end: episodes with ``decision_interval=5`` played with the shortcut and with the full mask built at every
  sub-step (the shortcut switched off) give identical observations, rewards, flags and trajectories.
"""

from __future__ import annotations

import numpy as np
import pytest

from drs_torchrl.contract import N_ACTIONS
from drs_torchrl.envs.core import MASCSSimulation


def _random_legal(rng, mask):
    return np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64)


@pytest.mark.parametrize("scenario,kw", [("lveb", {}), ("ij", {"obs_mode": "local"}),
                                         ("opi", {"action_set": "longitudinal"})])
def test_held_check_never_calls_an_illegal_action_legal(scenario, kw):
    sim = MASCSSimulation(scenario, n_av=2, horizon=80, **kw)
    rng = np.random.default_rng(0)
    said_legal = legal_tried = illegal_tried = 0
    try:
        obs = sim.reset(seed=4)
        for _ in range(80):
            mask = obs["action_mask"]
            for _ in range(6):
                act = rng.integers(0, N_ACTIONS, size=2)
                sim._decide()  # the decided state again, its mask not built: the shortcut runs
                held = sim._held_legal(act)
                full = sim._action_mask(decided=True)
                np.testing.assert_array_equal(full, mask)
                truth = bool(full[np.arange(2), act].all())
                assert truth or not held, (act, full[np.arange(2), act])
                legal_tried += truth
                illegal_tried += not truth
                said_legal += held
            res = sim.step(_random_legal(rng, mask))
            obs = res.obs
            if (res.terminated | res.truncated).all():
                break
    finally:
        sim.close()
    assert illegal_tried > 20 and legal_tried > 20
    assert said_legal >= 0.5 * legal_tried, (said_legal, legal_tried)


def _episode(sim, seed, decisions):
    rng = np.random.default_rng(100 + seed)
    obs = sim.reset(seed=seed)
    out = []
    for _ in range(decisions):
        res = sim.step(_random_legal(rng, obs["action_mask"]))
        obs = res.obs
        out.append((res.obs, res.reward, res.safety_reward, res.terminated, res.truncated, res.info,
                    sim.world_kinematics()[1]))
        if (res.terminated | res.truncated).all():
            break
    return out


@pytest.mark.parametrize("scenario,seed", [("lveb", 2), ("rpc", 5)])
def test_shortcut_plays_as_the_full_mask(scenario, seed):
    runs = []
    for shortcut in (True, False):
        sim = MASCSSimulation(scenario, n_av=2, decision_interval=5, horizon=150)
        if not shortcut:
            sim._held_legal = lambda act: False  # every sub-step builds the full mask (the old re-check)
        try:
            runs.append(_episode(sim, seed, 30))
        finally:
            sim.close()
    a, b = runs
    assert len(a) == len(b) and len(a) >= 10
    for sa, sb in zip(a, b):
        for k in sa[0]:
            np.testing.assert_array_equal(sa[0][k], sb[0][k])
        for xa, xb in zip(sa[1:5], sb[1:5]):
            np.testing.assert_array_equal(xa, xb)
        for k in sa[5]:
            np.testing.assert_array_equal(sa[5][k], sb[5][k])
        np.testing.assert_array_equal(sa[6], sb[6])
