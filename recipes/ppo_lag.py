"""PPO-Lagrangian: constrained PPO (task return subject to a mean safety cost), same env and GCN networks as CPPO.

    python recipes/ppo_lag.py
    python recipes/ppo_lag.py loss.cost_limit=0.01 -m seed=0,1,2

Per iteration: collect -> cost + task/cost GAEs -> dual ascent on the Lagrange multiplier -> clipped PPO on the
Lagrangian advantage over uniform minibatches. See docs/recipes.md.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

from drs_torchrl.training.config import to_schema  # importing it registers the YAML's schema before Hydra composes


@hydra.main(config_path="config", config_name="ppo_lag", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.training import Run, TrainingStopped

    to_schema(cfg, recipe="ppo_lag")  # every section's range checks (Hydra refused typos, wrong types, missing values)

    try:
        # validate, seed, run folder, logger, resume point;
        # leaving the block (an error included) restores the signal handlers and torch's thread count
        with Run.start(cfg, recipe="ppo_lag") as run:
            train(cfg, run)
    except TrainingStopped as stop:  # SIGINT/SIGTERM, a dead or hung collection worker: a checkpoint is written
        print(stop, flush=True)  # why, the checkpoint and the resume command
        raise SystemExit(stop.exit_code) from None  # 128 + signal (the shell's convention), 1 for a dead or hung worker


def train(cfg: DictConfig, run) -> None:
    """The recipe's training loop on a started :class:`~drs_torchrl.training.Run`."""
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

    from drs_torchrl.contract import Keys
    from drs_torchrl.training import TrainingStats, decision_dt, make_env_factory, optimise_epochs, scale_rewards_
    from drs_torchrl.training.updates import make_optimizer, set_scheduled_lr

    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)  # task actor, critic, cost critic

    loss = run.algorithm.build_loss(cfg, actor, modules)  # PPOLagrangianLoss(**cfg.loss)
    optim = make_optimizer(cfg, loss)  # Adam at cfg.optim.lr (fused kernel: cfg.optim.fused)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(int(cfg.collector.frames_per_batch)),
                                    sampler=SamplerWithoutReplacement(), batch_size=int(cfg.optim.minibatch_size))

    stats = TrainingStats(decision_dt(cfg))
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    collector = run.make_collector(env_factory, actor, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
        log = stats.update(batch)  # raw rewards: logged returns stay in the paper's units

        scale_rewards_(batch, cfg.loss.reward_scale, keys=[("next", *Keys.reward)])  # the cost stays raw
        with torch.no_grad():
            loss.compute_advantages(batch)  # cost, task GAE, cost GAE, Lagrangian advantage
        log["train/mean_cost"] = float(loss.mean_cost(batch))
        log["train/lagrange_multiplier"] = float(loss.update_multiplier(batch))
        buffer.empty()
        buffer.extend(batch.reshape(-1))
        log["loss/lr"] = set_scheduled_lr(cfg, optim, it / run.n_iters)  # cfg.optim.lr_schedule (constant by default)
        losses = optimise_epochs(loss, buffer, optim, epochs=cfg.optim.epochs, max_grad_norm=cfg.optim.max_grad_norm,
                                 max_bad_steps=cfg.optim.max_bad_steps, target_kl=cfg.optim.target_kl)
        collector.update_policy_weights_()

        log.update(losses)
        run.end_iteration(log, show={"lam": "train/lagrange_multiplier"})  # log, checkpoint, progress bar
    run.finish(actor)  # last.pt, final evaluation, close


if __name__ == "__main__":
    main()
