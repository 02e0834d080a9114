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


@hydra.main(config_path="config", config_name="reference", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.evaluation import (
        REFERENCE_NAMES as NAMES,
        aggregate_seeds,
        evaluate_reference,
        markdown_table,
        summary_markdown,
        write_results,
    )
    from drs_torchrl.training import hydra_run_dir

    torch.set_num_threads(int(cfg.torch_threads))
    out_dir = hydra_run_dir()
    scenarios = list(cfg.scenarios) if cfg.scenarios else [cfg.scenario]
    env_kwargs = OmegaConf.to_container(cfg.env_kwargs, resolve=True)
    results, runs = {}, []
    for sc in scenarios:
        for d in cfg.drivers:
            t = time.perf_counter()
            res = evaluate_reference(str(d), sc, episodes=int(cfg.episodes), n_av=int(cfg.n_av),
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
