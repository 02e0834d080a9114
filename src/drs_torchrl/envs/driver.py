"""The SUMO side of the AVs: the SUMO command line, the AVs' driving modes, moving them (``moveToXY``), reading
them back when SUMO drives them (``av_driver="sumo"``) and removing them.

Examples:
    >>> from drs_torchrl.envs.driver import sumo_args
    >>> args = sumo_args("x.net.xml", ["a.add.xml"], step_length=0.1, seed=3, av_driver="model", gui=False)
    >>> args[:6], args[args.index("--lanechange.duration") + 1]
    (['-n', 'x.net.xml', '-a', 'a.add.xml', '--step-length', '0.1'], '0')
"""

from __future__ import annotations

import math

import numpy as np

from drs_torchrl.envs._util import wrap
from drs_torchrl.envs.actions import A_MAX
from drs_torchrl.envs.world import AVState, centre_pose

__all__ = ["KEEP_ROUTE", "sumo_args", "configure_av", "move_avs", "read_sumo_driven", "remove_vehicle"]

#: moveToXY mapping mode of the AVs: 2 = map onto the nearest lane of any edge (route replaced) that the AV's vClass
#: may use. Not 6 (= 2 + ignore permissions): that maps AVs near a junction onto pedestrian crossings and walking
#: areas, which crashes SUMO 1.28 (segmentation fault in simulationStep) once pedestrians use them.
KEEP_ROUTE = 2


def sumo_args(net_file, additional_files, step_length: float, seed: int, av_driver: str, gui: bool) -> list[str]:
    """The SUMO command line (without the binary) of one episode."""
    return [
        "-n", str(net_file),
        "-a", ",".join(str(p) for p in additional_files),
        "--step-length", f"{step_length}",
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
        "--lanechange.duration", "2" if av_driver == "sumo" else "0",
        "--default.speeddev", "0.1",
    ] + (["--start", "true", "--quit-on-end", "true"] if gui else [])


def configure_av(api, av: str, av_driver: str, v_max: float, v_des: float) -> None:
    """``"model"``: SUMO's safety checks and lane changes off (the env moves the AV). ``"sumo"``: SUMO's default speed
    / lane-change modes with the AV's limits (``A_MAX``, ``v_max``) and desired speed ``v_des`` on its lane."""
    V = api.vehicle
    if av_driver != "sumo":
        V.setSpeedMode(av, 0)
        V.setLaneChangeMode(av, 0)
        return
    V.setSpeedMode(av, 31)
    V.setLaneChangeMode(av, 1621)
    V.setAccel(av, A_MAX)
    V.setDecel(av, A_MAX)
    V.setEmergencyDecel(av, A_MAX)
    V.setMaxSpeed(av, v_max)
    # SUMO's desired speed is speed factor x lane speed limit: make it v_des on the AV's lane
    V.setSpeedFactor(av, v_des / max(api.lane.getMaxSpeed(V.getLaneID(av)), 1e-3))


def move_avs(V, agents, rows, xn, yn, pn, vn, length, error) -> list[int]:
    """Move the AVs ``rows`` to the box-centre poses ``(xn, yn, pn)`` at speed ``vn``; returns the rows SUMO refused
    (no lane to map them onto: off the road)."""
    failed = []
    for i in rows:
        fx, fy = xn[i] + 0.5 * length[i] * math.cos(pn[i]), yn[i] + 0.5 * length[i] * math.sin(pn[i])
        try:
            V.moveToXY(agents[i], "", -1, fx, fy, 90.0 - math.degrees(pn[i]), keepRoute=KEEP_ROUTE)
            V.setSpeed(agents[i], float(vn[i]))
        except error:
            failed.append(i)
    return failed


def read_sumo_driven(V, agents, live, avs: AVState, step_length: float, goal_x: float):
    """``av_driver="sumo"``: read the AVs' poses into ``avs`` after a step; ``(lon_acc, lat_acc, gone)`` per AV.

    An AV that SUMO no longer lists (it left its route) before ``goal_x`` is ``gone`` (to be reported like an
    off-road AV); past the goal it stays live for the arrival check of the step.
    """
    A, dt = len(agents), step_length
    present = set(V.getIDList())
    s = avs.pose
    lon_acc, lat_acc, gone = np.zeros(A), np.zeros(A), np.zeros(A, dtype=bool)
    for i in live:
        av = agents[i]
        if av not in present:
            gone[i] = s[i, 0] < goal_x
            continue
        x, y, psi = centre_pose(V, av, avs.length[i])
        v = V.getSpeed(av)
        yaw = wrap(psi - s[i, 2]) / dt
        lon_acc[i] = (v - s[i, 3]) / dt
        lat_acc[i] = 0.5 * (v + s[i, 3]) * yaw
        s[i] = (x, y, psi, v)
        avs.accel[i], avs.yaw_rate[i] = lon_acc[i], yaw
    return lon_acc, lat_acc, gone


def remove_vehicle(api, vid: str, error) -> None:
    """Remove ``vid`` from SUMO (no error if it is already gone)."""
    try:
        api.vehicle.remove(vid)
    except error:
        pass
