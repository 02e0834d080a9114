"""CPPO: centralised PPO over the same GCN task network as DRS-PPO, with TorchRL's ``ClipPPOLoss`` (masked).

    python recipes/ppo.py                                   # LVEB, 2 AVs, default budget
    python recipes/ppo.py env.scenario=opi -m seed=0,1,2    # a seed sweep
    python recipes/ppo.py resume=outputs/<run>/checkpoints/ckpt_000010.pt

Same environment (with the DCZ risk annotator, so masks and logged risk match DRS-PPO), same task network, same
metrics; only the learner differs. See docs/recipes.md.
"""

from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf


@hydra.main(config_path="config", config_name="ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
    from tqdm.auto import tqdm

    from drs_torchrl.evaluation import env_step_length
    from drs_torchrl.objectives import make_cppo_loss
    from drs_torchrl.training import (
        Checkpointer, TrainingStats, build_policy, end_iteration, final_evaluation, make_env_factory,
        make_run_collector, optimise_epochs, scale_rewards_, seed_iteration, start_run, step_discount,
    )

    algorithm = cfg.algorithm
    run_dir, run_logger, start_iter, frames = start_run(cfg, algorithm)

    # Environment (one SUMO per worker) and the networks
    env_factory = make_env_factory(cfg, algorithm, training=True)
    probe = env_factory()
    dt = env_step_length(probe)  # the decision step (s)
    probe.close()
    actor, modules = build_policy(algorithm, cfg)
    gamma = step_discount(dt, gamma=cfg.loss.gamma, gamma_per_second=cfg.loss.gamma_per_second)

    # Loss: TorchRL's ClipPPOLoss on the per-agent keys with GAE; finished agents masked out of the loss, the
    # advantage standardisation and the logged diagnostics (MaskedClipPPOLoss)
    loss = make_cppo_loss(
        actor, modules["critic"], clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
        critic_coeff=cfg.loss.critic_coeff, loss_critic_type=cfg.loss.loss_critic_type,
        normalize_advantage=cfg.loss.normalize_advantage, gamma=gamma, lmbda=cfg.loss.lmbda,
    )
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    fpb = int(cfg.collector.frames_per_batch)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(fpb), sampler=SamplerWithoutReplacement(),
                                    batch_size=int(cfg.optim.minibatch_size))

    stats = TrainingStats(dt)
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    checkpointer = Checkpointer(run_dir, algorithm, components, OmegaConf.to_container(cfg, resolve=True),
                                cfg.checkpoint.interval)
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
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        buffer.empty()
        buffer.extend(batch.reshape(-1))
        losses = optimise_epochs(loss, buffer, optim, epochs=cfg.optim.epochs, max_grad_norm=cfg.optim.max_grad_norm,
                                 max_bad_steps=cfg.optim.max_bad_steps)
        collector.update_policy_weights_()

        log.update(losses)
        end_iteration(log, iteration=it + 1, frames=frames, batch_frames=batch.numel(), t0=t0, t_collect=t_collect,
                      modules=modules, run_logger=run_logger, checkpointer=checkpointer, pbar=pbar)
    pbar.close()
    collector.shutdown()
    last = checkpointer.save(n_iters, frames, name="last.pt")
    print(f"checkpoint: {last}", flush=True)
    final_evaluation(cfg, algorithm, actor, run_dir, run_logger, step=frames)
    run_logger.close()


if __name__ == "__main__":
    main()
