"""Checkpoints (round trip, RNG, refusals), loggers (CSV and offline W&B) and training statistics."""

import json
import math
import random

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.training import (
    CheckpointError,
    RunLogger,
    TrainingStats,
    iteration_seed,
    load_checkpoint,
    make_logger,
    save_checkpoint,
)


class NumpyState:
    """Something with a numpy state (like a sampler)."""

    def __init__(self, arr):
        self.arr = arr

    def state_dict(self):
        return {"arr": self.arr, "scalar": np.float32(2.5), "nested": [np.arange(3), (1, "a")]}

    def load_state_dict(self, s):
        self.arr = s["arr"]
        self.loaded = s


def _train_step(net, opt):
    loss = net(torch.randn(4, 3)).pow(2).sum()
    opt.zero_grad()
    loss.backward()
    opt.step()


def test_roundtrip_models_optimiser_rng(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    _train_step(net, opt)
    holder = NumpyState(np.arange(5, dtype=np.int32))
    path = save_checkpoint(
        tmp_path / "a" / "ckpt.pt", algorithm="drs_ppo", iteration=7, frames=700,
        components={"net": net, "opt": opt, "sampler": holder}, config={"seed": 1, "env": {"scenario": "lveb"}},
        extra={"hist": np.ones(2)},
    )
    # what comes next after the save, with the RNG as saved
    expect = (torch.rand(3), np.random.rand(2), random.random())
    x = torch.randn(4, 3)
    loss = net(x).pow(2).sum()
    opt.zero_grad(); loss.backward(); opt.step()

    net2 = torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    holder2 = NumpyState(None)
    ckpt = load_checkpoint(path, algorithm="drs_ppo", components={"net": net2, "opt": opt2, "sampler": holder2},
                           restore_rng=True)
    assert (ckpt["iteration"], ckpt["frames"], ckpt["config"]["env"]["scenario"]) == (7, 700, "lveb")
    got = (torch.rand(3), np.random.rand(2), random.random())
    assert torch.equal(got[0], expect[0]) and np.array_equal(got[1], expect[1]) and got[2] == expect[2]
    assert holder2.arr.dtype == np.int32 and np.array_equal(holder2.arr, np.arange(5))
    assert isinstance(holder2.loaded["nested"][0], np.ndarray) and holder2.loaded["nested"][1] == (1, "a")
    np.testing.assert_array_equal(ckpt["extra"]["hist"], np.ones(2))
    # optimiser state restored (Adam moments): the same step from the checkpoint gives the same parameters
    loss = net2(x).pow(2).sum()
    opt2.zero_grad(); loss.backward(); opt2.step()
    assert all(torch.equal(a, b) for a, b in zip(net.parameters(), net2.parameters()))
    # weights_only load works on the raw file
    raw = torch.load(path, weights_only=True)
    assert raw["algorithm"] == "drs_ppo"


def test_refusals_name_the_file_and_fix(tmp_path):
    net = torch.nn.Linear(3, 2)
    path = save_checkpoint(tmp_path / "c.pt", algorithm="cppo", iteration=1, frames=10, components={"net": net})
    with pytest.raises(CheckpointError, match=r"c\.pt.*'cppo', not 'drs_ppo'.*recipe"):
        load_checkpoint(path, algorithm="drs_ppo")
    with pytest.raises(CheckpointError, match=r"(?s)component .net. does not match.*same config"):
        load_checkpoint(path, algorithm="cppo", components={"net": torch.nn.Linear(4, 2)})
    with pytest.raises(CheckpointError, match="no component 'critic'"):
        load_checkpoint(path, components={"critic": net})
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match=r"corrupt\.pt.*not a readable.*resume from another"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.ones(2)}, other)
    with pytest.raises(CheckpointError, match="not a drs_torchrl checkpoint"):
        load_checkpoint(other)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(TypeError, match="cannot store a object"):
        save_checkpoint(tmp_path / "x.pt", algorithm="a", iteration=0, frames=0, components={"o": object()})
    assert not list(tmp_path.glob("*.tmp"))


def test_iteration_seed_is_a_pure_function():
    assert iteration_seed(3, 4) == iteration_seed(3, 4)
    assert len({iteration_seed(s, i) for s in range(5) for i in range(20)}) == 100
    assert all(0 <= iteration_seed(9, i) < 2**31 for i in range(10))


def test_csv_logger_and_history(tmp_path):
    logger = make_logger("csv", algorithm="cppo", scenario="lveb", seed=2, log_dir=tmp_path, config={"lr": 1e-3})
    log = RunLogger(tmp_path, logger)
    log.log({"train/task_return": 1.0, "frames": 10, "train/risk": float("nan")}, step=10)
    log.log({"train/task_return": 2.0, "frames": 20}, step=20)
    rows = [json.loads(r) for r in (tmp_path / "history.jsonl").read_text().splitlines()]
    assert [r["train/task_return"] for r in rows] == [1.0, 2.0] and math.isnan(rows[0]["train/risk"])  # NaN stays visible
    csv = (tmp_path / "cppo_lveb_s2" / "scalars" / "train" / "task_return.csv").read_text().split()
    assert csv == ["10,1.0", "20,2.0"]
    log.truncate(10)
    assert len((tmp_path / "history.jsonl").read_text().splitlines()) == 1
    assert make_logger("none", algorithm="a", scenario="b", seed=0, log_dir=tmp_path) is None
    with pytest.raises(ValueError, match="logger.backend='tensorboardx'"):
        make_logger("tensorboardx", algorithm="a", scenario="b", seed=0, log_dir=tmp_path)


