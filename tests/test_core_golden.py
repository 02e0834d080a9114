"""Bit-identical behaviour of the simulation core: golden digests of short episodes.

For fixed seeds and a fixed action sequence (seeded random *legal* actions drawn from each step's ``action_mask``),
every step's observation (nodes, adjacency, node_mask, kinematics, action_mask), task and safety reward,
terminated / truncated, every info field and the ground-truth world kinematics (the trajectories) are hashed
(sha256 of the arrays cast to float32 / bool / int64 bytes, in a fixed order). A refactor of the core must leave every
digest unchanged; a change of behaviour must regenerate them on purpose (``python tests/test_core_golden.py`` prints
the table) and say so in its commit.

The digests were generated from main at ed0c844 (before the core split of issue 11) and regenerated once for the
action-mask fix of issue 25 (the mask changed on purpose), with the paper's task reward
(``reward="paper"``, the core's only reward then); the kit reward is checked by its ranking
(``tests/test_reward_ranking.py``) and its terms' tests.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from drs_torchrl.contract import INFO_FIELDS
from drs_torchrl.envs.core import MASCSSimulation

_OBS_KEYS = ("nodes", "adjacency", "node_mask", "kinematics", "action_mask")

#: name -> (scenario, seed, decisions, MASCSSimulation keyword arguments)
CASES: dict[str, tuple[str, int, int, dict]] = {
    "lveb_2_di1_sev_fused": ("lveb", 3, 200, dict(n_av=2)),
    "lveb_2_di5_flat_local": ("lveb", 11, 60, dict(n_av=2, decision_interval=5, crash_penalty="flat", obs_mode="local")),
    "lveb_2_sumo": ("lveb", 5, 200, dict(n_av=2, av_driver="sumo")),
    "opi_2_di1_flat_local": ("opi", 7, 200, dict(n_av=2, crash_penalty="flat", obs_mode="local")),
    "opi_4_di5_sev_fused": ("opi", 2, 60, dict(n_av=4, decision_interval=5)),
    "rpc_4_di1_sev_fused": ("rpc", 4, 200, dict(n_av=4)),
    "rpc_2_di5_flat_local": ("rpc", 9, 60, dict(n_av=2, decision_interval=5, crash_penalty="flat", obs_mode="local")),
    "ij_2_di1_sev_local": ("ij", 1, 200, dict(n_av=2, obs_mode="local")),
    "opi_2_bcd_maxnodes4": ("opi", 8, 200, dict(n_av=2, constraints=("b", "c", "d"), max_nodes=4)),
    "ij_4_di5_flat_fused": ("ij", 6, 50, dict(n_av=4, decision_interval=5, crash_penalty="flat")),
}

#: name -> (sha256 of the episode, decisions taken, sum of task rewards, sum of safety rewards); regenerated for the
#: action-mask fix of issue 25 (constraint (a)'s backup manoeuvre, constraint (f)'s lateral bands), which changes
#: the masks and so every case with (a) or (f), the SUMO-driven one included (its observation holds the mask); and
#: once more for its two follow-ups that a random hypothesis search found (the exact discrete stopping distance of
#: the backup's stop; the lateral bands towards AVs more than 1.5 lane widths away)
GOLDEN: dict[str, tuple[str, int, float, float]] = {
    'lveb_2_di1_sev_fused': ('015bd9dd4fb9736f3411125bea3c9a03a7838a1f3bcb9d5ff8002fa2c5dbebcc', 200, 1009.398, 1009.686),
    'lveb_2_di5_flat_local': ('37309c2cd9c497de5ab20ce2fb00ba14b4622dde8eedc451adeedb0e0a5098df', 56, 792.515, 792.515),
    'lveb_2_sumo': ('d1c5664374df763219846889c2bdb1f546552f729165ce0b48920eb6db63c8d4', 200, 1353.594, 1353.594),
    'opi_2_di1_flat_local': ('351fa272eb3bd88df6ad2adb1492882ca81611e58a9ab11dbbf3e54e178f0288', 200, 261.12, 261.726),
    'opi_4_di5_sev_fused': ('0444b3abb05f15259d26ab5cc13edde1c6b1e8fdd545d70dc8987b1a0d0cd329', 60, 1943.268, 1944.183),
    'rpc_4_di1_sev_fused': ('f7e1277f464ffa03d43bf0cb3950bd767a6608147d804482cc76de911ec9bd7a', 200, 2111.556, 2116.536),
    'rpc_2_di5_flat_local': ('f50767e46c6b0c2aa778818100ee0c9307bb4cd98fd17d7c81c933df5335311d', 10, 76.475, 67.499),
    'ij_2_di1_sev_local': ('ea9fef51c50222457fb3525db549f3f221a20d04513b789fff4d6fac9988fb0c', 200, 758.643, 795.154),
    'opi_2_bcd_maxnodes4': ('82b219dc40bf4fdd15f6682ca8d2f8f4039d426545b264de8ce25114b0b2703f', 41, 125.915, 120.602),
    'ij_4_di5_flat_fused': ('6feb9bcf50b43e8529d31130a17342032a0735edd75c08345394889670aadbd7', 50, 1064.266, 1313.209),
}


def _feed(h, a) -> None:
    a = np.asarray(a)
    if a.dtype.kind == "f":
        a = a.astype(np.float32)
    elif a.dtype.kind in "iu":
        a = a.astype(np.int64)
    h.update(str(a.shape).encode())
    h.update(np.ascontiguousarray(a).tobytes())


def _feed_obs(h, obs) -> None:
    assert tuple(obs) == _OBS_KEYS
    for k in _OBS_KEYS:
        _feed(h, obs[k])


def run_case(name: str) -> tuple[str, int, float, float]:
    """Run one case and return its digest row."""
    scenario, seed, decisions, kw = CASES[name]
    sim = MASCSSimulation(scenario, **{"reward": "paper", **kw})  # the digests predate the kit reward (issue 16)
    rng = np.random.default_rng(1000 + seed)
    h = hashlib.sha256()
    task = safe = 0.0
    n = 0
    try:
        obs = sim.reset(seed=seed)
        _feed_obs(h, obs)
        ids, w = sim.world_kinematics()
        h.update(",".join(ids).encode())
        _feed(h, w)
        for n in range(1, decisions + 1):
            mask = obs["action_mask"]
            act = np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64)
            res = sim.step(act)
            obs = res.obs
            _feed_obs(h, obs)
            for a in (res.reward, res.safety_reward, res.terminated, res.truncated):
                _feed(h, a)
            assert tuple(res.info) == INFO_FIELDS
            for k in INFO_FIELDS:
                _feed(h, res.info[k])
            ids, w = sim.world_kinematics()
            h.update(",".join(ids).encode())
            _feed(h, w)
            _feed(h, np.array([sim.t]))
            task += float(res.reward.astype(np.float64).sum())
            safe += float(res.safety_reward.astype(np.float64).sum())
            if res.terminated.all() or (res.terminated | res.truncated).all():
                break
    finally:
        sim.close()
    return h.hexdigest(), n, round(task, 3), round(safe, 3)


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_episode(name):
    assert name in GOLDEN, f"no golden digest for {name}; regenerate with `python tests/test_core_golden.py`"
    got = run_case(name)
    exp = GOLDEN[name]
    assert got[1:] == pytest.approx(exp[1:], abs=1e-3), (got, exp)
    assert got[0] == exp[0], f"{name}: the episode changed (digest {got[0]} != {exp[0]})"


if __name__ == "__main__":  # print the GOLDEN table of the current code
    for name in CASES:
        print(f"    {name!r}: {run_case(name)!r},")
