"""``make_env``: the one way recipes build a MASCS environment, and :class:`EnvFactory`, its picklable factory for
worker processes (with :class:`DeterministicEpisodes`, the reproducible resets of training collectors)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torchrl.envs import ActionMask, Compose, EnvBase, Transform, TransformedEnv

from drs_torchrl.contract import Keys
from drs_torchrl.envs import core as _core
from drs_torchrl.envs.scenarios import scenario_names
from drs_torchrl.envs.torchrl_env import MASCSEnv
from drs_torchrl.envs.validation import check_count

__all__ = ["make_env", "EnvFactory", "DeterministicEpisodes", "iteration_seed", "validate_env_args", "OBS_MODES",
           "N_AV_RANGE"]

OBS_MODES = _core.OBS_MODES
BACKENDS = _core.BACKENDS
#: Supported numbers of AVs (inclusive), from the core.
N_AV_RANGE = (1, _core.MAX_AVS)
#: Training episode seeds stay below the evaluation seeds of ``drs_torchrl.envs.core`` (>= 1_000_000).
_TRAIN_SEED_MOD = 1_000_000


def validate_env_args(scenario: str, n_av: int, obs_mode: str = "fused", backend: str = "libsumo") -> None:
    """Raise a clear ``ValueError``/``TypeError`` for a bad argument, before any SUMO process starts.

    Examples:
        >>> from drs_torchrl.envs.factory import validate_env_args
        >>> validate_env_args("lveb", 2)
        >>> try:
        ...     validate_env_args("highway", 2)
        ... except ValueError as err:
        ...     print(str(err)[:34])
        unknown scenario 'highway'; choose
    """
    names = scenario_names()
    if not isinstance(scenario, str) or scenario not in names:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {names} or register it with "
                         "drs_torchrl.envs.scenarios.register_scenario.")
    if isinstance(n_av, bool) or not isinstance(n_av, int):
        raise TypeError(f"n_av must be an int, got {n_av!r} ({type(n_av).__name__}).")
    lo, hi = N_AV_RANGE
    if not lo <= n_av <= hi:
        raise ValueError(f"n_av={n_av} is out of range; the scenarios support {lo} to {hi} AVs.")
    if obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {obs_mode!r}; choose one of {OBS_MODES}.")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}.")


def make_env(
    scenario: str = "lveb",
    n_av: int = 2,
    seed: int | None = None,
    *,
    obs_mode: str = "fused",
    backend: str = "libsumo",
    device: torch.device | str = "cpu",
    transforms: Sequence[Transform] | Transform = (),
    deterministic_episodes: bool = False,
    num_worlds: int = 1,
    **kwargs: Any,
) -> EnvBase:
    """Build the native TorchRL environment of a MASCS scenario.

    Args:
        scenario: ``"lveb"``, ``"opi"``, ``"rpc"`` or ``"ij"``.
        n_av: number of AVs (``N_AV_RANGE``).
        seed: seed of the first reset (see :class:`~drs_torchrl.envs.torchrl_env.MASCSEnv`).
        obs_mode: ``"fused"`` or ``"local"``.
        backend: ``"libsumo"`` (one live simulation per process) or ``"traci"``.
        device: device of the output tensors.
        transforms: TorchRL transforms appended in order (the env is then a ``TransformedEnv``). A TorchRL
            :class:`~torchrl.envs.ActionMask` is appended last, so the transformed env's action spec carries the
            final mask (after any transform that edits ``("agents", "action_mask")``, e.g. the DCZ constraint (e))
            and ``env.rand_action()`` / ``check_env_specs`` draw only legal actions.
        deterministic_episodes: wrap the env in :class:`DeterministicEpisodes` (every reset seeded from the last
            ``set_seed``; what training collectors use) instead of a plain ``TransformedEnv``.
        num_worlds: ``K > 1`` builds a :class:`~drs_torchrl.envs.tiled_env.MASCSTiledEnv` (batch ``[K]``, ``K``
            worlds in one SUMO simulation) instead; it seeds its resets from ``set_seed`` itself (the
            :class:`DeterministicEpisodes` stream, world by world), so it is wrapped in a plain ``TransformedEnv``.
        **kwargs: ``max_nodes``, ``horizon``, ``gui`` and scenario overrides, forwarded to the core.

    Returns:
        :class:`MASCSEnv`, or a :class:`~torchrl.envs.TransformedEnv` (:class:`DeterministicEpisodes`) around it
        when ``transforms`` is not empty (``deterministic_episodes`` is set), ending with the ``ActionMask``.

    Examples:
        >>> from torchrl.envs import StepCounter
        >>> from drs_torchrl.envs import MaskedRandomPolicy, make_env
        >>> env = make_env("lveb", n_av=2, seed=0, horizon=8, transforms=[StepCounter()])
        >>> td = env.rollout(3, MaskedRandomPolicy(seed=0))
        >>> td["next", "step_count"].flatten().tolist()
        [1, 2, 3]
        >>> env.close()
    """
    validate_env_args(scenario, n_av, obs_mode, backend)
    if check_count(num_worlds, 1) is None:
        raise ValueError(f"num_worlds must be an integer >= 1 (worlds in one SUMO simulation), got {num_worlds!r}")
    if num_worlds > 1:
        from drs_torchrl.envs.tiled_env import MASCSTiledEnv

        env = MASCSTiledEnv(scenario, n_av, int(num_worlds), obs_mode=obs_mode, backend=backend, seed=seed,
                            device=device, **kwargs)
        deterministic_episodes = False  # the tiled env's own seed stream (see its module doc)
    else:
        env = MASCSEnv(scenario, n_av, obs_mode=obs_mode, backend=backend, seed=seed, device=device, **kwargs)
    if isinstance(transforms, Transform):
        transforms = [transforms]
    transforms = list(transforms)
    if not transforms and not deterministic_episodes:
        return env  # the native env keeps its own action spec's mask up to date
    transforms.append(ActionMask(action_key=Keys.action, mask_key=Keys.action_mask))
    return (DeterministicEpisodes if deterministic_episodes else TransformedEnv)(env, Compose(*transforms))


def iteration_seed(seed: int, iteration: int) -> int:
    """A 31-bit seed derived from ``(seed, iteration)`` (independent streams for every iteration).

    Examples:
        >>> from drs_torchrl.envs.factory import iteration_seed
        >>> iteration_seed(0, 1) == iteration_seed(0, 1) != iteration_seed(0, 2)
        True
    """
    if int(seed) < 0 or int(iteration) < 0:
        raise ValueError(f"seed and iteration must be non-negative integers, got seed={seed!r}, iteration={iteration!r}; "
                         "e.g. seed=0.")
    return int(np.random.SeedSequence([int(seed), int(iteration)]).generate_state(1)[0] & 0x7FFFFFFF)


class DeterministicEpisodes(TransformedEnv):
    """A :class:`~torchrl.envs.TransformedEnv` whose every reset is seeded from the last ``set_seed`` value.

    The MASCS core draws a fresh OS-entropy seed for a reset without a seed (so auto-resets inside a collector batch
    would differ run to run). Here, after ``set_seed(s)``, the ``k``-th reset gets the episode seed
    ``iteration_seed(s, k) mod 1_000_000`` (a training seed, disjoint from the evaluation seeds); an explicit
    ``reset(seed=...)`` (evaluation) is passed through untouched. Before any ``set_seed`` the env behaves as the
    plain one. Build it with ``make_env(..., deterministic_episodes=True)`` or
    ``EnvFactory(..., deterministic_episodes=True)`` (which also append the ``ActionMask``).

    Examples:
        >>> from drs_torchrl.envs import make_env
        >>> env = make_env("lveb", n_av=2, horizon=5, deterministic_episodes=True)
        >>> _ = env.set_seed(3)
        >>> a = env.reset()["agents", "observation", "kinematics"]
        >>> b = env.reset()["agents", "observation", "kinematics"]  # the 2nd episode of stream 3
        >>> _ = env.set_seed(3)
        >>> bool((env.reset()["agents", "observation", "kinematics"] == a).all()), bool((a == b).all())
        (True, False)
        >>> env.close()
    """

    _stream: int | None = None
    _count: int = 0

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        self._stream, self._count = (None if seed is None else int(seed)), 0
        return super().set_seed(seed, static_seed=static_seed)

    def _reset(self, tensordict=None, **kwargs):
        if kwargs.get("seed") is None and self._stream is not None:
            kwargs["seed"] = iteration_seed(self._stream, self._count) % _TRAIN_SEED_MOD
            self._count += 1
        return super()._reset(tensordict, **kwargs)


class EnvFactory:
    """Picklable zero-argument env constructor for :class:`~torchrl.envs.ParallelEnv` and multi-process collectors.

    Each call builds a fresh env in the calling process (one SUMO per worker) with :func:`make_env`, so the
    ``ActionMask`` is appended whenever the env is transformed. Transforms are passed as factories (zero-argument
    callables) so that every env gets its own transform instances. ``seed`` is the same for every env the factory
    builds: seed a batch with ``ParallelEnv.set_seed(s)`` (or the collector's ``set_seed``), which gives each worker
    its own seed. The training recipes use ``deterministic_episodes=True`` (see :class:`DeterministicEpisodes`).

    Args:
        scenario, n_av, seed, deterministic_episodes, **kwargs: as :func:`make_env`.
        transform_factories: zero-argument callables returning a transform each (e.g. classes or
            ``functools.partial`` objects; lambdas do not pickle under spawn).

    Examples:
        >>> import pickle
        >>> from torchrl.envs import StepCounter
        >>> from drs_torchrl.envs import EnvFactory
        >>> factory = EnvFactory("lveb", n_av=2, horizon=8)
        >>> env = pickle.loads(pickle.dumps(factory))()
        >>> env.n_av
        2
        >>> env.close()
        >>> factory = EnvFactory("lveb", 2, horizon=5, transform_factories=[StepCounter], deterministic_episodes=True)
        >>> env = pickle.loads(pickle.dumps(factory))()
        >>> type(env).__name__, [type(t).__name__ for t in env.transform], env.base_env.n_av
        ('DeterministicEpisodes', ['StepCounter', 'ActionMask'], 2)
        >>> env.close()
    """

    def __init__(
        self,
        scenario: str = "lveb",
        n_av: int = 2,
        seed: int | None = None,
        *,
        transform_factories: Sequence[Any] = (),
        deterministic_episodes: bool = False,
        **kwargs: Any,
    ) -> None:
        validate_env_args(scenario, n_av, kwargs.get("obs_mode", "fused"), kwargs.get("backend", "libsumo"))
        self.scenario = scenario
        self.n_av = n_av
        self.seed = seed
        self.transform_factories = tuple(transform_factories)
        self.deterministic_episodes = bool(deterministic_episodes)
        # not named ``kwargs``: torchrl's CloudpickleWrapper copies the factory's __dict__ onto itself
        self.env_kwargs = dict(kwargs)

    def __call__(self) -> EnvBase:
        transforms = [factory() for factory in self.transform_factories]
        return make_env(self.scenario, self.n_av, self.seed, transforms=transforms,
                        deterministic_episodes=self.deterministic_episodes, **self.env_kwargs)

    def __repr__(self) -> str:
        extra = "".join(f", {k}={v!r}" for k, v in self.env_kwargs.items())
        if self.deterministic_episodes:
            extra += ", deterministic_episodes=True"
        return f"{type(self).__name__}({self.scenario!r}, n_av={self.n_av}, seed={self.seed}{extra})"
