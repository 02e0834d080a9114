"""The simulation core shared by the PettingZoo and TorchRL faces: SUMO + AV bicycle model + graph observations.

:class:`MASCSSimulation` runs one scenario of the multi-agent safety-critical scenario set (MASCS) in SUMO. AVs are
moved by the bicycle model of :mod:`drs_torchrl.envs.actions` (``moveToXY`` + ``setSpeed`` with SUMO's own safety
checks off); SUMO drives background vehicles (BVs) and pedestrians; scenario triggers (lead braking, pedestrian
release, cut-in) come from :mod:`drs_torchrl.envs.scenarios`. Collisions are detected with our own oriented-box test
(:func:`drs_torchrl.geometry.boxes_overlap`), all AV-participant pairs at once.

Observations are ego-centric per AV (node 0 = the viewing AV, then the other AVs, BVs, pedestrians, then padding):

* ``nodes`` f32 ``[A, N, 24]``, every entry in ``[-1, 1]``: ``(x - x_ego)/100, (y - y_ego)/100`` (clipped),
  ``heading/pi`` (wrapped to ``[-pi, pi)``), ``speed/20`` (clipped), lane one-hot (3: the
  participant's driving lane counted from the right, lanes beyond the third map to the third; zeros off the driving
  lanes), type one-hot (AV, BV, pedestrian), then for vehicles ``(gap/50, clip((v_j - v)/20))`` to the nearest participant
  in each of front, rear, left-front, left-rear, right-front, right-rear within 50 m (defaults 1 and 0);
  pedestrians keep zeros there; then (beyond the paper's 22, see :class:`~drs_torchrl.contract.NodeFeat`) the
  longitudinal acceleration / 10 m/s^2 (clipped; vehicles: brake lights / V2V) and, for AVs, the lateral offset of
  the box centre from the centre of the nearest driving lane / lane width.
* ``adjacency`` f32 ``[A, N, N]``: 1 between participants at most ``SENSING_RANGE`` apart, and between all AVs (V2V);
  symmetric, **no self loops** (add them in the GCN).
* ``node_mask`` bool ``[A, N]``; ``kinematics`` f32 ``[A, N, KIN_FEATURES]`` (columns of :class:`~drs_torchrl.contract.Kin`,
  SI units, world frame); ``action_mask`` bool ``[A, 23]``.

Sensing: an AV perceives participants within ``SENSING_RANGE`` whose line of sight (centre to centre) is not blocked
by a parked vehicle's box. ``obs_mode="local"``: the own perception only; ``"fused"``: the union over all live AVs
(V2V), all live AVs always included.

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

import math
import pathlib
from dataclasses import dataclass, field

import numpy as np
import torch

from drs_torchrl.contract import (
    INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES, PAPER_NODE_FEATURES, PED_FEATURES, Kin, NodeFeat, NodeKind,
)
from drs_torchrl.envs import rewards as R
from drs_torchrl.envs.actions import ACTION_TABLE, HOLD, WHEELBASE, bicycle_step
from drs_torchrl.envs.backends import BACKENDS, SumoBackend
from drs_torchrl.envs.scenarios import SCENARIO_CLASSES, Scenario
from drs_torchrl.envs.validation import as_action_array
from drs_torchrl.geometry.boxes import box_corners, boxes_overlap, points_in_boxes, segments_hit_boxes
from drs_torchrl.geometry.surrogate import swept_box_ttc

__all__ = [
    "SCENARIOS", "EVAL_SEEDS", "eval_seeds", "train_seed", "StepResult", "MASCSSimulation", "SENSING_RANGE",
    "MAX_AVS", "OBS_MODES", "CONSTRAINTS", "PAPER_CONSTRAINTS", "AV_DRIVERS", "CRASH_PENALTIES",
    "ROAD_LOOKAHEAD",
]

SCENARIOS: tuple[str, ...] = ("lveb", "opi", "rpc", "ij")
MAX_AVS = 4
OBS_MODES = ("fused", "local")
#: who drives the AVs: ``"model"`` = the actions through our bicycle model; ``"sumo"`` = SUMO's own driver model
#: (Krauss car following, default speed and lane-change modes, the AV's limits), actions ignored (a reference row)
AV_DRIVERS = ("model", "sumo")
#: action constraints enforced by the env's mask: (a) off-road, (b) reversing, (c) U-turn, (d) lane-change rate,
#: (f) lateral safety (no steering towards a vehicle beside or about to be beside the AV; beyond the paper, which
#: has no lateral constraint; constraint (e), no accelerating under a low TTC, is the DCZ annotator's)
CONSTRAINTS = ("a", "b", "c", "d", "f")
#: collision penalty kinds: scaled by the impact speed (default) or the paper's flat C0
CRASH_PENALTIES = ("severity", "flat")
#: the paper's constraint set (a)-(d) (plus (e) in the DCZ annotator)
PAPER_CONSTRAINTS = ("a", "b", "c", "d")
#: sensing range (m): perception, adjacency and the neighbour features
SENSING_RANGE = 50.0
#: feature scales: relative positions by twice the sensing range (fused views reach past one AV's range), speeds
_POS_SCALE, _SPEED_SCALE, _ACCEL_SCALE = 2.0 * SENSING_RANGE, 20.0, 10.0
#: lane-change cool-down (s) of constraint (d) (the authors' 5 s)
LANE_CHANGE_COOLDOWN = 5.0
#: constraint (f): a vehicle is "beside" when its centre is 0.25..1.5 lane widths to one side and its box overlaps
#: the AV's longitudinally (plus LATERAL_MARGIN m) now or within LATERAL_HORIZON s at the current speeds
LATERAL_HORIZON, LATERAL_MARGIN = 2.0, 2.0
#: constraint (a): the straightened predicted box must also fit the road this far (m) ahead along the road direction
ROAD_LOOKAHEAD = 2.5
#: constraint (a), recovery of a box with a corner off the road: steps an action is held for when judging its effect
RECOVERY_STEPS = 5
#: maximum heading deviation from the road direction (rad) of constraint (c)
MAX_HEADING_DEV = math.radians(30.0)
_SIX = np.arange(6)
_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
_ACC, _STEER = ACTION_TABLE[:, 0].copy(), ACTION_TABLE[:, 1].copy()
_BETA = np.arctan(0.5 * np.tan(_STEER))
_COS_B, _SIN_B = np.cos(_BETA), np.sin(_BETA)
_YAW_GAIN = np.cos(_BETA) * np.tan(_STEER) / WHEELBASE
#: moveToXY mapping mode of the AVs: 2 = map onto the nearest lane of any edge (route replaced) that the AV's vClass
#: may use. Not 6 (= 2 + ignore permissions): that maps AVs near a junction onto pedestrian crossings and walking
#: areas, which crashes SUMO 1.28 (segmentation fault in simulationStep) once pedestrians use them.
_KEEP_ROUTE = 2
#: turning radius of the box centre at full steering lock (m)
_TURN_RADIUS = float(1.0 / _YAW_GAIN.max())
_EVAL_BASE = 1_000_000
_EVAL_OFFSET = {s: i * 10_000 for i, s in enumerate(SCENARIOS)}


def eval_seeds(scenario: str, n: int = 200) -> tuple[int, ...]:
    """The fixed evaluation seeds of ``scenario``: ``1_000_000 + 10_000 * index(scenario) + k`` for ``k < n``.

    Training seeds (see :func:`train_seed`) are always below 1_000_000, so the two sets are disjoint.
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {SCENARIOS}")
    if not 0 < n <= 10_000:
        raise ValueError(f"n must be in 1..10000, got {n}")
    return tuple(_EVAL_BASE + _EVAL_OFFSET[scenario] + k for k in range(n))


