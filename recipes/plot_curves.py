"""Training curves per algorithm with 95 % confidence bands over seeds, from the runs' history.jsonl.

    python recipes/plot_curves.py 'runs={DRS-PPO: multirun/drs_ppo_lveb_*/s*, CPPO: multirun/cppo_lveb_*/s*}' \
        metric=train/task_return out=curves.png

`runs` maps a label to a glob of run folders (one per seed); `metric` is any logged key.
"""

from __future__ import annotations

import glob

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="plot_curves", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.evaluation import load_history, plot_training_curves

    curves = {}
    for label, pattern in cfg.runs.items():
        dirs = sorted(glob.glob(str(pattern)))
        if not dirs:
            raise FileNotFoundError(f"runs.{label}: the pattern {pattern!r} matches no run folder.")
        curves[label] = [load_history(d, cfg.metric) for d in dirs]
    path = plot_training_curves(curves, cfg.out, ylabel=cfg.ylabel or cfg.metric, title=cfg.title)
    print(f"written: {path}", flush=True)


if __name__ == "__main__":
    main()
