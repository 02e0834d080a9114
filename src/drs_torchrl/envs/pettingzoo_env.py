"""PettingZoo face of the MASCS simulation core.

:class:`MASCSParallelEnv` is a :class:`pettingzoo.utils.env.ParallelEnv` for the wider MARL ecosystem. It works
through TorchRL's :class:`~torchrl.envs.libs.pettingzoo.PettingZooWrapper` (``use_mask=True, done_on_any=False,
categorical_actions=True``); the native :class:`~drs_torchrl.envs.torchrl_env.MASCSEnv` is the fast path and
produces the same trajectories.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from drs_torchrl.contract import INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES
from drs_torchrl.envs._faces import SAFETY_REWARD_INFO, reset_info
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.validation import as_action_array, check_horizon

__all__ = ["MASCSParallelEnv"]


class MASCSParallelEnv(ParallelEnv):
    """Multi-agent MASCS scenario in SUMO as a PettingZoo ``ParallelEnv``.

    Agents are ``av_0 .. av_{n_av-1}``; an agent leaves :attr:`agents` after the step on which it collided, left
    the road, arrived or hit the horizon. Per agent:

    * observation: a dict with ``nodes`` ``[N, 22]`` float32, ``adjacency`` ``[N, N]`` float32 in {0, 1},
      ``node_mask`` ``[N]`` bool, ``kinematics`` ``[N, KIN_FEATURES]`` float32 and ``action_mask`` ``[23]`` int8
      (1 = legal; int8 as gymnasium's ``Discrete.sample(mask=...)`` expects);
    * action: ``Discrete(23)`` (see :data:`~drs_torchrl.envs.actions.ACTION_TABLE`);
    * reward: the task reward; ``infos[agent]["safety_reward"]`` carries the safety reward, and the other info
      entries are ``contract.INFO_FIELDS`` (speed, lat_accel, lon_accel, collided, collided_with, off_road,
      arrived). ``reset`` returns every possible agent with the same info keys (as PettingZooWrapper requires).

    Actions for agents that are no longer in :attr:`agents` are ignored (PettingZooWrapper still sends them); a
    live agent without an action, or with a masked or out-of-range one, raises ``ValueError``.

    Args:
        scenario: one of :data:`~drs_torchrl.envs.core.SCENARIOS`.
        n_av: number of AVs.
        render_mode: ``None`` or ``"rgb_array"`` (then trajectories are recorded for :meth:`render`).
        **kwargs: forwarded to :class:`~drs_torchrl.envs.core.MASCSSimulation` (``obs_mode``, ``max_nodes``,
            ``horizon``, ``backend``, ``gui``, scenario overrides).

    Examples:
        >>> from drs_torchrl.envs import MASCSParallelEnv
        >>> env = MASCSParallelEnv("lveb", n_av=2, horizon=5)
        >>> obs, infos = env.reset(seed=0)
        >>> env.agents
        ['av_0', 'av_1']
        >>> sorted(obs["av_0"])
        ['action_mask', 'adjacency', 'kinematics', 'node_mask', 'nodes']
        >>> obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})
        >>> "safety_reward" in infos["av_0"]
        True
        >>> env.close()
    """

    metadata = {"name": "mascs_v0", "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(self, scenario: str = "lveb", n_av: int = 2, *, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported: use None or 'rgb_array'.")
        self.render_mode = render_mode
        if "horizon" in kwargs:
            kwargs["horizon"] = check_horizon(kwargs["horizon"])
        self._closed = False
        self.sim = MASCSSimulation(scenario, n_av, **kwargs)
        self.possible_agents = list(self.sim.agents)
        self.agents: list[str] = []
        n_nodes = self.sim.max_nodes
        self.observation_spaces = {agent: self._make_obs_space(n_nodes) for agent in self.possible_agents}
        self.action_spaces = {agent: spaces.Discrete(N_ACTIONS) for agent in self.possible_agents}
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._renderer = None
        self._last_obs: dict[str, np.ndarray] | None = None

    @staticmethod
    def _make_obs_space(n_nodes: int) -> spaces.Dict:
        inf = np.float32(np.inf)
        return spaces.Dict(
            {
                "nodes": spaces.Box(-inf, inf, (n_nodes, NODE_FEATURES), np.float32),
                "adjacency": spaces.Box(0.0, 1.0, (n_nodes, n_nodes), np.float32),
                "node_mask": spaces.Box(0, 1, (n_nodes,), np.bool_),
                "kinematics": spaces.Box(-inf, inf, (n_nodes, KIN_FEATURES), np.float32),
                "action_mask": spaces.Box(0, 1, (N_ACTIONS,), np.int8),
            }
        )

    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if self._closed:
            raise RuntimeError("reset() after close(): this env's SUMO simulation is closed; build a new env "
                               "(MASCSParallelEnv(...)) instead of reusing a closed one.")
        obs = self.sim.reset(seed=seed)
        self.agents = list(self.possible_agents)
        info = reset_info(obs)
        info[SAFETY_REWARD_INFO] = np.zeros(self.sim.n_av, dtype=np.float32)
        if self._renderer is not None:
            self._renderer.reset()
        self._record()
        return self._split_obs(obs, self.possible_agents), self._split_info(info, self.possible_agents)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        acting = self.agents
        missing = [agent for agent in acting if agent not in actions]
        if missing:
            raise ValueError(f"No action given for live agent(s) {missing}; step() needs one for every agent in env.agents.")
        act = np.zeros(self.sim.n_av, dtype=np.int64)
        for agent in acting:  # int() would truncate 0.5 to 0 and map True to 1: refuse those instead
            act[self._index[agent]] = as_action_array(np.asarray(actions[agent]).reshape(1), [agent])[0]
        res = self.sim.step(act)
        info = dict(res.info)
        info[SAFETY_REWARD_INFO] = res.safety_reward
        observations = self._split_obs(res.obs, acting)
        rewards = {agent: float(res.reward[self._index[agent]]) for agent in acting}
        terminations = {agent: bool(res.terminated[self._index[agent]]) for agent in acting}
        truncations = {agent: bool(res.truncated[self._index[agent]]) for agent in acting}
        infos = self._split_info(info, acting)
        self.agents = [agent for agent in acting if not (terminations[agent] or truncations[agent])]
        self._record()
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """RGB frame ``[H, W, 3]`` uint8 with the road, participants and their trajectories so far."""
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() called with render_mode=None; create the env with render_mode='rgb_array'.")
            return None
        return self._get_renderer().draw(self.sim.participants(), trajectories=True)

    def close(self) -> None:
        self._closed = True
        if getattr(self, "sim", None) is not None:
            self.sim.close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ helpers
    def _get_renderer(self):
        if self._renderer is None:
            from drs_torchrl.envs.render import TopDownRenderer

            self._renderer = TopDownRenderer(self.sim.net_file, title=self.sim.scenario.name)
        return self._renderer

    def _record(self) -> None:
        if self.render_mode == "rgb_array":
            self._get_renderer().record(self.sim.participants())

    def _split_obs(self, obs: dict[str, np.ndarray], agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for agent in agents:
            i = self._index[agent]
            out[agent] = {
                "nodes": obs["nodes"][i],
                "adjacency": obs["adjacency"][i],
                "node_mask": obs["node_mask"][i],
                "kinematics": obs["kinematics"][i],
                "action_mask": obs["action_mask"][i].astype(np.int8),
            }
        return out

    def _split_info(self, info: dict[str, np.ndarray], agents: list[str]) -> dict[str, dict[str, Any]]:
        names = (*INFO_FIELDS, SAFETY_REWARD_INFO)
        return {agent: {name: info[name][self._index[agent]] for name in names} for agent in agents}
