"""The data contract shared by every room of drs_torchrl.

This module is the single source of truth for TensorDict keys, feature layouts and sizes. Every other module
imports names from here instead of spelling keys inline, and every component accepts overrides of these keys
through its own ``set_keys``/constructor arguments.

All observations are ego-centric: in agent ``i``'s view, node 0 is AV ``i`` itself, then the other AVs,
background vehicles (BVs), pedestrians, then zero padding up to ``max_nodes``.

Examples:
    >>> from drs_torchrl.contract import Keys, Kin, NodeKind, N_ACTIONS, NODE_FEATURES
    >>> Keys.risk
    ('agents', 'risk')
    >>> int(Kin.SPEED), int(NodeKind.PED), N_ACTIONS, NODE_FEATURES
    (3, 3, 23, 24)
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "AGENT_GROUP",
    "Keys",
    "Kin",
    "NodeKind",
    "N_ACTIONS",
    "N_ACCEL_LEVELS",
    "N_STEER_LEVELS",
    "NODE_FEATURES",
    "PED_FEATURES",
    "PAPER_NODE_FEATURES",
    "NodeFeat",
    "KIN_FEATURES",
    "INFO_FIELDS",
    "EVENT_NAMES",
]

AGENT_GROUP = "agents"

#: Number of discrete actions: 11 accelerations + 13 steering angles - 1 shared "hold" (a=0, delta=0).
N_ACCEL_LEVELS = 11
N_STEER_LEVELS = 13
N_ACTIONS = N_ACCEL_LEVELS + N_STEER_LEVELS - 1

#: Node feature width: x, y, heading, speed, lane one-hot(3), type one-hot(3), (gap, rel. speed) x 6 neighbours
#: (the paper's 22), then longitudinal acceleration (brake lights / V2V) and the offset from the lane centre.
NODE_FEATURES = 24
#: Index of the first feature beyond the paper's 22 (see :class:`NodeFeat`).
PAPER_NODE_FEATURES = 22
#: Pedestrians fill only the first 10 node features (x, y, heading, speed, lane(3), type(3)); the rest are 0.
PED_FEATURES = 10

#: Names of the hazard events, in the order of the last dim of ``Keys.events``.
EVENT_NAMES = ("lead_braking", "ped_on_road", "cut_in")

#: Per-step info fields written by the environment under ``Keys.info``.
#: ``collided_with`` is the :class:`NodeKind` of the first contact (0 without); ``collided_ahead`` whether that contact
#: lies more ahead of the AV than beside it (rear-end vs side-swipe, in the AV's frame).
INFO_FIELDS = ("speed", "lat_accel", "lon_accel", "collided", "collided_with", "collided_ahead", "off_road", "arrived")


class NodeFeat(IntEnum):
    """Columns of the normalised node features ``("agents", "observation", "nodes")`` [A, N, NODE_FEATURES].

    ``X, Y``: position relative to the ego / 100 m (clipped to [-1, 1]); ``HEADING``: heading / pi; ``SPEED``:
    speed / 20 m/s; ``LANE`` (3 columns): lane one-hot from the right; ``TYPE`` (3): AV, BV, pedestrian one-hot;
    ``NEIGHBOURS`` (12): (gap / 50 m, relative speed / 20 m/s) to the front, rear, left-front, left-rear,
    right-front and right-rear neighbour (vehicles only); ``ACCEL``: longitudinal acceleration / 10 m/s^2 (clipped;
    brake lights and V2V, vehicles only); ``LANE_OFFSET``: lateral offset of the box centre from the centre of its
    lane / lane width (in [-0.5, 0.5] on the driving lanes, 0 off them and for pedestrians).
    """

    X = 0
    Y = 1
    HEADING = 2
    SPEED = 3
    LANE = 4
    TYPE = 7
    NEIGHBOURS = 10
    ACCEL = 22
    LANE_OFFSET = 23


class NodeKind(IntEnum):
    """Participant type code stored in ``Kin.KIND`` (0 marks padding)."""

    PAD = 0
    AV = 1
    BV = 2
    PED = 3


class Kin(IntEnum):
    """Columns of the raw kinematics tensor ``("agents", "observation", "kinematics")`` [A, N, KIN_FEATURES].

    SI units, world frame. ``X, Y`` is the centre of the participant's box (not SUMO's front bumper);
    ``HEADING`` is in radians, counter-clockwise from the +x (east) axis (SUMO: 0 deg = north, clockwise);
    ``SPEED`` is the signed speed along the heading; ``ACCEL`` the longitudinal acceleration of the last step;
    ``LENGTH``/``WIDTH`` the box extents; ``KIND`` a :class:`NodeKind` code; ``ON_ROAD`` is 1 when the participant
    stands on a lane open to vehicles (a pedestrian on the carriageway), else 0; ``YAW_RATE`` in rad/s;
    ``LAT_OFFSET`` the signed lateral offset (m, left positive) from the centre of the ego AV's current lane
    measured in the ego's road frame (0 for the ego itself).
    """

    X = 0
    Y = 1
    HEADING = 2
    SPEED = 3
    ACCEL = 4
    LENGTH = 5
    WIDTH = 6
    KIND = 7
    ON_ROAD = 8
    YAW_RATE = 9
    LAT_OFFSET = 10


KIN_FEATURES = len(Kin)


class Keys:
    """Default TensorDict keys (nested tuples) of the agent group ``"agents"``."""

    nodes = (AGENT_GROUP, "observation", "nodes")
    adjacency = (AGENT_GROUP, "observation", "adjacency")
    node_mask = (AGENT_GROUP, "observation", "node_mask")
    kinematics = (AGENT_GROUP, "observation", "kinematics")
    action_mask = (AGENT_GROUP, "action_mask")
    action = (AGENT_GROUP, "action")
    action_log_prob = (AGENT_GROUP, "action_log_prob")
    logits_task = (AGENT_GROUP, "logits_task")
    logits_safe = (AGENT_GROUP, "logits_safe")
    reward = (AGENT_GROUP, "reward")
    safety_reward = (AGENT_GROUP, "safety_reward")
    done = (AGENT_GROUP, "done")
    terminated = (AGENT_GROUP, "terminated")
    truncated = (AGENT_GROUP, "truncated")
    mask = (AGENT_GROUP, "mask")
    info = (AGENT_GROUP, "info")
    risk = (AGENT_GROUP, "risk")
    ttc = (AGENT_GROUP, "ttc")
    pet = (AGENT_GROUP, "pet")
    events = (AGENT_GROUP, "events")
    alpha = (AGENT_GROUP, "alpha")
    state_value = (AGENT_GROUP, "state_value")
    safety_state_value = (AGENT_GROUP, "safety_state_value")
    priority_weight = "priority_weight"
