"""Does the task reward rank the ways through a hazard as a driver would? The reward-ranking check.

On each scenario variant, a set of fixed policies plays the same episode: keep speed (hold), constant brakes of
-1 .. -5 m/s^2 from the hazard onset held to a standstill, the scripted :class:`~drs_torchrl.envs.reference.
LookAheadDriver` (planning for the env's decision step) and SUMO's own driver (``av_driver="sumo"``). For every AV
the discounted task return from the onset is computed; the reward *ranks* the variant for that AV when every
crash-free policy earns more than every crashing one. A reward that fails this (the paper's task terms with the
env's severity-scaled crash penalty: a gentle brake that ends in a soft crash out-earned a full stop) teaches a
learner to crash softly.

The hazard onset is the first decision at which any AV's :class:`~drs_torchrl.transforms.DCZRiskAnnotator`
hazard event holds (lead emergency braking, pedestrian on the carriageway, cut-in), so the check needs no
scenario-specific code.

Examples:
    >>> from drs_torchrl.evaluation.ranking import reward_ranking
    >>> rows = reward_ranking("lveb", [900000], policies=("keep", "brake5"))
    >>> sorted(rows[0].returns), len(rows[0].returns["keep"]) == 2
    (['brake5', 'keep'], True)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from drs_torchrl.contract import Keys
from drs_torchrl.envs.actions import ACTION_TABLE, HOLD
from drs_torchrl.envs.masks import nearest_legal

__all__ = ["ConstantBrake", "VariantRanking", "reward_ranking", "RANKING_POLICIES"]

#: the policies of the check: hold, constant brakes -1..-5 from the onset, the scripted rule, SUMO's driver
RANKING_POLICIES = ("keep", "brake1", "brake2", "brake3", "brake4", "brake5", "scripted", "sumo")


class ConstantBrake(TensorDictModuleBase):
    """Hold until a hazard event holds for any AV, then brake at ``-decel`` m/s^2 (one of 1..5) to a standstill.

    An illegal action (braking at a standstill is masked) becomes the nearest legal one; ``decel=0`` holds
    throughout (keep speed). Call :meth:`reset` between episodes.

    Examples:
        >>> from tensordict import TensorDict
        >>> pol = ConstantBrake(3)
        >>> td = TensorDict({"agents": {"action_mask": torch.ones(1, 23, dtype=torch.bool),
        ...                             "events": torch.tensor([[True, False, False]])}}, [])
        >>> int(pol(td)["agents", "action"][0])   # -3 m/s^2 is action 8
        8
    """

    def __init__(self, decel: int, *, events_key=Keys.events, action_mask_key=Keys.action_mask,
                 action_key=Keys.action) -> None:
        super().__init__()
        if decel not in range(6):
            raise ValueError(f"decel must be an integer level 0..5 (m/s^2), got {decel!r}")
        self.decel = int(decel)
        #: the action of this deceleration at zero steering (looked up in the action table)
        self.brake_action = HOLD if not decel else int(np.flatnonzero(
            (ACTION_TABLE[:, 0] == -float(decel)) & (ACTION_TABLE[:, 1] == 0.0))[0])
        self.events_key, self.action_mask_key, self.action_key = events_key, action_mask_key, action_key
        self.in_keys, self.out_keys = [events_key, action_mask_key], [action_key]
        self.onset: int | None = None
        self._t = 0

    def reset(self) -> None:
        self.onset, self._t = None, 0

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        mask = td.get(self.action_mask_key).cpu().numpy()
        if self.onset is None and bool(td.get(self.events_key).any()):
            self.onset = self._t
        want = np.full(mask.shape[:-1], self.brake_action if self.onset is not None else HOLD)
        act = nearest_legal(want.reshape(-1), mask.reshape(-1, mask.shape[-1])).reshape(want.shape)
        self._t += 1
        return td.set(self.action_key, torch.as_tensor(act, dtype=torch.int64))


@dataclass
class VariantRanking:
    """One variant of the check: per policy, each AV's discounted task return from the onset and whether it crashed.

    Attributes:
        seed: the episode seed.
        onset: the onset decision (None: no hazard event fired under keep speed).
        returns: policy -> ``[A]`` discounted task returns from the onset.
        crashed: policy -> ``[A]`` bool, the AV collided (or left the road).
    """

    seed: int
    onset: int | None
    returns: dict[str, np.ndarray] = field(default_factory=dict)
    crashed: dict[str, np.ndarray] = field(default_factory=dict)

    def margins(self) -> list[float]:
        """Per AV with both outcomes: min(crash-free return) - max(crashing return) (> 0: ranked)."""
        out = []
        names = list(self.returns)
        for i in range(len(next(iter(self.returns.values())))):
            safe = [self.returns[p][i] for p in names if not self.crashed[p][i]]
            bad = [self.returns[p][i] for p in names if self.crashed[p][i]]
            if safe and bad:
                out.append(float(min(safe) - max(bad)))
        return out


def _episode(env, policy, seed: int, max_steps: int):
    env.set_seed(seed)
    if hasattr(policy, "reset"):
        policy.reset()
    with torch.no_grad():
        td = env.rollout(max_steps, policy, break_when_any_done=False, break_when_all_done=True)
    r = td["next", "agents", "reward"].squeeze(-1).numpy()  # [T, A]
    crashed = (td["next", "agents", "info", "collided"] | td["next", "agents", "info", "off_road"]).any(0).numpy()
    events = td[Keys.events].any(-1).any(-1).numpy()  # [T]
    return r, crashed, (int(np.argmax(events)) if events.any() else None)


def reward_ranking(scenario: str, seeds: Sequence[int], *, policies: Sequence[str] = RANKING_POLICIES, n_av: int = 2,
                   decision_interval: int = 5, gamma_per_second: float = 0.9, **env_kwargs) -> list[VariantRanking]:
    """Play every policy on every seed and collect the per-AV discounted task returns from the hazard onset.

    The onset is taken from the keep-speed episode (the first policy's if ``"keep"`` is absent) and used for every
    policy of the variant, so all returns start at the same decision (0 when no event fired).

    Args:
        scenario: a registered scenario.
        seeds: episode seeds (use training-range validation seeds, never the evaluation seeds).
        policies: names from :data:`RANKING_POLICIES`.
        n_av, decision_interval, **env_kwargs: the env (``make_env``; e.g. ``reward="paper"``).
        gamma_per_second: discount per second of simulated time.

    Returns:
        One :class:`VariantRanking` per seed.
    """
    from drs_torchrl.envs import make_env
    from drs_torchrl.envs.reference import HoldPolicy, LookAheadDriver
    from drs_torchrl.evaluation.runner import env_step_length
    from drs_torchrl.transforms import DCZRiskAnnotator

    bad = [p for p in policies if p not in RANKING_POLICIES]
    if bad:
        raise ValueError(f"unknown ranking policies {bad}; choose from {RANKING_POLICIES}")

    def build(**extra):  # the annotator reads the scenario's lane width and road heading from the env
        return make_env(scenario, n_av=n_av, decision_interval=decision_interval,
                        transforms=[DCZRiskAnnotator()], **{**env_kwargs, **extra})

    env = build()  # libsumo holds one simulation per process: SUMO's driver gets its own env afterwards
    dt = env_step_length(env)  # the decision step (s)
    gamma = gamma_per_second ** dt
    max_steps = 10_000
    makers = {f"brake{b}": (lambda b=b: ConstantBrake(b)) for b in range(1, 6)}
    makers["keep"] = lambda: ConstantBrake(0)
    makers["scripted"] = lambda: LookAheadDriver.for_scenario(scenario, dt=dt)
    raw: dict[int, dict[str, tuple]] = {int(s): {} for s in seeds}
    try:
        for seed in raw:
            for name in (p for p in policies if p != "sumo"):
                raw[seed][name] = _episode(env, makers[name](), seed, max_steps)
    finally:
        env.close()
    if "sumo" in policies:
        env = build(av_driver="sumo")
        try:
            for seed in raw:
                raw[seed]["sumo"] = _episode(env, HoldPolicy(), seed, max_steps)
        finally:
            env.close()
    rows = []
    for seed, eps in raw.items():
        first = eps["keep"] if "keep" in eps else next(iter(eps.values()))
        onset = first[2]
        row = VariantRanking(seed, onset)
        for name in policies:
            r, crashed, _ = eps[name]
            rr = r[onset or 0:]
            row.returns[name] = (gamma ** np.arange(len(rr))[:, None] * rr).sum(0)
            row.crashed[name] = crashed
        rows.append(row)
    return rows
