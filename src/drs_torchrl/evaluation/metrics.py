"""The one metrics module: per-episode CR, AS, TT, ALA, ALO and Reward (DESIGN.md "Metrics").

Every number the kit reports about driving quality (evaluation tables, training logs, results) comes from
:class:`EpisodeMetrics`. It reads a trajectory TensorDict with a time dimension last (``[..., T]``) and the per-step
keys of the contract, and returns one row per episode:

======== ==================================================================================================
``cr``    100 if at least one AV collided (with a vehicle or a pedestrian) during the episode, else 0 (%).
``cr_av`` percentage of the episode's AVs that collided (the per-AV collision rate).
``as``    mean AV speed over alive AV-steps (m/s).
``tt``    mean over AVs of the time until the AV is done (arrived, collided, off-road; the horizon if never) (s).
``ala``   mean ``|lateral acceleration|`` over alive AV-steps (m/s^2).
``alo``   mean ``|longitudinal acceleration|`` over alive AV-steps (m/s^2).
``reward`` mean over AVs of (episode task return / the AV's alive steps), per 0.1 s simulation step
          (:data:`REWARD_STEP`: with action repeat a decision step of ``dt`` s sums ``dt / 0.1`` of them).
``off_road`` / ``arrived`` percentage of AVs that left the road / reached the end of their route.
``steps`` number of environment steps in the episode (any AV alive).
======== ==================================================================================================

An AV-step is *alive* when ``("agents", "mask")`` is True at time ``t`` (the AV acted at ``t``). The per-step info
(``speed``, ``lat_accel``, ``lon_accel``, ``collided``, ...) describes the outcome of the step, so it is read
under ``"next"``, like the task reward. Padding (episodes of different lengths stacked into one batch) is
marked with an optional ``valid_key`` (TorchRL's ``split_trajectories`` writes ``("collector", "mask")``).

Averages over episodes (:func:`summarize`) are plain means of the per-episode rows, so every episode counts once
whatever its length, as in the paper's Table I.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from drs_torchrl.contract import Keys, NodeKind

__all__ = ["COLLISION_TYPES", "METRICS", "METRIC_LABELS", "EpisodeMetrics", "collision_counts", "collision_shares",
           "summarize"]

#: Metric names in table order (the paper's Table I, plus per-AV collision rate and end causes).
#: the step length (s) the Reward metric is normalised to: the paper's (and the simulation's) 0.1 s step
REWARD_STEP = 0.1
METRICS = ("cr", "cr_av", "as", "tt", "ala", "alo", "reward", "off_road", "arrived", "steps")

#: Human-readable labels (the paper's abbreviations) used by tables and figures.
METRIC_LABELS = {
    "cr": "CR (%)",
    "cr_av": "CR per AV (%)",
    "as": "AS (m/s)",
    "tt": "TT (s)",
    "ala": "ALA (m/s^2)",
    "alo": "ALO (m/s^2)",
    "reward": "Reward",
    "off_road": "Off-road (%)",
    "arrived": "Arrived (%)",
    "steps": "Steps",
}


def _info(name: str) -> tuple[str, ...]:
    return ("next", *Keys.info, name)


class EpisodeMetrics:
    """Computes the paper's evaluation metrics for each episode of a trajectory batch.

    Args:
        dt: step length of the environment in seconds (for TT).
        mask_key: per-AV alive flag at time ``t``, shape ``[..., T, A]``.
        speed_key, lat_accel_key, lon_accel_key, collided_key, off_road_key, arrived_key: per-step info
            entries, shape ``[..., T, A]`` (a trailing singleton dim is accepted).
        reward_key: the task reward ``[..., T, A, 1]``.
        valid_key: optional bool ``[..., T]`` marking real (non-padding) steps; missing means all steps are real.

    The input is one episode ``[T]`` or a padded stack of episodes ``[E, T]`` (any leading batch dims); the
    output is a TensorDict of batch size ``[...]`` (``[]`` for one episode) with one float entry per name in
    :data:`METRICS`. Missing optional info (``off_road``, ``arrived``) gives NaN for that metric only.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.evaluation import EpisodeMetrics
        >>> T, A = 4, 2
        >>> mask = torch.tensor([[1, 1], [1, 1], [1, 0], [1, 0]], dtype=torch.bool)  # AV 1 crashes at t=1
        >>> info = {
        ...     "speed": torch.full((T, A), 10.0), "lat_accel": torch.zeros(T, A), "lon_accel": torch.ones(T, A),
        ...     "collided": torch.tensor([[0, 0], [0, 1], [0, 0], [0, 0]], dtype=torch.bool),
        ... }
        >>> td = TensorDict({"agents": {"mask": mask},
        ...     "next": {"agents": {"info": info, "reward": torch.ones(T, A, 1)}}}, batch_size=[T])
        >>> m = EpisodeMetrics(dt=0.1)(td)
        >>> m["cr"].item(), m["cr_av"].item(), m["as"].item(), round(m["tt"].item(), 3), m["reward"].item()
        (100.0, 50.0, 10.0, 0.3, 1.0)
    """

    def __init__(
        self,
        dt: float,
        *,
        mask_key: NestedKey = Keys.mask,
        speed_key: NestedKey = _info("speed"),
        lat_accel_key: NestedKey = _info("lat_accel"),
        lon_accel_key: NestedKey = _info("lon_accel"),
        collided_key: NestedKey = _info("collided"),
        off_road_key: NestedKey = _info("off_road"),
        arrived_key: NestedKey = _info("arrived"),
        reward_key: NestedKey = ("next", *Keys.reward),
        valid_key: NestedKey | None = ("collector", "mask"),
    ) -> None:
        if not dt > 0:
            raise ValueError(f"EpisodeMetrics: dt={dt!r} must be a positive step length in seconds (e.g. 0.1).")
        self.dt = float(dt)
        self.mask_key = mask_key
        self.speed_key = speed_key
        self.lat_accel_key = lat_accel_key
        self.lon_accel_key = lon_accel_key
        self.collided_key = collided_key
        self.off_road_key = off_road_key
        self.arrived_key = arrived_key
        self.reward_key = reward_key
        self.valid_key = valid_key

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _get(td: TensorDictBase, key: NestedKey, shape: torch.Size, *, required: bool = True) -> torch.Tensor | None:
        value = td.get(key, None)
        if value is None:
            if required:
                raise KeyError(
                    f"EpisodeMetrics: the trajectory has no entry {key!r}. Pass the right key to EpisodeMetrics(...) "
                    f"(available: {sorted(map(str, td.keys(True, True)))[:20]} ...)."
                )
            return None
        if value.shape != shape and value.shape[-1:] == (1,) and value.shape[:-1] == shape:
            value = value.squeeze(-1)
        if value.shape != shape:
            raise ValueError(f"EpisodeMetrics: {key!r} has shape {tuple(value.shape)}, expected {tuple(shape)} [..., T, A].")
        return value

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        if td.batch_dims < 1:
            raise ValueError("EpisodeMetrics: the trajectory needs a time dimension (batch_size [..., T]).")
        mask = td.get(self.mask_key, None)
        if mask is None:
            raise KeyError(f"EpisodeMetrics: the trajectory has no alive mask {self.mask_key!r}.")
        if mask.dim() == td.batch_dims + 2 and mask.shape[-1] == 1:
            mask = mask.squeeze(-1)
        if mask.dim() != td.batch_dims + 1:
            raise ValueError(f"EpisodeMetrics: mask {self.mask_key!r} has shape {tuple(mask.shape)}, expected [..., T, A].")
        shape = mask.shape
        alive = mask.bool()
        if self.valid_key is not None and (valid := td.get(self.valid_key, None)) is not None:
            alive = alive & valid.bool().reshape(*td.batch_size, 1)
        alive_f = alive.float()
        n_alive = alive_f.sum(-2)  # [..., A] alive steps per AV
        ever = n_alive > 0  # AV took part in the episode
        n_av = ever.float().sum(-1).clamp_min(1.0)  # [...]
        n_steps = alive_f.sum((-2, -1)).clamp_min(1.0)

        def over_alive_steps(key: NestedKey) -> torch.Tensor:
            x = self._get(td, key, shape).float().abs()
            return (x * alive_f).sum((-2, -1)) / n_steps

        def rate(key: NestedKey, required: bool) -> torch.Tensor:
            flag = self._get(td, key, shape, required=required)
            if flag is None:
                return torch.full(td.batch_size[:-1], float("nan"))
            per_av = (flag.bool() & alive).any(-2)  # [..., A]
            return 100.0 * (per_av & ever).float().sum(-1) / n_av

        collided = self._get(td, self.collided_key, shape).bool() & alive
        collided_av = collided.any(-2) & ever
        reward = self._get(td, self.reward_key, shape).float()
        per_av_reward = (reward * alive_f).sum(-2) / n_alive.clamp_min(1.0) * (REWARD_STEP / self.dt)
        speed = self._get(td, self.speed_key, shape).float()
        out = {
            "cr": 100.0 * collided_av.any(-1).float(),
            "cr_av": 100.0 * collided_av.float().sum(-1) / n_av,
            "as": (speed * alive_f).sum((-2, -1)) / n_steps,
            "tt": (n_alive * self.dt * ever).sum(-1) / n_av,
            "ala": over_alive_steps(self.lat_accel_key),
            "alo": over_alive_steps(self.lon_accel_key),
            "reward": (per_av_reward * ever).sum(-1) / n_av,
            "off_road": rate(self.off_road_key, required=False),
            "arrived": rate(self.arrived_key, required=False),
            "steps": alive.any(-1).float().sum(-1),
        }
        return TensorDict(out, batch_size=td.batch_size[:-1])


def summarize(episodes: TensorDictBase | Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Means over episodes of every metric (NaN-aware: a metric absent from every episode stays NaN).

    Args:
        episodes: the output of :class:`EpisodeMetrics` stacked over episodes (batch ``[E]``), or an iterable of
            per-episode mappings ``{metric: value}``.

    Returns:
        ``{metric: mean}`` plus ``"episodes"``: the number of episodes.

    Examples:
        >>> from drs_torchrl.evaluation import summarize
        >>> s = summarize([{"cr": 100.0, "as": 10.0}, {"cr": 0.0, "as": 12.0}])
        >>> s["cr"], s["as"], s["episodes"]
        (50.0, 11.0, 2)
    """
    if isinstance(episodes, TensorDictBase):
        rows = episodes.reshape(-1)
        n = rows.shape[0]
        names = list(rows.keys())
        columns = {k: rows.get(k).float() for k in names}
    else:
        rows_list: Sequence[Mapping[str, float]] = list(episodes)
        n = len(rows_list)
        names = list(dict.fromkeys(k for r in rows_list for k in r))
        columns = {k: torch.tensor([float(r.get(k, float("nan"))) for r in rows_list]) for k in names}
    if n == 0:
        raise ValueError("summarize: no episodes to summarise (evaluate at least one episode).")
    out = {k: float(torch.nanmean(v)) if torch.isfinite(v).any() else float("nan") for k, v in columns.items()}
    out["episodes"] = n
    return out


