"""The simulation core shared by the PettingZoo and TorchRL faces: SUMO + AV bicycle model + graph observations.

:class:`MASCSSimulation` runs one registered scenario (:mod:`drs_torchrl.envs.scenarios`; the MASCS set is
:data:`SCENARIOS`) in SUMO. AVs are moved by the bicycle model of :mod:`drs_torchrl.envs.actions` (``moveToXY`` +
``setSpeed`` with SUMO's own safety checks off); SUMO drives background vehicles (BVs) and pedestrians; the
scenario's triggers (lead braking, pedestrian release, cut-in) fire every step. The class only coordinates the rooms
of the core, each of one concern:

==================  ==========================================================================================
``road.py``         drivable area: ``on_road``, ``off_road_distance``, the AV road's lane index / centres
``world.py``        the AV state, the world read from SUMO each step, oriented-box collisions
``observation.py``  neighbour features, sensing / line of sight, graph views (their layout), reward conflicts
``masks.py``        one function per action constraint (``CONSTRAINT_FNS``) combined by ``action_mask``
``rewards.py``      the one reward definition (task and safety reward terms)
``driver.py``       the SUMO calls for the AVs (command line, modes, ``moveToXY``, SUMO-driven reading)
``stepping.py``     ``StepResult`` and the action repeat of ``decision_interval``
``scenarios/``      the scenario registry, the scenario classes and the ``ScenarioAPI`` their hooks get
==================  ==========================================================================================

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.core import MASCSSimulation
    >>> sim = MASCSSimulation("lveb", n_av=2)
    >>> obs = sim.reset(seed=0)
    >>> obs["nodes"].shape[0], obs["nodes"].shape[2], obs["action_mask"].shape
    (2, 24, (2, 23))
    >>> res = sim.step(np.zeros(2, dtype=np.int64))
    >>> res.reward.shape, bool(res.terminated.any())
    ((2,), False)
    >>> sim.close()
"""

from __future__ import annotations

import weakref

import pathlib
from dataclasses import dataclass

import numpy as np

from drs_torchrl.contract import INFO_FIELDS, N_ACTIONS, Kin
from drs_torchrl.envs import rewards as R
from drs_torchrl.envs._util import wrap
from drs_torchrl.envs.actions import A_MAX, ACTION_TABLE, HOLD, STEER_ACTIONS, bicycle_step
from drs_torchrl.envs.backends import BACKENDS, SumoBackend
from drs_torchrl.envs.driver import configure_av, move_avs, read_sumo_driven, remove_vehicle, sumo_args
from drs_torchrl.envs.masks import (  # noqa: F401 - the constraint constants are re-exported (they lived here)
    LANE_CHANGE_COOLDOWN, LATERAL_HORIZON, LATERAL_MARGIN, MAX_HEADING_DEV, RECOVERY_STEPS, ROAD_LOOKAHEAD, MaskState,
    action_mask, side_occupancy,
)
from drs_torchrl.envs.masks import nearest_legal as _nearest_legal  # noqa: F401 - re-exported
from drs_torchrl.envs.observation import (
    SENSING_RANGE, Neighbours, conflicts, graph_views, neighbour_features, node_features, perception,
)
from drs_torchrl.envs.road import Road
from drs_torchrl.envs.scenarios import (  # noqa: F401 - SCENARIOS and the seeds are re-exported
    EVAL_BASE, EVAL_SEEDS, SCENARIOS, Scenario, ScenarioAPI, check_lane_width, eval_seeds, get_scenario, train_seed,
)
from drs_torchrl.envs.stepping import ActionRepeat, StepResult
from drs_torchrl.envs.validation import as_action_array, check_choice, check_count, check_horizon, check_legal_actions
from drs_torchrl.envs.world import AVState, World, WorldReader, centre_pose, detect_collisions

__all__ = [
    "SCENARIOS", "EVAL_SEEDS", "eval_seeds", "train_seed", "StepResult", "MASCSSimulation", "SENSING_RANGE",
    "MAX_AVS", "OBS_MODES", "CONSTRAINTS", "PAPER_CONSTRAINTS", "AV_DRIVERS", "CRASH_PENALTIES",
    "ROAD_LOOKAHEAD",
]

