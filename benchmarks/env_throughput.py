"""Steps per second of the MASCS environment faces against a raw libsumo loop (LVEB, 2 AVs by default).

Measured in one process, in this order, over the same episodes (seeds ``seed .. seed+episodes-1``, the hold action
for every live AV, episodes cut at ``--steps`` steps):

(i)   raw libsumo: the SUMO calls one env step makes (``moveToXY`` + ``setSpeed`` per live AV, the scenario's
      trigger calls, ``simulationStep``, the id lists and per-vehicle/per-pedestrian getters of the world read, and
      removal of AVs on the steps the env removes them), without any of the env's Python/numpy work; the AV state
      the scenario triggers read is kept up to date (so the OPI/IJ pedestrian is released and the RPC cut-in starts
      as in the env), AVs are placed with ``keepRoute=2`` as the env does, and every episode must end with the
      background participants where the env left them (checked);
(ii)  the PettingZoo env :class:`~drs_torchrl.envs.MASCSParallelEnv` alone;
(iii) the PettingZoo env through TorchRL's ``PettingZooWrapper`` (``use_mask=True, done_on_any=False``);
(iv)  the native TorchRL env :class:`~drs_torchrl.envs.MASCSEnv`.

Resets are done outside the timed regions (every face resets with the same core call). Times are this process's
CPU time (``time.process_time``), so other jobs on the machine disturb them little. Prints steps/s, ms/step and the
cost ratio to (i), and the native face's own cost with the core replaced by a constant step result; ``--profile``
adds a cProfile of the core's step.

Run: ``python benchmarks/env_throughput.py [--scenario lveb] [--n-av 2] [--episodes 6] [--steps 150]``.
Targets: (iv)/(i) <= 5 and (iv) at least 3x faster than (iii).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import time

import numpy as np
import torch

# CPU time of this process (SUMO runs in-process through libsumo): robust to other jobs sharing the machine's cores.
_clock = time.process_time


def _world_signature(api, av_set) -> dict[str, tuple[float, float]]:
    """Positions of every background vehicle and pedestrian now (the check that both sides did the same SUMO work)."""
    V, P = api.vehicle, api.person
    out = {vid: V.getPosition(vid) for vid in V.getIDList() if vid not in av_set}
    out.update({pid: P.getPosition(pid) for pid in P.getIDList()})
    return out


def _check_same_world(scenario: str, seed: int, ref: dict, got: dict, tol: float = 1e-3) -> None:
    if ref.keys() != got.keys():
        raise RuntimeError(f"{scenario} seed {seed}: the raw loop ends with participants {sorted(got)}, the env with "
                           f"{sorted(ref)}: the loops did not make the same SUMO calls")
    worst = max((abs(ref[k][0] - got[k][0]) + abs(ref[k][1] - got[k][1]) for k in ref), default=0.0)
    if worst > tol:
        raise RuntimeError(f"{scenario} seed {seed}: background participants end {worst:.3f} m apart in the raw loop "
                           "and the env (a trigger fired differently): the loops did not make the same SUMO calls")


def _episode_plan(scenario: str, n_av: int, seeds: list[int], steps: int):
    """Run the core once per seed with the hold action; return per seed the alive mask before every step and the
    final positions of the background participants."""
    from drs_torchrl.envs import MASCSSimulation

    sim = MASCSSimulation(scenario, n_av, horizon=steps)
    plans, worlds = [], []
    try:
        for seed in seeds:
            sim.reset(seed=seed)
            alive = []
            while sim.alive.any() and sim.t < sim.horizon:
                alive.append(sim.alive.copy())
                res = sim.step(np.zeros(n_av, dtype=np.int64))
                if (res.terminated | res.truncated).all():
                    break
            plans.append(np.array(alive))
            worlds.append(_world_signature(sim.api, set(sim.agents)))
    finally:
        sim.close()
    return plans, worlds


def bench_raw(scenario: str, n_av: int, seeds: list[int], plans, worlds) -> tuple[float, int]:
    """(i): the env's SUMO calls only. Returns (seconds, steps).

    The AV state the scenario triggers read (``sim._av``: the time-to-arrival that releases the OPI/IJ pedestrian
    and starts the RPC cut-in; ``sim.alive``; ``sim.t``) is kept up to date as the env keeps it, the AVs are placed
    with ``moveToXY(..., keepRoute=2)`` as the env places them, and at the end of every episode the background
    participants must stand where the env left them (same SUMO work on both sides, else RuntimeError).
    """
    from drs_torchrl.envs import MASCSSimulation

    sim = MASCSSimulation(scenario, n_av, horizon=max(len(p) for p in plans) + 1)
    total, n = 0.0, 0
    cos, sin, deg = math.cos, math.sin, math.degrees
    try:
        for seed, plan, world in zip(seeds, plans, worlds):
            sim.reset(seed=seed)  # populates the scenario with the env's own reset (untimed)
            api = sim.api
            V, P = api.vehicle, api.person
            agents = sim.agents
            av_set = set(agents)
            state = sim._av  # centre x, y, heading, speed of the AVs: updated in place, the triggers read it
            half = 0.5 * sim._av_len
            variant = sim._variant
            dt = sim.step_length
            removed = np.zeros(n_av, dtype=bool)
            t0 = _clock()
            for k, alive in enumerate(plan):
                for i in np.flatnonzero(alive):
                    x, y, h, v = state[i]
                    x, y = x + v * cos(h) * dt, y + v * sin(h) * dt  # the bicycle model under the hold action
                    state[i, 0], state[i, 1] = x, y
                    V.moveToXY(agents[i], "", -1, x + half[i] * cos(h), y + half[i] * sin(h), 90.0 - deg(h),
                               keepRoute=2)
                    V.setSpeed(agents[i], float(v))
                sim.alive[:] = alive
                sim.t = k
                sim.scenario.control(sim.scenario_api, variant)  # the trigger calls (lead braking, releases, cut-in)
                api.simulationStep()
                parked = sim._parked  # the core reads parked cars once and caches them
                for vid in V.getIDList():
                    if vid in av_set or vid in parked:
                        continue
                    V.getPosition(vid)
                    V.getAngle(vid)
                    V.getSpeed(vid)
                    V.getAcceleration(vid)
                    V.getLaneIndex(vid)
                for pid in P.getIDList():
                    P.getPosition(pid)
                    P.getAngle(pid)
                    P.getSpeed(pid)
                nxt = plan[k + 1] if k + 1 < len(plan) else np.zeros(n_av, dtype=bool)
                for i in np.flatnonzero(alive & ~nxt & ~removed):
                    removed[i] = True
                    try:
                        V.remove(agents[i])
                    except Exception:  # noqa: BLE001 - already gone (off-road)
                        pass
            total += _clock() - t0
            n += len(plan)
            _check_same_world(scenario, seed, world, _world_signature(api, av_set))
    finally:
        sim.close()
    return total, n


def bench_pettingzoo(scenario: str, n_av: int, seeds: list[int], steps: int) -> tuple[float, int]:
    """(ii): MASCSParallelEnv with the hold action for every live agent."""
    from drs_torchrl.envs import MASCSParallelEnv

    env = MASCSParallelEnv(scenario, n_av=n_av, horizon=steps)
    total, n = 0.0, 0
    try:
        for seed in seeds:
            env.reset(seed=seed)
            t0 = _clock()
            while env.agents:
                env.step({agent: 0 for agent in env.agents})
                n += 1
            total += _clock() - t0
    finally:
        env.close()
    return total, n


def _torchrl_loop(env, seeds: list[int]) -> tuple[float, int]:
    from drs_torchrl.contract import Keys

    total, n = 0.0, 0
    n_av = env.full_action_spec[Keys.action].shape[-1]
    hold = torch.zeros(n_av, dtype=torch.int64)
    for seed in seeds:
        td = env.reset(seed=seed)
        t0 = _clock()
        while True:
            td.set(Keys.action, hold)
            td = env.step(td)
            nxt = td["next"]
            n += 1
            if bool(nxt["done"]):
                break
            td = env.step_mdp(td)
        total += _clock() - t0
    return total, n


def bench_wrapper(scenario: str, n_av: int, seeds: list[int], steps: int) -> tuple[float, int]:
    """(iii): MASCSParallelEnv through TorchRL's PettingZooWrapper."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from drs_torchrl.envs import MASCSParallelEnv

    pz = MASCSParallelEnv(scenario, n_av=n_av, horizon=steps)
    env = PettingZooWrapper(pz, group_map={"agents": pz.possible_agents}, use_mask=True, done_on_any=False,
                            categorical_actions=True)
    try:
        return _torchrl_loop(env, seeds)
    finally:
        env.close()


