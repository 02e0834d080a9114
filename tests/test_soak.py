"""benchmarks/soak.py on real SUMO, kept tiny: one cell, 1-episode chunks, a 5-step horizon."""

import importlib.util
import json
import pathlib
import sys

import pytest

_PATH = pathlib.Path(__file__).resolve().parent.parent / "benchmarks" / "soak.py"
_spec = importlib.util.spec_from_file_location("soak", _PATH)
soak = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("soak", soak)  # dataclasses look their module up there
_spec.loader.exec_module(soak)

CELL = dict(scenarios=["lveb"], n_avs=[2], obs_modes=["local"])


def test_one_chunk_is_recorded_and_a_rerun_resumes(tmp_path):
    written = soak.run_soak(tmp_path, **CELL, episodes_per_cell=1, chunk_episodes=1, horizon=5, progress=False)
    lines = (tmp_path / soak.JSONL).read_text().splitlines()
    assert len(written) == 1 and len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["chunk_id"] == "lveb/2/local/0" and rec["episode_seeds"] == [0, 0]
    assert rec["episodes"] == 1 and rec["errors"] == 0 and rec["error_tracebacks"] == []
    assert 1 <= rec["steps"] <= 5 and rec["horizon"] == 5 and rec["horizon_is_env_default"] is False
    assert rec["agent_steps"] >= rec["steps"]
    assert set(rec["nonfinite"]) == {"observation", "reward", "safety_reward", "risk", "alpha"}
    assert sum(rec["nonfinite"].values()) == 0 and rec["empty_mask_alive"] == 0 and rec["illegal_actions"] == 0
    for k in ("off_road_legal", "av_av_contacts", "av_av_side", "sumo_warnings", "sumo_errors", "python_warnings"):
        assert isinstance(rec[k], int) and rec[k] >= 0, k
    assert rec["sumo_captured"] is True
    assert rec["rss_start_mib"] > 0 and rec["rss_end_mib"] > 0 and rec["steps_per_s"] > 0
    assert rec["commit"] and rec["pid"] > 0

    # a rerun skips the finished chunk; a larger budget runs only the new chunk
    assert soak.run_soak(tmp_path, **CELL, episodes_per_cell=1, chunk_episodes=1, horizon=5, progress=False) == []
    more = soak.run_soak(tmp_path, **CELL, episodes_per_cell=2, chunk_episodes=1, horizon=5, progress=False)
    assert [r["chunk_id"] for r in more] == ["lveb/2/local/1"] and more[0]["episode_seeds"] == [1, 1]
    records = soak.read_records(tmp_path / soak.JSONL)
    assert [r["chunk_id"] for r in records] == ["lveb/2/local/0", "lveb/2/local/1"]
    table = soak.markdown_table(records)
    assert "| lveb | 2 | local | 2 |" in table

    # chunks of another size (or another horizon, or other seeds) would not line up with the ones recorded
    with pytest.raises(ValueError, match="Resume with the same values"):
        soak.run_soak(tmp_path, **CELL, episodes_per_cell=4, chunk_episodes=2, horizon=5, progress=False)
    with pytest.raises(ValueError, match="--first-seed 100000"):
        soak.run_soak(tmp_path, **CELL, episodes_per_cell=2, chunk_episodes=1, horizon=5, progress=False,
                      first_seed=100000)
    fresh = soak.run_soak(tmp_path / "fresh", **CELL, episodes_per_cell=1, chunk_episodes=1, horizon=5,
                          progress=False, first_seed=100000)
    assert fresh[0]["episode_seeds"] == [100000, 100000] and fresh[0]["first_seed"] == 100000


def test_an_error_is_recorded_with_its_traceback_not_swallowed():
    # n_av=5 is refused by make_env: every episode of the chunk is an error, each with the ValueError's text
    rec = soak.run_chunk("lveb", 5, "fused", 0, 2, 5, capture=None)
    assert rec["errors"] == 2 and rec["episodes"] == 0
    assert len(rec["error_tracebacks"]) == 2
    assert "ValueError" in rec["error_tracebacks"][0] and "n_av=5" in rec["error_tracebacks"][0]
    assert rec["error_tracebacks"][0].startswith("lveb/5/fused/0 episode seed 0")


def test_sumo_output_is_classified():
    text = ("Loading done.\n"
            "Warning: Vehicle 'av_2'; collision with vehicle 'av_0', lane='AB_1', gap=-0.24, time=3.60, stage=move.\n"
            "Warning: Teleporting vehicle 'bv_3'; waited too long (jam), lane='AB_0', time=12.00.\n"
            "Error: Answered with error to command 0xc4: Vehicle 'x' is not known.\n")
    got = soak.classify_sumo_output(text)
    assert (got["warnings"], got["collision_warnings"], got["other_warnings"], got["errors"]) == (2, 1, 1, 1)
    assert got["other_samples"][0].startswith("Warning: Teleporting vehicle 'bv_#'")
    assert len(got["other_samples"]) == 2


@pytest.mark.parametrize("heading", [0.0, 1.2])
def test_partner_side_in_the_av_frame(heading):
    import math

    import torch

    from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind

    def view(lon, lat, kind=NodeKind.AV):
        kin = torch.zeros(3, KIN_FEATURES)
        kin[:, Kin.LENGTH], kin[:, Kin.WIDTH] = 4.5, 1.8
        kin[:2, Kin.KIND] = int(NodeKind.AV)
        kin[0, Kin.HEADING] = heading
        kin[0, Kin.X], kin[0, Kin.Y] = 10.0, -3.0
        c, s = math.cos(heading), math.sin(heading)
        kin[1, Kin.X], kin[1, Kin.Y] = 10.0 + lon * c - lat * s, -3.0 + lon * s + lat * c
        kin[1, Kin.KIND] = int(kind)
        kin[2, Kin.KIND] = int(NodeKind.AV)  # a farther AV is not the partner
        kin[2, Kin.X], kin[2, Kin.Y] = 60.0, 60.0
        return kin

    assert soak.partner_side(view(4.6, 0.5)) == "ahead"
    assert soak.partner_side(view(-4.6, -0.5)) == "behind"
    assert soak.partner_side(view(1.0, 1.9)) == "beside"
    assert soak.partner_side(view(-1.0, -1.9)) == "beside"
    only_bv = view(4.6, 0.5, NodeKind.BV)
    only_bv[2, Kin.KIND] = int(NodeKind.BV)
    assert soak.partner_side(only_bv) == "unknown"


def test_partner_side_picks_the_touching_av_not_the_nearest_centre():
    import torch

    from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind

    # the soak's RPC, 3 AVs, seed 3, step 79: AV 0 is hit from behind (4.69 m back) while another AV rides two lanes
    # over, level with it (0.73 m ahead, 4.46 m left): its centre is nearer (4.52 m), but it is not the partner
    kin = torch.zeros(3, KIN_FEATURES)
    kin[:, Kin.KIND] = int(NodeKind.AV)
    kin[:, Kin.LENGTH], kin[:, Kin.WIDTH] = 4.5, 1.8
    kin[1, Kin.X], kin[1, Kin.Y] = 0.73, 4.46
    kin[2, Kin.X], kin[2, Kin.Y] = -4.69, 0.01
    assert soak.partner_side(kin) == "behind"


# The soak's two mask failures (an AV squeezed between the road edge and another AV, an off-road exit at the
# intersection) are fixed in the mask (issue 25) and guarded by tests/test_mask_guarantees.py, which builds both
# situations and plays them adversarially.