def train_seed(seed: int) -> int:
    """Map any integer to a training seed (``seed mod 1_000_000``), disjoint from :func:`eval_seeds`."""
    return int(seed) % _EVAL_BASE


#: 200 evaluation seeds per scenario (disjoint from training seeds, which are < 1_000_000)
EVAL_SEEDS: dict[str, tuple[int, ...]] = {s: eval_seeds(s) for s in SCENARIOS}


@dataclass
class StepResult:
    """What :meth:`MASCSSimulation.step` returns (all arrays indexed by AV, ``A = n_av``)."""

    obs: dict[str, np.ndarray]
    reward: np.ndarray
    safety_reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


def _clip(a, lo, hi):
    """``np.clip`` without its Python-level dispatch (a few microseconds per call on small arrays)."""
    return np.minimum(np.maximum(a, lo), hi)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _nearest_legal(actions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per AV, ``actions[i]`` if legal under ``mask[i]``, else the legal action nearest in (accel / A_MAX, steer /
    DELTA_MAX) (ties: the lower index). Rows without any legal action (finished AVs) keep their action."""
    legal = mask[np.arange(len(actions)), actions]
    if legal.all():
        return actions
    d = np.abs(_ACC[None, :] - _ACC[actions][:, None]) / np.abs(_ACC).max() + np.abs(
        _STEER[None, :] - _STEER[actions][:, None]) / np.abs(_STEER).max()
    d = np.where(mask, d, np.inf)
    return np.where(legal | ~mask.any(1), actions, d.argmin(1))


class MASCSSimulation:
    """One MASCS scenario in SUMO with ``n_av`` AVs under external control.

    Args:
        scenario: one of :data:`SCENARIOS`.
        n_av: number of AVs, 1..4.
        obs_mode: ``"fused"`` (union of all AVs' perception, V2V) or ``"local"`` (own perception, occlusion).
        max_nodes: nodes per view (padding); default: every participant the scenario can spawn.
        horizon: steps before truncation; default the scenario's.
        backend: ``"libsumo"`` (default; one live simulation per process) or ``"traci"``.
        gui: open sumo-gui (``backend="traci"`` only).
        constraints: which action constraints the mask enforces (subset of :data:`CONSTRAINTS`
            ``("a", "b", "c", "d", "f")``; :data:`PAPER_CONSTRAINTS` is the paper's ``("a", "b", "c", "d")``).
        net_file: override the scenario's net (must exist).
        crash_penalty: ``"severity"`` (default): a collision costs ``C0`` scaled by its impact speed
            (:func:`~drs_torchrl.envs.rewards.collision_severity`); ``"flat"``: the paper's ``C0`` whatever the
            impact. Off-road always costs ``C0``.
        decision_interval: simulation steps (of ``step_length`` = 0.1 s) each action is held for (action repeat; see
            :meth:`step`); the horizon stays counted in simulation steps, :attr:`dt` is the decision step (s).
        av_driver: ``"model"`` (default: the actions move the AVs) or ``"sumo"``: SUMO's driver model drives the AVs
            (default speed mode and lane-change mode, accel/decel/emergency decel ``A_MAX``, max speed ``v_max``,
            desired speed ``v_des``; lane changes take 2 s instead of SUMO's instantaneous jump), actions are ignored
            and the env reads the AVs' resulting state each step; observations, our box collisions, rewards and info
            are computed as for ``"model"``.
        **scenario_overrides: scenario parameters (see ``Scenario.params`` of each scenario), e.g.
            ``brake_decel=(9.0, 9.0)``.

    Raises:
        ValueError: unknown scenario / obs mode / backend / constraint / override, ``n_av`` outside 1..4.
        FileNotFoundError: the net file does not exist.
    """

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
        av_driver: str = "model",
        **scenario_overrides,
    ) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; expected one of {SCENARIOS}")
        if isinstance(n_av, bool) or not isinstance(n_av, (int, np.integer)) or not 1 <= n_av <= MAX_AVS:
            raise ValueError(f"n_av must be an integer in 1..{MAX_AVS}, got {n_av!r}")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; expected one of {OBS_MODES}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
        if av_driver not in AV_DRIVERS:
            raise ValueError(f"unknown av_driver {av_driver!r}; expected one of {AV_DRIVERS}")
        self.av_driver = av_driver
        bad = [c for c in constraints if c not in CONSTRAINTS]
        if bad:
            raise ValueError(f"unknown constraints {bad}; expected a subset of {CONSTRAINTS}")
        self.scenario: Scenario = SCENARIO_CLASSES[scenario](**scenario_overrides)
        self.net_file = pathlib.Path(net_file) if net_file is not None else self.scenario.net_file
        if not self.net_file.is_file():
            raise FileNotFoundError(
                f"net file {self.net_file} does not exist; rebuild the nets with "
                "`python -m drs_torchrl.sumo_nets.build` or pass an existing net_file"
            )
        self.n_av = int(n_av)
        self.agents: tuple[str, ...] = tuple(f"av_{i}" for i in range(self.n_av))
        self.obs_mode = obs_mode
        self.constraints = tuple(constraints)
        self.max_nodes = int(max_nodes) if max_nodes is not None else self.scenario.max_participants(self.n_av)
        if self.max_nodes < self.n_av:
            raise ValueError(f"max_nodes={self.max_nodes} must be at least n_av={self.n_av}")
        self.horizon = int(horizon) if horizon is not None else self.scenario.horizon
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if isinstance(decision_interval, bool) or not isinstance(decision_interval, (int, np.integer)) or decision_interval < 1:
            raise ValueError(f"decision_interval must be an integer >= 1 (simulation steps per action), got {decision_interval!r}")
        self.decision_interval = int(decision_interval)
        if crash_penalty not in CRASH_PENALTIES:
            raise ValueError(f"unknown crash_penalty {crash_penalty!r}; expected one of {CRASH_PENALTIES}")
        self.crash_penalty = crash_penalty
        self.backend = SumoBackend(backend, gui=gui, owner=f"MASCSSimulation({scenario!r}, n_av={n_av}) id={id(self):#x}")
        self._load_road()
        self.alive = np.zeros(self.n_av, dtype=bool)
        self.t = 0
        self._seed: int | None = None

    # ------------------------------------------------------------------ road geometry
    def _load_road(self) -> None:
        import sumolib

        net = sumolib.net.readNet(str(self.net_file), withInternal=True)
        rects = []
        for edge in net.getEdges(withInternal=True):
            if edge.getFunction() in ("crossing", "walkingarea"):
                continue
            lanes = [ln for ln in edge.getLanes() if ln.allows("passenger")]
            if not lanes:
                continue
            shapes = [np.asarray(ln.getShape(), dtype=np.float64) for ln in lanes]
            idx = [ln.getIndex() for ln in lanes]
            straight = all(len(sh) == 2 for sh in shapes)
            if straight and idx == list(range(idx[0], idx[0] + len(idx))) and len(lanes) > 1:
                # contiguous straight lanes of one edge: one rectangle spanning all of them
                d = shapes[0][1] - shapes[0][0]
                h = math.atan2(d[1], d[0])
                nx, ny = -math.sin(h), math.cos(h)
                offs = [float((sh[0] - shapes[0][0]) @ (nx, ny)) for sh in shapes]
                wid = [ln.getWidth() for ln in lanes]
                lo = min(o - 0.5 * w_ for o, w_ in zip(offs, wid))
                hi = max(o + 0.5 * w_ for o, w_ in zip(offs, wid))
                mid = 0.5 * (shapes[0][0] + shapes[0][1]) + 0.5 * (lo + hi) * np.array([nx, ny])
                rects.append((mid[0], mid[1], h, float(np.hypot(*d)) + 0.5, hi - lo))
                continue
            for lane, shape in zip(lanes, shapes):
                seg = np.diff(shape, axis=0)
                heads = np.arctan2(seg[:, 1], seg[:, 0])
                if edge.getFunction() == "internal" and np.abs(_wrap(heads - heads[0])).max() > 0.01:
                    # curved turning lanes inside a junction are not part of the AVs' drivable area: they bulge
                    # past the straight lanes, and an AV on them could be trapped where the exit lanes are narrower
                    continue
                for p0, p1 in zip(shape[:-1], shape[1:]):
                    d = p1 - p0
                    ln = float(np.hypot(*d))
                    if ln < 1e-6:
                        continue
                    rects.append(((p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2, math.atan2(d[1], d[0]), ln + 0.5, lane.getWidth()))
        self._road = np.asarray(rects, dtype=np.float64)  # [R, 5]: cx, cy, h, length, width
        r = self._road
        self._road_fast = (r[:, 0], r[:, 1], np.cos(r[:, 2]), np.sin(r[:, 2]), 0.5 * r[:, 3] + 1e-9, 0.5 * r[:, 4] + 1e-9)
        first = net.getEdge(self.scenario.av_edges[0])
        lanes = [ln for ln in first.getLanes() if ln.allows("passenger")]
        self.lane_y = np.array([ln.getShape()[0][1] for ln in lanes])  # driving lanes of the AV road, right to left
        self.lane_width = float(lanes[0].getWidth())

    def on_road(self, px, py) -> np.ndarray:
        """Whether points lie on a lane open to passenger cars (the drivable area)."""
        cx, cy, c, s, hl, hw = self._road_fast
        dx = np.asarray(px, dtype=np.float64)[..., None] - cx
        dy = np.asarray(py, dtype=np.float64)[..., None] - cy
        return ((np.abs(dx * c + dy * s) <= hl) & (np.abs(dy * c - dx * s) <= hw)).any(-1)

    def off_road_distance(self, px, py) -> np.ndarray:
        """Distance (m) of points to the drivable area: 0 exactly where :meth:`on_road` is True."""
        cx, cy, c, s, hl, hw = self._road_fast
        dx = np.asarray(px, dtype=np.float64)[..., None] - cx
        dy = np.asarray(py, dtype=np.float64)[..., None] - cy
        u = np.maximum(np.abs(dx * c + dy * s) - hl, 0.0)
        w = np.maximum(np.abs(dy * c - dx * s) - hw, 0.0)
        return np.sqrt(u * u + w * w).min(-1)

    def av_lane_index(self, y) -> np.ndarray:
        """Driving-lane index (0 = rightmost) of the AV road nearest to ``y``."""
        return np.abs(np.asarray(y)[..., None] - self.lane_y).argmin(-1)

    # ------------------------------------------------------------------ SUMO access used by the scenarios
    @property
    def api(self):
        """The TraCI API of the live simulation (libsumo module or traci connection)."""
        return self.backend.api

    def add_vehicle(self, vid: str, route: str, vtype: str, lane: int, pos: float, speed: float) -> None:
        """Insert a vehicle now; ``pos`` is its front bumper along the first edge of ``route`` (m)."""
        self._added.append(vid)
        self.api.vehicle.add(vid, route, typeID=vtype, depart="now", departLane=str(int(lane)), departPos=f"{pos:.3f}",
                             departSpeed=f"{max(speed, 0.0):.3f}")

    def add_person(self, pid: str, edges: list[str], pos: float, speed: float = 0.0, arrival_pos: float = -1) -> None:
        """Insert a pedestrian with one walking stage along ``edges``; ``speed`` 0 holds it until released."""
        P = self.api.person
        P.add(pid, edges[0], pos, depart=-3, typeID="ped")  # depart now
        P.appendWalkingStage(pid, edges, arrival_pos)
        P.setSpeed(pid, max(speed, 0.0))

    def time_to_arrival(self, x_target: float, lanes=None) -> float:
        """Smallest time (s) any live AV needs to bring its front bumper to ``x_target`` at its current speed.

        ``lanes`` restricts to AVs in these driving lanes. AVs past the target or stopped give ``inf``.
        """
        s = self._av
        m = self.alive.copy()
        if lanes is not None:
            m &= (self.av_lane_index(s[:, 1])[:, None] == np.asarray(lanes)[None, :]).any(1)
        front = s[:, 0] + 0.5 * self._av_len * np.cos(s[:, 2])
        dist = x_target - front
        ok = m & (dist > 0) & (s[:, 3] > 0.1)
        if not ok.any():
            return math.inf
        return float(np.min(dist[ok] / s[ok, 3]))

    # ------------------------------------------------------------------ episode
    def _sumo_args(self, seed: int) -> list[str]:
        sc = self.scenario
        return [
            "-n", str(self.net_file),
            "-a", ",".join(str(p) for p in sc.additional_files),
            "--step-length", f"{self.step_length}",
            "--seed", str(int(seed) % (2**31 - 1)),
            "--collision.action", "warn",
            "--collision.mingap-factor", "0",
            "--collision.check-junctions", "true",
            "--intermodal-collision.action", "warn",
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--duration-log.disable", "true",
            "--time-to-teleport", "-1",
            "--insertion-checks", "collision",
            "--pedestrian.model", "striping",
            "--lanechange.duration", "2" if self.av_driver == "sumo" else "0",
            "--default.speeddev", "0.1",
        ] + (["--start", "true", "--quit-on-end", "true"] if self.backend.gui else [])

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start a new episode (a random variant of the scenario drawn from ``seed``); returns the observation."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0]) % _EVAL_BASE
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
        self._seed = int(seed)
        rng = np.random.default_rng(self._seed)
        self.backend.start_or_load(self._sumo_args(self._seed))
        self.t = 0
        self.alive = np.ones(self.n_av, dtype=bool)
        self._parked: set[str] = set()
        self._parked_rows: dict[str, tuple] = {}
        self._dims: dict[str, tuple[float, float]] = {}
        self._prev_heading: dict[str, float] = {}
        self._lc_timer = np.full(self.n_av, 1e9)
        self._added: list[str] = []
        self._variant = self.scenario.sample(rng, self.n_av)
        self.scenario.populate(self, self._variant)
        for i, av in enumerate(self.agents):
            lane, pos, v = self._variant["av"][i]
            self.add_vehicle(av, "r_main", "av", self.scenario.first_drive_lane + lane, pos, v)
        self.api.simulationStep()
        V = self.api.vehicle
        present = set(V.getIDList())
        missing = [a for a in self._added if a not in present]
        if missing:
            raise RuntimeError(
                f"SUMO did not insert {missing} at reset of {self.scenario.name!r} (seed {seed}): the placement of the "
                "variant overlaps; check the scenario's position ranges"
            )
        self._av = np.zeros((self.n_av, 4))  # x, y, psi, v (centre of box)
        self._av_len, self._av_wid = np.zeros(self.n_av), np.zeros(self.n_av)
        for i, av in enumerate(self.agents):
            if self.av_driver == "sumo":  # SUMO drives it with the AV's limits and the scenario's desired speed
                self._sumo_driver_limits(av)
            else:
                V.setSpeedMode(av, 0)
                V.setLaneChangeMode(av, 0)
            ln, wd = V.getLength(av), V.getWidth(av)
            self._av_len[i], self._av_wid[i] = ln, wd
            fx, fy = V.getPosition(av)
            psi = math.radians(90.0 - V.getAngle(av))
            self._av[i] = (fx - 0.5 * ln * math.cos(psi), fy - 0.5 * ln * math.sin(psi), psi, V.getSpeed(av))
        self._av_acc = np.zeros(self.n_av)
        self._av_yaw = np.zeros(self.n_av)
        self._av_lane = self.av_lane_index(self._av[:, 1])
        self.scenario.after_insert(self, self._variant)
        self._read_world()
        return self._observe()

    # ------------------------------------------------------------------ world state
    def _read_world(self) -> None:
        """Read BVs and pedestrians from SUMO and assemble the world arrays (AVs first, then BVs, then peds)."""
        api = self.api
        V, P = api.vehicle, api.person
        av_set = self._av_set = set(self.agents)
        bv_ids = [v for v in V.getIDList() if v not in av_set]
        ped_ids = list(P.getIDList())
        prev, dt, lane0 = self._prev_heading, self.step_length, self.scenario.first_drive_lane
        parked, cache = self._parked, self._parked_rows
        cos, sin, rad = math.cos, math.sin, math.radians
        rows = []  # x, y, heading, speed, accel, length, width, kind, on_road, yaw rate, lateral offset, lane, parked
        for vid in bv_ids:
            if vid in parked:
                row = cache.get(vid)
                if row is None:
                    ln, wd = V.getLength(vid), V.getWidth(vid)
                    fx, fy = V.getPosition(vid)
                    h = rad(90.0 - V.getAngle(vid))
                    row = cache[vid] = (fx - 0.5 * ln * cos(h), fy - 0.5 * ln * sin(h), h, 0.0, 0.0, ln, wd,
                                        NodeKind.BV, 0.0, 0.0, 0.0, -1, 1)
                rows.append(row)
                continue
            dims = self._dims.get(vid)
            if dims is None:
                dims = self._dims[vid] = (V.getLength(vid), V.getWidth(vid))
            ln = dims[0]
            fx, fy = V.getPosition(vid)
            h = rad(90.0 - V.getAngle(vid))
            ph = prev.get(vid)
            yaw = 0.0 if ph is None else ((h - ph + math.pi) % (2 * math.pi) - math.pi) / dt
            lane = V.getLaneIndex(vid) - lane0
            rows.append((fx - 0.5 * ln * cos(h), fy - 0.5 * ln * sin(h), h, V.getSpeed(vid), V.getAcceleration(vid), ln,
                         dims[1], NodeKind.BV, 1.0, yaw, 0.0, lane, 0))
        for pid in ped_ids:
            x, y = P.getPosition(pid)
            h = rad(90.0 - P.getAngle(pid))
            ph = prev.get(pid)
            yaw = 0.0 if ph is None else ((h - ph + math.pi) % (2 * math.pi) - math.pi) / dt
            rows.append((x, y, h, P.getSpeed(pid), 0.0, 0.3, 0.5, NodeKind.PED, 0.0, yaw, 0.0, -1, 0))
        live = np.flatnonzero(self.alive)
        na, nb, npd = len(live), len(bv_ids), len(ped_ids)
        m = na + nb + npd
        full = np.empty((m, KIN_FEATURES + 2))
        if rows:
            full[na:] = rows
        s = self._av[live]
        full[:na, : Kin.ACCEL] = s
        full[:na, Kin.ACCEL] = self._av_acc[live]
        full[:na, Kin.LENGTH] = self._av_len[live]
        full[:na, Kin.WIDTH] = self._av_wid[live]
        full[:na, Kin.KIND] = NodeKind.AV
        full[:na, Kin.ON_ROAD] = 1.0
        full[:na, Kin.YAW_RATE] = self._av_yaw[live]
        full[:na, Kin.LAT_OFFSET] = 0.0
        full[:na, KIN_FEATURES] = self._av_lane[live]
        full[:na, KIN_FEATURES + 1] = 0
        w = full[:, :KIN_FEATURES]
        if npd:
            pr = slice(na + nb, m)
            w[pr, Kin.ON_ROAD] = self.on_road(w[pr, Kin.X], w[pr, Kin.Y])
        ids = [self.agents[i] for i in live] + bv_ids + ped_ids
        self._prev_heading = dict(zip(ids, w[:, Kin.HEADING].tolist()))
        self._w, self._ids, self._lane, self._live = w, ids, full[:, KIN_FEATURES].astype(np.int64), live
        self._n_live, self._nb, self._np = na, nb, npd
        self._is_parked = full[:, KIN_FEATURES + 1] > 0

    # ------------------------------------------------------------------ features
    def _neighbour_features(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gap, dv) to front/rear/left-front/left-rear/right-front/right-rear for every participant, and the
        front gap (m) used by the following-distance reward."""
        m = len(w)
        if m == 0:  # nobody left on the road
            self._obstacle = {"gap": np.zeros(0), "closing": np.zeros(0), "lat": np.zeros(0)}
            return np.zeros((0, 12)), np.zeros(0)
        x, y, h, v, ln = w[:, Kin.X], w[:, Kin.Y], w[:, Kin.HEADING], w[:, Kin.SPEED], w[:, Kin.LENGTH]
        c, s = np.cos(h)[:, None], np.sin(h)[:, None]
        dx, dy = x[None, :] - x[:, None], y[None, :] - y[:, None]
        lon = dx * c + dy * s
        lat = -dx * s + dy * c
        gap = np.abs(lon) - 0.5 * (ln[:, None] + ln[None, :])
        lw = self.lane_width
        cand = (w[:, Kin.ON_ROAD] > 0)[None, :] & ~np.eye(m, dtype=bool) & (gap < SENSING_RANGE)
        # neighbour category of every pair: 0 front, 1 rear, 2 left-front, 3 left-rear, 4 right-front, 5 right-rear
        side = np.where(np.abs(lat) < 0.5 * lw, 0, np.where(lat > 0, 1, 2))
        ok = cand & (np.abs(lat) < 1.5 * lw)
        ahead = lon > 0
        cat = 2 * side + (~ahead)
        gap_c = _clip(gap, 0.0, SENSING_RANGE)
        dv = v[None, :] * np.cos(h[None, :] - h[:, None]) - v[:, None]
        ar = np.arange(m)
        g6 = np.full((m, 6, m), np.inf)
        ri, ci = np.nonzero(ok)
        g6[ri, cat[ri, ci], ci] = gap_c[ri, ci]
        j = g6.argmin(2)  # [m, 6]
        best = g6[ar[:, None], _SIX[None, :], j]
        has = np.isfinite(best)
        feats = np.empty((m, 12))
        feats[:, 0::2] = np.where(has, best, SENSING_RANGE) / SENSING_RANGE
        feats[:, 1::2] = _clip(np.where(has, dv[ar[:, None], j], 0.0) / _SPEED_SCALE, -1.0, 1.0)
        front_gap = np.where(has[:, 0], np.maximum(gap[ar, j[:, 0]], 0.0), np.inf)
        # leading obstacle (avoidance reward): nearest participant ahead overlapping the row's corridor
        wd = w[:, Kin.WIDTH]
        corridor = cand & ahead & (np.abs(lat) < 0.5 * (wd[:, None] + wd[None, :]) + 0.5)
        g = np.where(corridor, gap_c, np.inf)
        jo = g.argmin(1)
        og = g[ar, jo]
        fin = np.isfinite(og)
        self._obstacle = {"gap": og, "closing": np.where(fin, -dv[ar, jo], 0.0), "lat": np.where(fin, lat[ar, jo], 0.0)}
        return feats, front_gap

    def _observe(self, feats: np.ndarray | None = None) -> dict[str, np.ndarray]:
        w, na, m = self._w, self._n_live, len(self._w)
        A, N = self.n_av, self.max_nodes
        kind = w[:, Kin.KIND].astype(np.int64)
        if feats is None:
            feats, self._front_gap = self._neighbour_features(w)
        x, y = w[:, Kin.X], w[:, Kin.Y]
        dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
        adj = dist <= SENSING_RANGE
        adj[:na, :na] = True
        np.fill_diagonal(adj, False)
        # perception of each live AV: range + line of sight past parked vehicles
        sensed = dist[:na] <= SENSING_RANGE
        if self._is_parked.any() and na:
            pk = np.flatnonzero(self._is_parked)
            hit = segments_hit_boxes(
                x[:na, None, None], y[:na, None, None], x[None, :, None], y[None, :, None],
                x[pk][None, None], y[pk][None, None], w[pk, Kin.HEADING][None, None], w[pk, Kin.LENGTH][None, None],
                w[pk, Kin.WIDTH][None, None],
            )
            hit &= pk[None, None, :] != np.arange(m)[None, :, None]  # a box does not hide itself
            sensed &= ~hit.any(-1)
        if na:
            sensed[:, :na] |= np.eye(na, dtype=bool)
        if self.obs_mode == "fused" and na:
            vis = np.broadcast_to(sensed.any(0), (na, m)).copy()
            vis[:, :na] = True
        else:
            vis = sensed
        # node features (absolute part) of every participant
        base = np.zeros((m, NODE_FEATURES))
        base[:, 2] = _wrap(w[:, Kin.HEADING]) / np.pi
        base[:, 3] = _clip(w[:, Kin.SPEED] / _SPEED_SCALE, 0.0, 1.0)
        ln = self._lane
        on_lane = ln >= 0
        base[np.flatnonzero(on_lane), 4 + _clip(ln[on_lane], 0, 2)] = 1.0
        base[np.arange(m), 7 + _clip(kind - 1, 0, 2)] = 1.0
        veh = kind != NodeKind.PED
        base[veh, PED_FEATURES:PAPER_NODE_FEATURES] = feats[veh]
        # beyond the paper: longitudinal acceleration (brake lights / V2V) and, for AVs, the lane-centre offset
        base[veh, NodeFeat.ACCEL] = _clip(w[veh, Kin.ACCEL] / _ACCEL_SCALE, -1.0, 1.0)
        if na:
            lane_c = self.lane_y[_clip(self._av_lane[self._live], 0, len(self.lane_y) - 1)]
            base[:na, NodeFeat.LANE_OFFSET] = _clip((w[:na, Kin.Y] - lane_c) / self.lane_width, -1.0, 1.0)
        # gather per view: ego first, then other visible participants in world order (AVs, BVs, peds)
        nodes = np.zeros((A, N, NODE_FEATURES), dtype=np.float32)
        adjv = np.zeros((A, N, N), dtype=np.float32)
        nmask = np.zeros((A, N), dtype=bool)
        kin = np.zeros((A, N, KIN_FEATURES), dtype=np.float32)
        self._views = {}
        if na:
            big = m + 1
            key = np.where(vis, np.arange(m)[None, :], big).astype(np.float64)
            if vis.sum(1).max() > N:  # keep the nearest participants when a view overflows max_nodes
                order = np.argsort(np.where(vis, dist[:na], np.inf), axis=1, kind="stable")
                rank = np.empty_like(order)
                np.put_along_axis(rank, order, np.arange(m)[None, :].repeat(na, 0), axis=1)
                key = np.where(rank < N, key, big)
            key[np.arange(na), np.arange(na)] = -1
            g = np.argsort(key, axis=1, kind="stable")[:, :N]  # [na, <=N]
            valid = key[np.arange(na)[:, None], g] < big
            nn = g.shape[1]
            gi = np.where(valid, g, 0)
            rows = self._live
            feat = base[gi]  # [na, nn, NODE_FEATURES]
            ego = np.arange(na)
            feat[..., 0] = _clip((x[gi] - x[ego][:, None]) / _POS_SCALE, -1.0, 1.0)
            feat[..., 1] = _clip((y[gi] - y[ego][:, None]) / _POS_SCALE, -1.0, 1.0)
            feat *= valid[..., None]
            nodes[rows, :nn] = feat
            a = adj[gi[:, :, None], gi[:, None, :]] & valid[:, :, None] & valid[:, None, :]
            adjv[rows, :nn, :nn] = a
            nmask[rows, :nn] = valid
            k = w[gi].copy()
            lane_c = self.lane_y[_clip(self._av_lane[rows], 0, len(self.lane_y) - 1)]
            k[..., Kin.LAT_OFFSET] = k[..., Kin.Y] - lane_c[:, None]
            k[:, 0, Kin.LAT_OFFSET] = 0.0
            k *= valid[..., None]
            kin[rows, :nn] = k
            self._views = {"index": gi, "valid": valid}
        self._mask = self._action_mask()
        # what the safety reward of the next transition needs from this state (the TTC search of the braking reward
        # runs lazily in step(), only when an AV brakes: the term is 0 otherwise)
        self._conflict = self._conflicts(ttc=False)
        self._pre = (w, na, self._live)
        return {"nodes": nodes, "adjacency": adjv, "node_mask": nmask, "kinematics": kin, "action_mask": self._mask.copy()}

    # ------------------------------------------------------------------ masks
    def _action_mask(self) -> np.ndarray:
        A = self.n_av
        mask = np.zeros((A, N_ACTIONS), dtype=bool)
        mask[:, HOLD] = True
        live = np.flatnonzero(self.alive)
        if not len(live):
            return mask
        s = self._av[live]
        acc, steer = _ACC[None], _STEER[None]
        x, y, psi, v = (s[:, i : i + 1] for i in range(4))
        ok = np.ones((len(live), N_ACTIONS), dtype=bool)
        vmax, dt = self.scenario.v_max, self.step_length
        # the bicycle model of actions.bicycle_step, with the per-action constants precomputed
        cp, sp = np.cos(psi), np.sin(psi)
        vdt = v * dt
        xn = x + vdt * (cp * _COS_B - sp * _SIN_B)
        yn = y + vdt * (sp * _COS_B + cp * _SIN_B)
        pn = psi + vdt * _YAW_GAIN
        if "a" in self.constraints:  # the whole box stays on the drivable area after the step
            c, sn = np.cos(pn)[..., None], np.sin(pn)[..., None]
            dl = _CORNERS[:, 0] * self._av_len[live, None, None]  # [L, 1, 4]
            dw = _CORNERS[:, 1] * self._av_wid[live, None, None]
            px = xn[..., None] + dl * c - dw * sn  # [L, 23, 4]
            py = yn[..., None] + dl * sn + dw * c
            # the predicted box must be on the road, and it must still be able to straighten out: turning back to the road direction at full lock shifts the
            # box by R (1 - cos dev) sideways and R sin|dev| forwards (R the turning radius at full lock); that box
            # must be on the road too, so no legal action leads into a departure that no later action can avoid
            rh = self.scenario.road_heading
            dev = _wrap(pn - rh)[..., None]
            # (+ one step of drift along the old heading per step of turning lag, and 5 cm)
            side = (_TURN_RADIUS * (1.0 - np.cos(dev)) + vdt[..., None] * np.abs(np.sin(dev)) + 0.05) * np.sign(dev)
            fwd = _TURN_RADIUS * np.abs(np.sin(dev))
            sx = fwd * math.cos(rh) - side * math.sin(rh)
            sy = fwd * math.sin(rh) + side * math.cos(rh)
            # ... and the straightened box must still fit the road ROAD_LOOKAHEAD m further along the road direction:
            # where the drivable area narrows ahead (a junction's crossing road ends), a box that drifted sideways
            # inside the wider part would otherwise be caught with a corner past the narrower exit lanes
            ax, ay = ROAD_LOOKAHEAD * math.cos(rh), ROAD_LOOKAHEAD * math.sin(rh)
            qx, qy = px + sx, py + sy
            # one on-road test for the three boxes: [L, 23, 12] corners
            ok_a = self.on_road(np.concatenate([px, qx, qx + ax], -1), np.concatenate([py, qy, qy + ay], -1)).all(-1)
            # recovery: a box that already has a corner off the drivable area (it can get there only through the
            # fallback below) may only take actions that reduce its off-road extent (the summed distance of its corners
            # to the drivable area), or, if none does, the ones that leave it least off
            cur = self._av[live]
            cc, cs = np.cos(cur[:, 2:3]), np.sin(cur[:, 2:3])
            dl0, dw0 = dl[:, 0], dw[:, 0]  # [L, 4]
            e0 = self.off_road_distance(cur[:, :1] + dl0 * cc - dw0 * cs, cur[:, 1:2] + dl0 * cs + dw0 * cc).sum(-1)
            off_now = np.flatnonzero(e0 > 0.0)
            if len(off_now):
                e1 = self.off_road_distance(px[off_now], py[off_now]).sum(-1)  # [k, 23]
                # (a turn back first swings the rear corner out a little: also allow, by at most 2 cm, an action whose
                # extent is smaller after RECOVERY_STEPS steps of holding it)
                ex, ey, ep, ev = (a_[off_now] for a_ in (xn, yn, pn, v))
                for _ in range(RECOVERY_STEPS - 1):
                    ev = _clip(ev + acc * dt, 0.0, vmax)
                    ex, ey = ex + ev * dt * np.cos(ep + _BETA), ey + ev * dt * np.sin(ep + _BETA)
                    ep = ep + ev * dt * _YAW_GAIN
                ce, se = np.cos(ep)[..., None], np.sin(ep)[..., None]
                dlk, dwk = dl[off_now], dw[off_now]
                ek = self.off_road_distance(ex[..., None] + dlk * ce - dwk * se, ey[..., None] + dlk * se + dwk * ce).sum(-1)
                back = (e1 < e0[off_now, None] - 1e-6) | ((ek < e0[off_now, None] - 1e-6) & (e1 <= e0[off_now, None] + 0.02))
                least = e1 <= e1.min(1, keepdims=True) + 1e-9
                ok_a[off_now] = np.where(back.any(1, keepdims=True), back, least)
            ok &= ok_a
        if "b" in self.constraints:  # no reversing: no braking at standstill; no accelerating beyond v_max
            ok &= ~((acc < 0) & (v <= 1e-3))
            ok &= ~((acc > 0) & (v >= vmax - 1e-6))
        dev_now = np.abs(_wrap(psi - self.scenario.road_heading))
        dev_new = np.abs(_wrap(pn - self.scenario.road_heading))
        if "c" in self.constraints:  # no U-turns: heading within MAX_HEADING_DEV of the road (or turning back to it)
            ok &= (dev_new <= MAX_HEADING_DEV) | (dev_new < dev_now - 1e-9)
        if "d" in self.constraints:  # lane-change cool-down: after a lane change only straightening steering
            cool = (self._lc_timer[live] < LANE_CHANGE_COOLDOWN)[:, None]
            ok &= ~(cool & (steer != 0) & (dev_new > dev_now + 1e-9))
        if "f" in self.constraints:  # lateral safety: no heading towards a vehicle beside (now or soon) unless turning away
            side = self._side_occupancy(live)  # [L, 2] bool: (right, left)
            dev_s = _wrap(pn - self.scenario.road_heading)  # signed, left positive
            dev_s0 = _wrap(psi - self.scenario.road_heading)
            for k, sgn in ((0, -1.0), (1, 1.0)):
                towards = (sgn * dev_s > 1e-9) & (sgn * dev_s >= sgn * dev_s0 - 1e-9)
                ok &= ~(side[:, k : k + 1] & towards)
        stuck = ~ok.any(1)
        if stuck.any():
            # nothing satisfies the constraints: keep (a) if it alone allows something (the road before the other
            # constraints), else the actions whose predicted box, then straightened and look-ahead boxes, are least
            # off the road; among those, the ones that turn most towards the road direction
            rows = np.flatnonzero(stuck)
            cand = np.ones((len(rows), N_ACTIONS), dtype=bool)
            if "a" in self.constraints:
                cand = ok_a[rows].copy()
                empty = np.flatnonzero(~cand.any(1))
                if len(empty):
                    r_ = rows[empty]
                    e_box = self.off_road_distance(px[r_], py[r_]).sum(-1)
                    e_ahead = self.off_road_distance(np.concatenate([qx[r_], qx[r_] + ax], -1),
                                                     np.concatenate([qy[r_], qy[r_] + ay], -1)).sum(-1)
                    least = e_box <= e_box.min(1, keepdims=True) + 1e-9
                    e_ahead = np.where(least, e_ahead, np.inf)
                    cand[empty] = e_ahead <= e_ahead.min(1, keepdims=True) + 1e-9
            d = np.where(cand, dev_new[rows], np.inf)
            ok[rows] = cand & (d <= d.min(1, keepdims=True) + 1e-9)
        mask[live] = ok
        return mask

    def _side_occupancy(self, live: np.ndarray) -> np.ndarray:
        """Constraint (f): whether a vehicle is beside each live AV (or will be within ``LATERAL_HORIZON`` s), per
        side ``[L, 2]`` (right, left), in the road frame, from the ground-truth world state."""
        w, na = self._w, self._n_live
        out = np.zeros((len(live), 2), dtype=bool)
        if not na or len(w) < 2:
            return out
        rh = self.scenario.road_heading
        cr, sr = math.cos(rh), math.sin(rh)
        veh = w[:, Kin.KIND] != NodeKind.PED
        dx, dy = w[None, :, Kin.X] - w[:na, None, Kin.X], w[None, :, Kin.Y] - w[:na, None, Kin.Y]
        lon, lat = dx * cr + dy * sr, -dx * sr + dy * cr
        vlon = w[:, Kin.SPEED] * np.cos(w[:, Kin.HEADING] - rh)
        end = lon + (vlon[None, :] - vlon[:na, None]) * LATERAL_HORIZON
        closest = np.where(np.sign(lon) != np.sign(end), 0.0, np.minimum(np.abs(lon), np.abs(end)))
        overlap = closest < 0.5 * (w[:na, None, Kin.LENGTH] + w[None, :, Kin.LENGTH]) + LATERAL_MARGIN
        lw = self.lane_width
        beside = veh[None, :] & overlap & (np.abs(lat) >= 0.25 * lw) & (np.abs(lat) < 1.5 * lw)
        beside[np.arange(na), np.arange(na)] = False
        out[:, 0] = (beside & (lat < 0)).any(1)
        out[:, 1] = (beside & (lat > 0)).any(1)
        return out

    # ------------------------------------------------------------------ conflicts (for the safety reward)
    def _conflicts(self, ttc: bool, pre=None) -> dict[str, np.ndarray]:
        """What the safety reward of the next transition needs, per AV (ground truth, not the view).

        ``"avoid"``: the leading obstacle (from the neighbour search). ``"brake"`` (with ``ttc=True``): the
        participant with the smallest swept-box TTC (the shared :func:`~drs_torchrl.geometry.swept_box_ttc`), among
        those within ``SENSING_RANGE``, in the world state ``pre = (world, n_live, live rows)``.
        """
        A = self.n_av
        out = {"ttc": np.full(A, np.inf), "gap": np.full(A, np.inf), "closing": np.zeros(A), "lat": np.zeros(A)}
        w, na, rows = pre if pre is not None else (self._w, self._n_live, self._live)
        if not na or len(w) < 2:
            return out
        if self.scenario.safety_kind == "avoid":
            for k in ("gap", "closing", "lat"):
                out[k][rows] = self._obstacle[k][:na]
            return out
        if not ttc:
            return out
        d = np.hypot(w[:na, None, Kin.X] - w[None, :, Kin.X], w[:na, None, Kin.Y] - w[None, :, Kin.Y])
        if not (d[:, na:] <= SENSING_RANGE).any() and na < 2:
            return out
        t = torch.from_numpy(w)
        e, o = t[:na, None], t[None, :]
        ttc = swept_box_ttc(
            e[..., Kin.X], e[..., Kin.Y], e[..., Kin.HEADING], e[..., Kin.SPEED], e[..., Kin.LENGTH], e[..., Kin.WIDTH],
            o[..., Kin.X], o[..., Kin.Y], o[..., Kin.HEADING], o[..., Kin.SPEED], o[..., Kin.LENGTH], o[..., Kin.WIDTH],
        ).numpy()
        ttc[np.arange(na), np.arange(na)] = np.inf
        ttc[d > SENSING_RANGE] = np.inf
        j = ttc.argmin(1)
        tt = ttc[np.arange(na), j]
        ex, ey, eh, ev, el = (w[:na, c] for c in (Kin.X, Kin.Y, Kin.HEADING, Kin.SPEED, Kin.LENGTH))
        dx, dy = w[j, Kin.X] - ex, w[j, Kin.Y] - ey
        lon = dx * np.cos(eh) + dy * np.sin(eh)
        lat = -dx * np.sin(eh) + dy * np.cos(eh)
        out["ttc"][rows] = tt
        out["gap"][rows] = np.maximum(np.abs(lon) - 0.5 * (el + w[j, Kin.LENGTH]), 0.0)
        out["closing"][rows] = ev - w[j, Kin.SPEED] * np.cos(w[j, Kin.HEADING] - eh)
        out["lat"][rows] = lat
        return out

    # ------------------------------------------------------------------ step
    def step(self, actions) -> StepResult:
        """Apply one action per AV (int64 ``[A]``), advance SUMO by one decision step (``decision_interval``
        simulation steps, see :meth:`_advance_repeated`) and return the result."""
        if not self.backend.live or self._seed is None:
            raise RuntimeError("call reset() before step()")
        if self.t >= self.horizon or not self.alive.any():
            raise RuntimeError("the episode is over (all AVs done or horizon reached); call reset()")
        act = np.asarray(actions)
        if act.shape != (self.n_av,):
            raise ValueError(f"actions must have shape ({self.n_av},), got {act.shape}")
        act = as_action_array(act, self.agents)  # refuses bools, fractions and NaN instead of casting them
        live = np.flatnonzero(self.alive)
        sumo_driven = self.av_driver == "sumo"
        for i in live if not sumo_driven else ():  # SUMO's driver model: the actions are ignored
            a = int(act[i])
            if not 0 <= a < N_ACTIONS:
                raise ValueError(f"action {a} of {self.agents[i]} is outside 0..{N_ACTIONS - 1}")
            if not self._mask[i, a]:
                raise ValueError(
                    f"action {a} of {self.agents[i]} is masked (illegal) in this state; legal actions: "
                    f"{np.flatnonzero(self._mask[i]).tolist()}"
                )
        if self.decision_interval == 1:
            return self._advance(act)
        return self._advance_repeated(act)

    def _advance_repeated(self, act: np.ndarray) -> StepResult:
        """Hold each AV's action for ``decision_interval`` simulation steps (action repeat).

        Every sub-step re-checks the mask of the state it starts from: an action that became illegal (e.g.
        accelerating at ``v_max``, constraint (f) after a neighbour moved alongside) is replaced by the legal action
        nearest in (acceleration, steering). Rewards of both kinds are summed over the sub-steps; collision,
        off-road and arrival flags are OR-ed (``collided_with`` keeps the first contact); speed and accelerations
        are means over the sub-steps each AV was alive; the episode ends at the first sub-step where it ends.
        """
        A, k = self.n_av, self.decision_interval
        task, safe = np.zeros(A, dtype=np.float32), np.zeros(A, dtype=np.float32)
        info_sum = {n: np.zeros(A) for n in ("speed", "lat_accel", "lon_accel")}
        flags = {n: np.zeros(A, dtype=bool) for n in ("collided", "off_road", "arrived")}
        coll_with = np.zeros(A, dtype=np.int64)
        coll_ahead = np.zeros(A, dtype=bool)
        alive_steps = np.zeros(A)
        a = act.copy()
        for sub in range(k):
            if sub:
                a = _nearest_legal(a, self._mask)
            alive0 = self.alive.copy()
            res = self._advance(a)
            task += res.reward
            safe += res.safety_reward
            alive_steps += alive0
            for n in info_sum:
                info_sum[n] += np.where(alive0, res.info[n], 0.0)
            for n in flags:
                flags[n] |= res.info[n]
            first = coll_with == 0
            coll_ahead = np.where(first, res.info["collided_ahead"], coll_ahead)
            coll_with = np.where(first, res.info["collided_with"], coll_with)
            if not self.alive.any() or self.t >= self.horizon:
                break
        info = {n: (info_sum[n] / np.maximum(alive_steps, 1)).astype(np.float32) for n in info_sum}
        info.update(flags, collided_with=coll_with, collided_ahead=coll_ahead)
        info = {n: info[n] for n in INFO_FIELDS}
        return StepResult(res.obs, task, safe, res.terminated, res.truncated, info)

    def _advance(self, act: np.ndarray) -> StepResult:
        """One simulation step with already validated actions."""
        A = self.n_av
        live = np.flatnonzero(self.alive)
        sumo_driven = self.av_driver == "sumo"
        api, V = self.api, self.api.vehicle
        was_alive = self.alive.copy()
        acc = np.zeros(A)
        steer = np.zeros(A)
        if not sumo_driven:
            acc[live], steer[live] = ACTION_TABLE[act[live], 0], ACTION_TABLE[act[live], 1]
        s = self._av
        v0 = s[:, 3].copy()
        xn, yn, pn, vn = bicycle_step(s[:, 0], s[:, 1], s[:, 2], s[:, 3], acc, steer, self.step_length, self.scenario.v_max)
        lon_acc = (vn - v0) / self.step_length
        yaw = _wrap(pn - s[:, 2]) / self.step_length
        lat_acc = 0.5 * (v0 + vn) * yaw
        off_road = np.zeros(A, dtype=bool)
        off_road[live] = ~self.on_road(xn[live], yn[live])
        for i in live if not sumo_driven else ():
            av = self.agents[i]
            if off_road[i]:
                continue
            fx, fy = xn[i] + 0.5 * self._av_len[i] * math.cos(pn[i]), yn[i] + 0.5 * self._av_len[i] * math.sin(pn[i])
            try:
                V.moveToXY(av, "", -1, fx, fy, 90.0 - math.degrees(pn[i]), keepRoute=_KEEP_ROUTE)
                V.setSpeed(av, float(vn[i]))
            except self.backend.error:
                off_road[i] = True
        if sumo_driven:
            off_road[:] = False
        else:
            s[live, 0], s[live, 1], s[live, 2], s[live, 3] = xn[live], yn[live], _wrap(pn[live]), vn[live]
            self._av_acc[live], self._av_yaw[live] = lon_acc[live], yaw[live]
            self._update_av_lanes()
        for i in np.flatnonzero(off_road):
            self._remove_av(i)
        self.scenario.control(self, self._variant)
        api.simulationStep()
        self.t += 1
        if sumo_driven:  # read the state SUMO's driver model gave the AVs
            lon_acc, lat_acc, off_road = self._read_sumo_avs(live)
            acc = lon_acc.copy()  # the safety reward's braking term sees the realised acceleration
        self._read_world()
        # collisions of every live AV with every participant, one vectorised box test
        collided = np.zeros(A, dtype=bool)
        coll_with = np.zeros(A, dtype=np.int64)
        coll_ahead = np.zeros(A, dtype=bool)
        impact = np.full(A, np.inf)  # impact speed of the first contact; inf (flat C0) for off-road
        w, na = self._w, self._n_live
        if na:
            # boxes can only overlap when the centres are closer than the sum of the half diagonals
            rad = 0.5 * np.hypot(w[:, Kin.LENGTH], w[:, Kin.WIDTH])
            d2 = (w[:na, None, Kin.X] - w[None, :, Kin.X]) ** 2 + (w[:na, None, Kin.Y] - w[None, :, Kin.Y]) ** 2
            near = d2 <= (rad[:na, None] + rad[None, :]) ** 2
            near[np.arange(na), np.arange(na)] = False
            if near.any():
                ia, io = np.nonzero(near)
                e, o = w[ia], w[io]
                ov = boxes_overlap(e[:, Kin.X], e[:, Kin.Y], e[:, Kin.HEADING], e[:, Kin.LENGTH], e[:, Kin.WIDTH],
                                   o[:, Kin.X], o[:, Kin.Y], o[:, Kin.HEADING], o[:, Kin.LENGTH], o[:, Kin.WIDTH])
                hit = np.zeros((na, len(w)), dtype=bool)
                hit[ia[ov], io[ov]] = True
                rows = self._live
                anyhit = hit.any(1)
                collided[rows] = anyhit
                first = hit.argmax(1)
                coll_with[rows] = np.where(anyhit, w[first, Kin.KIND].astype(np.int64), 0)
                ddx, ddy, eh = w[first, Kin.X] - w[:na, Kin.X], w[first, Kin.Y] - w[:na, Kin.Y], w[:na, Kin.HEADING]
                c_lon, c_lat = ddx * np.cos(eh) + ddy * np.sin(eh), -ddx * np.sin(eh) + ddy * np.cos(eh)
                coll_ahead[rows] = anyhit & (c_lon > np.abs(c_lat))
                vx, vy = w[:, Kin.SPEED] * np.cos(w[:, Kin.HEADING]), w[:, Kin.SPEED] * np.sin(w[:, Kin.HEADING])
                impact[rows] = np.where(anyhit, np.hypot(vx[first] - vx[:na], vy[first] - vy[:na]), 0.0)
        arrived = self.alive & ~collided & (s[:, 0] >= self.scenario.goal_x)
        # rewards: following distance after the step, conflict of the state where the action was chosen
        feats, self._front_gap = self._neighbour_features(w)
        front_gap = np.full(A, np.inf)
        front_gap[self._live] = self._front_gap[:na]
        crash = collided | off_road
        task = R.task_reward(crash, s[:, 3], self.scenario.v_des, front_gap, lon_acc, lat_acc,
                             impact_speed=impact if self.crash_penalty == "severity" else None)
        c = self._conflict
        if self.scenario.safety_kind == "brake" and (acc[live] < 0).any():
            c = self._conflicts(ttc=True, pre=self._pre)
        safe = R.safety_reward(task, self.scenario.safety_kind, gap=c["gap"], ttc=c["ttc"], closing_speed=c["closing"],
                               obstacle_lat=c["lat"], steer=steer, accel=acc)
        task = np.where(was_alive, task, 0.0).astype(np.float32)
        safe = np.where(was_alive, safe, 0.0).astype(np.float32)
        for i in np.flatnonzero(collided | arrived):
            self._remove_av(i)
        if (collided | arrived).any():
            self._read_world()
            feats = None
        terminated = ~self.alive
        truncated = self.alive & (self.t >= self.horizon)
        obs = self._observe(feats)
        info = {
            "speed": np.where(was_alive, s[:, 3], 0.0).astype(np.float32),
            "lat_accel": np.where(was_alive, lat_acc, 0.0).astype(np.float32),
            "lon_accel": np.where(was_alive, lon_acc, 0.0).astype(np.float32),
            "collided": collided,
            "collided_with": coll_with,
            "collided_ahead": coll_ahead,
            "off_road": off_road,
            "arrived": arrived,
        }
        assert tuple(info) == INFO_FIELDS
        return StepResult(obs, task, safe, terminated, truncated, info)

    def _update_av_lanes(self) -> None:
        new_lane = self.av_lane_index(self._av[:, 1])
        self._lc_timer = np.where(new_lane != self._av_lane, 0.0, self._lc_timer + self.step_length)
        self._av_lane = new_lane

    def _sumo_driver_limits(self, av: str) -> None:
        """``av_driver="sumo"``: SUMO's default speed / lane-change modes, the AV's limits, desired speed v_des."""
        from drs_torchrl.envs.actions import A_MAX

        V, sc = self.api.vehicle, self.scenario
        V.setSpeedMode(av, 31)
        V.setLaneChangeMode(av, 1621)
        V.setAccel(av, A_MAX)
        V.setDecel(av, A_MAX)
        V.setEmergencyDecel(av, A_MAX)
        V.setMaxSpeed(av, sc.v_max)
        # SUMO's desired speed is speed factor x lane speed limit: make it v_des on the AV's lane
        V.setSpeedFactor(av, sc.v_des / max(self.api.lane.getMaxSpeed(V.getLaneID(av)), 1e-3))

    def _read_sumo_avs(self, live: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``av_driver="sumo"``: read the AVs' poses from SUMO after a step; ``(lon_acc, lat_acc, gone)`` per AV.

        An AV that SUMO no longer lists (it left its route) before the goal is ``gone`` (removed, reported like an
        off-road AV); past the goal it stays live for the arrival check of the step.
        """
        A, dt = self.n_av, self.step_length
        V = self.api.vehicle
        present = set(V.getIDList())
        s = self._av
        lon_acc, lat_acc, gone = np.zeros(A), np.zeros(A), np.zeros(A, dtype=bool)
        for i in live:
            av = self.agents[i]
            if av not in present:
                gone[i] = s[i, 0] < self.scenario.goal_x
                continue
            ln = self._av_len[i]
            fx, fy = V.getPosition(av)
            psi = math.radians(90.0 - V.getAngle(av))
            v = V.getSpeed(av)
            yaw = _wrap(psi - s[i, 2]) / dt
            lon_acc[i] = (v - s[i, 3]) / dt
            lat_acc[i] = 0.5 * (v + s[i, 3]) * yaw
            s[i] = (fx - 0.5 * ln * math.cos(psi), fy - 0.5 * ln * math.sin(psi), psi, v)
            self._av_acc[i], self._av_yaw[i] = lon_acc[i], yaw
        self._update_av_lanes()
        for i in np.flatnonzero(gone):
            self._remove_av(i)
        return lon_acc, lat_acc, gone

    def _remove_av(self, i: int) -> None:
        av = self.agents[i]
        self.alive[i] = False
        try:
            self.api.vehicle.remove(av)
        except self.backend.error:
            pass

    # ------------------------------------------------------------------ misc
    def participants(self) -> dict:
        """Current world state for rendering: ``{"net_file": Path, "t": int, "participants": {id: {...}}}``.

        Each participant has ``kind`` (a :class:`NodeKind` name), ``x, y`` (box centre, m), ``heading`` (rad, CCW from
        +x), ``length``, ``width`` (m), ``speed`` (m/s) and ``parked`` (bool).
        """
        out = {}
        for k, pid in enumerate(self._ids):
            r = self._w[k]
            out[pid] = {
                "kind": NodeKind(int(r[Kin.KIND])).name, "x": float(r[Kin.X]), "y": float(r[Kin.Y]),
                "heading": float(r[Kin.HEADING]), "length": float(r[Kin.LENGTH]), "width": float(r[Kin.WIDTH]),
                "speed": float(r[Kin.SPEED]), "parked": bool(self._is_parked[k]),
            }
        return {"net_file": self.net_file, "t": self.t, "participants": out}

    def world_kinematics(self) -> tuple[list[str], np.ndarray]:
        """Ground-truth ids and kinematics ``[M, KIN_FEATURES]`` of every participant (AVs, BVs, pedestrians)."""
        return list(self._ids), self._w.copy()

    def close(self) -> None:
        """Close the SUMO simulation (idempotent)."""
        self.backend.close()
        self.alive = np.zeros(self.n_av, dtype=bool)

    def __repr__(self) -> str:
        return f"MASCSSimulation(scenario={self.scenario.name!r}, n_av={self.n_av}, backend={self.backend.kind!r})"
