"""DRS-PPO: Dynamic Residual Safe PPO (the paper's method) on a MASCS scenario.

    python recipes/drs_ppo.py                                   # the main job: LVEB, 2 AVs, a few minutes on 2 CPUs
    python recipes/drs_ppo.py env.scenario=ij collector.num_workers=2
    python recipes/drs_ppo.py -m seed=0,1,2                     # a seed sweep
    python recipes/drs_ppo.py resume=outputs/<run>/checkpoints/ckpt_000010.pt

Pipeline, top to bottom: env + DCZRiskAnnotator (risk) + AlphaScheduler (alpha) -> hybrid actor (task head + a
safety head of 27 % of its size, mixed by alpha) -> collector -> two GAEs (task and safety rewards) ->
risk-prioritised on-policy minibatches with IS weights -> DualPPOLoss -> Adam step -> parameter-norm projection.
Logs to offline W&B, checkpoints every `checkpoint.interval` iterations, evaluates at the end. See docs/recipes.md.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from drs_torchrl.training.config import to_schema  # importing it registers the YAML's schema before Hydra composes


@hydra.main(config_path="config", config_name="drs_ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.training import Run, TrainingStopped

    to_schema(cfg, recipe="drs_ppo")  # every section's range checks (Hydra refused typos, wrong types, missing values)

    try:
        # validate, seed, run folder, logger, resume point;
        # leaving the block (an error included) restores the signal handlers and torch's thread count
        with Run.start(cfg, recipe="drs_ppo") as run:
            train(cfg, run)
    except TrainingStopped as stop:  # SIGINT/SIGTERM, a dead or hung collection worker: a checkpoint is written
        print(stop, flush=True)  # why, the checkpoint and the resume command
        raise SystemExit(stop.exit_code) from None  # 128 + signal (the shell's convention), 1 for a dead or hung worker


def train(cfg: DictConfig, run) -> None:
    """The recipe's training loop on a started :class:`~drs_torchrl.training.Run`."""
    from drs_torchrl.training import TrainingStats, decision_dt, make_env_factory
    from drs_torchrl.training.updates import DualPPOUpdate, make_optimizer

    # Environment with risk and alpha (one SUMO per worker), the hybrid actor and both critics
    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)

    # Learner: DualPPOLoss (cfg.loss, both GAEs), Adam; the update of an iteration: rewards x cfg.loss.reward_scale
    # -> both GAEs on the rollout -> risk-prioritised minibatches with IS weights (cfg.sampler) -> cfg.optim.epochs
    # of guarded Adam steps, each followed by the norm projection of task (C) and safety (rho * C) (cfg.projection)
    loss = run.algorithm.build_loss(cfg, actor, modules)
    optim = make_optimizer(cfg, loss)  # Adam at cfg.optim.lr (fused kernel: cfg.optim.fused)
    update = DualPPOUpdate(cfg, loss, optim, modules)

    stats = TrainingStats(decision_dt(cfg), high_risk=cfg.alpha.tau_risk)
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    collector = run.make_collector(env_factory, actor, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
        log = stats.update(batch)  # raw rewards: logged returns stay in the paper's units
        log.update(update(batch, progress=it / run.n_iters))  # progress: cfg.optim.lr_schedule
        collector.update_policy_weights_()
        run.end_iteration(log, show={"alpha": "train/alpha"})  # log, checkpoint, progress bar
    run.finish(actor)  # last.pt, final evaluation, close


if __name__ == "__main__":
    main()
