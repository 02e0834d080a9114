"""The metrics module on hand-built episodes with known answers; aggregation, tables and figures."""

import json
import math

import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.evaluation import (
    EpisodeMetrics,
    aggregate_seeds,
    markdown_table,
    plot_training_curves,
    read_results,
    summarize,
    t_interval,
    write_results,
)


def episode(mask, speed, lat, lon, collided, reward, off_road=None, arrived=None):
    mask = torch.tensor(mask, dtype=torch.bool)
    T = mask.shape[0]
    info = {
        "speed": torch.tensor(speed, dtype=torch.float32),
        "lat_accel": torch.tensor(lat, dtype=torch.float32),
        "lon_accel": torch.tensor(lon, dtype=torch.float32),
        "collided": torch.tensor(collided, dtype=torch.bool),
    }
    if off_road is not None:
        info["off_road"] = torch.tensor(off_road, dtype=torch.bool)
    if arrived is not None:
        info["arrived"] = torch.tensor(arrived, dtype=torch.bool)
    r = torch.tensor(reward, dtype=torch.float32).unsqueeze(-1)
    return TensorDict({"agents": {"mask": mask}, "next": {"agents": {"info": info, "reward": r}}}, batch_size=[T])


def test_known_answers_one_episode():
    # AV0 lives 4 steps and arrives; AV1 collides on its 2nd step (then finished: zero-filled, mask False).
    td = episode(
        mask=[[1, 1], [1, 1], [1, 0], [1, 0]],
        speed=[[10, 4], [12, 6], [14, 99], [16, 99]],  # 99 on dead steps must be ignored
        lat=[[0.5, -1.0], [-0.5, 1.0], [0.0, 50], [0.0, 50]],
        lon=[[1, -2], [-1, -4], [2, 50], [0, 50]],
        collided=[[0, 0], [0, 1], [0, 0], [0, 0]],
        reward=[[1, 2], [3, 4], [5, 99], [7, 99]],
        arrived=[[0, 0], [0, 0], [0, 0], [1, 0]],
        off_road=[[0, 0], [0, 0], [0, 0], [0, 0]],
    )
    m = EpisodeMetrics(dt=0.1)(td)
    assert m.batch_size == torch.Size([])
    assert m["cr"].item() == 100.0
    assert m["cr_av"].item() == 50.0
    # alive AV-steps: AV0 x4 (10,12,14,16) + AV1 x2 (4,6) -> 62 / 6
    assert m["as"].item() == pytest.approx(62 / 6)
    assert m["tt"].item() == pytest.approx((0.4 + 0.2) / 2)
    assert m["ala"].item() == pytest.approx((0.5 + 0.5 + 0 + 0 + 1 + 1) / 6)
    assert m["alo"].item() == pytest.approx((1 + 1 + 2 + 0 + 2 + 4) / 6)
    # reward: AV0 16/4 = 4, AV1 6/2 = 3 -> 3.5
    assert m["reward"].item() == pytest.approx(3.5)
    assert m["arrived"].item() == 50.0 and m["off_road"].item() == 0.0
    assert m["steps"].item() == 4


def test_no_collision_and_missing_optional_info_is_nan():
    td = episode(
        mask=[[1, 1]] * 3, speed=[[5, 5]] * 3, lat=[[0, 0]] * 3, lon=[[0, 0]] * 3,
        collided=[[0, 0]] * 3, reward=[[1, 1]] * 3,
    )
    m = EpisodeMetrics(dt=0.5)(td)
    assert m["cr"].item() == 0.0 and m["cr_av"].item() == 0.0
    assert m["tt"].item() == pytest.approx(1.5)
    assert math.isnan(m["arrived"].item()) and math.isnan(m["off_road"].item())


