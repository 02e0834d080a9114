"""A vectorised toy task with the MASCS key contract, for learning checks without SUMO.

:class:`BrakeOrCrashEnv` is a pure-torch :class:`~torchrl.envs.EnvBase` with ``batch_size=[n_envs]``. Each of the
``n_agents`` AVs drives along its own straight lane towards a goal ``road_length`` m ahead. At a random step a
stopped obstacle (a background vehicle) appears ahead of it, just beyond the distance the AV needs to stop from its
current speed at full braking, and clears ``hazard_duration`` steps later. At full speed stopping takes 30 steps of
(almost only) the hardest brake; any weaker reaction crashes into the obstacle about 20-30 steps later (penalty,
terminated). So the credit for a crash lies ~30 steps before it. Brisk driving is rewarded (speed reward per step,
arrival bonus), so standing still does not pay either.

It writes exactly the keys and layouts of :class:`~drs_torchrl.envs.MASCSEnv` (group ``"agents"``, ego-centric
graph with node 0 = the ego AV, then the other AVs, then the obstacles; raw kinematics in the columns of
:class:`~drs_torchrl.contract.Kin`, so :class:`~drs_torchrl.transforms.DCZRiskAnnotator` computes a real TTC risk
on it and :class:`~drs_torchrl.transforms.AlphaScheduler` an alpha), per-AV ``done``/``terminated``/``truncated``
that stay True, ``("agents", "mask")`` (alive at that step), zero rows and an action mask allowing only action 0
for finished AVs, and the ``("agents", "info", ...)`` fields of ``contract.INFO_FIELDS``.

Actions are the 23 of :data:`~drs_torchrl.envs.actions.ACTION_TABLE`; only the acceleration is used. The action
mask forbids every steering action (the toy has one lane per AV), braking at standstill (no reversing) and
accelerating at the speed limit.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from drs_torchrl.contract import AGENT_GROUP, INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES, Keys, Kin, NodeKind
from drs_torchrl.envs._faces import INFO_DTYPES
from drs_torchrl.envs.actions import ACTION_TABLE

__all__ = ["BrakeOrCrashEnv", "REWARD_MODES", "evaluate_episodes"]

#: the toy's reward modes (:class:`BrakeOrCrashEnv`'s ``reward_mode``)
REWARD_MODES = ("task_plus_safety", "safety_only")

_LANE_WIDTH = 3.2
_LENGTH, _WIDTH = 4.5, 1.8
_SENSE_RANGE = 50.0  # normalisation of gaps (m), as the real node features
_NP_TO_TORCH = {"float32": torch.float32, "bool": torch.bool, "int64": torch.int64}
_OBS = Keys.nodes[1]  # "observation"


def _leaf(key: tuple[str, ...]) -> str:
    if key[0] != AGENT_GROUP:  # pragma: no cover - guards a contract change
        raise RuntimeError(f"BrakeOrCrashEnv writes every key under the agent group, got {key!r}")
    return key[-1]


class BrakeOrCrashEnv(EnvBase):
    """Brake early or crash: a vectorised multi-agent toy task with the real env's key contract.

    Per AV and episode (drawn from the env's own seeded generator): start position ``U(0, 20)`` m, goal
    ``U(road_length)`` m, start speed ``U(0.5, 1) * v_max``,
    the step at which its obstacle appears ``U{hazard_steps}``, and a safety margin
    ``U(margin)`` m added to the full-braking stopping distance when the obstacle is placed. Kinematics per step
    (``dt`` s): ``v <- clip(v + a dt, 0, v_max)``, ``x <- x + v dt``.

    Rewards per alive AV and step depend on ``reward_mode``:

    * ``"task_plus_safety"`` (default): task ``speed_reward * v / v_max``, ``+ arrival_bonus`` on reaching the goal,
      ``- crash_penalty * (0.2 + 0.8 v / v_max)`` on hitting the obstacle at speed ``v`` (terminated); safety = task
      ``- 10 * speed_reward`` while the AV can no longer stop before a present obstacle. The task reward alone
      teaches braking here (a crash costs task reward too).
    * ``"safety_only"``: the task reward is 0 at every step (no signal about anything, braking included); the safety
      reward is ``brake_reward`` for each step at which the AV commands the hardest brake (``-a_max``, legal whenever
      the AV moves) while its obstacle is present, 0 for any other action, and ``- crash_penalty * (0.2 + 0.8 v /
      v_max)`` on a crash. Only the safety stream can learn to brake (``tests/test_safety_head_ladder.py``).

    An AV ends when it crashes or arrives (terminated) or at ``horizon`` (truncated).

    :meth:`oracle_action` is a policy that solves every episode (drive at ``v_max``, brake at ``-a_max`` once an
    obstacle is visible, go on when it has cleared); ``info["collided"]`` and ``info["arrived"]`` score a policy.

    Args:
        n_envs: number of parallel episodes (the env's batch size).
        n_agents: AVs per episode.
        horizon: episode length (steps).
        road_length: ``(low, high)`` distance (m) from the start to the goal, drawn per AV and episode (so AVs
            finish at different times and finished AVs leave dead rows in a batch).
        v_max: speed limit (m/s); with ``a_max = 5`` m/s^2 and ``dt = 0.1`` s the default 15 m/s takes 30 steps to stop.
        hazard_steps: ``(first, last)`` step at which an AV's obstacle may appear.
        hazard_duration: steps an obstacle stays.
        margin: ``(low, high)`` extra distance (m) beyond the stopping distance at which an obstacle appears.
        speed_reward: task reward per step at ``v_max`` (brisk driving).
        crash_penalty: penalty of a crash at ``v_max`` (task and safety reward; only the safety reward under
            ``"safety_only"``); a crash at speed ``v`` costs ``crash_penalty * (0.2 + 0.8 v / v_max)``.
        arrival_bonus: task reward on reaching the goal.
        reward_mode: ``"task_plus_safety"`` or ``"safety_only"`` (see above).
        brake_reward: ``"safety_only"``: safety reward of a step of the hardest brake while the obstacle is present.
        seed: seed of the episode generator.
        device: device of the tensors.

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> from drs_torchrl.envs import BrakeOrCrashEnv, MaskedRandomPolicy
        >>> env = BrakeOrCrashEnv(n_envs=4, n_agents=2, seed=0)
        >>> check_env_specs(env)
        >>> env.evaluate(env.oracle_action, seed=1)  # the oracle brings every AV home
        {'success': 1.0, 'collision': 0.0, 'arrived': 1.0}
        >>> env.evaluate(MaskedRandomPolicy(seed=0), seed=1)["success"] < 0.5
        True
        >>> td = env.rollout(200, MaskedRandomPolicy(seed=0), break_when_any_done=False)
        >>> td["agents", "observation", "nodes"].shape, td["agents", "action_mask"].shape
        (torch.Size([4, 200, 2, 4, 24]), torch.Size([4, 200, 2, 23]))

        In ``"safety_only"`` mode the task reward is 0; the safety reward pays the hardest brake at the obstacle:

        >>> env = BrakeOrCrashEnv(n_envs=4, n_agents=2, reward_mode="safety_only", seed=0)
        >>> td = env.rollout(200, env.oracle_action, break_when_any_done=False)
        >>> r, r_safe = td["next", "agents", "reward"], td["next", "agents", "safety_reward"]
        >>> float(r.abs().max()), round(float(r_safe.max()), 4), float(r_safe.min())  # the oracle never crashes
        (0.0, 1.0, 0.0)
    """

    batch_locked = True

    def __init__(
        self,
        n_envs: int = 16,
        n_agents: int = 2,
        *,
        horizon: int = 200,
        road_length: tuple[float, float] = (60.0, 130.0),
        v_max: float = 15.0,
        dt: float = 0.1,
        hazard_steps: tuple[int, int] = (5, 45),
        hazard_duration: int = 40,
        margin: tuple[float, float] = (1.5, 3.0),
        speed_reward: float = 0.05,
        crash_penalty: float = 3.0,
        arrival_bonus: float = 1.0,
        reward_mode: str = "task_plus_safety",
        brake_reward: float = 1.0,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if n_envs < 1 or n_agents < 1 or horizon < 1:
            raise ValueError(f"need n_envs, n_agents, horizon >= 1, got {n_envs}, {n_agents}, {horizon}")
        if not (0 <= hazard_steps[0] <= hazard_steps[1]) or not (0 <= margin[0] <= margin[1]):
            raise ValueError(f"hazard_steps and margin must be ordered non-negative ranges, got {hazard_steps}, {margin}")
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {REWARD_MODES}, got {reward_mode!r}")
        super().__init__(device=device, batch_size=torch.Size([n_envs]))
        self.n_envs, self.n_agents, self.horizon = int(n_envs), int(n_agents), int(horizon)
        self.n_nodes = 2 * self.n_agents  # ego, other AVs, then one obstacle slot per AV (own lane first)
        self.road_length = (float(road_length[0]), float(road_length[1]))
        self.v_max, self.dt = float(v_max), float(dt)
        self.hazard_steps, self.hazard_duration = (int(hazard_steps[0]), int(hazard_steps[1])), int(hazard_duration)
        self.margin = (float(margin[0]), float(margin[1]))
        self.speed_reward, self.crash_penalty, self.arrival_bonus = float(speed_reward), float(crash_penalty), float(
            arrival_bonus)
        self.reward_mode, self.brake_reward = reward_mode, float(brake_reward)
        table = torch.tensor(ACTION_TABLE.tolist(), dtype=torch.float32)
        self.accel_table = table[:, 0].to(self.device)
        self.a_max = float(self.accel_table.max())
        self._steer = (table[:, 1] != 0).to(self.device)
        self._accel = (table[:, 0] > 0).to(self.device)
        self._brake = (table[:, 0] < 0).to(self.device)
        self._hardest_brake = int(torch.argmin(table[:, 0]))  # -a_max, no steering
        self._hold = ((table[:, 0] == 0) & (table[:, 1] == 0)).to(self.device)
        self._gen = torch.Generator(device="cpu")
        self._gen.manual_seed(0 if seed is None else int(seed))
        # ego-centric node order: node j of agent i's view is AV perm[i, j] (j < A) or the obstacle of AV perm[i, j-A]
        idx = torch.arange(self.n_agents)
        order = torch.stack([torch.cat([idx[i:i + 1], idx[:i], idx[i + 1:]]) for i in range(self.n_agents)])
        self._order = order.to(self.device)
        self._make_specs()
        self._state: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        E, A, N, dev = self.n_envs, self.n_agents, self.n_nodes, self.device

        def boolean(*shape):
            return Categorical(n=2, shape=torch.Size((E, *shape)), dtype=torch.bool, device=dev)

        group = Composite(
            {
                _OBS: Composite(
                    {
                        _leaf(Keys.nodes): Unbounded(shape=(E, A, N, NODE_FEATURES), device=dev),
                        _leaf(Keys.adjacency): Bounded(0.0, 1.0, shape=(E, A, N, N), device=dev),
                        _leaf(Keys.node_mask): boolean(A, N),
                        _leaf(Keys.kinematics): Unbounded(shape=(E, A, N, KIN_FEATURES), device=dev),
                    },
                    shape=(E, A),
                ),
                _leaf(Keys.action_mask): boolean(A, N_ACTIONS),
                _leaf(Keys.mask): boolean(A),
                _leaf(Keys.info): Composite(
                    {
                        name: boolean(A) if INFO_DTYPES[name].name == "bool"
                        else Unbounded(shape=(E, A), dtype=_NP_TO_TORCH[INFO_DTYPES[name].name], device=dev)
                        for name in INFO_FIELDS
                    },
                    shape=(E, A),
                ),
            },
            shape=(E, A),
        )
        self.observation_spec = Composite({AGENT_GROUP: group}, shape=(E,))
        self.action_spec = Composite(
            {AGENT_GROUP: Composite({_leaf(Keys.action): Categorical(N_ACTIONS, shape=(E, A), device=dev)}, shape=(E, A))},
            shape=(E,),
        )
        self._action_leaf = self.input_spec["full_action_spec"][Keys.action]
        self.reward_spec = Composite(
            {AGENT_GROUP: Composite({_leaf(Keys.reward): Unbounded(shape=(E, A, 1), device=dev),
                                     _leaf(Keys.safety_reward): Unbounded(shape=(E, A, 1), device=dev)}, shape=(E, A))},
            shape=(E,),
        )
        done = Composite({name: boolean(1) for name in ("done", "terminated", "truncated")}, shape=(E,))
        done[AGENT_GROUP] = Composite(
            {_leaf(k): boolean(A, 1) for k in (Keys.done, Keys.terminated, Keys.truncated)}, shape=(E, A)
        )
        self.done_spec = done

    # ------------------------------------------------------------------ physics helpers
    def stopping_distance(self, v: torch.Tensor) -> torch.Tensor:
        """Distance (m) travelled from speed ``v`` under full braking with this env's update rule."""
        dv = self.a_max * self.dt
        n = torch.floor(v / dv + 1e-6)
        return self.dt * (n * v - dv * n * (n + 1) / 2)

    def oracle_action(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the solving action: full brake while an obstacle is in the lane, else full throttle (or hold)."""
        kin = tensordict.get(Keys.kinematics)
        nm = tensordict.get(Keys.node_mask)
        A = self.n_agents
        ahead = (nm[..., A] & (kin[..., A, Kin.X] > kin[..., 0, Kin.X]))  # own obstacle present
        accel_id = int(torch.argmax(self.accel_table))
        brake_id = int(torch.argmin(self.accel_table))
        action = torch.where(ahead, brake_id, accel_id)
        amask = tensordict.get(Keys.action_mask)
        legal = amask.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        tensordict.set(Keys.action, torch.where(legal, action, 0))
        return tensordict

    def evaluate(self, policy, *, seed: int | None = None) -> dict[str, float]:
        """Scores ``policy`` on one episode per env (see :func:`evaluate_episodes`)."""
        return evaluate_episodes(self, policy, seed=seed)

    # ------------------------------------------------------------------ reset / step
    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(shape, generator=self._gen).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        E, A = self.n_envs, self.n_agents
        reset = None if tensordict is None else tensordict.get("_reset", None)
        which = torch.ones(E, dtype=torch.bool, device=self.device) if reset is None else reset.reshape(E).bool()
        lo, hi = self.hazard_steps
        new = {
            "x": 20.0 * self._rand(E, A),
            "goal": self.road_length[0] + (self.road_length[1] - self.road_length[0]) * self._rand(E, A),
            "v": self.v_max * (0.5 + 0.5 * self._rand(E, A)),
            "accel": torch.zeros(E, A, device=self.device),
            "t": torch.zeros(E, 1, device=self.device),
            "t_hazard": torch.randint(lo, hi + 1, (E, A), generator=self._gen).to(self.device).float(),
            "margin": self.margin[0] + (self.margin[1] - self.margin[0]) * self._rand(E, A),
            "hazard_x": torch.zeros(E, A, device=self.device),
            "hazard_on": torch.zeros(E, A, dtype=torch.bool, device=self.device),
            "t_clear": torch.zeros(E, A, device=self.device),
            "alive": torch.ones(E, A, dtype=torch.bool, device=self.device),
            "terminated": torch.zeros(E, A, dtype=torch.bool, device=self.device),
            "truncated": torch.zeros(E, A, dtype=torch.bool, device=self.device),
        }
        if not self._state:
            self._state = new
        else:
            for key, val in new.items():
                w = which.view(E, *([1] * (val.ndim - 1)))
                self._state[key] = torch.where(w, val, self._state[key])
        s = self._state
        zeros_info = {name: torch.zeros(E, A, dtype=_NP_TO_TORCH[INFO_DTYPES[name].name], device=self.device)
                      for name in INFO_FIELDS}
        zeros_info["speed"] = torch.where(s["alive"], s["v"], 0.0)
        out = self._observe(zeros_info, s["alive"])
        grp = out.get(AGENT_GROUP)
        done_av = (s["terminated"] | s["truncated"]).unsqueeze(-1)
        grp.set(_leaf(Keys.done), done_av)
        grp.set(_leaf(Keys.terminated), s["terminated"].unsqueeze(-1))
        grp.set(_leaf(Keys.truncated), s["truncated"].unsqueeze(-1))
        self._set_root_done(out, s["terminated"], s["truncated"])
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s = self._state
        alive = s["alive"]
        action = tensordict.get(Keys.action).long()
        accel = torch.where(alive, self.accel_table[action], 0.0)
        v_old = s["v"]
        v = torch.where(alive, (v_old + accel * self.dt).clamp(0.0, self.v_max), 0.0)
        x = torch.where(alive, s["x"] + v * self.dt, s["x"])
        s["t"] = s["t"] + 1
        t = s["t"].expand_as(x)
        # crash: overlap with the obstacle present at the start of the step
        hazard_was_on = s["hazard_on"]
        crashed = alive & hazard_was_on & (s["hazard_x"] - x < _LENGTH)
        arrived = alive & ~crashed & (x >= s["goal"])
        # obstacles clear, then appear (just beyond the full-braking stopping distance)
        s["hazard_on"] = s["hazard_on"] & (t < s["t_clear"])
        appear = alive & ~crashed & ~arrived & (t == s["t_hazard"])
        s["hazard_x"] = torch.where(appear, x + _LENGTH + self.stopping_distance(v) + s["margin"], s["hazard_x"])
        s["t_clear"] = torch.where(appear, t + self.hazard_duration, s["t_clear"])
        s["hazard_on"] = s["hazard_on"] | appear
        terminated = crashed | arrived
        truncated = alive & ~terminated & (t >= self.horizon)
        gap = s["hazard_x"] - x - _LENGTH
        cannot_stop = alive & ~terminated & s["hazard_on"] & (gap < self.stopping_distance(v))
        # crash severity grows with the impact speed, so that every bit of braking pays, even before a full stop
        crash_cost = self.crash_penalty * (0.2 + 0.8 * v / self.v_max) * crashed
        if self.reward_mode == "safety_only":  # no task signal; braking at the obstacle (present at the step's start)
            reward = torch.zeros_like(v)
            hardest = action == self._hardest_brake
            safety = self.brake_reward * (alive & hazard_was_on & hardest) - crash_cost
        else:
            reward = torch.where(alive, self.speed_reward * v / self.v_max, 0.0)
            reward = reward + self.arrival_bonus * arrived - crash_cost
            safety = reward - 10.0 * self.speed_reward * cannot_stop
        s["x"], s["v"] = x, v
        s["accel"] = torch.where(alive, (v - v_old) / self.dt, 0.0)
        s["terminated"] = s["terminated"] | terminated
        s["truncated"] = s["truncated"] | truncated
        s["alive"] = alive & ~terminated & ~truncated
        info = {
            "speed": v,
            "lat_accel": torch.zeros_like(v),
            "lon_accel": s["accel"].clone(),
            "collided": crashed,
            "collided_with": torch.where(crashed, 1, 0).to(torch.int64),
            "collided_ahead": crashed,  # the only obstacle is ahead
            "off_road": torch.zeros_like(crashed),
            "arrived": arrived,
        }
        out = self._observe(info, alive)
        grp = out.get(AGENT_GROUP)
        grp.set(_leaf(Keys.reward), reward.unsqueeze(-1))
        grp.set(_leaf(Keys.safety_reward), safety.unsqueeze(-1))
        grp.set(_leaf(Keys.done), (s["terminated"] | s["truncated"]).unsqueeze(-1))
        grp.set(_leaf(Keys.terminated), s["terminated"].unsqueeze(-1))
        grp.set(_leaf(Keys.truncated), s["truncated"].unsqueeze(-1))
        self._set_root_done(out, s["terminated"], s["truncated"])
        return out

    def _set_root_done(self, out: TensorDictBase, terminated: torch.Tensor, truncated: torch.Tensor) -> None:
        done = (terminated | truncated).all(-1, keepdim=True)
        term = terminated.all(-1, keepdim=True)
        out.set("done", done)
        out.set("terminated", term)
        out.set("truncated", done & ~term)

    # ------------------------------------------------------------------ observation
    def _observe(self, info: dict[str, torch.Tensor], info_mask: torch.Tensor) -> TensorDict:
        """The agent group (batch ``[E, A]``) of the current state; ``info`` rows outside ``info_mask`` are zeroed."""
        s = self._state
        E, A, N, dev = self.n_envs, self.n_agents, self.n_nodes, self.device
        alive = s["alive"]
        lane = torch.arange(A, device=dev).expand(E, A)
        y = lane.float() * _LANE_WIDTH
        # world-frame kinematics of every participant [E, 2A, K]: AVs then obstacles
        kin = torch.zeros(E, 2 * A, KIN_FEATURES, device=dev)
        kin[..., :A, Kin.X] = s["x"]
        kin[..., :A, Kin.SPEED] = s["v"]
        kin[..., :A, Kin.ACCEL] = s["accel"]
        kin[..., :A, Kin.KIND] = float(NodeKind.AV)
        kin[..., A:, Kin.X] = s["hazard_x"]  # centre of the obstacle box
        kin[..., A:, Kin.KIND] = float(NodeKind.BV)
        kin[..., :A, Kin.Y] = y
        kin[..., A:, Kin.Y] = y
        kin[..., Kin.LENGTH] = _LENGTH
        kin[..., Kin.WIDTH] = _WIDTH
        kin[..., Kin.ON_ROAD] = 1.0
        present = torch.cat([alive, s["hazard_on"] & alive], -1)  # [E, 2A]
        # ego-centric views [E, A, N]: node j = participant order[i, j] (AV) / A + order[i, j - A] (obstacle)
        idx = torch.cat([self._order, self._order + A], -1)  # [A, N]
        view = kin[:, idx]  # [E, A, N, K]
        node_mask = present[:, idx] & alive.unsqueeze(-1)
        view = view.clone()
        view[..., Kin.LAT_OFFSET] = view[..., Kin.Y] - view[..., :1, Kin.Y]
        view = torch.where(node_mask.unsqueeze(-1), view, 0.0)
        # normalised node features
        ego_x, ego_v = view[..., :1, Kin.X], view[..., :1, Kin.SPEED]
        nodes = torch.zeros(E, A, N, NODE_FEATURES, device=dev)
        nodes[..., 0] = torch.where(
            torch.arange(N, device=dev) == 0, view[..., Kin.X] / s["goal"].unsqueeze(-1),
            (view[..., Kin.X] - ego_x) / _SENSE_RANGE,
        )
        nodes[..., 1] = view[..., Kin.LAT_OFFSET] / _LANE_WIDTH
        nodes[..., 3] = view[..., Kin.SPEED] / self.v_max
        lane_of = torch.cat([lane, lane], -1)[:, idx] % 3  # [E, A, N]
        nodes[..., 4:7] = torch.nn.functional.one_hot(lane_of, 3).float()
        kind = view[..., Kin.KIND].long().clamp(1, 3) - 1
        nodes[..., 7:10] = torch.nn.functional.one_hot(kind, 3).float()
        # (gap, relative speed) to the front neighbour in the own lane (the obstacle); other neighbours: none
        nodes[..., 10:22:2] = 1.0
        own_obstacle = node_mask[..., A]
        gap = (view[..., A, Kin.X] - ego_x[..., 0] - _LENGTH).clamp(0.0, _SENSE_RANGE)
        nodes[..., 0, 10] = torch.where(own_obstacle, gap / _SENSE_RANGE, 1.0)
        nodes[..., 0, 11] = torch.where(own_obstacle, -ego_v[..., 0] / self.v_max, 0.0)
        nodes = torch.where(node_mask.unsqueeze(-1), nodes, 0.0)
        nm_f = node_mask.float()
        adjacency = nm_f.unsqueeze(-1) * nm_f.unsqueeze(-2)
        # action mask: no steering, no braking at standstill, no accelerating at the limit, no standing still in a
        # clear lane; dead AVs: action 0 only
        v = s["v"].unsqueeze(-1)
        stopped = v <= 1e-6
        clear = ~(s["hazard_on"]).unsqueeze(-1)
        amask = ~self._steer & ~(self._brake & stopped) & ~(self._accel & (v >= self.v_max - 1e-6))
        amask = amask & ~(self._hold & stopped & clear)  # no standing still in a clear lane
        amask = torch.where(alive.unsqueeze(-1), amask, torch.arange(N_ACTIONS, device=dev) == 0)
        self._action_leaf.update_mask(amask.clone())
        info = {k: torch.where(info_mask, v_, torch.zeros_like(v_)) for k, v_ in info.items()}
        group = TensorDict(
            {
                _OBS: {
                    _leaf(Keys.nodes): nodes,
                    _leaf(Keys.adjacency): adjacency,
                    _leaf(Keys.node_mask): node_mask,
                    _leaf(Keys.kinematics): view,
                },
                _leaf(Keys.action_mask): amask,
                _leaf(Keys.mask): alive.clone(),
                _leaf(Keys.info): info,
            },
            batch_size=(E, A),
            device=dev,
        )
        return TensorDict({AGENT_GROUP: group}, batch_size=(E,), device=dev)


@torch.no_grad()
def evaluate_episodes(env: EnvBase, policy, *, seed: int | None = None) -> dict[str, float]:
    """Runs one episode in every env of a batched env and scores ``policy`` per AV-episode.

    Works on :class:`BrakeOrCrashEnv` and on a :class:`~torchrl.envs.TransformedEnv` around it (e.g. with the
    risk annotator and alpha scheduler a DRS actor needs); any env with the contract's info keys and a ``horizon``.

    Args:
        env: the batched env (``batch_size=[n_envs]``).
        policy: a callable on TensorDicts writing ``Keys.action`` (an actor under the exploration type of your
            choice, :meth:`BrakeOrCrashEnv.oracle_action`, a :class:`~drs_torchrl.envs.MaskedRandomPolicy`).
        seed: reseeds the env first (the same seed gives the same episodes).

    Returns:
        ``success`` (share of AV-episodes that arrived without a collision), ``collision``, ``arrived``.

    Examples:
        >>> from drs_torchrl.envs.toy import BrakeOrCrashEnv, evaluate_episodes
        >>> env = BrakeOrCrashEnv(n_envs=8, n_agents=3, seed=0)
        >>> evaluate_episodes(env, env.oracle_action, seed=3)
        {'success': 1.0, 'collision': 0.0, 'arrived': 1.0}
    """
    if seed is not None:
        env.set_seed(seed)
    td = env.reset()
    collided = arrived = None
    info = Keys.info
    for _ in range(int(env.horizon)):
        td = env.step(policy(td))
        c, a = td.get(("next", *info, "collided")), td.get(("next", *info, "arrived"))
        collided = c if collided is None else collided | c
        arrived = a if arrived is None else arrived | a
        if bool(td.get(("next", "done")).all()):
            break
        td = step_mdp(td)
    rate = lambda x: round(float(x.float().mean()), 4)  # noqa: E731
    return {"success": rate(arrived & ~collided), "collision": rate(collided), "arrived": rate(arrived)}
