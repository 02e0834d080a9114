"""Evaluate the reference drivers on a scenario's fixed evaluation seeds with the same metrics as checkpoints.

    python recipes/reference.py                                   # scripted + sumo + keep on LVEB, 200 episodes
    python recipes/reference.py scenario=opi 'drivers=[scripted,sumo]' episodes=50
    python recipes/reference.py 'scenarios=[lveb,opi,rpc,ij]' episodes=200

Drivers: ``scripted`` (the look-ahead rule drs_torchrl.envs.reference.LookAheadDriver on the observation),
``sumo`` (SUMO's own driver model moves the AVs: make_env(..., av_driver="sumo")), ``keep`` (every AV keeps its
speed). Each driver is one row (one "seed": the drivers are deterministic) of the usual results table; writes
<stem>.md/.json/.csv in the output dir and prints it.
"""

from __future__ import annotations

import json
import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

NAMES = {"scripted": "Scripted look-ahead", "sumo": "SUMO driver", "keep": "Keep speed"}


def evaluate_driver(driver: str, scenario: str, *, episodes: int = 200, n_av: int = 2, progress: bool = False,
                    env_kwargs: dict | None = None):
    """One reference driver on the first ``episodes`` evaluation seeds of ``scenario``: an ``EvaluationResult``."""
    from drs_torchrl.envs import make_env
    from drs_torchrl.envs.reference import REFERENCE_DRIVERS, HoldPolicy, LookAheadDriver
    from drs_torchrl.evaluation import evaluate_policy

    if driver not in REFERENCE_DRIVERS:
        raise ValueError(f"unknown driver {driver!r}; expected one of {REFERENCE_DRIVERS}")
    kw = dict(env_kwargs or {})
    if driver == "sumo":
        kw["av_driver"] = "sumo"
    env = make_env(scenario, n_av=n_av, **kw)
    try:
        policy = LookAheadDriver.for_scenario(scenario) if driver == "scripted" else HoldPolicy()
        return evaluate_policy(env, policy, episodes=episodes, scenario=scenario, progress=progress)
    finally:
        env.close()


@hydra.main(config_path="config", config_name="reference", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.evaluation import aggregate_seeds, markdown_table, summary_markdown, write_results
    from drs_torchrl.training import hydra_run_dir

    torch.set_num_threads(int(cfg.torch_threads))
    out_dir = hydra_run_dir()
    scenarios = list(cfg.scenarios) if cfg.scenarios else [cfg.scenario]
    env_kwargs = OmegaConf.to_container(cfg.env_kwargs, resolve=True)
    results, runs = {}, []
    for sc in scenarios:
        for d in cfg.drivers:
            t = time.perf_counter()
            res = evaluate_driver(str(d), sc, episodes=int(cfg.episodes), n_av=int(cfg.n_av),
                                  progress=bool(cfg.progress), env_kwargs=env_kwargs)
            wall = time.perf_counter() - t
            print(summary_markdown(res.summary, title=f"{NAMES[d]} on {sc} ({len(res.seeds)} episodes, {wall:.0f} s)"),
                  flush=True)
            results.setdefault(sc, {})[NAMES[d]] = aggregate_seeds([res.summary])
            runs.append({"driver": str(d), "scenario": sc, "episodes": len(res.seeds), "wall_s": wall,
                         "summary": res.summary})
    paths = write_results(results, out_dir, stem=cfg.stem)
    (out_dir / "runs.json").write_text(json.dumps(runs, indent=2) + "\n")
    print(f"\nReference drivers, {cfg.episodes} evaluation episodes each:\n")
    print(markdown_table(results), flush=True)
    print(f"\nwritten: {', '.join(str(p) for p in paths.values())}", flush=True)


if __name__ == "__main__":
    main()
