"""CPPO: centralised PPO over the same GCN task network as DRS-PPO, with TorchRL's ``ClipPPOLoss`` (masked).

    python recipes/ppo.py                                   # LVEB, 2 AVs, default budget
    python recipes/ppo.py env.scenario=opi -m seed=0,1,2    # a seed sweep
    python recipes/ppo.py resume=outputs/<run>/checkpoints/ckpt_000010.pt

Same environment (with the DCZ risk annotator, so masks and logged risk match DRS-PPO), same task network, same
metrics; only the learner differs. See docs/recipes.md.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

    from drs_torchrl.training import Run, TrainingStats, decision_dt, make_env_factory, optimise_epochs, scale_rewards_

    run = Run.start(cfg, recipe="ppo")  # validate, seed, run folder, logger, resume point

    # Environment (one SUMO per worker) and the networks
    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)

    # Loss: TorchRL's ClipPPOLoss on the per-agent keys with GAE (cfg.loss); finished agents masked out of the loss,
    # the advantage standardisation and the logged diagnostics (MaskedClipPPOLoss)
    loss = run.algorithm.build_loss(cfg, actor, modules)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(int(cfg.collector.frames_per_batch)),
                                    sampler=SamplerWithoutReplacement(), batch_size=int(cfg.optim.minibatch_size))

    stats = TrainingStats(decision_dt(cfg))
    components = {**{f"model.{k}": m for k, m in modules.items()}, "loss": loss, "optim": optim, "stats": stats}
    collector = run.make_collector(env_factory, actor, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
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
        run.end_iteration(log)  # log, checkpoint, progress bar
    run.finish(actor)  # last.pt, final evaluation, close


if __name__ == "__main__":
    main()
