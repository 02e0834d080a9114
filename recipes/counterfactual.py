"""Were a checkpoint's crashes avoidable, and by what? Counterfactual replays of every collision.

    python recipes/counterfactual.py checkpoint=outputs/<run>/checkpoints/last.pt episodes=40

Plays greedy episodes on validation seeds, then replays each AV collision from its seed and recorded actions up to
0.5, 1, 2, 3 s before the contact and from the DCZ's warning, and branches with the crashing AV driven by the safety
head alone, the hardest legal brake or the scripted reference driver (the other AVs keep the policy). Each crash is
classified as avoidable by braking at the warning (the reaction is missing), avoidable only earlier (too fast or too
close) or not avoidable by the AV (with who hit whom). Prints the table and writes counterfactual.md / .json.
"""

from __future__ import annotations

import json

import hydra
import torch
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="counterfactual", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from dataclasses import asdict

    from drs_torchrl.evaluation.counterfactual import crash_table, explain_crashes
    from drs_torchrl.training import hydra_run_dir, load_policy

    torch.set_num_threads(int(cfg.torch_threads))
    env, actor, ckpt = load_policy(cfg.checkpoint)
    algorithm, run_cfg = ckpt["algorithm"], ckpt["config"]
    scenario = run_cfg["env"]["scenario"]
    seeds = range(int(cfg.first_seed), int(cfg.first_seed) + int(cfg.episodes))
    ks = tuple(float(k) for k in cfg.ks)
    try:
        cases = explain_crashes(env, actor, seeds, scenario, ks=ks, tau=float(cfg.tau_risk),
                                controllers=tuple(cfg.controllers), progress=bool(cfg.progress))
    finally:
        env.close()
    title = f"{algorithm} on {scenario}, {cfg.episodes} greedy episodes from seed {cfg.first_seed} ({cfg.checkpoint})"
    text = crash_table(cases, ks, title)
    print(text, flush=True)
    out = hydra_run_dir()
    (out / "counterfactual.md").write_text(text)
    rows = [{**asdict(c), "avoided": {f"{k[0]}@{k[1]}": v for k, v in c.avoided.items()}} for c in cases]
    (out / "counterfactual.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