MAX_AVS = 4
OBS_MODES = ("fused", "local")
#: who drives the AVs: ``"model"`` = the actions through our bicycle model; ``"sumo"`` = SUMO's own driver model
#: (Krauss car following, default speed and lane-change modes, the AV's limits), actions ignored (a reference row)
AV_DRIVERS = ("model", "sumo")
#: action constraints enforced by the env's mask (:mod:`drs_torchrl.envs.masks`): (a) off-road, (b) reversing,
#: (c) U-turn, (d) lane-change rate, (f) lateral safety (no steering towards a vehicle beside or about to be beside
#: the AV; beyond the paper, which has no lateral constraint; constraint (e), no accelerating under a low TTC, is the
#: DCZ annotator's)
CONSTRAINTS = ("a", "b", "c", "d", "f")
#: collision penalty kinds: scaled by the impact speed (default) or the paper's flat C0
CRASH_PENALTIES = ("severity", "flat")
#: the action sets of the ``action_set`` option: all 23 actions, or the 11 accelerations (no steering)
ACTION_SETS = ("full", "longitudinal")
#: the paper's constraint set (a)-(d) (plus (e) in the DCZ annotator)
PAPER_CONSTRAINTS = ("a", "b", "c", "d")


@dataclass
class _Decision:
    """What the env keeps of the state an action is chosen in: its mask (computed on first use from
    ``mask_inputs``, the state's live AVs; a :class:`~drs_torchrl.envs.worlds.TiledSimulation` fills the masks of
    all its worlds in one call instead), the safety reward's conflict (the TTC search of the braking reward runs
    lazily in the step, only when an AV brakes), that state's world and its neighbour features (the graph views of
    the state are built from them; between the sub-steps of a decision only the live AVs' front gaps and obstacles,
    ``features`` ``None``)."""

    mask_inputs: tuple
    conflict: dict[str, np.ndarray]
    world: World
    neighbours: Neighbours
    mask: np.ndarray | None = None


