"""CPPO: centralised PPO over the same GCN task network as DRS-PPO, with TorchRL's ``ClipPPOLoss`` (masked).

    python recipes/ppo.py                                   # LVEB, 2 AVs, default budget
    python recipes/ppo.py env.scenario=opi -m seed=0,1,2    # a seed sweep
    python recipes/ppo.py resume=outputs/<run>/checkpoints/ckpt_000010.pt

Same environment (with the DCZ risk annotator, so masks and logged risk match DRS-PPO), same task network, same
metrics; only the learner differs. See docs/recipes.md.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from drs_torchrl.training.config import to_schema  # importing it registers the YAML's schema before Hydra composes


@hydra.main(config_path="config", config_name="ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.training import Run, TrainingStopped

    to_schema(cfg, recipe="ppo")  # every section's range checks (Hydra refused typos, wrong types, missing values)

    try:
        # validate, seed, run folder, logger, resume point;
        # leaving the block (an error included) restores the signal handlers and torch's thread count
        with Run.start(cfg, recipe="ppo") as run:
            train(cfg, run)
    except TrainingStopped as stop:  # SIGINT/SIGTERM, a dead or hung collection worker: a checkpoint is written
        print(stop, flush=True)  # why, the checkpoint and the resume command
        raise SystemExit(stop.exit_code) from None  # 128 + signal (the shell's convention), 1 for a dead or hung worker


def train(cfg: DictConfig, run) -> None:
    """The recipe's training loop on a started :class:`~drs_torchrl.training.Run`."""
    from drs_torchrl.training import TrainingStats, decision_dt, make_env_factory
    from drs_torchrl.training.updates import PPOUpdate, make_optimizer

    # Environment (one SUMO per worker) and the networks
    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)

    # Loss: TorchRL's ClipPPOLoss on the per-agent keys with GAE (cfg.loss); finished agents masked out of the loss,
    # the advantage standardisation and the logged diagnostics (MaskedClipPPOLoss). The update of an iteration:
    # rewards x cfg.loss.reward_scale -> GAE on the rollout -> uniform minibatches -> cfg.optim.epochs of Adam steps
    loss = run.algorithm.build_loss(cfg, actor, modules)
    optim = make_optimizer(cfg, loss)  # Adam at cfg.optim.lr (fused kernel: cfg.optim.fused)
    update = PPOUpdate(cfg, loss, optim)

    stats = TrainingStats(decision_dt(cfg))
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    collector = run.make_collector(env_factory, actor, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
        log = stats.update(batch)  # raw rewards: logged returns stay in the paper's units
        log.update(update(batch, progress=it / run.n_iters))  # progress: cfg.optim.lr_schedule
        collector.update_policy_weights_()
        run.end_iteration(log)  # log, checkpoint, progress bar
    run.finish(actor)  # last.pt, final evaluation, close


if __name__ == "__main__":
    main()
