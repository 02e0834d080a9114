"""The end of a training run (in process, tiny budgets, W&B offline): the printed summary names the checkpoint, the
W&B run, the evaluation GIF and the command that evaluates the checkpoint, and each of them is real."""

import json
import shlex

import pytest

from drs_torchrl.training import Run, make_env_factory


def _tiny_run(run_dir, frames=10, **eval_cfg):
    cfg = {"algorithm": "drs_ppo", "seed": 0, "env": {"n_av": 2, "horizon": 10}, "progress": False,
           "collector": {"frames_per_batch": 10, "total_frames": frames, "num_workers": 1, "reset_at_each_iter": True},
           "logger": {"backend": "wandb"}, "checkpoint": {"interval": 0},
           "eval": {"episodes": 1, "gif_size": [160, 60], **eval_cfg}}
    run = Run.start(cfg, recipe="drs_ppo", run_dir=run_dir)
    actor, modules = run.algorithm.build_policy(cfg)
    run.make_collector(make_env_factory(cfg, "drs_ppo", training=True), actor, {"model.critic": modules["critic"]})
    for _ in run.batches():
        run.end_iteration({})
    return run, run.finish(actor)


def test_end_of_run_prints_checkpoint_wandb_run_gif_and_evaluate_command(tmp_path, capsys):
    from PIL import Image

    run, last = _tiny_run(tmp_path / "run")
    out = capsys.readouterr().out
    lines = {ln.split(":", 1)[0].strip(): ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("  ")}
    assert f"run finished (drs_ppo): {run.dir}" in out
    assert lines["checkpoint"] == str(last) and last.is_file()
    (wb,) = (run.dir / "wandb").glob("offline-run-*")
    assert lines["W&B run"] == f"{wb} (offline; upload with: wandb sync {wb})" and any(wb.glob("run-*.wandb"))
    gif = run.dir / "media" / "eval_000010.gif"
    assert lines["GIF"] == str(gif) and Image.open(gif).size == (160, 60)
    assert json.loads((run.dir / "eval.json").read_text())["media"]["gif"] == str(gif)
    # the command is the real CLI of recipes/evaluate.py: its checkpoints= override names last.pt
    cmd = shlex.split(lines["evaluate"])
    assert cmd[:2] == ["python", "recipes/evaluate.py"] and cmd[2] == f"checkpoints=[{last}]" and cmd[3] == "episodes=200"
    assert out.rstrip().endswith(lines["evaluate"])  # the last thing the run prints


def test_gif_off_and_bad_gif_options(tmp_path, capsys):
    run, _ = _tiny_run(tmp_path / "off", gif=False)
    assert "GIF:        none (no final evaluation, or eval.gif=false)" in capsys.readouterr().out
    assert not (run.dir / "media").exists()
    with pytest.raises(ValueError, match=r"eval.gif_size=\[10, 10\] must be \[width, height\] in pixels \(>= 16"):
        _tiny_run(tmp_path / "bad", gif_size=[10, 10])


def test_periodic_evaluation_logs_the_same_media_at_each_interval(tmp_path, capsys):
    from test_recipes import wandb_history

    run, _ = _tiny_run(tmp_path / "periodic", frames=30, interval=2)  # 3 iterations: at 2 (periodic) and 3 (final)
    capsys.readouterr()
    evals = [r for r in map(json.loads, (run.dir / "history.jsonl").read_text().splitlines()) if "eval/cr" in r]
    assert [r["step"] for r in evals] == [20, 30] and all("eval/collision_share/ped" in r for r in evals)
    assert sorted(p.name for p in (run.dir / "media").iterdir()) == ["eval_000020.gif", "eval_000030.gif"]
    (wb,) = (run.dir / "wandb").glob("offline-run-*")
    rows = wandb_history(next(wb.glob("run-*.wandb")))
    assert [r["frames"] for r in rows if "eval/summary/_type" in r] == [20, 30]
    assert sum("eval/episode/_type" in r for r in rows) == 2
    with pytest.raises(ValueError, match=r"eval.interval=-1 is invalid: it must be a whole number >= 0"):
        _tiny_run(tmp_path / "bad", interval=-1)