def bench_native(scenario: str, n_av: int, seeds: list[int], steps: int) -> tuple[float, int]:
    """(iv): the native MASCSEnv."""
    from drs_torchrl.envs import make_env

    env = make_env(scenario, n_av=n_av, horizon=steps)
    try:
        return _torchrl_loop(env, seeds)
    finally:
        env.close()


class _ConstantCore:
    """Stands in for the core after a real step: returns that step's result again (for the face's own cost)."""

    def __init__(self, sim, result) -> None:
        self.n_av, self.alive, self._result = sim.n_av, np.ones(sim.n_av, dtype=bool), result
        self._result.terminated[:] = False
        self._result.truncated[:] = False

    def step(self, actions):
        return self._result


def bench_native_face_only(scenario: str, n_av: int, n_steps: int = 600) -> tuple[float, int]:
    """The native face's own cost per step (EnvBase.step + step_mdp) with the core replaced by a constant result."""
    from drs_torchrl.contract import Keys
    from drs_torchrl.envs import make_env

    env = make_env(scenario, n_av=n_av, horizon=10_000)
    real = env.sim
    try:
        td = env.reset(seed=0)
        result = real.step(np.zeros(n_av, dtype=np.int64))
        env._sim = _ConstantCore(real, result)  # benchmark-only swap; restored below
        hold = torch.zeros(n_av, dtype=torch.int64)
        t0 = _clock()
        for _ in range(n_steps):
            td.set(Keys.action, hold)
            td = env.step_mdp(env.step(td))
        return _clock() - t0, n_steps
    finally:
        env._sim = real
        env.close()


