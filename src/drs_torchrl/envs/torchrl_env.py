"""Native TorchRL face of the MASCS simulation core.

:class:`MASCSEnv` is an :class:`~torchrl.envs.EnvBase` that writes the core's numpy arrays straight into
TensorDicts (zero-copy ``torch.from_numpy``, no per-agent Python loop), with the key contract of
``drs_torchrl.contract.Keys``. It is the environment :func:`drs_torchrl.envs.make_env` returns.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from drs_torchrl.contract import AGENT_GROUP, INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.envs._faces import INFO_DTYPES, episode_done_flags, reset_info
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.validation import check_count, check_horizon

__all__ = ["MASCSEnv"]

# Entry names inside the agent group, read off the key contract (the core's observation dict uses the leaf names).
_OBS_KEYS = (Keys.nodes, Keys.adjacency, Keys.node_mask, Keys.kinematics)
_OBS_NAMES = tuple(key[-1] for key in _OBS_KEYS)
_OBS = Keys.nodes[1]
_ACTION_MASK, _MASK, _INFO = Keys.action_mask[1], Keys.mask[1], Keys.info[1]
_REWARD, _SAFETY_REWARD = Keys.reward[1], Keys.safety_reward[1]
_DONE, _TERMINATED, _TRUNCATED = Keys.done[1], Keys.terminated[1], Keys.truncated[1]
if any(k[0] != AGENT_GROUP for k in (*_OBS_KEYS, Keys.action_mask, Keys.mask, Keys.reward, Keys.done)) or any(
    k[:2] != (AGENT_GROUP, _OBS) for k in _OBS_KEYS
):  # pragma: no cover - guards a contract change this face does not support
    raise RuntimeError("MASCSEnv expects every key of contract.Keys it writes under the one agent group")
_TORCH_DTYPE = {np.dtype(np.float32): torch.float32, np.dtype(np.bool_): torch.bool, np.dtype(np.int64): torch.int64}


def _bool_spec(shape: tuple[int, ...], device: torch.device) -> Categorical:
    return Categorical(n=2, shape=torch.Size(shape), dtype=torch.bool, device=device)


def _put(spec: Composite, key: tuple[str, ...], leaf: Any, group_shape: torch.Size) -> None:
    """Set ``spec[key] = leaf``, creating the intermediate Composites (root shape the spec's, below it
    ``group_shape``)."""
    node = spec
    for depth, name in enumerate(key[:-1]):
        if name not in node.keys():
            node[name] = Composite(shape=group_shape, device=spec.device)
        node = node[name]
    node[key[-1]] = leaf


def make_specs(n_av: int, n_nodes: int, dev: torch.device, batch: tuple[int, ...] = ()) -> tuple[Composite, ...]:
    """The ``(observation, action, reward, done)`` specs of the key contract for ``n_av`` AVs and ``n_nodes``-node
    graphs, under batch dims ``batch`` (``()`` for one world, ``(K,)`` for the worlds of a
    :class:`~drs_torchrl.envs.tiled_env.MASCSTiledEnv`)."""
    B = tuple(batch)
    group_shape = torch.Size([*B, n_av])

    obs = Composite(shape=B, device=dev)
    _put(obs, Keys.nodes, Unbounded(shape=(*B, n_av, n_nodes, NODE_FEATURES), dtype=torch.float32, device=dev), group_shape)
    _put(obs, Keys.adjacency, Bounded(0.0, 1.0, shape=(*B, n_av, n_nodes, n_nodes), dtype=torch.float32, device=dev), group_shape)
    _put(obs, Keys.node_mask, _bool_spec((*B, n_av, n_nodes), dev), group_shape)
    _put(obs, Keys.kinematics, Unbounded(shape=(*B, n_av, n_nodes, KIN_FEATURES), dtype=torch.float32, device=dev), group_shape)
    _put(obs, Keys.action_mask, _bool_spec((*B, n_av, N_ACTIONS), dev), group_shape)
    _put(obs, Keys.mask, _bool_spec((*B, n_av), dev), group_shape)
    for name in INFO_FIELDS:
        dtype = _TORCH_DTYPE[INFO_DTYPES[name]]
        leaf = _bool_spec((*B, n_av), dev) if dtype is torch.bool else Unbounded(shape=(*B, n_av), dtype=dtype, device=dev)
        _put(obs, (*Keys.info, name), leaf, group_shape)

    act = Composite(shape=B, device=dev)
    _put(act, Keys.action, Categorical(n=N_ACTIONS, shape=(*B, n_av), dtype=torch.int64, device=dev), group_shape)

    rew = Composite(shape=B, device=dev)
    _put(rew, Keys.reward, Unbounded(shape=(*B, n_av, 1), dtype=torch.float32, device=dev), group_shape)
    _put(rew, Keys.safety_reward, Unbounded(shape=(*B, n_av, 1), dtype=torch.float32, device=dev), group_shape)

    done = Composite(shape=B, device=dev)
    for name in ("done", "terminated", "truncated"):
        done[name] = _bool_spec((*B, 1), dev)
    for key in (Keys.done, Keys.terminated, Keys.truncated):
        _put(done, key, _bool_spec((*B, n_av, 1), dev), group_shape)
    return obs, act, rew, done


class MASCSEnv(EnvBase):
    """Multi-agent MASCS scenario (LVEB, OPI, RPC, IJ) in SUMO as a native TorchRL environment.

    One instance owns one simulation core (:class:`~drs_torchrl.envs.core.MASCSSimulation`); with the libsumo
    backend only one may live per process, so vectorise with :class:`~torchrl.envs.ParallelEnv` or multi-process
    collectors (one SUMO per worker; use :class:`~drs_torchrl.envs.factory.EnvFactory` as the picklable factory).

    Keys (group ``"agents"``, ``A = n_av`` AVs, ``N = max_nodes``):

    * observation: ``("agents","observation", nodes|adjacency|node_mask|kinematics)`` of shapes ``[A, N, 22]``,
      ``[A, N, N]``, ``[A, N]`` (bool), ``[A, N, KIN_FEATURES]``; ``("agents","action_mask")`` ``[A, 23]`` bool;
      ``("agents","mask")`` ``[A]`` bool, the AV is alive at that time step (so in a rollout the root entry is the
      time-``t`` loss mask and ``("next","agents","mask")`` is already False on an AV's terminal step);
      ``("agents","info", <field>)`` ``[A]`` for every ``contract.INFO_FIELDS`` entry.
    * action: ``("agents","action")`` ``[A]`` int64 in ``0..22`` (:data:`~drs_torchrl.envs.actions.ACTION_TABLE`).
    * rewards: ``("agents","reward")`` ``[A, 1]`` task reward and ``("agents","safety_reward")`` ``[A, 1]``
      safety reward, both in the reward spec (``env.reward_keys`` lists both; stock losses use the first).
    * done: ``("agents", done|terminated|truncated)`` ``[A, 1]`` stay True once an AV has ended; the root
      ``done`` is True when every AV is done, root ``terminated`` when every AV terminated, root ``truncated``
      when the episode is done and at least one AV was cut by the horizon.

    Finished AVs keep zero observation rows and an action mask allowing only action 0; their actions are ignored.

    Args:
        scenario: one of :data:`~drs_torchrl.envs.core.SCENARIOS`.
        n_av: number of AVs (agents ``av_0 .. av_{n_av-1}``).
        obs_mode: ``"fused"`` (V2V-shared graph) or ``"local"`` (own sensing with occlusion).
        max_nodes: graph size ``N`` (default: the scenario's).
        horizon: episode length in steps (default: the scenario's).
        backend: ``"libsumo"`` (fast, one per process) or ``"traci"``.
        gui: open sumo-gui (traci backend only).
        seed: seed of the first reset (later resets continue the core's episode stream; ``set_seed`` or
            ``reset(seed=...)`` pick a variant explicitly).
        device: device of the output tensors.
        **scenario_overrides: forwarded to the scenario definition of the core.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from drs_torchrl.envs import MASCSEnv, MaskedRandomPolicy
        >>> env = MASCSEnv("lveb", n_av=2, horizon=10, seed=0)
        >>> env.reward_keys
        [('agents', 'reward'), ('agents', 'safety_reward')]
        >>> check_env_specs(env, seed=0)
        >>> td = env.rollout(5, MaskedRandomPolicy(seed=0))
        >>> td["agents", "action"].shape, td["next", "agents", "safety_reward"].shape
        (torch.Size([5, 2]), torch.Size([5, 2, 1]))
        >>> env.close()
    """

    batch_locked = True
    # The done spec is complete (done/terminated/truncated at the root and per agent), so TorchRL need not complete
    # it. Its completion defines a recursive closure holding the env: a reference cycle that kept a dropped env (and
    # its SUMO simulation, the process's only libsumo one) alive until the cyclic garbage collector ran.
    auto_complete_done_specs = False

    def __init__(
        self,
        scenario: str = "lveb",
        n_av: int = 2,
        *,
        obs_mode: str = "fused",
        max_nodes: int | None = None,
        horizon: int | None = None,
        backend: str = "libsumo",
        gui: bool = False,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        **scenario_overrides: Any,
    ) -> None:
        if seed is not None and check_count(seed, 0) is None:
            raise ValueError(f"seed must be a non-negative integer or None, got seed={seed!r}; e.g. seed=0 (or "
                             "set_seed(s) later).")
        super().__init__(device=device, batch_size=torch.Size([]))
        self._sim = MASCSSimulation(
            scenario,
            n_av,
            obs_mode=obs_mode,
            max_nodes=max_nodes,
            horizon=check_horizon(horizon),
            backend=backend,
            gui=gui,
            **scenario_overrides,
        )
        self.is_closed = False  # EnvBase starts "closed"; this env owns a live simulation from here on
        self._pending_seed = seed
        self._make_specs()

    # ------------------------------------------------------------------ properties
    @property
    def sim(self) -> MASCSSimulation:
        """The simulation core (for rendering and diagnostics; do not step it directly)."""
        return self._sim

    @property
    def scenario(self) -> str:
        """Name of the scenario (``"lveb"``, ...)."""
        return self._sim.scenario.name

    @property
    def n_av(self) -> int:
        return self._sim.n_av

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(self._sim.agents)

    @property
    def max_nodes(self) -> int:
        return self._sim.max_nodes

    @property
    def horizon(self) -> int:
        return self._sim.horizon

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        n_av, dev = self._sim.n_av, self.device
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = make_specs(
            n_av, self._sim.max_nodes, dev)
        # The action leaf carries the current action mask (as PettingZooWrapper does), so that
        # ``env.rand_action()`` and ``check_env_specs`` only draw legal actions. Finished AVs allow only action 0.
        self._action_leaf = self.input_spec["full_action_spec"][Keys.action]
        self._group_shape = torch.Size([n_av])
        self._cpu_or_none = self.device if self.device.type == "cpu" else None

    # ------------------------------------------------------------------ core loop
    def _set_seed(self, seed: int | None) -> None:
        self._pending_seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, seed: int | None = None, **kwargs: Any) -> TensorDictBase:
        if self.__dict__.get("is_closed", False):
            raise RuntimeError("reset() after close(): this env's SUMO simulation is closed; build a new env "
                               "(make_env(...) / MASCSEnv(...)) instead of reusing a closed one.")
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        obs = self._sim.reset(seed=seed)
        n_av = self._sim.n_av
        self._action_leaf.update_mask(torch.from_numpy(obs[_ACTION_MASK].copy()))
        false_av = torch.zeros(n_av, 1, dtype=torch.bool)
        false_root = torch.zeros(1, dtype=torch.bool)
        group = self._group_td(obs, reset_info(obs), torch.from_numpy(self._sim.alive.copy()))
        group._tensordict.update({_DONE: false_av, _TERMINATED: false_av.clone(), _TRUNCATED: false_av.clone()})
        return self._root_td(group, false_root, false_root.clone(), false_root.clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(Keys.action)
        res = self._sim.step(action.detach().cpu().numpy())  # the core refuses float/bool/NaN actions
        term, trunc = np.asarray(res.terminated), np.asarray(res.truncated)
        done_all, term_all, trunc_all = episode_done_flags(term, trunc)
        self._action_leaf.update_mask(torch.from_numpy(res.obs[_ACTION_MASK].copy()))
        done_av = term | trunc
        group = self._group_td(res.obs, res.info, torch.from_numpy(~done_av))
        group._tensordict.update(
            {
                _REWARD: torch.from_numpy(np.asarray(res.reward, dtype=np.float32)).unsqueeze(-1),
                _SAFETY_REWARD: torch.from_numpy(np.asarray(res.safety_reward, dtype=np.float32)).unsqueeze(-1),
                _DONE: torch.from_numpy(done_av).unsqueeze(-1),
                _TERMINATED: torch.from_numpy(term.copy()).unsqueeze(-1),
                _TRUNCATED: torch.from_numpy(trunc.copy()).unsqueeze(-1),
            }
        )
        return self._root_td(group, torch.tensor([done_all]), torch.tensor([term_all]), torch.tensor([trunc_all]))

    # The outputs are assembled with ``TensorDict._new_unsafe`` (as TorchRL's own envs do): every leaf is a fresh
    # CPU tensor of the right shape by construction, so the per-leaf validation of ``TensorDict.__init__`` (most of
    # the cost of a step) is skipped. For a non-CPU device the finished tree is moved once.
    def _group_td(self, obs: dict[str, np.ndarray], info: dict[str, np.ndarray], alive: torch.Tensor) -> TensorDict:
        """The ``"agents"`` sub-TensorDict (batch ``[A]``) from the core's arrays, without copies."""
        return TensorDict._new_unsafe(
            {
                _OBS: {name: torch.from_numpy(obs[name]) for name in _OBS_NAMES},
                _ACTION_MASK: torch.from_numpy(obs[_ACTION_MASK]),
                _MASK: alive,
                _INFO: {name: torch.from_numpy(np.asarray(info[name])) for name in INFO_FIELDS},
            },
            batch_size=self._group_shape,
            device=self._cpu_or_none,
        )

    def _root_td(self, group: TensorDict, done: torch.Tensor, terminated: torch.Tensor, truncated: torch.Tensor) -> TensorDict:
        out = TensorDict._new_unsafe(
            {AGENT_GROUP: group, "done": done, "terminated": terminated, "truncated": truncated},
            batch_size=torch.Size([]),
            device=self._cpu_or_none,
        )
        return out if self._cpu_or_none is not None else out.to(self.device)

    # ------------------------------------------------------------------ misc
    def render(self, **kwargs: Any) -> np.ndarray:
        """Top-down RGB frame ``[H, W, 3]`` uint8 of the current world state (see :mod:`drs_torchrl.envs.render`).

        ``kwargs`` (``size``, ``bounds``, ...) configure the renderer on the first call only.
        """
        from drs_torchrl.envs.render import TopDownRenderer

        if getattr(self, "_renderer", None) is None:
            self._renderer = TopDownRenderer(self._sim.net_file, **kwargs)
        return self._renderer.draw(self._sim.participants(), trajectories=False, title=self.scenario)

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim = self.__dict__.get("_sim")
        if sim is not None and not self.__dict__.get("is_closed", False):
            sim.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(scenario={self.scenario!r}, n_av={self._sim.n_av}, "
            f"max_nodes={self._sim.max_nodes}, horizon={self._sim.horizon}, device={self.device})"
        )
