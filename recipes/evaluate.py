"""Evaluate checkpoints with the paper's metrics and aggregate over training seeds (Table I style).

    python recipes/evaluate.py 'checkpoints=[outputs/drs_ppo_lveb_s0_*/checkpoints/last.pt]'
    python recipes/evaluate.py 'checkpoints=[multirun/*/s*/checkpoints/last.pt]' episodes=200
    python recipes/evaluate.py 'checkpoints=[...]' 'reference=[scripted,sumo]'   # + reference-driver rows
    python recipes/evaluate.py 'reference=[scripted,sumo,keep]' 'scenarios=[lveb,opi,rpc,ij]' stem=reference
    python recipes/evaluate.py 'reference=[sumo]' scenario=opi episodes=50 +env_kwargs.horizon=100
    python recipes/evaluate.py 'from_runs=[<eval dirs>/*/runs.json]'   # aggregate evaluations made earlier

Each checkpoint is rebuilt from the config stored in it (same env, transforms and network sizes), run on the first
`episodes` fixed evaluation seeds of its scenario with deterministic actions, and scored with
drs_torchrl.evaluation (CR, AS, TT, ALA, ALO, Reward). Checkpoints of one (scenario, algorithm) are aggregated over
their training seeds: mean and 95 % Student-t interval. ``reference=[scripted, sumo, keep]`` adds the reference
drivers (drs_torchrl.evaluation.evaluate_reference: ``scripted`` = the look-ahead rule LookAheadDriver, ``sumo`` =
SUMO's own driver model moves the AVs, ``keep`` = every AV keeps its speed) as rows on the same evaluation seeds of
every scenario evaluated (or of ``scenarios`` / ``scenario`` when no checkpoint is given; ``n_av`` AVs,
``env_kwargs`` forwarded to make_env). Each driver is one row (one "seed": the drivers are deterministic). Writes
<stem>.md/.json/.csv and runs.json in the output dir and prints the table. One overall progress bar counts every
episode of every checkpoint and reference row, with its ETA (``progress=false`` turns it off).
"""

from __future__ import annotations

import glob
import json
import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf


def expand(patterns) -> list[str]:
    """Checkpoint paths from paths and glob patterns (sorted, de-duplicated)."""
    patterns = [patterns] if isinstance(patterns, str) else list(patterns)
    paths: list[str] = []
    for p in patterns:
        hits = sorted(glob.glob(str(p))) if any(c in str(p) for c in "*?[") else [str(p)]
        if not hits:
            raise FileNotFoundError(f"checkpoints: the pattern {p!r} matches no file.")
        paths += [h for h in hits if h not in paths]
    if not paths:
        raise ValueError("checkpoints=[...] is empty: pass the ckpt_*.pt / last.pt files to evaluate.")
    return paths


@hydra.main(config_path="config", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.evaluation import (
        REFERENCE_NAMES,
        aggregate_seeds,
        evaluate_reference,
        markdown_table,
        progress_bar,
        summary_markdown,
        write_results,
    )
    from drs_torchrl.training import ALGORITHMS, evaluate_checkpoint, hydra_run_dir

    def label(algorithm: str) -> str:
        return ALGORITHMS[algorithm].label if algorithm in ALGORITHMS else algorithm

    torch.set_num_threads(int(cfg.torch_threads))
    out_dir = hydra_run_dir()
    runs, grouped = [], {}
    reference = list(cfg.get("reference") or [])
    env_kwargs = OmegaConf.to_container(cfg.env_kwargs, resolve=True)
    for runs_file in expand(cfg.get("from_runs") or []) if cfg.get("from_runs") else []:
        # aggregate evaluations already made (their runs.json), e.g. one evaluation per seed as each run finished
        for r in json.loads(open(runs_file).read()):
            runs.append(r)
            name = label(r["algorithm"]) if "algorithm" in r else REFERENCE_NAMES[r["reference"]]
            grouped.setdefault(r["scenario"], {}).setdefault(name, []).append(r["summary"])
    paths = expand(cfg.checkpoints) if cfg.checkpoints or not (reference or cfg.get("from_runs")) else []
    # one overall bar over every episode to play (the reference rows' scenarios are known up front unless they
    # come from the checkpoints: then they join the total once the checkpoints are read)
    ref_scenarios = [] if paths else list(cfg.scenarios) or ([cfg.scenario] if cfg.scenario else [])
    bar = progress_bar((len(paths) + len(reference) * len(ref_scenarios)) * int(cfg.episodes), "evaluate",
                       enabled=bool(cfg.progress))
    for path in paths:
        res, ckpt = evaluate_checkpoint(path, episodes=int(cfg.episodes), scenario=cfg.scenario,
                                        deterministic=bool(cfg.deterministic), progress=bar,
                                        overrides=dict(cfg.overrides))
        c = ckpt["config"] or {}
        scenario = cfg.scenario or c.get("env", {}).get("scenario", "?")
        algo = label(ckpt["algorithm"])
        bar.write(summary_markdown(res.summary, title=f"{algo} seed {c.get('seed')} ({path})"))
        runs.append({"checkpoint": path, "algorithm": ckpt["algorithm"], "scenario": scenario, "seed": c.get("seed"),
                     "frames": ckpt["frames"], "episodes": len(res.seeds), "summary": res.summary})
        grouped.setdefault(scenario, {}).setdefault(algo, []).append(res.summary)
    scenarios = list(grouped) or list(cfg.scenarios) or ([cfg.scenario] if cfg.scenario else [])
    if reference and len(scenarios) != len(ref_scenarios):
        bar.total += len(reference) * (len(scenarios) - len(ref_scenarios)) * int(cfg.episodes)
        bar.refresh()
    for scenario in scenarios:
        for d in reference:  # deterministic drivers: one row each, same seeds and metrics
            t = time.perf_counter()
            res = evaluate_reference(str(d), scenario, episodes=int(cfg.episodes), n_av=int(cfg.n_av),
                                     progress=bar, env_kwargs=env_kwargs)
            wall = time.perf_counter() - t
            bar.write(summary_markdown(res.summary, title=f"{REFERENCE_NAMES[d]} on {scenario} ({len(res.seeds)} "
                                                          f"episodes, {wall:.0f} s)"))
            runs.append({"reference": str(d), "scenario": scenario, "episodes": len(res.seeds), "wall_s": wall,
                         "summary": res.summary})
            grouped.setdefault(scenario, {})[REFERENCE_NAMES[d]] = [res.summary]
    bar.close()
    results = {s: {a: aggregate_seeds(v, confidence=float(cfg.confidence)) for a, v in by_a.items()}
               for s, by_a in grouped.items()}
    paths = write_results(results, out_dir, stem=cfg.stem)
    (out_dir / "runs.json").write_text(json.dumps(runs, indent=2) + "\n")
    print(f"\nMean and {100 * cfg.confidence:.0f} % CI over training seeds, {cfg.episodes} evaluation episodes each:\n")
    print(markdown_table(results), flush=True)
    print(f"\nwritten: {', '.join(str(p) for p in paths.values())}", flush=True)


if __name__ == "__main__":
    main()
