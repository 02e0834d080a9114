"""End-to-end training throughput of the recipes' pipeline (DRS-PPO and CPPO), built from the project's builders.

For every (algorithm, n_av, collection workers) it builds what ``recipes/drs_ppo.py`` / ``recipes/ppo.py`` build from
``recipes/config/<algo>.yaml`` (``make_env_factory(training=True)``, ``build_policy``, ``make_collector``,
``DualPPOLoss`` / ``make_cppo_loss``, ``RiskRolloutMinibatcher`` / a replay buffer, ``optimise_epochs``) and times,
per iteration (``seed_iteration`` + one batch), the collection and the update separately and together. Next to them
it measures the env's own steps/s in this process (the same transformed env, masked random actions, no collector,
no policy), so the figures can be read as ratios on a noisy machine. SUMO steps/s = frames/s x decision_interval.

The first batch of every collector (process start, warm-up) is not timed. Frames/s are wall-clock (the workers run
in other processes), so other load on the machine shows in them; the ``CPU ms/f`` columns are this process's CPU time
per frame (``time.process_time``: with 1 worker all of collection, with 2 the main process's share), which other
load disturbs far less: compare those across code versions.

Usage::

    python benchmarks/train_throughput.py                      # all 8 rows, 2 timed iterations each
    python benchmarks/train_throughput.py --algos drs_ppo --n-av 2 --workers 1 --profile   # + cProfile of one iteration
    python benchmarks/train_throughput.py collector.frames_per_batch=300   # any recipe override after the options
    python benchmarks/train_throughput.py --algos drs_ppo --n-av 2 --workers 1 2 --worlds 1 11   # K worlds a process
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time
from pathlib import Path

import torch

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
RECIPE_CONFIG = {"drs_ppo": "drs_ppo", "cppo": "ppo"}


def load_cfg(algorithm: str, overrides: list[str]):
    """The recipe's config (hydra compose of ``recipes/config/<recipe>.yaml``) with ``overrides``."""
    from drs_torchrl.training.config import compose_recipe

    return compose_recipe(RECIPE_CONFIG[algorithm], list(overrides), CONFIG_DIR)


class Pipeline:
    """The collector, loss, optimiser and minibatching of one recipe run (no logger, no checkpoints)."""

    def __init__(self, cfg, algorithm: str) -> None:
        from drs_torchrl.evaluation import env_step_length
        from drs_torchrl.training import build_policy, make_collector, make_env_factory, step_discount
        from drs_torchrl.training.updates import make_optimizer

        self.cfg, self.algorithm = cfg, algorithm
        self.env_factory = make_env_factory(cfg, algorithm, training=True)
        probe = self.env_factory()
        dt = env_step_length(probe)
        probe.close()
        self.actor, self.modules = build_policy(algorithm, cfg)
        gamma = step_discount(dt, gamma=cfg.loss.gamma, gamma_per_second=cfg.loss.gamma_per_second)
        lc = cfg.loss
        common = dict(clip_epsilon=lc.clip_epsilon, entropy_coeff=lc.entropy_coeff, critic_coeff=lc.critic_coeff,
                      loss_critic_type=lc.loss_critic_type, normalize_advantage=lc.normalize_advantage,
                      gamma=gamma, lmbda=lc.lmbda)
        self.fpb = int(cfg.collector.frames_per_batch)
        if algorithm == "drs_ppo":
            from drs_torchrl.data import RiskRolloutMinibatcher
            from drs_torchrl.objectives import DualPPOLoss
            from drs_torchrl.training.updates import build_projection

            self.loss = DualPPOLoss(self.actor, self.modules["critic"], self.modules.get("safety_critic"),
                                    ratio_mode=lc.ratio_mode, **common)
            self.loss.make_value_estimator(gamma=gamma, lmbda=lc.lmbda)
            self.projection = build_projection(cfg, self.modules)  # the recipe's bounds (cfg.projection)
            sc = cfg.sampler
            self.batches = RiskRolloutMinibatcher(int(cfg.optim.minibatch_size), kappa=sc.kappa, beta=sc.beta,
                                                  floor=sc.floor, without_replacement=sc.without_replacement)
        else:
            from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

            from drs_torchrl.objectives import make_cppo_loss

            self.loss = make_cppo_loss(self.actor, self.modules["critic"], **common)
            self.projection = None
            self.batches = TensorDictReplayBuffer(storage=LazyTensorStorage(self.fpb),
                                                  sampler=SamplerWithoutReplacement(),
                                                  batch_size=int(cfg.optim.minibatch_size))
        self.optim = make_optimizer(cfg, self.loss)
        self.collector = make_collector(self.env_factory, self.actor, frames_per_batch=self.fpb,
                                        total_frames=10**9, num_workers=int(cfg.collector.num_workers),
                                        reset_at_each_iter=bool(cfg.collector.reset_at_each_iter))
        self._data = iter(self.collector)

    def collect(self, iteration: int):
        from drs_torchrl.training import seed_iteration

        seed_iteration(self.collector, int(self.cfg.seed), iteration)
        return next(self._data)

    def update(self, batch) -> dict[str, float]:
        from drs_torchrl.training import optimise_epochs, scale_rewards_

        cfg = self.cfg
        scale_rewards_(batch, cfg.loss.reward_scale)
        with torch.no_grad():
            if self.algorithm == "drs_ppo":
                self.loss.estimate_advantages(batch)
                self.batches.set_rollout(batch)
            else:
                self.loss.value_estimator(batch, params=self.loss.critic_network_params,
                                          target_params=self.loss.target_critic_network_params)
                self.batches.empty()
                self.batches.extend(batch.reshape(-1))
        out = optimise_epochs(self.loss, self.batches, self.optim, epochs=cfg.optim.epochs,
                              max_grad_norm=cfg.optim.max_grad_norm, after_step=self.projection,
                              max_bad_steps=cfg.optim.max_bad_steps)
        self.collector.update_policy_weights_()
        return out

    def close(self) -> None:
        self.collector.shutdown()


