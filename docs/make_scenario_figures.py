"""Render one figure per MASCS scenario into ``docs/img/scenario_<name>.png`` and refresh ``docs/scenarios.md``.

For each scenario the first evaluation seed is played with a scripted keep-speed policy (the hold action for every
AV), so the hazard unfolds undisturbed. The figure shows the scene at the hazard, with every trajectory so far: the
last step before the first AV ends (its crash, usually), or, when no AV ends within ``--max-steps`` steps, the step
of the closest approach of an AV to a pedestrian (to any other participant in scenarios without pedestrians). The parameter table of
each scenario (its randomisation ranges and fixed values, read from the scenario definition) is written between
the ``<!-- scenario:<name> -->`` markers of ``docs/scenarios.md`` together with the definition's docstring, so the
page always matches the code.

Run from the repository root: ``python docs/make_scenario_figures.py [lveb opi rpc ij]``.
"""

from __future__ import annotations

import argparse
import inspect
import re
from pathlib import Path

import numpy as np

from drs_torchrl.contract import NodeKind
from drs_torchrl.envs import SCENARIOS, MASCSSimulation, TopDownRenderer, eval_seeds

DOCS = Path(__file__).resolve().parent
IMG = DOCS / "img"
PAGE = DOCS / "scenarios.md"


def play_and_save(scenario: str, seed: int, max_steps: int, path: Path, n_av: int = 2, width: int = 1400):
    """Keep-speed episode rendered at the hazard; returns (path, summary, scenario definition)."""
    sim = MASCSSimulation(scenario, n_av=n_av)
    recorder = TopDownRenderer(sim.net_file, size=(64, 64))  # records the trajectories
    try:
        sim.reset(seed=seed)
        frames = [sim.participants()]
        recorder.record(frames[0])
        ended = []
        hold = np.zeros(n_av, dtype=np.int64)
        while len(frames) <= max_steps and sim.t < sim.horizon:
            res = sim.step(hold)
            if (res.terminated | res.truncated).any():
                ended = [a for a, d in zip(sim.agents, res.terminated | res.truncated) if d]
                break  # keep the frame of the step before the first AV ended
            frames.append(sim.participants())
            recorder.record(frames[-1])
        if ended:
            pick, why = len(frames) - 1, f"the last step before the first AV ended ({', '.join(ended)})"
        else:  # no AV ended: the closest approach of an AV to a pedestrian (or to any other participant)
            pick, why = _closest_approach(frames)
            why = f"the closest approach of an AV to {why} (no AV ended within {len(frames) - 1} steps)"
        frame = frames[pick]
        step = pick
        summary = {"horizon": sim.horizon, "max_nodes": sim.max_nodes, "why": why, "t": step * sim.step_length}
        scenario_def, net_file = sim.scenario, sim.net_file
    finally:
        recorder.close()
        sim.close()
    # the view: the AV trajectories and the participants within 40 m of an AV; the height follows its aspect
    traj, kinds = recorder.trajectories, recorder.trajectory_kinds
    av_pts = np.vstack([traj[k] for k, kind in kinds.items() if kind == int(NodeKind.AV)])
    now = np.array([[r["x"], r["y"]] for r in frame["participants"].values()])
    near = now[np.hypot(*(now[:, None, :] - av_pts[None, -200:, :]).transpose(2, 0, 1)).min(1) <= 40.0]
    pts = np.vstack([av_pts, near])
    margin = 10.0
    (xmin, ymin), (xmax, ymax) = pts.min(0) - margin, pts.max(0) + margin
    height = int(np.clip(width * (ymax - ymin) / (xmax - xmin), 260, 1000))
    renderer = TopDownRenderer(net_file, size=(width, height), bounds=(xmin, ymin, xmax, ymax))
    try:
        renderer.load_trajectories(recorder.trajectories, recorder.trajectory_kinds)
        title = f"{scenario.upper()}  eval seed {seed}  keep speed  t = {summary['t']:.1f} s"
        renderer.save(path, frame, title=title)
    finally:
        renderer.close()
    return path, summary, scenario_def


def _closest_approach(frames: list[dict]) -> tuple[int, str]:
    """Index of the frame where an AV is closest to a pedestrian (else to any non-AV), and what it approached."""
    best = (np.inf, 0, "another participant")
    for k, frame in enumerate(frames):
        recs = frame["participants"]
        avs = [np.array([r["x"], r["y"]]) for r in recs.values() if r["kind"] == "AV"]
        peds = [np.array([r["x"], r["y"]]) for r in recs.values() if r["kind"] == "PED"]
        others = peds or [np.array([r["x"], r["y"]]) for r in recs.values() if r["kind"] != "AV"]
        if not avs or not others:
            continue
        d = min(float(np.hypot(*(a - o))) for a in avs for o in others)
        if d < best[0]:
            best = (d, k, "a pedestrian" if peds else "another participant")
    return best[1], f"{best[2]} ({best[0]:.1f} m)"


def _fmt(value) -> str:
    if isinstance(value, tuple) and len(value) == 2:
        lo, hi = value
        return f"{lo:g}" if lo == hi else f"U({lo:g}, {hi:g})"
    if isinstance(value, float):
        return f"{value:g}"
    return f"`{value}`"


def parameter_table(scenario_obj, summary: dict) -> str:
    cls = type(scenario_obj)
    rows = [("horizon (steps of 0.1 s)", summary["horizon"]), ("max_nodes (2 AVs)", summary["max_nodes"])]
    for attr in ("v_des", "v_max", "goal_x", "safety_kind"):
        if hasattr(cls, attr):
            rows.append((attr, getattr(cls, attr)))
    lines = ["| parameter | value |", "|---|---|"]
    lines += [f"| {name} | {_fmt(v) if not isinstance(v, int) else v} |" for name, v in rows]
    lines += [f"| `{name}` | {_fmt(v)} |" for name, v in scenario_obj.params.items()]
    return "\n".join(lines)


def update_page(name: str, block: str) -> None:
    text = PAGE.read_text()
    pattern = re.compile(rf"(<!-- scenario:{name} -->\n).*?(<!-- /scenario:{name} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{PAGE} lacks the markers <!-- scenario:{name} --> ... <!-- /scenario:{name} -->")
    PAGE.write_text(pattern.sub(lambda m: m.group(1) + block.rstrip("\n") + "\n" + m.group(2), text))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenarios", nargs="*", default=list(SCENARIOS))
    parser.add_argument("--max-steps", type=int, default=200)
    args = parser.parse_args(argv)
    IMG.mkdir(parents=True, exist_ok=True)
    for name in args.scenarios:
        seed = eval_seeds(name, 1)[0]
        path, summary, sc = play_and_save(name, seed, args.max_steps, IMG / f"scenario_{name}.png")
        description = " ".join(inspect.getdoc(type(sc)).split("Examples:")[0].split())  # the definition's own docstring
        block = (
            f"{description}\n\n"
            f"![{name}](img/scenario_{name}.png)\n\n"
            f"*Eval seed {seed}, every AV keeps its speed (action 0); frame at t = {summary['t']:.1f} s, "
            f"{summary['why']}.*\n\n" + parameter_table(sc, summary)
        )
        update_page(name, block)
        print(f"{name}: {path} ({path.stat().st_size} bytes), t = {summary['t']:.1f} s, {summary['why']}")


if __name__ == "__main__":
    main()
