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

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf


@hydra.main(config_path="config", config_name="drs_ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from tqdm.auto import tqdm

    from drs_torchrl.data import RiskRolloutMinibatcher
    from drs_torchrl.evaluation import env_step_length
    from drs_torchrl.objectives import DualPPOLoss, ParameterNormProjection
    from drs_torchrl.training import (
        Checkpointer, TrainingStats, build_policy, end_iteration, final_evaluation, make_env_factory,
        make_run_collector, optimise_epochs, scale_rewards_, seed_iteration, start_run, step_discount,
    )

    algorithm = cfg.algorithm
    run_dir, run_logger, start_iter, frames = start_run(cfg, algorithm)

    # Environment with risk and alpha (one SUMO per worker), the hybrid actor and both critics
    env_factory = make_env_factory(cfg, algorithm, training=True)
    probe = env_factory()
    dt = env_step_length(probe)  # the decision step (s)
    probe.close()
    actor, modules = build_policy(algorithm, cfg)
    gamma = step_discount(dt, gamma=cfg.loss.gamma, gamma_per_second=cfg.loss.gamma_per_second)

    # Learner: DualPPOLoss, Adam, and the norm projection of task (C) and safety (rho * C) parameters
    loss = DualPPOLoss(
        actor, modules["critic"], modules.get("safety_critic"), ratio_mode=cfg.loss.ratio_mode,
        clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff, critic_coeff=cfg.loss.critic_coeff,
        loss_critic_type=cfg.loss.loss_critic_type, normalize_advantage=cfg.loss.normalize_advantage,
        gamma=gamma, lmbda=cfg.loss.lmbda,
    )
    loss.make_value_estimator(gamma=gamma, lmbda=cfg.loss.lmbda)  # both GAEs, built before any resume
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    projection = None
    if cfg.projection.enabled and cfg.projection.max_norm is not None:  # a fixed C (the paper's preset: 12)
        projection = ParameterNormProjection(modules["task_actor"], modules["safety_actor"],
                                             max_norm=cfg.projection.max_norm, ratio=cfg.projection.safety_ratio)
    elif cfg.projection.enabled:  # C from the initial norms: inactive at initialisation (docs/learner.md)
        projection = ParameterNormProjection.from_initial_norms(modules["task_actor"], modules["safety_actor"],
                                                                ratio=cfg.projection.safety_ratio,
                                                                headroom=cfg.projection.headroom)
    minibatcher = RiskRolloutMinibatcher(int(cfg.optim.minibatch_size), kappa=cfg.sampler.kappa,
                                         beta=cfg.sampler.beta, floor=cfg.sampler.floor,
                                         without_replacement=cfg.sampler.without_replacement)

    stats = TrainingStats(dt, high_risk=cfg.alpha.tau_risk)
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    checkpointer = Checkpointer(run_dir, algorithm, components, OmegaConf.to_container(cfg, resolve=True),
                                cfg.checkpoint.interval)
    fpb = int(cfg.collector.frames_per_batch)
    collector, n_iters = make_run_collector(cfg, env_factory, actor, checkpointer, start_iter)

    pbar = tqdm(total=n_iters * fpb, initial=frames, unit="frames", disable=not cfg.progress, desc=algorithm)
    data_iter = iter(collector)
    for it in range(start_iter, n_iters):
        t0 = time.perf_counter()
        seed_iteration(collector, cfg.seed, it)
        batch = next(data_iter)
        t_collect = time.perf_counter() - t0
        frames += batch.numel()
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
        end_iteration(log, iteration=it + 1, frames=frames, batch_frames=batch.numel(), t0=t0, t_collect=t_collect,
                      modules=modules, run_logger=run_logger, checkpointer=checkpointer, pbar=pbar,
                      show={"alpha": "train/alpha"})
    pbar.close()
    collector.shutdown()
    last = checkpointer.save(n_iters, frames, name="last.pt")
    print(f"checkpoint: {last}", flush=True)
    final_evaluation(cfg, algorithm, actor, run_dir, run_logger, step=frames)
    run_logger.close()


if __name__ == "__main__":
    main()