def test_wandb_offline_run(tmp_path):
    logger = make_logger("wandb", algorithm="drs_ppo", scenario="lveb", seed=0, log_dir=tmp_path, config={"a": 1})
    log = RunLogger(tmp_path, logger)
    log.log({"train/x": 1.0}, step=1)
    log.close()
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].glob("*.wandb"))


def _batch(rewards, dones, collided, traj_ids, risk=None):
    T, A = len(rewards), len(rewards[0])
    info = {"speed": torch.arange(T * A, dtype=torch.float32).view(T, A), "lat_accel": torch.zeros(T, A),
            "lon_accel": torch.zeros(T, A), "collided": torch.tensor(collided, dtype=torch.bool)}
    td = TensorDict({"agents": {"mask": torch.ones(T, A, dtype=torch.bool)},
                     "collector": {"traj_ids": torch.tensor(traj_ids)},
                     "next": {"done": torch.tensor(dones).view(T, 1),
                              "agents": {"info": info, "reward": torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1),
                                         "safety_reward": 2 * torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1)}}},
                    batch_size=[T])
    if risk is not None:
        td["agents", "risk"] = torch.tensor(risk, dtype=torch.float32).unsqueeze(-1)
        td["agents", "alpha"] = torch.full((T, A, 1), 0.2)
    return td


def test_training_stats_completed_episodes_only():
    # episode 0: steps 0-1 (done, AV1 collides); episode 1: steps 2-4 (done); episode 2: step 5, cut by the batch end
    b = _batch(rewards=[[1, 1], [1, -9], [2, 2], [2, 2], [2, 2], [50, 50]],
               dones=[False, True, False, False, True, False],
               collided=[[0, 0], [0, 1], [0, 0], [0, 0], [0, 0], [0, 0]],
               traj_ids=[0, 0, 1, 1, 1, 2], risk=[[0.1, 0.9]] * 6)
    st = TrainingStats(dt=0.1, window=3, high_risk=0.5)
    s = st.update(b)
    assert s["train/episodes"] == 2
    assert s["train/task_return"] == pytest.approx(((2 + -8) / 2 + 6) / 2)
    assert s["train/safety_return"] == pytest.approx(2 * s["train/task_return"])
    assert s["train/episode_cr"] == 50.0 and s["train/collision_rate"] == 50.0
    assert s["train/mean_speed"] == pytest.approx(5.5) and s["train/risk"] == pytest.approx(0.5)
    assert s["train/high_risk_share"] == 0.5 and s["train/alpha"] == pytest.approx(0.2)
    # a second batch, collision-free: window of 3 keeps the last 3 episodes [100, 0, 0]
    b2 = _batch([[1, 1]] * 2, [False, True], [[0, 0]] * 2, [3, 3])
    s2 = st.update(b2)
    assert s2["train/collision_rate"] == pytest.approx(100 / 3) and s2["train/episode_cr"] == 0.0
    # two workers [W, T]: trajectories are not joined across workers
    w = torch.stack([b2, b2], 0)
    assert st.update(w)["train/episodes"] == 2
    st2 = TrainingStats(dt=0.1, window=3)
    st2.load_state_dict(st.state_dict())
    assert list(st2.recent) == list(st.recent)


def test_training_stats_count_the_collision_of_an_av_that_finished_first():
    # AV 1 collides at t=1 and is done; AV 0 drives on to the episode's end at t=4. The collector's traj_ids (which
    # also read the per-agent done keys) start a new "trajectory" at every step after AV 1 finished: the episode
    # must still count as one episode with a collision.
    b = _batch(rewards=[[1, 1], [1, -9], [2, 0], [2, 0], [2, 0]],
               dones=[False, False, False, False, True],
               collided=[[0, 0], [0, 1], [0, 0], [0, 0], [0, 0]],
               traj_ids=[0, 0, 1, 2, 3])
    b["agents", "mask"][2:, 1] = False
    s = TrainingStats(dt=0.1).update(b)
    assert s["train/episodes"] == 1
    assert s["train/episode_cr"] == 100.0
    assert s["train/task_return"] == pytest.approx((8 + -8) / 2)


def test_training_stats_collision_types_from_a_real_collector():
    from torchrl.collectors import Collector

    from drs_torchrl.envs import MaskedRandomPolicy, make_env

    env = make_env("lveb", n_av=2, seed=0, decision_interval=5, horizon=100)
    col = Collector(env, MaskedRandomPolicy(seed=0), frames_per_batch=100, total_frames=100)
    try:
        batch = next(iter(col))
    finally:
        col.shutdown()
    s = TrainingStats(dt=0.5).update(batch)
    hit = (batch["next", "agents", "info", "collided"] & batch["agents", "mask"]).sum().item()
    assert hit > 0  # keep-speed-like random play crashes into the braking lead
    assert sum(s[f"train/coll_{k}"] for k in ("av_av", "bv_ahead", "bv_side", "ped")) == hit
    # every collision belongs to a completed episode here (reset at each batch start, horizon 100 = 20 decisions)
    n_eps = int(batch["next", "done"].sum())
    assert s["train/episodes"] == n_eps
    crashed_eps = s["train/episode_cr"] / 100 * n_eps
    assert crashed_eps >= 1
