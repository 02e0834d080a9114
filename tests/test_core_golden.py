"""Bit-identical behaviour of the simulation core: golden digests of short episodes.

For fixed seeds and a fixed action sequence (seeded random *legal* actions drawn from each step's ``action_mask``),
every step's observation (nodes, adjacency, node_mask, kinematics, action_mask), task and safety reward,
terminated / truncated, every info field and the ground-truth world kinematics (the trajectories) are hashed
(sha256 of the arrays cast to float32 / bool / int64 bytes, in a fixed order). A refactor of the core must leave every
digest unchanged; a change of behaviour must regenerate them on purpose (``python tests/test_core_golden.py`` prints
the table) and say so in its commit.

The digests were generated from main at ed0c844 (before the core split of issue 11), with the paper's task reward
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

#: name -> (sha256 of the episode, decisions taken, sum of task rewards, sum of safety rewards) from main at ed0c844
GOLDEN: dict[str, tuple[str, int, float, float]] = {
    'lveb_2_di1_sev_fused': ('2fcdb6edcfc00c928804d8638d2570c73cc753762d44f96b22345ce23e57610a', 200, 1281.785, 1282.8),
    'lveb_2_di5_flat_local': ('912afcd4eea2778423c1382390ddf40042223cfb4c251bd3781a1be2b3ccdf92', 60, 498.743, 498.743),
    'lveb_2_sumo': ('bf04d0d9f9aac6dc4293dedfb0becca8a3011c5c76c8c0b30a6e98c499037578', 200, 1353.594, 1353.594),
    'opi_2_di1_flat_local': ('ce95c6a8204fb24c1ab3adc872e22469c3286c2b38950efb26911b70cb8e7ba3', 200, 1206.343, 1207.079),
    'opi_4_di5_sev_fused': ('a7f64244240b02808db203ae52234a01129f8eacbfc1127b8b6a76bbb86bf647', 60, 925.775, 924.658),
    'rpc_4_di1_sev_fused': ('b0518c704ea139a46fc7ce65ecf9e378a9d9e5b889ae8f226631b8a2a5c0d493', 200, 1866.865, 1874.416),
    'rpc_2_di5_flat_local': ('800f8e36c91b0e9c1aa267b1532e23342aef0b09f6e82b9e0aff0f61b4e26e26', 16, 298.548, 296.101),
    'ij_2_di1_sev_local': ('31a6fa367d9cb1d9d6b5f029a1fcb7e8b4a7abae3415af6e6aa90b4267bb6685', 92, 251.866, 360.145),
    'opi_2_bcd_maxnodes4': ('82b219dc40bf4fdd15f6682ca8d2f8f4039d426545b264de8ce25114b0b2703f', 41, 125.915, 120.602),
    'ij_4_di5_flat_fused': ('9500b70bf5d05debfe033a480b866988c3214f9d6cdabd25eb69a1bd5d1848c3', 36, 1128.507, 1324.807),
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
