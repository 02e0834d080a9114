"""Watch two policies drive the same evaluation episode: a side-by-side top-down GIF.

    python recipes/render_episode.py 'checkpoints=[<drs run>/checkpoints/last.pt, <cppo run>/checkpoints/last.pt]' \
        'labels=[DRS-PPO, CPPO]' seed_index=0 out=docs/img/lveb_drs_vs_cppo.gif

Each checkpoint's env and policy are rebuilt from the config stored in it, as `evaluate_checkpoint` does (same
transforms and network sizes; `overrides` default `env.horizon: null`, the full scenario horizon that the evaluation
plays: `env.train_horizon` only caps the training collection). Every checkpoint plays the same episode seed (the
`seed_index`-th evaluation seed of its scenario, or an explicit `seed`) with deterministic actions, rendered one frame
per decision (drs_torchrl.evaluation.video). The panels are stacked top to bottom in the order of `checkpoints`,
the shorter episode holding its last frame, and written as a GIF (plus its last frame as a PNG). With
`wandb_run_dir` the GIF is also logged to an offline W&B run in that folder.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

NAMES = {"drs_ppo": "DRS-PPO", "cppo": "CPPO", "ppo_lag": "PPO-Lag", "cdqn": "CDQN", "cd3qn": "CD3QN"}


def load_run(path: str, overrides: dict):
    """``(algorithm, config, env, actor)`` of a checkpoint, rebuilt like ``training.evaluate_checkpoint``."""
    from drs_torchrl.training import build_policy, load_checkpoint, make_env_factory

    ckpt = load_checkpoint(path)
    algorithm, cfg = ckpt["algorithm"], json.loads(json.dumps(ckpt["config"] or {}))  # deep copy
    for dotted, value in overrides.items():
        node = cfg
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    env = make_env_factory(cfg, algorithm)()  # training=False: the full horizon, not env.train_horizon
    actor, modules = build_policy(algorithm, cfg, env.full_action_spec)
    load_checkpoint(path, algorithm=algorithm, components={f"model.{k}": m for k, m in modules.items()})
    return algorithm, cfg, env, actor


@hydra.main(config_path="config", config_name="render_episode", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.evaluation import env_step_length, evaluation_seeds
    from drs_torchrl.evaluation.video import episode_frames, save_gif, side_by_side

    torch.set_num_threads(int(cfg.torch_threads))
    paths = [str(p) for p in cfg.checkpoints]
    if len(paths) not in (1, 2):
        raise ValueError(f"checkpoints: give one or two checkpoints to render, got {len(paths)}.")
    if cfg.labels is not None and len(cfg.labels) != len(paths):
        raise ValueError(f"labels: {len(cfg.labels)} names for {len(paths)} checkpoints.")
    overrides = OmegaConf.to_container(cfg.overrides, resolve=True) or {}

    # 1. play the same episode with every checkpoint, one frame per decision
    episodes, seed = [], None
    for i, path in enumerate(paths):
        algorithm, run_cfg, env, actor = load_run(path, overrides)
        try:
            scenario = run_cfg["env"]["scenario"]
            ep_seed = int(cfg.seed) if cfg.seed is not None else evaluation_seeds(scenario, int(cfg.seed_index) + 1)[-1]
            if seed is not None and ep_seed != seed:
                raise ValueError(f"{path} is a {scenario} run: its evaluation seed {ep_seed} differs from {seed}; "
                                 "render checkpoints of one scenario, or pass an explicit seed=...")
            seed = ep_seed
            label = str(cfg.labels[i]) if cfg.labels is not None else NAMES.get(algorithm, algorithm)
            frames = episode_frames(env, actor, seed, deterministic=bool(cfg.deterministic), size=tuple(cfg.size),
                                    title=f"{label} | {scenario} seed {seed}", trajectories=bool(cfg.trajectories),
                                    follow=None if cfg.follow is None else float(cfg.follow))
            dt = env_step_length(env)
        finally:
            env.close()
        episodes.append((label, frames))
        print(f"{label}: {len(frames) - 1} decisions ({(len(frames) - 1) * dt:.1f} s) on {scenario} seed {seed}"
              f" ({path})", flush=True)

    # 2. stack the panels and write the GIF (+ the last frame as a PNG)
    if len(episodes) == 2:
        stacked = side_by_side(episodes[0][1], episodes[1][1], labels=[episodes[0][0], episodes[1][0]])
    else:
        stacked = episodes[0][1]
    out = save_gif(stacked, cfg.out, fps=float(cfg.fps))
    print(f"written: {out} ({len(stacked)} frames, {out.stat().st_size / 1e6:.2f} MB)", flush=True)
    if cfg.still:
        from PIL import Image

        still = out.with_name(out.stem + "_last.png")
        Image.fromarray(stacked[-1]).save(still)
        print(f"written: {still}", flush=True)

    # 3. optionally log it to an offline W&B run
    if cfg.wandb_run_dir:
        os.environ["WANDB_MODE"] = "offline"
        import wandb

        run_dir = Path(str(cfg.wandb_run_dir))
        run_dir.mkdir(parents=True, exist_ok=True)
        run = wandb.init(project=str(cfg.wandb_project), dir=str(run_dir), mode="offline", job_type="render",
                         name=f"render_{out.stem}", config={"checkpoints": paths, "seed": seed,
                                                            "labels": [e[0] for e in episodes]})
        run.log({"episode": wandb.Video(str(out), format="gif", caption=" vs ".join(e[0] for e in episodes))})
        run.finish()
        print(f"logged to the offline W&B run in {run_dir}", flush=True)


if __name__ == "__main__":
    main()