#: AV collisions by first contact (the env's ``collided_with`` / ``collided_ahead`` info): with another AV, with a
#: background vehicle ahead of the AV (rear-end), beside or behind it (side-swipe, being hit), with a pedestrian.
COLLISION_TYPES = ("av_av", "bv_ahead", "bv_side", "ped")


def collision_counts(td: TensorDictBase, alive: torch.Tensor, info_key: NestedKey = ("next", *Keys.info)) -> dict[str, float]:
    """AV collisions of a batch by type (:data:`COLLISION_TYPES`) and off-road exits, counted over ``alive`` AV-steps.

    Args:
        td: steps ``[..., A]``-shaped info under ``info_key`` (``collided``, ``collided_with``, optionally
            ``collided_ahead`` and ``off_road``).
        alive: bool ``[..., A]``: the AV-steps that count (alive and not padding).
        info_key: where the per-step info lives.

    Returns:
        ``{type: count}`` for every collision type, plus ``"off_road"`` when the info has it; ``{}`` when the info
        has no ``collided`` / ``collided_with`` entry.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.evaluation.metrics import collision_counts
        >>> info = {"collided": torch.tensor([[True, True]]), "collided_with": torch.tensor([[2, 3]]),
        ...         "collided_ahead": torch.tensor([[True, False]])}
        >>> collision_counts(TensorDict({"next": {"agents": {"info": info}}}, [1]), torch.ones(1, 2, dtype=torch.bool))
        {'av_av': 0.0, 'bv_ahead': 1.0, 'bv_side': 0.0, 'ped': 1.0}
    """
    got = {n: td.get((*info_key, n), None) for n in ("collided", "collided_with", "collided_ahead", "off_road")}
    if got["collided"] is None or got["collided_with"] is None:
        return {}
    hit = got["collided"].reshape(alive.shape).bool() & alive
    kind = got["collided_with"].reshape(alive.shape)
    ahead = got["collided_ahead"].reshape(alive.shape).bool() if got["collided_ahead"] is not None else hit
    out = {
        "av_av": float((hit & (kind == NodeKind.AV)).sum()),
        "bv_ahead": float((hit & (kind == NodeKind.BV) & ahead).sum()),
        "bv_side": float((hit & (kind == NodeKind.BV) & ~ahead).sum()),
        "ped": float((hit & (kind == NodeKind.PED)).sum()),
    }
    if got["off_road"] is not None:
        out["off_road"] = float((got["off_road"].reshape(alive.shape).bool() & alive).sum())
    return out


def collision_shares(counts: Mapping[str, float]) -> dict[str, float]:
    """The share of each collision type among all collisions (0 for every type when there was none).

    Examples:
        >>> from drs_torchrl.evaluation.metrics import collision_shares
        >>> collision_shares({"av_av": 1.0, "bv_ahead": 3.0, "bv_side": 0.0, "ped": 0.0, "off_road": 2.0})
        {'av_av': 0.25, 'bv_ahead': 0.75, 'bv_side': 0.0, 'ped': 0.0}
    """
    total = sum(float(counts.get(t, 0.0)) for t in COLLISION_TYPES)
    return {t: float(counts.get(t, 0.0)) / total if total > 0 else 0.0 for t in COLLISION_TYPES}
