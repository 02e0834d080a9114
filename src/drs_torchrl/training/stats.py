"""Training-loop statistics from collected batches (what the recipes log every iteration).

:class:`TrainingStats` reads a collected batch (``[T]`` from one worker, ``[W, T]`` from several), splits it into
trajectories with TorchRL's :func:`~torchrl.collectors.utils.split_trajectories`, scores the *completed* episodes
with the one metrics module (:class:`~drs_torchrl.evaluation.EpisodeMetrics`) and keeps a window of recent episodes
for the collision rate. Step statistics (speed, risk, alpha, share of high-risk steps) are means over alive
AV-steps of the batch.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.collectors.utils import split_trajectories

from drs_torchrl.contract import Keys
from drs_torchrl.evaluation.metrics import EpisodeMetrics, collision_counts
from drs_torchrl.training.guard import StepGuard

__all__ = ["LossAverager", "TrainingStats", "optimise_epochs", "parameter_norms"]


_EPISODE_IDS = ("collector", "episode_ids")


class TrainingStats:
    """Per-iteration training statistics.

    Args:
        dt: env step length (s), for the metrics module.
        window: number of recent completed episodes behind ``collision_rate``.
        high_risk: the risk threshold of a "high-risk" step (the AlphaScheduler's ``tau_risk``).
        risk_key, alpha_key: optional per-agent ``[..., A, 1]`` entries (skipped when absent).
        reward_key, safety_reward_key, mask_key, done_key: contract keys.

    Returned keys of :meth:`update` (prefix ``train/``): ``task_return`` and ``safety_return`` (mean over completed
    episodes of the mean over AVs of the episode return), ``episode_cr`` (collision rate of this batch's completed
    episodes, %), ``collision_rate`` (over the last ``window`` completed episodes, %), ``episodes``, ``mean_speed``,
    ``risk``, ``alpha``, ``high_risk_share``, the 10/50/90 % quantiles of risk and alpha over alive AV-steps
    (``risk_p10`` ...), and this batch's collision counts by contact: ``coll_av_av``, ``coll_bv_ahead``,
    ``coll_bv_side`` (beside or behind), ``coll_ped``, plus ``off_road`` exits. Values without data are NaN.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.training import TrainingStats
        >>> T, A = 3, 2
        >>> info = {"speed": torch.full((T, A), 5.0), "lat_accel": torch.zeros(T, A), "lon_accel": torch.zeros(T, A),
        ...         "collided": torch.zeros(T, A, dtype=torch.bool)}
        >>> done = torch.tensor([False, False, True]).view(T, 1)
        >>> batch = TensorDict({"agents": {"mask": torch.ones(T, A, dtype=torch.bool)},
        ...     "collector": {"traj_ids": torch.zeros(T, dtype=torch.int64)},
        ...     "next": {"done": done, "agents": {"info": info, "reward": torch.ones(T, A, 1)}}}, batch_size=[T])
        >>> s = TrainingStats(dt=0.1).update(batch)
        >>> s["train/task_return"], s["train/episodes"], s["train/mean_speed"]
        (3.0, 1.0, 5.0)
    """

    def __init__(
        self,
        dt: float,
        *,
        window: int = 100,
        high_risk: float = 0.5,
        risk_key: NestedKey = Keys.risk,
        alpha_key: NestedKey = Keys.alpha,
        reward_key: NestedKey = ("next", *Keys.reward),
        safety_reward_key: NestedKey = ("next", *Keys.safety_reward),
        mask_key: NestedKey = Keys.mask,
        done_key: NestedKey = ("next", "done"),
        speed_key: NestedKey = ("next", *Keys.info, "speed"),
    ) -> None:
        self.metrics = EpisodeMetrics(dt, mask_key=mask_key, reward_key=reward_key, speed_key=speed_key)
        self.recent: deque[float] = deque(maxlen=int(window))
        self.high_risk = float(high_risk)
        self.risk_key, self.alpha_key = risk_key, alpha_key
        self.reward_key, self.safety_reward_key = reward_key, safety_reward_key
        self.mask_key, self.done_key, self.speed_key = mask_key, done_key, speed_key
        self.total_episodes = 0

    def state_dict(self) -> dict:
        """The recent-episode window and counters (kept in checkpoints)."""
        return {"recent": list(self.recent), "total_episodes": self.total_episodes}

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`."""
        self.recent.clear()
        self.recent.extend(float(x) for x in state["recent"])
        self.total_episodes = int(state["total_episodes"])

    def _alive_mean(self, x: torch.Tensor, alive: torch.Tensor) -> float:
        x = x.reshape(alive.shape).float()
        n = alive.sum()
        return float((x * alive).sum() / n) if n > 0 else float("nan")

    def _with_episode_ids(self, batch: TensorDictBase) -> TensorDictBase:
        """A shallow copy of a ``[T]`` batch with episode ids from the root done (an episode ends at its done)."""
        done = batch.get(self.done_key).reshape(batch.shape[-1], -1).any(-1).long()
        ids = torch.cumsum(done, 0) - done  # the done step still belongs to its episode
        out = batch.copy()
        out.set(_EPISODE_IDS, ids)
        return out

    def _collision_types(self, batch: TensorDictBase, alive: torch.Tensor) -> dict[str, float]:
        """Counts of this batch's AV collisions by contact (AV-AV, AV-BV ahead, AV-BV beside/behind, AV-pedestrian)
        and of off-road exits, from the env's ``collided_with`` / ``collided_ahead`` / ``off_road`` info."""
        counts = collision_counts(batch, alive, self.speed_key[:-1])
        return {(f"train/{k}" if k == "off_road" else f"train/coll_{k}"): v for k, v in counts.items()}

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Statistics of one collected batch (also feeds the recent-episode window)."""
        nan = float("nan")
        alive = batch.get(self.mask_key).bool()
        alive_f = alive.float()
        out = {"train/mean_speed": self._alive_mean(batch.get(self.speed_key), alive_f)}
        risk = batch.get(self.risk_key, None)
        out["train/risk"] = self._alive_mean(risk, alive_f) if risk is not None else nan
        out["train/high_risk_share"] = (
            self._alive_mean((risk.reshape(alive.shape) >= self.high_risk).float(), alive_f) if risk is not None else nan
        )
        alpha = batch.get(self.alpha_key, None)
        out["train/alpha"] = self._alive_mean(alpha, alive_f) if alpha is not None else nan
        for name, x in (("risk", risk), ("alpha", alpha)):  # distribution over alive AV-steps (W&B-friendly scalars)
            if x is not None and alive.any():
                q = torch.quantile(x.reshape(alive.shape)[alive].float(), torch.tensor([0.1, 0.5, 0.9]))
                out.update({f"train/{name}_p{p_}": float(v) for p_, v in zip((10, 50, 90), q)})
        out.update(self._collision_types(batch, alive))

        # [W, T] (several workers): split per worker, so trajectories never join across workers
        parts = batch.reshape(-1, batch.shape[-1]).unbind(0) if batch.batch_dims > 1 else (batch,)
        # episodes by the env's own (root) done: the collector's traj_ids start a new "trajectory" on every step
        # after the first AV finished (it reads the per-agent done keys too), which split an episode into a head and
        # one-step tails and hid the head's collisions from the metrics
        trajs = [split_trajectories(self._with_episode_ids(b), trajectory_key=_EPISODE_IDS) for b in parts]
        task, safe, collided = [], [], []
        for tr in trajs:
            valid = tr.get(("collector", "mask"))
            length = valid.sum(-1)
            last = (length - 1).clamp_min(0)
            done_last = tr.get(self.done_key).reshape(*tr.batch_size, -1).any(-1)
            complete = done_last.gather(-1, last.unsqueeze(-1)).squeeze(-1) & (length > 0)
            if not complete.any():
                continue
            tr = tr[complete]
            m = self.metrics(tr)
            a = tr.get(self.mask_key).bool() & tr.get(("collector", "mask")).unsqueeze(-1)
            ever = a.any(-2).float()
            n_av = ever.sum(-1).clamp_min(1.0)
            for key, sink in ((self.reward_key, task), (self.safety_reward_key, safe)):
                r = tr.get(key, None)
                if r is None:
                    continue
                ret = (r.reshape(a.shape).float() * a).sum(-2)  # [E, A]
                sink.append((ret * ever).sum(-1) / n_av)
            collided.append(m["cr"])
        if collided:
            cr = torch.cat(collided)
            self.recent.extend(cr.tolist())
            self.total_episodes += cr.numel()
            out["train/episodes"] = float(cr.numel())
            out["train/episode_cr"] = float(cr.mean())
        else:
            out["train/episodes"] = 0.0
            out["train/episode_cr"] = nan
        out["train/task_return"] = float(torch.cat(task).mean()) if task else nan
        out["train/safety_return"] = float(torch.cat(safe).mean()) if safe else nan
        out["train/collision_rate"] = float(sum(self.recent) / len(self.recent)) if self.recent else nan
        return out


def parameter_norms(modules: dict[str, torch.nn.Module], prefix: str = "norm/") -> dict[str, float]:
    """L2 norm of all parameters of each named module (``{prefix + name: norm}``).

    Examples:
        >>> import torch
        >>> from drs_torchrl.training import parameter_norms
        >>> lin = torch.nn.Linear(1, 1, bias=False); _ = torch.nn.init.constant_(lin.weight, 3.0)
        >>> parameter_norms({"lin": lin})
        {'norm/lin': 3.0}
    """
    out = {}
    for name, module in modules.items():
        sq = sum(float(p.detach().pow(2).sum()) for p in module.parameters())
        out[prefix + name] = sq**0.5
    return out


class LossAverager:
    """Averages the scalar entries of loss outputs (``loss_*`` and diagnostics) over an iteration's minibatches.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.training import LossAverager
        >>> avg = LossAverager()
        >>> avg.add(TensorDict({"loss_a": torch.tensor(1.0)}, [])); avg.add(TensorDict({"loss_a": torch.tensor(3.0)}, []))
        >>> avg.result()
        {'loss/loss_a': 2.0}
    """

    def __init__(self, prefix: str = "loss/") -> None:
        self.prefix = prefix
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, out: TensorDictBase | dict, **extra: float) -> None:
        """Adds one minibatch's outputs (scalar tensors only) and any extra scalars."""
        items = list(out.items()) + list(extra.items())
        for k, v in items:
            if isinstance(v, torch.Tensor):
                if v.numel() != 1:
                    continue
                v = float(v.detach())
            name = k if isinstance(k, str) else "_".join(k)
            self.sums[name] = self.sums.get(name, 0.0) + float(v)
            self.counts[name] = self.counts.get(name, 0) + 1

    def result(self) -> dict[str, float]:
        """``{prefix + name: mean}``, then resets."""
        out = {self.prefix + k: s / self.counts[k] for k, s in self.sums.items()}
        self.sums, self.counts = {}, {}
        return out


def optimise_epochs(
    loss: torch.nn.Module,
    minibatches: Iterable[TensorDictBase],
    optim: torch.optim.Optimizer,
    *,
    epochs: int,
    max_grad_norm: float,
    after_step: Callable[[], dict[str, float]] | None = None,
    max_bad_steps: int = 3,
    warn_grad_norm: float = 1e6,
    guard: StepGuard | None = None,
    target_kl: float | None = None,
    kl_keys: Iterable[str] = ("kl_approx",),
) -> dict[str, float]:
    """The PPO-style update of one iteration: ``epochs`` passes over ``minibatches``, one Adam step per minibatch.

    Each step sums the loss module's ``loss_*`` entries, back-propagates, clips the gradient norm to
    ``max_grad_norm`` and steps ``optim``; ``after_step`` (e.g. a :class:`~drs_torchrl.objectives.ParameterNormProjection`)
    runs after every step and its scalars are averaged as ``loss/proj_<name>`` (a 0/1 flag such as the projection's
    ``active_task`` averages to the share of the iteration's applied steps in which it was 1). ``minibatches`` is
    iterated once per epoch, so it must be re-iterable (a replay buffer, a
    :class:`~drs_torchrl.data.RiskRolloutMinibatcher`).

    **KL early stop** (``target_kl``, as Stable-Baselines3's PPO): before each step, the loss's approximate KL of the
    current policy from the one that collected the batch (the largest of its ``kl_keys`` outputs present, measured
    on that minibatch by the forward pass the step would use) is compared with ``1.5 * target_kl``; above it, the
    step is not taken and the iteration's update ends there. ``loss/kl_stop`` is 1 in an iteration that stopped so,
    ``loss/kl_stop_steps`` the number of minibatches it went through before (applied or skipped by the guard).

    Every step is guarded (:class:`~drs_torchrl.training.guard.StepGuard`): a non-finite loss or gradient norm skips
    it, non-finite parameters after the step or the projection restore the pre-step parameters and optimiser state;
    ``max_bad_steps`` bad steps in a row raise :class:`~drs_torchrl.training.guard.NonFiniteError`; a gradient norm
    above ``warn_grad_norm`` warns. Skipped steps are left out of the loss averages. Pass ``guard`` to keep the
    count of bad steps in a row across iterations.

    Returns:
        The iteration's averages of every loss term and diagnostic over the applied steps, plus ``loss/grad_norm``
        (see :class:`LossAverager`), ``loss/bad_steps``, ``loss/grad_norm_max`` and ``loss/grad_norm_warnings``;
        with ``target_kl``, ``loss/kl_stop`` and ``loss/kl_stop_steps``.

    Raises:
        NonFiniteError: ``max_bad_steps`` non-finite steps in a row.
        ValueError: ``target_kl`` is not a positive number.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.training import optimise_epochs
        >>> w = torch.nn.Linear(1, 1)
        >>> loss = lambda td: TensorDict({"loss_mse": (w(td["x"]) - 1).pow(2).mean()}, [])
        >>> loss.parameters = w.parameters
        >>> batches = [TensorDict({"x": torch.ones(4, 1)}, [4])]
        >>> logs = optimise_epochs(loss, batches, torch.optim.SGD(w.parameters(), lr=0.1), epochs=2, max_grad_norm=1.0)
        >>> sorted(logs)
        ['loss/bad_steps', 'loss/grad_norm', 'loss/grad_norm_max', 'loss/grad_norm_warnings', 'loss/loss_mse']
    """
    if target_kl is not None and not (isinstance(target_kl, (int, float)) and target_kl > 0):
        raise ValueError(f"target_kl={target_kl!r} is invalid: it must be a positive number (the approximate KL per "
                         "update above which, x 1.5, the update stops, e.g. 0.05) or None (no early stop)")
    if guard is None:
        guard = StepGuard(optim, max_bad_steps=max_bad_steps, warn_grad_norm=warn_grad_norm)
    losses = LossAverager()
    kl_keys = tuple(kl_keys)
    steps, stopped = 0, False
    for _ in range(int(epochs)):
        if stopped:
            break
        for minibatch in minibatches:
            out = loss(minibatch)
            if target_kl is not None:
                kl = max((float(out[k]) for k in kl_keys if k in out.keys()), default=None)
                if kl is None:
                    raise KeyError(f"target_kl is set but the loss wrote none of the KL diagnostics {kl_keys}; "
                                   f"it wrote {sorted(out.keys())}: pass kl_keys naming its approximate KL")
                if kl > 1.5 * target_kl:
                    stopped = True
                    break
            steps += 1
            total = sum(v for k, v in out.items() if k.startswith("loss_"))
            optim.zero_grad()
            if not guard.check_loss(total, out):
                continue
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), max_grad_norm)
            if not guard.check_grad(grad_norm):
                continue
            guard.snapshot()
            optim.step()
            if not guard.check_params("optim.step()"):
                continue
            extra = after_step() if after_step is not None else {}
            if after_step is not None and not guard.check_params("the projection (after_step)"):
                continue
            guard.good()
            losses.add(out, grad_norm=grad_norm, **{f"proj_{k}": v for k, v in extra.items()})
    early = {} if target_kl is None else {"loss/kl_stop": float(stopped), "loss/kl_stop_steps": float(steps)}
    return {**losses.result(), **guard.result(), **early}
