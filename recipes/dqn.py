"""CDQN and CD3QN (double + dueling): the value-based baselines over the same GCN and environment.

    python recipes/dqn.py                        # CDQN on LVEB
    python recipes/dqn.py algorithm=cd3qn        # double + dueling
    python recipes/dqn.py algorithm=cd3qn buffer.risk_prioritized=true -m seed=0,1,2

Per iteration: collect with a masked e-greedy policy -> extend the replay -> `optim.updates_per_batch` DQNLoss
steps (target network by soft or hard updates) -> anneal epsilon. Greedy actions at evaluation. See docs/recipes.md.
"""

from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf


@hydra.main(config_path="config", config_name="dqn", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate
    from tqdm.auto import tqdm

    from drs_torchrl.contract import Keys
    from drs_torchrl.data import make_risk_replay_buffer
    from drs_torchrl.evaluation import env_step_length
    from drs_torchrl.modules.qnets import ACTION_VALUE_KEY, CHOSEN_ACTION_VALUE_KEY, make_egreedy_policy
    from drs_torchrl.training import (
        Checkpointer, LossAverager, ReplayContents, TrainingStats, build_policy, end_iteration, final_evaluation,
        make_env_factory, make_run_collector, seed_iteration, start_run,
    )

    algorithm = cfg.algorithm
    if algorithm not in ("cdqn", "cd3qn"):
        raise ValueError(f"recipes/dqn.py trains algorithm=cdqn or algorithm=cd3qn, got algorithm={algorithm!r}.")
    run_dir, run_logger, start_iter, frames = start_run(cfg, algorithm)

    env_factory = make_env_factory(cfg, algorithm, training=True)
    probe = env_factory()
    dt, action_spec = env_step_length(probe), probe.full_action_spec.clone()
    probe.close()
    actor, modules = build_policy(algorithm, cfg, action_spec)  # greedy QValueActor (evaluation policy)
    explore = make_egreedy_policy(actor, action_spec, eps_init=cfg.exploration.eps_init,
                                  eps_end=cfg.exploration.eps_end,
                                  annealing_num_steps=cfg.exploration.annealing_frames)

    double = cfg.double_dqn if cfg.double_dqn is not None else algorithm == "cd3qn"
    loss = DQNLoss(actor, double_dqn=bool(double), delay_value=True, loss_function=cfg.loss.loss_function)
    loss.set_keys(action=Keys.action, action_value=ACTION_VALUE_KEY, value=CHOSEN_ACTION_VALUE_KEY,
                  reward=Keys.reward, done=Keys.done, terminated=Keys.terminated)
    loss.loss_mask_key = Keys.mask
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    if cfg.loss.target_update == "soft":
        target_updater = SoftUpdate(loss, tau=cfg.loss.tau)
    else:
        target_updater = HardUpdate(loss, value_network_update_interval=cfg.loss.hard_update_interval)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    if cfg.buffer.risk_prioritized:
        buffer = make_risk_replay_buffer(cfg.buffer.size, batch_size=cfg.buffer.batch_size, kappa=cfg.buffer.kappa,
                                         beta=cfg.buffer.beta)
    else:
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer.size), batch_size=cfg.buffer.batch_size)

    stats = TrainingStats(dt)
    components = {**{f"model.{k}": m for k, m in modules.items()}, "explore": explore, "loss": loss, "optim": optim,
                  "stats": stats, "replay": ReplayContents(buffer)}
    checkpointer = Checkpointer(run_dir, algorithm, components, OmegaConf.to_container(cfg, resolve=True),
                                cfg.checkpoint.interval)
    fpb = int(cfg.collector.frames_per_batch)
    collector, n_iters = make_run_collector(cfg, env_factory, explore, checkpointer, start_iter)

    pbar = tqdm(total=n_iters * fpb, initial=frames, unit="frames", disable=not cfg.progress, desc=algorithm)
    data_iter = iter(collector)
    for it in range(start_iter, n_iters):
        t0 = time.perf_counter()
        seed_iteration(collector, cfg.seed, it)
        batch = next(data_iter)
        t_collect = time.perf_counter() - t0
        frames += batch.numel()
        log = stats.update(batch)
        buffer.extend(batch.reshape(-1))
        explore[-1].step(batch.numel())

        losses = LossAverager()
        for _ in range(cfg.optim.updates_per_batch):
            out = loss(buffer.sample())
            optim.zero_grad()
            out["loss"].backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.max_grad_norm)
            optim.step()
            target_updater.step()
            losses.add(out, grad_norm=grad_norm)
        collector.update_policy_weights_()

        log.update(losses.result())
        log["train/epsilon"] = float(explore[-1].eps)
        end_iteration(log, iteration=it + 1, frames=frames, batch_frames=batch.numel(), t0=t0, t_collect=t_collect,
                      modules=modules, run_logger=run_logger, checkpointer=checkpointer, pbar=pbar,
                      show={"eps": "train/epsilon"})
    pbar.close()
    collector.shutdown()
    last = checkpointer.save(n_iters, frames, name="last.pt")
    print(f"checkpoint: {last}", flush=True)
    final_evaluation(cfg, algorithm, actor, run_dir, run_logger, step=frames)
    run_logger.close()


if __name__ == "__main__":
    main()