class MASCSSimulation:
    """One MASCS scenario in SUMO with ``n_av`` AVs under external control.

    The class coordinates the rooms of the env core: :class:`~drs_torchrl.envs.road.Road` (drivable area),
    :mod:`~drs_torchrl.envs.world` (AV state, world reading, collisions), :mod:`~drs_torchrl.envs.observation`
    (neighbour features, sensing, graph views, conflicts), :mod:`~drs_torchrl.envs.masks` (constraints),
    :mod:`~drs_torchrl.envs.rewards` and :mod:`~drs_torchrl.envs.driver` (SUMO calls for the AVs).

    Args:
        scenario: a registered scenario (:func:`~drs_torchrl.envs.scenarios.scenario_names`; the MASCS set is
            :data:`SCENARIOS`).
        n_av: number of AVs, 1..4.
        obs_mode: ``"fused"`` (union of all AVs' perception, V2V) or ``"local"`` (own perception, occlusion).
        max_nodes: nodes per view (padding); default: every participant the scenario can spawn.
        horizon: steps before truncation; default the scenario's.
        backend: ``"libsumo"`` (default; one live simulation per process) or ``"traci"``.
        gui: open sumo-gui (``backend="traci"`` only).
        constraints: which action constraints the mask enforces (subset of :data:`CONSTRAINTS`
            ``("a", "b", "c", "d", "f")``; :data:`PAPER_CONSTRAINTS` is the paper's ``("a", "b", "c", "d")``).
        net_file: override the scenario's net (must exist).
        decision_interval: simulation steps (of ``step_length`` = 0.1 s) each action is held for (action repeat; see
            :meth:`step`); the horizon stays counted in simulation steps, :attr:`dt` is the decision step (s).
        crash_penalty: ``"severity"`` (default): a collision costs ``C0`` scaled by its impact speed
            (:func:`~drs_torchrl.envs.rewards.collision_severity`); ``"flat"``: the paper's ``C0`` whatever the
            impact. Off-road always costs the full penalty.
        reward: the task reward (:data:`~drs_torchrl.envs.rewards.REWARD_KINDS`): ``"kit"`` (default; time-headway
            following term, lane keeping, a crash penalty above anything a crash avoids) or ``"paper"`` (the
            paper's terms and ``C0``); see :mod:`~drs_torchrl.envs.rewards`. The safety reward adds its risk term
            to whichever task reward this is.
        av_driver: ``"model"`` (default: the actions move the AVs) or ``"sumo"``: SUMO's driver model drives the AVs
            (default speed mode and lane-change mode, accel/decel/emergency decel ``A_MAX``, max speed ``v_max``,
            desired speed ``v_des``; lane changes take 2 s instead of SUMO's instantaneous jump), actions are ignored
            and the env reads the AVs' resulting state each step; observations, our box collisions, rewards and info
            are computed as for ``"model"``.
        background_traffic: place the scenario's background vehicles (default True). False keeps only the AVs and
            the hazard's own actors (lead, parked row, cut-in car, pedestrians): the simpler rungs of the
            learnability ladder (``benchmarks/learnability.py``). The variant is drawn the same either way.
        action_set: ``"full"`` (default, the 23 actions) or ``"longitudinal"`` (the mask also forbids the 12
            steering actions: the 11 accelerations only), a rung of the learnability ladder.
        safety_reward: the safety reward's risk term(s) (:data:`~drs_torchrl.envs.rewards.SAFETY_KINDS`): ``None``
            (default) the scenario's (the paper's: ``"avoid"`` for LVEB, OPI and RPC, ``"brake"`` for IJ);
            ``"avoid+brake"`` pays both the avoidance and the braking term.
        brake_a0: the deceleration (m/s^2) at which the safety reward's braking term saturates (default
            :data:`~drs_torchrl.envs.rewards.A0`, 4); 5 (``actions.A_MAX``) ranks the hardest legal brake above
            every gentler one (issue 31).
        **scenario_overrides: scenario parameters (see ``Scenario.params`` of each scenario), e.g.
            ``brake_decel=(9.0, 9.0)``.

    Raises:
        ValueError: unknown scenario / obs mode / backend / constraint / override, ``n_av`` outside 1..4.
        FileNotFoundError: the net file does not exist.

    Examples:
        >>> import numpy as np
        >>> sim = MASCSSimulation("opi", n_av=2, obs_mode="local", decision_interval=5)
        >>> obs = sim.reset(seed=1)
        >>> res = sim.step(np.zeros(2, dtype=np.int64))  # 5 simulation steps of action 0
        >>> sim.t, sim.dt, res.safety_reward.dtype, sorted(res.info)[:2]
        (5, 0.5, dtype('float32'), ['arrived', 'collided'])
        >>> sim.close()
    """

    #: SUMO step (s); each instance takes its scenario spec's ``step_length``
    step_length: float = 0.1

    @property
    def dt(self) -> float:
        """Length (s) of one decision step: ``step_length * decision_interval``."""
        return self.step_length * self.decision_interval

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
        constraints: tuple[str, ...] = CONSTRAINTS,
        net_file: str | pathlib.Path | None = None,
        decision_interval: int = 1,
        crash_penalty: str = "severity",
        reward: str = "kit",
        av_driver: str = "model",
        safety_reward: str | None = None,
        brake_a0: float = R.A0,
        background_traffic: bool = True,
        action_set: str = "full",
        _host: Any = None,
        **scenario_overrides,
    ) -> None:
        self.spec = spec = get_scenario(scenario)
        if check_count(n_av, 1, MAX_AVS) is None:
            raise ValueError(f"n_av must be an integer in 1..{MAX_AVS}, got {n_av!r}")
        self.obs_mode = check_choice("obs_mode", obs_mode, OBS_MODES)
        check_choice("backend", backend, BACKENDS)
        self.av_driver = check_choice("av_driver", av_driver, AV_DRIVERS)
        bad = [c for c in constraints if c not in CONSTRAINTS]
        if bad:
            raise ValueError(f"unknown constraints {bad}; expected a subset of {CONSTRAINTS}")
        self.scenario: Scenario = spec.scenario(**scenario_overrides)
        self.step_length = spec.step_length
        self.net_file = pathlib.Path(net_file) if net_file is not None else spec.net_file
        if not self.net_file.is_file():
            raise FileNotFoundError(
                f"net file {self.net_file} does not exist; rebuild the nets with "
                "`python -m drs_torchrl.sumo_nets.build` or pass an existing net_file"
            )
        check_lane_width(spec, self.net_file)  # a net built after registration, or a net_file= of its own
        self.n_av = int(n_av)
        self.agents: tuple[str, ...] = tuple(f"av_{i}" for i in range(self.n_av))
        self.constraints = tuple(constraints)
        self.max_nodes = int(max_nodes) if max_nodes is not None else self.scenario.max_participants(self.n_av)
        if self.max_nodes < self.n_av:
            raise ValueError(f"max_nodes={self.max_nodes} must be at least n_av={self.n_av}")
        # check_horizon refuses fractions (1.5 became 1 here), bools and values below 1, naming the fix
        self.horizon = check_horizon(horizon) if horizon is not None else spec.horizon
        if check_count(decision_interval, 1) is None:
            raise ValueError(f"decision_interval must be an integer >= 1 (simulation steps per action), got {decision_interval!r}")
        self.decision_interval = int(decision_interval)
        self.crash_penalty = check_choice("crash_penalty", crash_penalty, CRASH_PENALTIES)
        self.reward_kind = check_choice("reward", reward, R.REWARD_KINDS)
        if not isinstance(background_traffic, (bool, np.bool_)):
            raise ValueError(f"background_traffic must be True or False, got {background_traffic!r}")
        self.background_traffic = bool(background_traffic)
        self.action_set = check_choice("action_set", action_set, ACTION_SETS)
        self.safety_kind = check_choice("safety_reward", safety_reward or self.scenario.safety_kind, R.SAFETY_KINDS)
        if isinstance(brake_a0, bool) or not isinstance(brake_a0, (int, float)) or not 0 < brake_a0 <= 2 * A_MAX:
            raise ValueError(f"brake_a0={brake_a0!r} is invalid: it is the deceleration (m/s^2) at which the braking "
                             f"reward saturates, in (0, {2 * A_MAX:g}], e.g. {A_MAX:g} (the hardest legal brake)")
        self.brake_a0 = float(brake_a0)
        #: the conflicts of the chosen state the safety reward needs: the leading obstacle ("avoid") and, computed
        #: only when an AV brakes, the smallest-TTC participant ("brake")
        self._safety_terms = tuple(self.safety_kind.split("+"))
        # a world of a TiledSimulation (envs/worlds.py) shares its host's simulation and sees it through a WorldAPI
        self.backend = _host.backend if _host is not None else SumoBackend(
            backend, gui=gui, owner=f"MASCSSimulation({scenario!r}, n_av={n_av}) id={id(self):#x}")
        self._api, self._hosted = None, _host is not None
        self.road = Road.from_net(self.net_file, self.scenario.av_edges[0])
        self.lane_y, self.lane_width = self.road.lane_y, self.road.lane_width
        self.on_road, self.off_road_distance, self.av_lane_index = (
            self.road.on_road, self.road.off_road_distance, self.road.lane_index)
        self.reader = WorldReader(self.step_length, self.scenario.first_drive_lane)
        self.avs, self.world = AVState.empty(self.n_av), World.empty()
        self.alive = np.zeros(self.n_av, dtype=bool)
        self.t = 0
        self._seed: int | None = None
        #: the narrow face of this simulation the scenario's hooks get. It holds a weak proxy of the simulation: a
        #: strong back-reference made a reference cycle, so a dropped env kept its SUMO simulation (libsumo: the
        #: process's only one) until the cyclic garbage collector ran
        self.scenario_api = ScenarioAPI(weakref.proxy(self))
        # the scenario-facing calls, kept on the simulation for existing callers
        self.add_vehicle, self.add_person, self.time_to_arrival = (
            self.scenario_api.add_vehicle, self.scenario_api.add_person, self.scenario_api.time_to_arrival)

    @property
    def api(self):
        """The TraCI API of the live simulation (libsumo module or traci connection; a tiled world's
        :class:`~drs_torchrl.envs.worlds.WorldAPI`)."""
        return self._api if self._api is not None else self.backend.api

    @property
    def variant(self):
        """The scenario variant of the current episode (a :class:`~drs_torchrl.envs.scenarios.Variant`)."""
        return self._variant

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start a new episode (a random variant of the scenario drawn from ``seed``); returns the observation."""
        if self.__dict__.get("_closed", False):
            raise RuntimeError("reset() after close(): this simulation's SUMO is closed; build a new one "
                               "(MASCSSimulation(...)) instead of reusing a closed one.")
        if self._hosted:
            raise RuntimeError("a world of a TiledSimulation is reset by its host: call TiledSimulation.reset(seeds)")
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0]) % EVAL_BASE
        if check_count(seed, 0) is None:
            raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
        self._seed = int(seed)
        rng = np.random.default_rng(self._seed)
        sc, spec, ctx = self.scenario, self.spec, self.scenario_api
        self.backend.start_or_load(sumo_args(self.net_file, spec.additional_files, self.step_length, self._seed,
                                             self.av_driver, self.backend.gui))
        try:
            return self._start_episode(rng, sc, spec, ctx)
        except BaseException:
            # a reset that failed half-way (a scenario hook, an insertion SUMO refused, Ctrl-C) must not keep the
            # process's libsumo simulation: stop it, so that the next env (or the next reset) can start SUMO
            self._release()
            raise

    def _start_episode(self, rng: np.random.Generator, sc: Scenario, spec: Any, ctx: ScenarioAPI) -> dict[str, np.ndarray]:
        self._populate(rng, sc, spec, ctx)
        self.api.simulationStep()
        return self._after_insert()

    def _populate(self, rng: np.random.Generator, sc: Scenario, spec: Any, ctx: ScenarioAPI) -> None:
        """The first half of a reset, before the simulation step that inserts the episode's participants: draw the
        variant from ``rng`` and add its vehicles, pedestrians and AVs (``depart="now"``)."""
        self.t = 0
        self.alive = np.ones(self.n_av, dtype=bool)
        self.reader.reset()
        self.avs = AVState.empty(self.n_av)
        ctx.added.clear()
        self._variant = sc.sample(rng, self.n_av)
        if not self.background_traffic:
            self._variant.bvs = []
        sc.populate(ctx, self._variant)
        for av, p in zip(self.agents, self._variant.av):
            ctx.place(av, p, vtype=spec.av_vtype)

    def _after_insert(self) -> dict[str, np.ndarray]:
        """The second half of a reset, after the inserting simulation step: check the insertions, take over the AVs,
        run the scenario's ``after_insert`` hook and observe."""
        sc, ctx, avs, seed = self.scenario, self.scenario_api, self.avs, self._seed
        V = self.api.vehicle
        present = set(V.getIDList())
        missing = [a for a in ctx.added if a not in present]
        if missing:
            raise RuntimeError(
                f"SUMO did not insert {missing} at reset of {sc.name!r} (seed {seed}): the placement of the "
                "variant overlaps; check the scenario's position ranges"
            )
        for i, av in enumerate(self.agents):
            configure_av(self.api, av, self.av_driver, sc.v_max, sc.v_des)
            avs.length[i], avs.width[i] = V.getLength(av), V.getWidth(av)
            avs.pose[i] = (*centre_pose(V, av, avs.length[i]), V.getSpeed(av))
        avs.lane = self.av_lane_index(avs.pose[:, 1])
        sc.after_insert(ctx, self._variant)
        self._read_world()
        return self._observe()

    def step(self, actions) -> StepResult:
        """Apply one action per AV (int64 ``[A]``), advance SUMO by one decision step (``decision_interval``
        simulation steps, see :class:`~drs_torchrl.envs.stepping.ActionRepeat`) and return the result."""
        if not self.backend.live or self._seed is None:
            raise RuntimeError("call reset() before step()")
        rep = self._begin_decision(actions)
        while True:
            pre = self._pre_step(rep)
            self.api.simulationStep()
            if self._post_step(rep, pre):
                return self._end_decision(rep)

    # A decision in sub-steps, so that the worlds of one simulation (envs/worlds.py) can step in lockstep: per
    # sub-step every world runs _pre_step, the simulation steps once, every world runs _post_step.
    def _begin_decision(self, actions) -> ActionRepeat:
        """Validates the actions of a decision and starts its action repeat."""
        if self.t >= self.horizon or not self.alive.any():
            raise RuntimeError("the episode is over (all AVs done or horizon reached); call reset()")
        act = np.asarray(actions)
        if act.shape != (self.n_av,):
            raise ValueError(f"actions must have shape ({self.n_av},), got {act.shape}")
        act = as_action_array(act, self.agents)  # refuses bools, fractions and NaN instead of casting them
        if self.av_driver != "sumo":  # SUMO's driver model: the actions are ignored
            check_legal_actions(act, self._mask, np.flatnonzero(self.alive), self.agents, N_ACTIONS)
        return ActionRepeat(act, self.decision_interval)

    def _pre_step(self, rep: ActionRepeat, act: np.ndarray | None = None, kin: tuple | None = None) -> tuple:
        """The sub-step's actions (re-checked against the mask of the state it starts from: ``rep.action``, or
        ``act`` with its ``kin``\ ematics when already drawn) applied before the simulation step; returns what
        :meth:`_post_step` needs."""
        if act is None:
            act = rep.action(self._mask)
        return self.alive.copy(), self._move(act, kin)

    def _post_step(self, rep: ActionRepeat, pre: tuple) -> bool:
        """Reads the simulation step's outcome into the repeat; True when the decision is over (its last sub-step,
        or the episode ended). Only the state a decision ends in is observed: the sub-steps keep the mask and the
        safety reward's conflict (``_decide``) but skip the graph views (``_graph``, built once at the end); the last
        sub-step computes the full neighbour features the graph reads (an early end computes them there)."""
        sensed = self._sense(pre[1])
        world = sensed[1]
        col = detect_collisions(world, self.n_av)
        nb = self._neighbours(world, self._full_features(rep))
        return self._finish_sub_step(rep, pre, sensed, col, nb)

    def _full_features(self, rep: ActionRepeat) -> bool:
        """Whether this sub-step's neighbour features are the graph's (all rows, all slots): with one sub-step a
        decision, and at a decision's last sub-step; else only the live AVs' front gaps and obstacles."""
        k = self.decision_interval
        return k == 1 or rep.sub == k - 1

    def _neighbours(self, world: World, full: bool) -> Neighbours:
        return neighbour_features(world.w, self.lane_width) if full else neighbour_features(
            world.w, self.lane_width, world.n_live, slots=False)

    def _finish_sub_step(self, rep: ActionRepeat, pre: tuple, sensed: tuple, col, nb: Neighbours,
                         rewards: tuple | None = None) -> bool:
        """The sub-step's result from its sensed world, collisions, neighbour features (and rewards, when already
        computed), folded into the repeat."""
        res = self._conclude(sensed, col, nb, observe=self.decision_interval == 1, rewards=rewards)
        rep.add(res, pre[0])
        return rep.sub >= self.decision_interval or not self.alive.any() or self.t >= self.horizon

    def _end_decision(self, rep: ActionRepeat) -> StepResult:
        res = rep.result()
        if self.decision_interval > 1:
            res.obs = self._graph()
        return res

    def _advance(self, act: np.ndarray, observe: bool = True, full: bool = False) -> StepResult:
        """One simulation step with already validated actions (``observe=False``: no graph views in ``obs``; then
        only the live AVs' front gaps and obstacles of the neighbour features unless ``full``)."""
        moved = self._move(act)
        self.api.simulationStep()
        sensed = self._sense(moved)
        world = sensed[1]
        return self._conclude(sensed, detect_collisions(world, self.n_av), self._neighbours(world, observe or full),
                              observe)

    def _move(self, act: np.ndarray, kin: tuple | None = None) -> tuple:
        """The AVs' half of a simulation step before SUMO steps: the bicycle model moves the live AVs (``moveToXY``),
        the ones it takes off the road are removed, the scenario's triggers fire. ``kin``: the step's
        :meth:`_kinematics`, when already computed (a tiled simulation computes every world's in one call)."""
        A, sc, avs, dt = self.n_av, self.scenario, self.avs, self.step_length
        live = np.flatnonzero(self.alive)
        sumo_driven = self.av_driver == "sumo"
        was_alive = self.alive.copy()
        acc, steer, xn, yn, pn, vn, lon_acc, yaw, lat_acc, on_road = self._kinematics(act) if kin is None else kin
        s = avs.pose
        off_road = np.zeros(A, dtype=bool)
        if not sumo_driven:
            off_road[live] = ~on_road[live]
            on = live[~off_road[live]]
            off_road[move_avs(self.api.vehicle, self.agents, on, xn, yn, pn, vn, avs.length, self.backend.error)] = True
            s[live] = np.stack((xn, yn, wrap(pn), vn), 1)[live]
            avs.accel[live], avs.yaw_rate[live] = lon_acc[live], yaw[live]
            avs.update_lanes(self.av_lane_index, dt)
        for i in np.flatnonzero(off_road):
            self._remove_av(i)
        sc.control(self.scenario_api, self._variant)
        return live, was_alive, acc, steer, lon_acc, lat_acc, off_road

    def _kinematics(self, act: np.ndarray, alive: np.ndarray | None = None, pose: np.ndarray | None = None) -> tuple:
        """The bicycle model's step of the AVs (``alive``, ``pose``: default this world's; the rows of several
        worlds concatenated give each world's rows): ``(acc, steer, x, y, heading, speed, lon_acc, yaw_rate,
        lat_acc, on_road)`` per row, every one row-wise; 0 acceleration and steering for finished AVs (and with
        ``av_driver="sumo"``)."""
        alive = self.alive if alive is None else alive
        s = self.avs.pose if pose is None else pose
        dt, v_max = self.step_length, self.scenario.v_max
        if self.av_driver == "sumo":
            acc, steer = np.zeros(len(s)), np.zeros(len(s))
        else:  # the live AVs' (acceleration, steering); 0 for the finished ones
            acc, steer = np.where(alive, ACTION_TABLE[act].T, 0.0)
        v0 = s[:, 3].copy()
        xn, yn, pn, vn = bicycle_step(s[:, 0], s[:, 1], s[:, 2], s[:, 3], acc, steer, dt, v_max)
        lon_acc = (vn - v0) / dt
        yaw = wrap(pn - s[:, 2]) / dt
        lat_acc = 0.5 * (v0 + vn) * yaw
        return acc, steer, xn, yn, pn, vn, lon_acc, yaw, lat_acc, self.on_road(xn, yn)

    def _sense(self, moved: tuple) -> tuple:
        """After SUMO stepped: the SUMO-driven AVs' state (``av_driver="sumo"``) and the world read."""
        live, was_alive, acc, steer, lon_acc, lat_acc, off_road = moved
        sc, avs, dt = self.scenario, self.avs, self.step_length
        self.t += 1
        if self.av_driver == "sumo":  # read the state SUMO's driver model gave the AVs
            lon_acc, lat_acc, off_road = read_sumo_driven(self.api.vehicle, self.agents, live, avs, dt, sc.goal_x)
            avs.update_lanes(self.av_lane_index, dt)
            for i in np.flatnonzero(off_road):
                self._remove_av(i)
            acc = lon_acc.copy()  # the safety reward's braking term sees the realised acceleration
        return (live, was_alive, acc, steer, lon_acc, lat_acc, off_road), self._read_world()

    def _conclude(self, sensed: tuple, col, nb: Neighbours, observe: bool, rewards: tuple | None = None) -> StepResult:
        """The world's half of a simulation step from the world read after it (``sensed``), its collisions and
        neighbour features (the rewards and the next sub-step read only the live AVs' rows; the decision's graph
        the full features): arrivals, rewards (``rewards``: already computed), removals, the next state's mask (and
        graph views with ``observe``)."""
        (live, was_alive, acc, steer, lon_acc, lat_acc, off_road), world = sensed
        sc, s = self.scenario, self.avs.pose
        arrived = self.alive & ~col.collided & (s[:, 0] >= sc.goal_x)
        if rewards is None:
            rewards = self._rewards(world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live, was_alive)
        task, safe = rewards
        done = col.collided | arrived
        for i in np.flatnonzero(done):
            self._remove_av(i)
        if done.any():
            self._read_world()
            nb = None
        obs = self._observe(nb) if observe else self._decide(nb)
        speed, lat_a, lon_a = np.where(was_alive, np.stack((s[:, 3], lat_acc, lon_acc)), 0.0).astype(np.float32)
        info = {
            "speed": speed,
            "lat_accel": lat_a,
            "lon_accel": lon_a,
            "collided": col.collided,
            "collided_with": col.collided_with,
            "collided_ahead": col.collided_ahead,
            "off_road": off_road,
            "arrived": arrived,
        }
        assert tuple(info) == INFO_FIELDS
        return StepResult(obs, task, safe, ~self.alive, self.alive & (self.t >= self.horizon), info)

    def _rewards(self, world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live, was_alive):
        """Task and safety reward ``[A]`` of a step (:mod:`~drs_torchrl.envs.rewards`): the following distance after
        the step, the conflict of the state where the action was chosen; 0 for AVs finished before the step."""
        task, safe = self._reward_values(self._reward_args(world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live))
        return self._alive_rewards(task, safe, was_alive)

    @staticmethod
    def _alive_rewards(task: np.ndarray, safe: np.ndarray, was_alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.where(was_alive, task, 0.0).astype(np.float32), np.where(was_alive, safe, 0.0).astype(np.float32)

    def _reward_args(self, world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live) -> dict:
        """What the reward terms read, each ``[A]`` (``None`` for a term this reward kind does not use): every term
        is per AV, so the worlds of a tiled simulation concatenate these and compute their rewards in one call."""
        A, sc = self.n_av, self.scenario
        front_gap = np.full(A, np.inf)
        front_gap[world.live] = nb.front_gap[: world.n_live]
        pose = self.avs.pose
        lane_off = heading_dev = None
        if self.reward_kind == "kit":
            # avs.lane is the lane index of these poses (update_lanes after the move / the read)
            lane_off = (pose[:, 1] - self.road.lane_centre(self.avs.lane)) / (0.5 * self.lane_width)
            heading_dev = wrap(pose[:, 2] - sc.road_heading)
        c = cb = self._decision.conflict
        pre = self._decision.world
        if "brake" in self._safety_terms and (acc[live] < 0).any():
            cb = conflicts(pre.w, pre.n_live, pre.live, A, "brake", ttc=True)
        if self.safety_kind == "brake":
            c = cb
        return {"crashed": col.collided | off_road, "speed": pose[:, 3], "front_gap": front_gap, "lon_acc": lon_acc,
                "lat_acc": lat_acc, "impact": col.impact_speed if self.crash_penalty == "severity" else None,
                "lane_off": lane_off, "heading_dev": heading_dev, "gap": c["gap"], "ttc": cb["ttc"],
                "closing": c["closing"], "lat": c["lat"], "steer": steer, "acc": acc, "brake_gap": cb["gap"]}

    def _reward_values(self, r: dict) -> tuple[np.ndarray, np.ndarray]:
        """Task and safety reward of :meth:`_reward_args` (of one world, or of several concatenated)."""
        task = R.task_reward(r["crashed"], r["speed"], self.scenario.v_des, r["front_gap"], r["lon_acc"], r["lat_acc"],
                             impact_speed=r["impact"], kind=self.reward_kind, lane_offset=r["lane_off"],
                             heading_dev=r["heading_dev"])
        safe = R.safety_reward(task, self.safety_kind, gap=r["gap"], ttc=r["ttc"], closing_speed=r["closing"],
                               obstacle_lat=r["lat"], steer=r["steer"], accel=r["acc"], brake_gap=r["brake_gap"],
                               brake_a0=self.brake_a0)
        return task, safe

    def _remove_av(self, i: int) -> None:
        self.alive[i] = False
        remove_vehicle(self.api, self.agents[i], self.backend.error)

    # ------------------------------------------------------------------ world, observation, mask
    def _read_world(self) -> World:
        self.world = self.reader.read(self.api, self.agents, self.alive, self.avs, self.on_road)
        return self.world

    def _observe(self, nb=None) -> dict[str, np.ndarray]:
        """The observation of the current world (``nb``: its neighbour features when already computed); keeps the
        mask and the safety reward's conflict of this state for the next step."""
        self._decide(neighbour_features(self.world.w, self.lane_width) if nb is None else nb)
        return self._graph()

    def _decide(self, nb=None) -> None:
        """Keeps the action mask (its inputs) and the safety reward's conflict of the current world for the next
        (sub-)step."""
        world = self.world
        w, na, live = world.w, world.n_live, world.live
        if nb is None:
            nb = neighbour_features(w, self.lane_width, na, slots=False)
        self._decision = _Decision(self._mask_inputs(), conflicts(w, na, live, self.n_av, self._safety_terms[0],
                                                                  nb.obstacle), world, nb)

    def _graph(self) -> dict[str, np.ndarray]:
        """The graph views and action mask of the current world (after :meth:`_decide` on it)."""
        world, avs, d = self.world, self.avs, self._decision
        w, na, live = world.w, world.n_live, world.live
        nb = d.neighbours
        if nb.features is None:  # the sub-steps' front gaps and obstacles only
            nb = d.neighbours = neighbour_features(w, self.lane_width)
        dist, adj, vis = perception(w, na, world.parked, self.obs_mode)
        lane_c = self.road.lane_centre(avs.lane[live])
        base = node_features(w, world.lane, na, nb.features, (w[:na, Kin.Y] - lane_c) / self.lane_width)
        obs = graph_views(w, base, dist, adj, vis, live, self.n_av, self.max_nodes, lane_c)
        obs["action_mask"] = self._mask.copy()
        return obs

    def _action_mask(self) -> np.ndarray:
        """The action mask ``[n_av, 23]`` of the current state."""
        return self._compute_mask(self._mask_inputs())

    def _mask_inputs(self) -> tuple:
        """What the mask of the current state reads: the live AVs' rows (copies: the poses move in place), the
        world."""
        live, avs = np.flatnonzero(self.alive), self.avs
        return live, avs.pose[live], avs.length[live], avs.width[live], avs.lc_timer[live], self.world

    def _mask_state(self, inputs: tuple, world: Any = None, group: Any = None) -> MaskState:
        _, pose, length, width, lc_timer, own = inputs
        sc = self.scenario
        return MaskState(pose, length, width, lc_timer, own if world is None else world, self.road, sc.v_max,
                         sc.road_heading, self.step_length, goal_s=sc.goal_x, group=group)  # arrival: x >= goal_x

    def _compute_mask(self, inputs: tuple, ms: MaskState | None = None) -> np.ndarray:
        """The mask ``[n_av, 23]`` from :meth:`_mask_inputs` (``ms``: their constraint state when already built)."""
        live = inputs[0]
        mask = action_mask(self._mask_state(inputs) if ms is None else ms, live, self.n_av, self.constraints)
        return self._restrict(mask)

    def _restrict(self, mask: np.ndarray) -> np.ndarray:
        if self.action_set == "longitudinal":
            mask[:, STEER_ACTIONS] = False
            mask[~mask.any(1), HOLD] = True
        return mask

    def _side_occupancy(self, live: np.ndarray) -> np.ndarray:
        """Constraint (f)'s side occupancy ``[L, 2]`` (see :func:`~drs_torchrl.envs.masks.side_occupancy`)."""
        return side_occupancy(self.world, len(live), self.scenario.road_heading, self.lane_width)

    # views of the state under their earlier names (tests, benchmarks and docs scripts read them)
    _av = property(lambda self: self.avs.pose)
    _av_len = property(lambda self: self.avs.length)
    _av_wid = property(lambda self: self.avs.width)
    @property
    def _mask(self) -> np.ndarray:
        """The action mask of the state the next action is chosen in (computed on first use)."""
        d = self._decision
        if d.mask is None:
            d.mask = self._compute_mask(d.mask_inputs)
        return d.mask
    _parked = property(lambda self: self.reader.parked)

    # ------------------------------------------------------------------ misc
    def participants(self) -> dict:
        """Current world state for rendering: ``{"net_file": Path, "t": int, "participants": {id: {...}}}``
        (see :meth:`~drs_torchrl.envs.world.World.records`)."""
        return {"net_file": self.net_file, "t": self.t, "participants": self.world.records()}

    def world_kinematics(self) -> tuple[list[str], np.ndarray]:
        """Ground-truth ids and kinematics ``[M, KIN_FEATURES]`` of every participant (AVs, BVs, pedestrians)."""
        return list(self.world.ids), self.world.w.copy()

    def close(self) -> None:
        """Close the SUMO simulation (idempotent); a later :meth:`reset` is refused (build a new simulation)."""
        self._closed = True
        self._release()

    def _release(self) -> None:
        """Stops SUMO without closing the simulation for good (a failed reset; the next reset starts it again)."""
        self.backend.close()
        self.alive = np.zeros(self.n_av, dtype=bool)

    def __repr__(self) -> str:
        return f"MASCSSimulation(scenario={self.scenario.name!r}, n_av={self.n_av}, backend={self.backend.kind!r})"
