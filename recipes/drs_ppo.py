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
import torch
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="drs_ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.data import RiskRolloutMinibatcher
    from drs_torchrl.objectives import ParameterNormProjection
    from drs_torchrl.training import (
        Run, TrainingStats, cfg_kwargs, decision_dt, make_env_factory, optimise_epochs, scale_rewards_,
    )

    run = Run.start(cfg, recipe="drs_ppo")  # validate, seed, run folder, logger, resume point

    # Environment with risk and alpha (one SUMO per worker), the hybrid actor and both critics
    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)

    # Learner: DualPPOLoss (cfg.loss, both GAEs), Adam, and the norm projection of task (C) and safety (rho * C)
    loss = run.algorithm.build_loss(cfg, actor, modules)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    projection = None
    if cfg.projection.enabled and cfg.projection.max_norm is not None:  # a fixed C (the paper's preset: 12)
        projection = ParameterNormProjection(modules["task_actor"], modules["safety_actor"],
                                             max_norm=cfg.projection.max_norm, ratio=cfg.projection.safety_ratio)
    elif cfg.projection.enabled:  # C from the initial norms: inactive at initialisation (docs/learner.md)
        projection = ParameterNormProjection.from_initial_norms(modules["task_actor"], modules["safety_actor"],
                                                                ratio=cfg.projection.safety_ratio,
                                                                headroom=cfg.projection.headroom)
    minibatcher = RiskRolloutMinibatcher(int(cfg.optim.minibatch_size), **cfg_kwargs(cfg.sampler))

    stats = TrainingStats(decision_dt(cfg), high_risk=cfg.alpha.tau_risk)
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    collector = run.make_collector(env_factory, actor, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
        log = stats.update(batch)  # raw rewards: logged returns stay in the paper's units

        scale_rewards_(batch, cfg.loss.reward_scale)
        with torch.no_grad():
            loss.estimate_advantages(batch)  # both GAEs on the whole rollout, before minibatching
        minibatcher.set_rollout(batch)
        # risk-prioritised minibatches with "priority_weight" IS weights; the norm projection after every step
        losses = optimise_epochs(loss, minibatcher, optim, epochs=cfg.optim.epochs,
                                 max_grad_norm=cfg.optim.max_grad_norm, after_step=projection,
                                 max_bad_steps=cfg.optim.max_bad_steps)
        collector.update_policy_weights_()

        log.update(losses)
        run.end_iteration(log, show={"alpha": "train/alpha"})  # log, checkpoint, progress bar
    run.finish(actor)  # last.pt, final evaluation, close


if __name__ == "__main__":
    main()