def env_steps_per_s(cfg, algorithm: str, frames: int) -> tuple[float, float]:
    """Steps/s (wall) and CPU ms/step of the run's transformed env alone in this process (masked random actions, no
    collector, no policy)."""
    from drs_torchrl.envs import MaskedRandomPolicy
    from drs_torchrl.training import make_env_factory

    env = make_env_factory(cfg, algorithm, training=True)()
    try:
        env.set_seed(int(cfg.seed))
        policy = MaskedRandomPolicy(seed=0)
        env.rollout(20, policy, break_when_any_done=False)  # warm-up
        steps = max(frames // max(env.batch_size.numel(), 1), 1)  # a step of a K-world env is K frames
        frames = steps * max(env.batch_size.numel(), 1)
        t0, c0 = time.perf_counter(), time.process_time()
        env.rollout(steps, policy, break_when_any_done=False)
        return frames / (time.perf_counter() - t0), 1e3 * (time.process_time() - c0) / frames
    finally:
        env.close()


def run_row(algorithm: str, n_av: int, workers: int, iters: int, overrides: list[str], profile: bool = False,
            worlds: int = 1):
    cfg = load_cfg(algorithm, [f"env.n_av={n_av}", f"collector.num_workers={workers}", f"collector.num_worlds={worlds}",
                               *overrides])
    if worlds > 1:  # one training episode per world a batch (what make_env_factory requires)
        from drs_torchrl.envs.scenarios import get_scenario

        horizon = min(cfg.env.horizon or get_scenario(cfg.env.scenario).horizon, cfg.env.train_horizon or 10**9)
        cfg.collector.frames_per_batch = workers * worlds * -(-horizon // int(cfg.env.decision_interval or 1))
    torch.manual_seed(int(cfg.seed))
    torch.set_num_threads(int(cfg.torch_threads))
    pipe = Pipeline(cfg, algorithm)
    t_col = t_upd = c_col = c_upd = 0.0
    prof = cProfile.Profile() if profile else None
    try:
        pipe.update(pipe.collect(0))  # warm-up (worker start, first compile of everything): not timed
        for it in range(1, iters + 1):
            if prof is not None:
                prof.enable()
            t0, c0 = time.perf_counter(), time.process_time()
            batch = pipe.collect(it)
            t1, c1 = time.perf_counter(), time.process_time()
            pipe.update(batch)
            t2, c2 = time.perf_counter(), time.process_time()
            c_col += c1 - c0
            c_upd += c2 - c1
            if prof is not None:
                prof.disable()
            t_col += t1 - t0
            t_upd += t2 - t1
    finally:
        pipe.close()
    frames = iters * pipe.fpb
    env_sps, env_cpu = env_steps_per_s(cfg, algorithm, min(pipe.fpb, 300 * worlds))
    di = int(cfg.env.decision_interval or 1)
    row = dict(algorithm=algorithm, n_av=n_av, workers=workers, worlds=worlds, collect=frames / t_col, update=frames / t_upd,
               total=frames / (t_col + t_upd), env=env_sps, di=di, cpu_col=1e3 * c_col / frames,
               cpu_upd=1e3 * c_upd / frames, cpu_env=env_cpu)
    if prof is not None:
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(40)
        s2 = io.StringIO()
        pstats.Stats(prof, stream=s2).sort_stats("tottime").print_stats(30)
        row["profile"] = out.getvalue() + s2.getvalue()
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algos", nargs="+", default=["drs_ppo", "cppo"], choices=sorted(RECIPE_CONFIG))
    parser.add_argument("--n-av", nargs="+", type=int, default=[2, 4])
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--worlds", nargs="+", type=int, default=[1],
                        help="worlds per process (collector.num_worlds; K > 1: one training episode per world a batch)")
    parser.add_argument("--iters", type=int, default=2, help="timed iterations per row (after one warm-up)")
    parser.add_argument("--profile", action="store_true", help="cProfile the timed iterations (in-process part)")
    parser.add_argument("overrides", nargs="*", help="recipe config overrides (hydra syntax)")
    args = parser.parse_args(argv)
    rows = []
    print(f"{'algo':<8}{'AVs':>4}{'workers':>8}{'worlds':>7}{'collect f/s':>12}{'update f/s':>11}{'total f/s':>10}"
          f"{'env steps/s':>12}{'collect/env':>12}{'total/env':>10}{'SUMO steps/s':>13}"
          f"{'CPU ms/f: collect':>18}{'update':>7}{'env':>6}", flush=True)
    for algorithm in args.algos:
        for n_av in args.n_av:
            for workers, worlds in ((w, k) for w in args.workers for k in args.worlds):
                r = run_row(algorithm, n_av, workers, args.iters, args.overrides, args.profile, worlds)
                rows.append(r)
                print(f"{algorithm:<8}{n_av:>4}{workers:>8}{worlds:>7}{r['collect']:>12.1f}{r['update']:>11.1f}{r['total']:>10.1f}"
                      f"{r['env']:>12.1f}{r['collect'] / r['env']:>12.2f}{r['total'] / r['env']:>10.2f}"
                      f"{r['total'] * r['di']:>13.0f}{r['cpu_col']:>18.2f}{r['cpu_upd']:>7.2f}{r['cpu_env']:>6.2f}",
                      flush=True)
                if "profile" in r:
                    print(r["profile"], flush=True)
    return rows


if __name__ == "__main__":
    main()