def profile_core(scenario: str, n_av: int, seeds: list[int], steps: int, top: int = 25) -> str:
    """cProfile of the core's step (the hold action) over the same episodes."""
    from drs_torchrl.envs import MASCSSimulation

    sim = MASCSSimulation(scenario, n_av, horizon=steps)
    prof = cProfile.Profile()
    try:
        for seed in seeds:
            sim.reset(seed=seed)
            act = np.zeros(n_av, dtype=np.int64)
            prof.enable()
            while sim.alive.any() and sim.t < sim.horizon:
                res = sim.step(act)
                if (res.terminated | res.truncated).all():
                    break
            prof.disable()
    finally:
        sim.close()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="lveb")
    parser.add_argument("--n-av", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=150, help="episode length cap (horizon) in steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved repetitions; the best round counts")
    parser.add_argument("--profile", action="store_true", help="print a cProfile of the core's step")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = list(range(args.seed, args.seed + args.episodes))

    plans, worlds = _episode_plan(args.scenario, args.n_av, seeds, args.steps)
    loops = {
        "(i) raw libsumo": lambda: bench_raw(args.scenario, args.n_av, seeds, plans, worlds),
        "(ii) PettingZoo env": lambda: bench_pettingzoo(args.scenario, args.n_av, seeds, args.steps),
        "(iii) PettingZooWrapper": lambda: bench_wrapper(args.scenario, args.n_av, seeds, args.steps),
        "(iv) native MASCSEnv": lambda: bench_native(args.scenario, args.n_av, seeds, args.steps),
    }
    # interleaved rounds, best round per loop: robust to other load on the machine
    results: dict[str, tuple[float, int]] = {}
    for _ in range(args.rounds):
        for name, loop in loops.items():
            sec, n = loop()
            if name not in results or sec < results[name][0]:
                results[name] = (sec, n)
    steps = {name: n for name, (_, n) in results.items()}
    if len(set(steps.values())) != 1:
        raise RuntimeError(f"the loops ran different numbers of steps: {steps}")
    base_ms = 1e3 * results["(i) raw libsumo"][0] / steps["(i) raw libsumo"]
    print(f"{args.scenario.upper()}, {args.n_av} AVs, {len(seeds)} episodes, {steps['(i) raw libsumo']} steps per loop "
          f"(hold action), best of {args.rounds} interleaved rounds, torch threads = 1")
    print(f"{'loop':<26}{'steps/s':>10}{'ms/step':>10}{'cost / (i)':>12}")
    ms = {}
    for name, (sec, n) in results.items():
        ms[name] = 1e3 * sec / n
        print(f"{name:<26}{n / sec:>10.0f}{ms[name]:>10.3f}{ms[name] / base_ms:>12.2f}")
    iii, iv = ms["(iii) PettingZooWrapper"], ms["(iv) native MASCSEnv"]
    print(f"(iv)/(i) = {iv / base_ms:.2f}  (target <= 5)")
    print(f"(iii)/(iv) = {iii / iv:.2f}  (target >= 3)")
    face_sec, face_n = min(bench_native_face_only(args.scenario, args.n_av) for _ in range(args.rounds))
    face = 1e3 * face_sec / face_n
    print(f"native face alone (core replaced by a constant result): {face:.3f} ms/step = {face / base_ms:.1f} x (i)")
    pz = ms["(ii) PettingZoo env"]
    print(f"over the PettingZoo env: the wrapper adds {iii - pz:.3f} ms/step, the native face {iv - pz:+.3f} ms/step")
    if args.profile:
        print(profile_core(args.scenario, args.n_av, seeds, args.steps))
    return ms


if __name__ == "__main__":
    main()