def test_padded_stack_equals_single_episodes():
    a = episode([[1, 1], [1, 0]], [[3, 4], [5, 0]], [[0, 0]] * 2, [[1, 1]] * 2, [[0, 1], [0, 0]], [[1, -100], [2, 0]])
    b = episode([[1, 1]] * 3, [[7, 8]] * 3, [[1, 1]] * 3, [[0, 0]] * 3, [[0, 0]] * 3, [[1, 1]] * 3)
    metrics = EpisodeMetrics(dt=0.1)
    # pad a to length 3 with garbage and a valid flag, as split_trajectories does
    pad = episode([[1, 1]], [[1000, 1000]], [[9, 9]], [[9, 9]], [[1, 1]], [[500, 500]])
    a_pad = torch.cat([a, pad], 0)
    a_pad["collector", "mask"] = torch.tensor([True, True, False])
    b["collector", "mask"] = torch.ones(3, dtype=torch.bool)
    batch = torch.stack([a_pad, b], 0)
    m = metrics(batch)
    assert m.batch_size == torch.Size([2])
    for i, single in enumerate((metrics(a), metrics(b))):
        for k in ("cr", "cr_av", "as", "tt", "ala", "alo", "reward", "steps"):
            assert m[k][i].item() == pytest.approx(single[k].item()), k
    s = summarize(m)
    assert s["episodes"] == 2 and s["cr"] == 50.0


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="dt"):
        EpisodeMetrics(dt=0)
    td = episode([[1, 1]], [[1, 1]], [[0, 0]], [[0, 0]], [[0, 0]], [[0, 0]])
    del td["next", "agents", "info", "speed"]
    with pytest.raises(KeyError, match="speed"):
        EpisodeMetrics(dt=0.1)(td)
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])


def test_t_interval_matches_formula():
    vals = [0.0, 10.0, 20.0, 30.0, 40.0]
    s = t_interval(vals)
    sd = math.sqrt(sum((v - 20.0) ** 2 for v in vals) / 4)
    assert s.mean == 20.0
    assert s.half_width == pytest.approx(2.7764451051977987 * sd / math.sqrt(5))
    assert math.isnan(t_interval([3.0]).half_width) and t_interval([3.0]).mean == 3.0
    assert t_interval([1.0, float("nan"), 3.0]).n == 2


def test_tables_and_roundtrip(tmp_path):
    res = {
        "lveb": {
            "CPPO": aggregate_seeds([{"cr": 30.0, "as": 10.0}, {"cr": 40.0, "as": 11.0}, {"cr": 35.0, "as": 12.0}]),
            "DRS-PPO": aggregate_seeds([{"cr": 0.0, "as": 12.0}, {"cr": 5.0, "as": 13.0}, {"cr": 1.0, "as": 11.0}]),
        }
    }
    md = markdown_table(res, metrics=["cr", "as"])
    rows = md.splitlines()
    assert rows[0] == "| Scenario | Metric | CPPO | DRS-PPO |"
    assert "**2.00 ±" in rows[2] and "**35.00" not in rows[2]  # lower CR wins
    assert "**12.00 ±" in rows[3] and rows[3].count("**") == 2  # higher AS wins, only one bold cell
    paths = write_results(res, tmp_path, stem="t")
    back = read_results(paths["json"])
    assert back["lveb"]["CPPO"]["cr"].mean == pytest.approx(35.0)
    assert back["lveb"]["DRS-PPO"]["as"].values == (12.0, 13.0, 11.0)
    csv_rows = paths["csv"].read_text().splitlines()
    assert csv_rows[0].startswith("scenario,algorithm,metric,mean,ci95")
    assert len(csv_rows) == 1 + 4
    assert json.loads(paths["json"].read_text())["lveb"]["CPPO"]["cr"]["n"] == 3


def test_figure_written(tmp_path):
    runs = {"A": [([0, 1, 2], [0, 1, 2]), ([0, 1, 2, 3], [1, 1, 1, 1])], "B": [([0, 2], [3, 3])]}
    p = plot_training_curves(runs, tmp_path / "sub" / "c.png", title="t")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
