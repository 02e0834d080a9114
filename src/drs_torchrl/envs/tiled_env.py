"""Many worlds as one batched TorchRL environment: :class:`MASCSTiledEnv`, ``batch_size=[K]``.

The env runs a :class:`~drs_torchrl.envs.worlds.TiledSimulation` (``K`` worlds of one scenario in one SUMO
simulation) and writes what :class:`~drs_torchrl.envs.torchrl_env.MASCSEnv` writes for one world, with a leading world
dim: ``("agents", ...)`` entries are ``[K, n_av, ...]``, the root flags ``[K, 1]``. A collector then runs one policy
forward for all ``K x n_av`` agents of a step, and one process holds ``K`` worlds.

Episodes: every world starts together at a reset of all worlds. A world whose episode ended (its root ``done``) is
*idle* until the next reset of all worlds: when the collector resets it alone (a ``"_reset"`` entry), it comes back
with ``done`` False, every agent's ``("agents", "mask")`` False, zero observations and rewards, and only action 0
legal; the losses, samplers and statistics skip such rows as they skip a finished AV. Size the batch so that every
world plays one whole training episode per collector batch (``frames_per_batch = K * decisions per episode``, with
``reset_at_each_iter``); the idle share of a batch is what episodes ending early leave unused.

Seeding: after ``set_seed(s)`` the ``j``-th reset of all worlds gives world ``k`` the episode seed
``iteration_seed(s, j * K + k) mod 1_000_000`` (a training seed, as
:class:`~drs_torchrl.envs.factory.DeterministicEpisodes` draws them); without one the seeds come from OS entropy.
``reset(seed=...)`` seeds world ``k`` with ``seed + k``.

Examples:
    >>> from torchrl.envs.utils import check_env_specs
    >>> from drs_torchrl.envs import MaskedRandomPolicy
    >>> from drs_torchrl.envs.tiled_env import MASCSTiledEnv
    >>> env = MASCSTiledEnv("lveb", n_av=2, num_worlds=3, horizon=20, decision_interval=5)
    >>> env.batch_size, env.full_action_spec["agents", "action"].shape
    (torch.Size([3]), torch.Size([3, 2]))
    >>> check_env_specs(env, seed=0)
    >>> td = env.rollout(4, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    >>> td["next", "agents", "reward"].shape, td["next", "done"].shape
    (torch.Size([3, 4, 2, 1]), torch.Size([3, 4, 1]))
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from drs_torchrl.contract import AGENT_GROUP, INFO_FIELDS, Keys
from drs_torchrl.envs.actions import HOLD
from drs_torchrl.envs._faces import INFO_DTYPES, episode_done_flags, reset_info
from drs_torchrl.envs.torchrl_env import _ACTION_MASK, _DONE, _INFO, _MASK, _OBS, _OBS_NAMES, _REWARD, \
    _SAFETY_REWARD, _TERMINATED, _TRUNCATED, make_specs
from drs_torchrl.envs.validation import check_count
from drs_torchrl.envs.worlds import TiledSimulation

__all__ = ["MASCSTiledEnv"]

class MASCSTiledEnv(EnvBase):
    """``num_worlds`` worlds of one MASCS scenario in one SUMO simulation, as one TorchRL env of batch ``[K]``.

    Keys and specs are :class:`~drs_torchrl.envs.torchrl_env.MASCSEnv`'s with a leading world dim; see the module
    doc for the idle worlds and the seeding.

    Args:
        scenario: a registered scenario.
        n_av: AVs per world.
        num_worlds: ``K`` (>= 1).
        seed: seed stream of the resets (as ``set_seed``).
        device: device of the output tensors.
        tile_cache: folder of the tiled nets (default: :func:`~drs_torchrl.sumo_nets.tiles.tiled_net`'s).
        **core_kwargs: every :class:`~drs_torchrl.envs.core.MASCSSimulation` argument (``obs_mode``,
            ``decision_interval``, ``horizon``, ``reward``, scenario overrides, ...), the same for every world.

    Examples:
        >>> from drs_torchrl.envs.tiled_env import MASCSTiledEnv
        >>> env = MASCSTiledEnv("ij", n_av=2, num_worlds=2, seed=5, decision_interval=5)
        >>> td = env.reset()
        >>> first = env.worlds_seeds
        >>> _ = env.reset()  # the next reset of the stream: new seeds
        >>> second = env.worlds_seeds
        >>> _ = env.set_seed(5)
        >>> _ = env.reset()  # the same stream again: the same seed for each world, a different one per world
        >>> td["agents", "mask"].tolist(), env.worlds_seeds == first, len(set(first + second))
        ([[True, True], [True, True]], True, 4)
        >>> env.close()
    """

    batch_locked = True
    auto_complete_done_specs = False

    def __init__(self, scenario: str = "lveb", n_av: int = 2, num_worlds: int = 2, *, seed: int | None = None,
                 device: torch.device | str = "cpu", tile_cache: Any = None, **core_kwargs: Any) -> None:
        if seed is not None and check_count(seed, 0) is None:
            raise ValueError(f"seed must be a non-negative integer or None, got seed={seed!r}")
        if check_count(num_worlds, 1) is None:
            raise ValueError(f"num_worlds must be an integer >= 1 (worlds in the one SUMO simulation), got "
                             f"{num_worlds!r}")
        super().__init__(device=device, batch_size=torch.Size([int(num_worlds)]))
        self._sim = TiledSimulation(scenario, n_av, int(num_worlds), tile_cache=tile_cache, **core_kwargs)
        self.is_closed = False
        K, A = self._sim.num_worlds, self._sim.n_av
        first = self._sim.worlds[0]
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = make_specs(
            A, first.max_nodes, self.device, (K,))
        self._action_leaf = self.input_spec["full_action_spec"][Keys.action]
        self._group_shape = torch.Size([K, A])
        self._cpu_or_none = self.device if self.device.type == "cpu" else None
        self._stream, self._count = (None if seed is None else int(seed)), 0
        self.worlds_seeds: list[int] = []
        # what an idle world emits (zeros, only action 0 legal, no agent alive)
        self._idle = {name: np.zeros((A, *spec.shape[2:]), dtype=np.bool_ if spec.dtype == torch.bool else np.float32)
                      for name, spec in ((n, self.observation_spec[(*Keys.nodes[:-1], n)]) for n in _OBS_NAMES)}
        hold = np.zeros((A, self.full_action_spec[Keys.action].space.n), dtype=bool)
        hold[:, HOLD] = True
        self._idle[_ACTION_MASK] = hold
        self._idle_info = {name: np.zeros(A, dtype=dtype) for name, dtype in INFO_DTYPES.items()}

    @property
    def sim(self) -> TiledSimulation:
        """The tiled simulation (for diagnostics; do not step it directly)."""
        return self._sim

    @property
    def num_worlds(self) -> int:
        return self._sim.num_worlds

    @property
    def n_av(self) -> int:
        return self._sim.n_av

    # ------------------------------------------------------------------ core loop
    def _set_seed(self, seed: int | None) -> None:
        self._stream, self._count = (None if seed is None else int(seed)), 0

    def _seeds(self, seed: int | None) -> list[int]:
        from drs_torchrl.envs.factory import _TRAIN_SEED_MOD, iteration_seed  # noqa: PLC0415 - imports this module

        K = self.num_worlds
        if seed is not None:
            return [int(seed) + k for k in range(K)]
        if self._stream is None:
            return [int(s) % _TRAIN_SEED_MOD for s in np.random.SeedSequence().generate_state(K)]
        j, self._count = self._count, self._count + 1
        return [iteration_seed(self._stream, j * K + k) % _TRAIN_SEED_MOD for k in range(K)]

    def _reset(self, tensordict: TensorDictBase | None = None, seed: int | None = None, **kwargs: Any) -> TensorDictBase:
        if self.__dict__.get("is_closed", False):
            raise RuntimeError("reset() after close(): build a new MASCSTiledEnv instead of reusing a closed one.")
        K, A = self.num_worlds, self.n_av
        part = None if tensordict is None else tensordict.get("_reset", None)
        if part is not None and not bool(part.all()) and self._sim.active.any():
            # the collector resets the worlds whose episodes ended: they idle until the next reset of all worlds
            return self._assemble([None] * K, reset=True)
        self.worlds_seeds = self._seeds(seed)
        obs = self._sim.reset(self.worlds_seeds)
        return self._assemble(obs, reset=True)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(Keys.action).detach().cpu().numpy()
        res = self._sim.step(action)
        return self._assemble(res, reset=False)

    def _assemble(self, per_world: list, reset: bool) -> TensorDictBase:
        """The batched TensorDict of one reset or step: world ``k`` from its observation dict (reset) or
        :class:`~drs_torchrl.envs.stepping.StepResult` (step), an idle world's rows for ``None``."""
        K, A = self.num_worlds, self.n_av
        obs_rows, info_rows, alive = [], [], np.zeros((K, A), dtype=bool)
        rew, srew = np.zeros((K, A, 1), dtype=np.float32), np.zeros((K, A, 1), dtype=np.float32)
        term, trunc = np.zeros((K, A), dtype=bool), np.zeros((K, A), dtype=bool)
        root = np.zeros((3, K, 1), dtype=bool)  # done, terminated, truncated
        for k, item in enumerate(per_world):
            if item is None:
                obs_rows.append(self._idle)
                info_rows.append(self._idle_info)
            elif reset:
                obs_rows.append(item)
                info_rows.append(reset_info(item))
                alive[k] = self._sim.worlds[k].alive
            else:
                obs_rows.append(item.obs)
                info_rows.append(item.info)
                term[k], trunc[k] = item.terminated, item.truncated
                alive[k] = ~(term[k] | trunc[k])
                rew[k, :, 0], srew[k, :, 0] = item.reward, item.safety_reward
                root[:, k, 0] = episode_done_flags(term[k], trunc[k])
        amask = np.stack([o[_ACTION_MASK] for o in obs_rows])
        self._action_leaf.update_mask(torch.from_numpy(amask.copy()))
        group = {
            _OBS: {name: torch.from_numpy(np.stack([o[name] for o in obs_rows])) for name in _OBS_NAMES},
            _ACTION_MASK: torch.from_numpy(amask),
            _MASK: torch.from_numpy(alive),
            _INFO: {name: torch.from_numpy(np.stack([np.asarray(i[name]) for i in info_rows])) for name in INFO_FIELDS},
            _DONE: torch.from_numpy(term | trunc).unsqueeze(-1),
            _TERMINATED: torch.from_numpy(term).unsqueeze(-1),
            _TRUNCATED: torch.from_numpy(trunc).unsqueeze(-1),
        }
        if not reset:
            group[_REWARD], group[_SAFETY_REWARD] = torch.from_numpy(rew), torch.from_numpy(srew)
        out = TensorDict._new_unsafe(
            {AGENT_GROUP: TensorDict._new_unsafe(group, batch_size=self._group_shape, device=self._cpu_or_none),
             "done": torch.from_numpy(root[0]), "terminated": torch.from_numpy(root[1]),
             "truncated": torch.from_numpy(root[2])},
            batch_size=self.batch_size, device=self._cpu_or_none)
        return out if self._cpu_or_none is not None else out.to(self.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim = self.__dict__.get("_sim")
        if sim is not None and not self.__dict__.get("is_closed", False):
            sim.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(scenario={self._sim.worlds[0].scenario.name!r}, n_av={self.n_av}, " \
               f"num_worlds={self.num_worlds}, device={self.device})"
