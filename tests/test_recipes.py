"""The recipes end to end on real SUMO (tiny budgets): train, log, checkpoint, evaluate, resume, refuse.

Every recipe runs as a user runs it (``python recipes/<name>.py overrides...`` in a subprocess), two iterations of
a short LVEB horizon. Two collection workers run in tests/test_reliability.py (the signal and exact-resume tests). Resume: 4 iterations in one go, or 2 + resume for 2, give identical final parameters.
"""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from drs_torchrl.training import CheckpointError, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
# Tiny but real: 40-step episodes, 2 iterations of 80 frames, small minibatches, 2 evaluation episodes.
TINY = [
    "env.horizon=40", "collector.frames_per_batch=80", "collector.total_frames=160", "eval.episodes=2",
    "collector.num_workers=1", "collector.num_worlds=1",
    "checkpoint.interval=1", "progress=false", "logger.backend=csv",
]
# the resume tests extend the budget (2 iterations, then resume to 4), which re-times a linear lr schedule: constant
PPO_TINY = ["optim.epochs=1", "optim.minibatch_size=40", "optim.lr_schedule=constant"]


def run(script, run_dir, *overrides, check=True):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "PYTHONWARNINGS": "ignore",
           # the recipes import the package of this source tree (as the tests do), not whichever one is installed
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])}
    cmd = [sys.executable, str(RECIPES / script), f"hydra.run.dir={run_dir}", *overrides]
    proc = subprocess.run(cmd, cwd=run_dir.parent, env=env, capture_output=True, text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def history(run_dir):
    return [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]


def model_state(path):
    ckpt = torch.load(path, weights_only=True)
    return {f"{name}.{k}": v for name, sd in ckpt["state"].items() if name.startswith("model.") for k, v in sd.items()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    base = tmp_path_factory.mktemp("recipes")
    runs = {
        "drs_ppo": (base / "drs_ppo", run("drs_ppo.py", base / "drs_ppo", *TINY, *PPO_TINY, "logger.backend=wandb")),
        "cppo": (base / "cppo", run("ppo.py", base / "cppo", *TINY, *PPO_TINY)),
    }
    return base, runs


def _check_run(run_dir, proc, algorithm, n_iters=2):
    rows = [r for r in history(run_dir) if "iteration" in r]
    assert [r["iteration"] for r in rows] == list(range(1, n_iters + 1))
    assert rows[-1]["frames"] == 80 * n_iters
    for key in ("train/task_return", "train/collision_rate", "train/mean_speed", "train/risk",
                "train/high_risk_share", "time/fps"):
        assert key in rows[-1], key
    assert any(k.startswith("loss/") for k in rows[-1]) and any(k.startswith("norm/") for k in rows[-1])
    ckpts = sorted(p.name for p in (run_dir / "checkpoints").glob("*.pt"))
    assert ckpts == [f"ckpt_{i:06d}.pt" for i in range(1, n_iters + 1)] + ["last.pt"]
    ckpt = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["algorithm"] == algorithm and ckpt["iteration"] == n_iters and ckpt["frames"] == 80 * n_iters
    assert "CR (%)" in proc.stdout and "2 evaluation episodes" in proc.stdout
    summary = json.loads((run_dir / "eval.json").read_text())["summary"]
    assert summary["episodes"] == 2 and 0.0 <= summary["cr"] <= 100.0 and summary["tt"] <= 4.0 + 1e-6


def test_drs_ppo_end_to_end(trained):
    _, runs = trained
    run_dir, proc = runs["drs_ppo"]
    _check_run(run_dir, proc, "drs_ppo")
    row = history(run_dir)[-2]
    assert 0.2 - 1e-6 <= row["train/alpha"] <= 0.8 + 1e-6  # alpha in [1 - alpha0, alpha0]
    assert "loss/loss_objective_safe" in row and "loss/proj_norm_safe" in row
    assert len(list((run_dir / "wandb").glob("offline-run-*"))) == 1


def wandb_history(run_file):
    """The history rows of an offline ``run-*.wandb`` file, read with wandb's own record schema (the file is a
    LevelDB-style log of 32 KiB blocks of ``wandb_internal_pb2.Record`` chunks after a 7-byte header)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data, block, pos, chunks, buf = run_file.read_bytes(), 32768, 7, [], b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # block trailer
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind == 1:  # full
            chunks.append(chunk)
        elif kind in (2, 3):  # first, middle
            buf = (buf if kind == 3 else b"") + chunk
        elif kind == 4:  # last
            chunks.append(buf + chunk)
    rows = []
    for raw in chunks:
        rec = pb.Record()
        rec.ParseFromString(raw)
        if rec.WhichOneof("record_type") == "history":
            rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in rec.history.item})
    return rows


def test_drs_ppo_logs_evaluation_media_to_the_offline_wandb_run(trained):
    """The final evaluation's table, GIF and collision-type shares are in the offline W&B run (its .wandb file
    and files/media/), and the run's end names them and the command that evaluates the checkpoint."""
    from PIL import Image

    _, runs = trained
    run_dir, proc = runs["drs_ppo"]
    (wb,) = (run_dir / "wandb").glob("offline-run-*")
    rows = wandb_history(next(wb.glob("run-*.wandb")))
    media = next(r for r in rows if "eval/summary/_type" in r)  # the media are logged in one row
    logged = {k: v for r in rows for k, v in r.items()}  # TorchRL logs each scalar in a row of its own
    assert media["eval/summary/_type"] == "table-file" and media["eval/collision_types/_type"] == "table-file"
    assert media["eval/episode/_type"] == "video-file" and media["eval/episode/path"].endswith(".gif")
    ev = json.loads((run_dir / "eval.json").read_text())
    table = json.loads((wb / "files" / media["eval/summary/path"]).read_text())
    assert table["columns"] == ["metric", "label", "value"]
    values = {row[0]: row[2] for row in table["data"]}
    assert values["cr"] == pytest.approx(ev["summary"]["cr"]) and values["episodes"] == 2
    gif = Image.open(wb / "files" / media["eval/episode/path"])
    assert gif.format == "GIF" and gif.size == (480, 160) and 2 <= gif.n_frames <= 60
    assert (run_dir / "media" / "eval_000160.gif").read_bytes() == (wb / "files" / media["eval/episode/path"]).read_bytes()
    # collision-type shares: scalars in the W&B history and in history.jsonl, a table, and eval.json
    kinds = ("av_av", "bv_ahead", "bv_side", "ped")
    shares = {k: logged[f"eval/collision_share/{k}"] for k in kinds}
    assert shares == pytest.approx(ev["collision_shares"]) and history(run_dir)[-1]["eval/collision_share/ped"] == shares["ped"]
    counts = json.loads((wb / "files" / media["eval/collision_types/path"]).read_text())
    assert [row[0] for row in counts["data"]] == list(kinds)
    total = sum(row[1] for row in counts["data"])
    assert sum(shares.values()) == pytest.approx(1.0 if total else 0.0)
    assert all(row[2] == pytest.approx(row[1] / total if total else 0.0) for row in counts["data"])
    # the end of the run: checkpoint, W&B run, GIF and the evaluation command
    last = run_dir / "checkpoints" / "last.pt"
    assert f"W&B run:    {wb}" in proc.stdout and f"GIF:        {run_dir / 'media' / 'eval_000160.gif'}" in proc.stdout
    assert f"evaluate:   python recipes/evaluate.py 'checkpoints=[{last}]' episodes=200" in proc.stdout


def test_cppo_end_to_end(trained):
    _, runs = trained
    run_dir, proc = runs["cppo"]
    _check_run(run_dir, proc, "cppo")
    assert (run_dir / "cppo_lveb_s0" / "scalars" / "train" / "task_return.csv").is_file()
    assert (run_dir / "media" / "eval_000160.gif").is_file()  # the GIF whatever the backend
    assert (run_dir / "cppo_lveb_s0" / "scalars" / "eval" / "collision_share" / "bv_ahead.csv").is_file()


def test_evaluate_reads_checkpoints(trained):
    base, runs = trained
    out = base / "eval"
    ckpts = [str(runs[a][0] / "checkpoints" / "last.pt") for a in ("drs_ppo", "cppo")]
    proc = run("evaluate.py", out, f"checkpoints=[{','.join(ckpts)}]", "episodes=3", "progress=true")
    assert "| LVEB | CR |" in proc.stdout
    # one overall bar over both checkpoints' episodes (6), with its ETA; no bar per checkpoint
    bar = proc.stderr.replace("\r", "\n")
    assert "evaluate: 100%" in bar and "| 6/6 [" in bar and "evaluation:" not in bar
    res = json.loads((out / "results.json").read_text())
    assert set(res["lveb"]) == {"DRS-PPO", "CPPO"} and res["lveb"]["CPPO"]["cr"]["n"] == 1
    runs_json = json.loads((out / "runs.json").read_text())
    assert [r["episodes"] for r in runs_json] == [3, 3]
    assert (out / "results.md").read_text().startswith("| Scenario | Metric | DRS-PPO | CPPO |")


def test_evaluate_reference_rows_alone_on_several_scenarios(tmp_path):
    """The former recipes/reference.py: reference drivers only, several scenarios, n_av and env_kwargs."""
    out = tmp_path / "ref"
    proc = run("evaluate.py", out, "reference=[keep,scripted]", "scenarios=[lveb,opi]", "episodes=1", "n_av=1",
               "+env_kwargs.horizon=10", "stem=reference", "progress=false")
    assert "| LVEB | CR |" in proc.stdout and "| OPI | CR |" in proc.stdout
    res = json.loads((out / "reference.json").read_text())
    assert set(res) == {"lveb", "opi"} and set(res["opi"]) == {"Keep speed", "Scripted look-ahead"}
    runs_json = json.loads((out / "runs.json").read_text())
    assert [(r["reference"], r["scenario"]) for r in runs_json] == [
        ("keep", "lveb"), ("scripted", "lveb"), ("keep", "opi"), ("scripted", "opi")]
    assert all(r["summary"]["steps"] <= 10 and r["wall_s"] >= 0 for r in runs_json)


def test_other_algorithm_and_corrupt_checkpoints_are_refused(trained, tmp_path):
    _, runs = trained
    cppo_ckpt = runs["cppo"][0] / "checkpoints" / "last.pt"
    proc = run("drs_ppo.py", tmp_path / "a", *TINY, *PPO_TINY, f"resume={cppo_ckpt}", check=False)
    assert proc.returncode != 0
    assert "was written by algorithm 'cppo', not 'drs_ppo'" in proc.stderr and str(cppo_ckpt) in proc.stderr
    bad = tmp_path / "bad.pt"  # a truncated copy of the real checkpoint (in process: same code path as resume=)
    bad.write_bytes(cppo_ckpt.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt.*is not a readable drs_torchrl checkpoint"):
        load_checkpoint(bad, algorithm="cppo")


def test_resume_gives_identical_parameters(tmp_path):
    common = [*TINY, *PPO_TINY, "checkpoint.interval=2", "eval.episodes=0"]
    full = tmp_path / "full"
    run("drs_ppo.py", full, *common, "collector.total_frames=320")
    half = tmp_path / "half"
    run("drs_ppo.py", half, *common, "collector.total_frames=160")
    resumed = tmp_path / "resumed"
    run("drs_ppo.py", resumed, *common, "collector.total_frames=320", f"resume={half / 'checkpoints' / 'last.pt'}")
    a, b = model_state(full / "checkpoints" / "last.pt"), model_state(resumed / "checkpoints" / "last.pt")
    assert a.keys() == b.keys() and len(a) > 10
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:5]
    # the run really trained: parameters moved away from the first checkpoint
    first = model_state(half / "checkpoints" / "ckpt_000002.pt")
    assert any(not torch.equal(a[k], first[k]) for k in a)
    # one continuous history: the resumed run's folder holds the checkpoint run's rows, then its own
    assert [r["iteration"] for r in history(resumed) if "iteration" in r] == [1, 2, 3, 4]


def test_ppo_lag_end_to_end(tmp_path):
    proc = run("ppo_lag.py", tmp_path / "lag", *TINY, *PPO_TINY, "eval.gif=false")
    _check_run(tmp_path / "lag", proc, "ppo_lag")
    assert not (tmp_path / "lag" / "media").exists() and "GIF:        none" in proc.stdout  # eval.gif=false
    row = history(tmp_path / "lag")[-2]
    assert row["train/lagrange_multiplier"] >= 0.0 and row["train/mean_cost"] >= 0.0


def test_dqn_end_to_end(tmp_path):
    """CD3QN (double + dueling, risk-prioritised replay): the DQN recipe's widest path; CDQN's training steps run in
    test_dqn_step_guard_stops_a_diverging_run, its networks in tests/test_qnets.py."""
    algorithm = "cd3qn"
    proc = run("dqn.py", tmp_path / algorithm, *TINY, f"algorithm={algorithm}", "optim.updates_per_batch=4",
               "buffer.risk_prioritized=true")
    _check_run(tmp_path / algorithm, proc, algorithm)
    eps = [r["train/epsilon"] for r in history(tmp_path / algorithm) if "train/epsilon" in r]
    assert eps[1] < eps[0] <= 1.0


def test_dqn_step_guard_stops_a_diverging_run(tmp_path):
    """The DQN recipe's own update loop is guarded like the PPO family's (issue 18): lr=1e30 makes the Q-values
    overflow; the non-finite steps are skipped and the third in a row stops the run with the fix, never applied."""
    proc = run("dqn.py", tmp_path / "nan", *TINY, "optim.updates_per_batch=8", "optim.lr=1e30", check=False)
    assert proc.returncode != 0
    assert "NonFiniteError: 3 optimiser steps in a row were non-finite" in proc.stderr, proc.stderr[-3000:]
    assert "lower optim.lr" in proc.stderr


def test_diagnose_reads_a_drs_checkpoint(trained):
    base, runs = trained
    out = base / "diag"
    ckpt = runs["drs_ppo"][0] / "checkpoints" / "last.pt"
    run("diagnose.py", out, f"checkpoint={ckpt}", "episodes=2", "progress=false")
    rep = json.loads((out / "diagnose.json").read_text())
    assert rep["algorithm"] == "drs_ppo" and rep["episodes"] == 2 and rep["av_episodes"] == 4
    steps = rep["all_alive_steps"]
    assert 0.0 < steps["risk"] <= 1.0 and 0.2 - 1e-6 <= steps["alpha"] <= 0.8 + 1e-6
    assert 0.0 <= steps["task_head_brakes"] <= 1.0 and 0.0 <= steps["safe_head_brakes"] <= 1.0


def test_drs_ppo_with_worlds_in_one_sumo_trains_and_resumes_exactly(tmp_path, monkeypatch):
    """collector.num_worlds=2: two LVEB worlds in one SUMO simulation per batch, one training episode each (8
    decisions: 40 steps / decision_interval 5); 4 iterations in one go and 2 + resume for 2 give identical
    parameters, so the tiled env's seeding keeps exact resume."""
    monkeypatch.setenv("DRS_TORCHRL_TILE_CACHE", str(tmp_path / "tiles"))  # not the user's cache
    common = ["env.horizon=40", "collector.num_worlds=2", "collector.num_workers=1", "collector.frames_per_batch=16",
              "checkpoint.interval=2",
              "optim.epochs=1", "optim.minibatch_size=16", "optim.lr_schedule=constant", "eval.episodes=0",
              "progress=false", "logger.backend=csv"]
    full, half, resumed = tmp_path / "full", tmp_path / "half", tmp_path / "resumed"
    run("drs_ppo.py", full, *common, "collector.total_frames=64")
    rows = [r for r in history(full) if "iteration" in r]
    assert [r["train/episodes"] for r in rows] == [2.0] * 4 and rows[-1]["frames"] == 64
    run("drs_ppo.py", half, *common, "collector.total_frames=32")
    run("drs_ppo.py", resumed, *common, "collector.total_frames=64", f"resume={half / 'checkpoints' / 'last.pt'}")
    a, b = model_state(full / "checkpoints" / "last.pt"), model_state(resumed / "checkpoints" / "last.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # a batch that does not hold one episode per world is refused with the value to set, before any SUMO starts
    from drs_torchrl.training import make_env_factory
    from drs_torchrl.training.config import compose_recipe

    bad = compose_recipe("drs_ppo", [*common, "collector.frames_per_batch=20", "collector.total_frames=40"],
                         RECIPES / "config")
    with pytest.raises(ValueError, match=r"frames_per_batch=20 does not hold one training episode per world.*"
                                         r"set collector.frames_per_batch=16"):
        make_env_factory(bad, "drs_ppo", training=True)
