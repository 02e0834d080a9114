"""CDQN and CD3QN (double + dueling): the value-based baselines over the same GCN and environment.

    python recipes/dqn.py                        # CDQN on LVEB
    python recipes/dqn.py algorithm=cd3qn        # double + dueling
    python recipes/dqn.py algorithm=cd3qn buffer.risk_prioritized=true -m seed=0,1,2

Per iteration: collect with a masked e-greedy policy -> extend the replay -> `optim.updates_per_batch` DQNLoss
steps (target network by soft or hard updates) -> anneal epsilon. Greedy actions at evaluation. See docs/recipes.md.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

from drs_torchrl.training.config import to_schema  # importing it registers the YAML's schema before Hydra composes


@hydra.main(config_path="config", config_name="dqn", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from drs_torchrl.training import Run, TrainingStopped

    to_schema(cfg, recipe="dqn")  # every section's range checks (Hydra refused typos, wrong types, missing values)

    try:
        # algorithm=cdqn or cd3qn; validate, seed, run folder, logger, resume point;
        # leaving the block (an error included) restores the signal handlers and torch's thread count
        with Run.start(cfg, recipe="dqn") as run:
            train(cfg, run)
    except TrainingStopped as stop:  # SIGINT/SIGTERM, a dead or hung collection worker: a checkpoint is written
        print(stop, flush=True)  # why, the checkpoint and the resume command
        raise SystemExit(stop.exit_code) from None  # 128 + signal (the shell's convention), 1 for a dead or hung worker


def train(cfg: DictConfig, run) -> None:
    """The recipe's training loop on a started :class:`~drs_torchrl.training.Run`."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.objectives import HardUpdate, SoftUpdate

    from drs_torchrl.data import make_risk_replay_buffer
    from drs_torchrl.modules.qnets import make_egreedy_policy
    from drs_torchrl.training import (
        LossAverager, ReplayContents, StepGuard, TrainingStats, action_spec, decision_dt, make_env_factory,
    )
    from drs_torchrl.training.updates import make_optimizer

    env_factory = make_env_factory(cfg, cfg.algorithm, training=True)
    actor, modules = run.algorithm.build_policy(cfg)  # greedy QValueActor (evaluation policy)
    explore = make_egreedy_policy(actor, action_spec(cfg), eps_init=cfg.exploration.eps_init,
                                  eps_end=cfg.exploration.eps_end,
                                  annealing_num_steps=cfg.exploration.annealing_frames)

    loss = run.algorithm.build_loss(cfg, actor, modules)  # DQNLoss (double for cd3qn unless double_dqn says)
    if cfg.loss.target_update == "soft":
        target_updater = SoftUpdate(loss, tau=cfg.loss.tau)
    else:
        target_updater = HardUpdate(loss, value_network_update_interval=cfg.loss.hard_update_interval)
    optim = make_optimizer(cfg, loss)  # Adam at cfg.optim.lr (fused kernel: cfg.optim.fused)
    # skips non-finite steps; optim.max_bad_steps of them in a row (across iterations) stop the run (NonFiniteError)
    guard = StepGuard(optim, max_bad_steps=int(cfg.optim.get("max_bad_steps", 3)))
    if cfg.buffer.risk_prioritized:
        buffer = make_risk_replay_buffer(cfg.buffer.size, batch_size=cfg.buffer.batch_size, kappa=cfg.buffer.kappa,
                                         beta=cfg.buffer.beta)
    else:
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer.size), batch_size=cfg.buffer.batch_size)

    stats = TrainingStats(decision_dt(cfg))
    components = {**{f"model.{k}": m for k, m in modules.items()}, "explore": explore, "loss": loss, "optim": optim,
                  "stats": stats, "replay": ReplayContents(buffer)}
    collector = run.make_collector(env_factory, explore, components)  # resumes cfg.resume into the components

    for it, batch in run.batches():  # seeded from (seed, iteration)
        log = stats.update(batch)
        buffer.extend(batch.reshape(-1))
        explore[-1].step(batch.numel())

        losses = LossAverager()
        for _ in range(cfg.optim.updates_per_batch):  # each step guarded: a non-finite one is skipped, never applied
            out = loss(buffer.sample())
            optim.zero_grad()
            if not guard.check_loss(out["loss"], out):
                continue
            out["loss"].backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.max_grad_norm)
            if not guard.check_grad(grad_norm):
                continue
            guard.snapshot()
            optim.step()
            if not guard.check_params("optim.step()"):
                continue
            guard.good()
            target_updater.step()  # the target follows applied steps only
            losses.add(out, grad_norm=grad_norm)
        collector.update_policy_weights_()
        log.update(guard.result())  # loss/bad_steps, loss/grad_norm_max, loss/grad_norm_warnings

        log.update(losses.result())
        log["train/epsilon"] = float(explore[-1].eps)
        run.end_iteration(log, show={"eps": "train/epsilon"})  # log, checkpoint, progress bar
    run.finish(actor)  # greedy actor: last.pt, final evaluation, close


if __name__ == "__main__":
    main()
