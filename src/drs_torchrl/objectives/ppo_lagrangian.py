"""PPO-Lagrangian: a constrained-RL baseline the paper lacks (the authors' code has one).

The policy maximises the task return subject to an average per-step safety cost below ``cost_limit``:

``max_theta J_r(theta)  s.t.  J_c(theta) <= d``,  relaxed to  ``min_{lambda >= 0} max_theta J_r - lambda (J_c - d)``.

Per step ``t`` and agent ``i``, the **safety cost** is computed by the loss itself from what the environment and the
risk annotator already write (no extra transform):

``c = 1[collided at t+1] + w_ttc * 1[TTC at t+1 < ttc_threshold]``

read from ``("next", "agents", "info", "collided")`` and ``("next", "agents", "ttc")``
(:class:`~drs_torchrl.transforms.DCZRiskAnnotator`), written to ``("next", "agents", "cost")`` (``[..., A, 1]``, a
reward-like entry, so GAE runs on it). ``ttc_threshold=None`` gives a collision-only cost.

A **cost critic** ``V_c`` (any value module writing ``cost_value``, e.g. :func:`make_cost_critic`, the project's
GCN critic) is regressed on its GAE target. The policy is trained by TorchRL's :class:`~torchrl.objectives.ClipPPOLoss`
(wrapped, not rewritten; as :class:`~drs_torchrl.objectives.MaskedClipPPOLoss`, so advantage standardisation and
diagnostics count alive agent-steps only) on the Lagrangian advantage

``A_L = (A_r - lambda A_c) / (1 + lambda)``

(dividing by ``1 + lambda`` keeps the advantage scale bounded as lambda grows). The **multiplier** is a projected
dual-ascent variable: ``lambda <- clip(lambda + lr_lambda (mean cost - d), 0, lambda_max)`` per call of
:meth:`PPOLagrangianLoss.update_multiplier`, with the mean cost over alive agent-steps of the rollout. Replay IS
weights (``"priority_weight"``) and the agent mask weight every loss term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import GAE

from drs_torchrl.contract import AGENT_GROUP, Keys
from drs_torchrl._checks import wrong_shape
from drs_torchrl.objectives.masked_ppo import MaskedClipPPOLoss, check_rollout_keys
from drs_torchrl.modules.critics import make_value_module

__all__ = ["PPOLagrangianLoss", "make_cost_critic", "COST_KEY", "COST_VALUE_KEY"]

#: Default keys of the safety cost and its critic (not in ``contract.Keys``: only this baseline uses them).
COST_KEY = (AGENT_GROUP, "cost")
COST_VALUE_KEY = (AGENT_GROUP, "cost_value")


def make_cost_critic(**kwargs) -> TensorDictModule:
    """The project's GCN value module writing the cost value ``("agents", "cost_value")``.

    Keyword arguments go to :func:`~drs_torchrl.modules.critics.make_value_module` (keys, ``net``).

    Examples:
        >>> make_cost_critic().out_keys
        [('agents', 'cost_value')]
    """
    kwargs.setdefault("out_keys", (COST_VALUE_KEY,))
    return make_value_module(**kwargs)


class PPOLagrangianLoss(LossModule):
    """Clipped PPO on the Lagrangian advantage, with a cost critic and a projected Lagrange multiplier.

    Use per rollout (``[T]`` or ``[n_envs, T]``, GAE needs whole trajectories)::

        loss.compute_advantages(rollout)   # cost, task GAE, cost GAE (no grad)
        loss.update_multiplier(rollout)    # dual ascent on lambda
        for minibatch in ...:              # e.g. drs_torchrl.data.RiskRolloutMinibatcher
            out = loss(minibatch)
            (out["loss_objective"] + out["loss_critic"] + out["loss_cost_critic"] + out["loss_entropy"]).backward()

    Args:
        actor_network: a probabilistic actor writing ``action``/``sample_log_prob`` (e.g.
            :func:`~drs_torchrl.modules.make_task_actor`).
        critic_network: the task value module (writes ``value``).
        cost_critic_network: the cost value module (writes ``cost_value``; default :func:`make_cost_critic`).

    Keyword Args:
        cost_limit (float): ``d``, the allowed mean cost per alive agent-step, ``>= 0``.
        lagrange_init (float): initial multiplier, ``>= 0``. Defaults to 0.
        lagrange_lr (float): dual step size, ``> 0``. Defaults to 0.05.
        lagrange_max (float, optional): upper clip of the multiplier. Defaults to ``None`` (no clip).
        ttc_threshold (float, optional): TTC (s) under which a step costs ``ttc_cost_weight``; ``None``: collisions
            only. Defaults to 1.5.
        ttc_cost_weight (float): cost of a low-TTC step. Defaults to 0.5.
        gamma, lmbda (float): discount and GAE lambda of both advantages. Defaults to 0.99, 0.95.
        clip_epsilon, entropy_coeff, critic_coeff, loss_critic_type, normalize_advantage: forwarded to
            :class:`~drs_torchrl.objectives.MaskedClipPPOLoss` (``normalize_advantage`` standardises the Lagrangian
            advantage over the alive agent-steps of each minibatch).
        cost_critic_coeff (float): weight of the cost-critic regression. Defaults to 1.0.
        use_prioritized_weights (bool): weight every term by ``"priority_weight"`` when present. Defaults to True.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.modules import make_task_actor, make_value_module
        >>> loss = PPOLagrangianLoss(make_task_actor(), make_value_module(), cost_limit=0.05, lagrange_lr=1.0)
        >>> T, A, N = 6, 2, 5
        >>> def obs():
        ...     mask = torch.ones(T, A, 23, dtype=torch.bool)
        ...     return {"observation": {"nodes": torch.randn(T, A, N, 24), "adjacency": torch.ones(T, A, N, N),
        ...             "node_mask": torch.ones(T, A, N, dtype=torch.bool)}, "action_mask": mask,
        ...             "mask": torch.ones(T, A, dtype=torch.bool), "ttc": torch.full((T, A, 1), 10.0)}
        >>> td = TensorDict({"agents": obs(), "next": {"agents": {**obs(), "reward": torch.randn(T, A, 1),
        ...     "done": torch.zeros(T, A, 1, dtype=torch.bool), "terminated": torch.zeros(T, A, 1, dtype=torch.bool),
        ...     "info": {"collided": torch.zeros(T, A, dtype=torch.bool)}}}}, [T])
        >>> td["next", "agents", "info", "collided"][2, 0] = True  # one collision in 12 agent-steps
        >>> with torch.no_grad():
        ...     td = loss.actor_network(td)
        >>> _ = loss.compute_advantages(td)
        >>> loss.update_multiplier(td)  # mean cost 1/12 > 0.05: lambda rises from 0
        tensor(0.0333)
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_cost_critic', 'loss_critic', 'loss_entropy', 'loss_objective']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys of :class:`PPOLagrangianLoss` (defaults from :class:`~drs_torchrl.contract.Keys`).

        ``collided``, ``ttc``, ``cost`` and ``reward``/``done``/``terminated`` are read (or written) under ``"next"``.
        """

        action: NestedKey = Keys.action
        sample_log_prob: NestedKey = Keys.action_log_prob
        mask: NestedKey = Keys.mask
        priority_weight: NestedKey = Keys.priority_weight
        reward: NestedKey = Keys.reward
        done: NestedKey = Keys.done
        terminated: NestedKey = Keys.terminated
        value: NestedKey = Keys.state_value
        advantage: NestedKey = (AGENT_GROUP, "advantage")
        value_target: NestedKey = (AGENT_GROUP, "value_target")
        collided: NestedKey = (*Keys.info, "collided")
        ttc: NestedKey = Keys.ttc
        cost: NestedKey = COST_KEY
        cost_value: NestedKey = COST_VALUE_KEY
        cost_advantage: NestedKey = (AGENT_GROUP, "cost_advantage")
        cost_value_target: NestedKey = (AGENT_GROUP, "cost_value_target")
        lagrangian_advantage: NestedKey = (AGENT_GROUP, "lagrangian_advantage")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        cost_critic_network: TensorDictModule | None = None,
        *,
        cost_limit: float,
        lagrange_init: float = 0.0,
        lagrange_lr: float = 0.05,
        lagrange_max: float | None = None,
        ttc_threshold: float | None = 1.5,
        ttc_cost_weight: float = 0.5,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.01,
        critic_coeff: float = 1.0,
        cost_critic_coeff: float = 1.0,
        loss_critic_type: str = "smooth_l1",
        normalize_advantage: bool = False,
        use_prioritized_weights: bool = True,
    ) -> None:
        for name, val, low in (("cost_limit", cost_limit, 0.0), ("lagrange_init", lagrange_init, 0.0)):
            if not (math.isfinite(val) and val >= low):
                raise ValueError(f"{name} must be a finite number >= {low}, got {name}={val!r}.")
        if not (math.isfinite(lagrange_lr) and lagrange_lr > 0):
            raise ValueError(f"lagrange_lr must be > 0, got lagrange_lr={lagrange_lr!r}.")
        if lagrange_max is not None and not lagrange_max >= lagrange_init:
            raise ValueError(f"lagrange_max must be None or >= lagrange_init, got lagrange_max={lagrange_max!r}.")
        if ttc_threshold is not None and not ttc_threshold > 0:
            raise ValueError(f"ttc_threshold must be > 0 or None (collision-only cost), got {ttc_threshold!r}.")
        if ttc_cost_weight < 0:
            raise ValueError(f"ttc_cost_weight must be >= 0, got {ttc_cost_weight!r}.")
        super().__init__()
        self._in_keys = None
        self.reduction = "mean"
        self.cost_limit = float(cost_limit)
        self.lagrange_lr = float(lagrange_lr)
        self.lagrange_max = None if lagrange_max is None else float(lagrange_max)
        self.ttc_threshold = None if ttc_threshold is None else float(ttc_threshold)
        self.ttc_cost_weight = float(ttc_cost_weight)
        self.cost_critic_coeff = float(cost_critic_coeff)
        self.use_prioritized_weights = bool(use_prioritized_weights)
        self.gamma, self.lmbda = float(gamma), float(lmbda)
        self.register_buffer("lagrange_multiplier", torch.tensor(float(lagrange_init)))
        self.ppo = MaskedClipPPOLoss(
            actor_network,
            critic_network,
            clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coeff > 0,
            entropy_coeff=entropy_coeff if entropy_coeff > 0 else None,
            critic_coeff=critic_coeff,
            loss_critic_type=loss_critic_type,
            normalize_advantage=normalize_advantage,
            reduction="none",
        )
        self.cost_critic_network = make_cost_critic() if cost_critic_network is None else cost_critic_network
        self._critic_network = critic_network
        self.loss_mask_key = Keys.mask
        self.ppo.loss_mask_key = Keys.mask
        self._configure()

    # ------------------------------------------------------------------ keys
    @property
    def actor_network(self) -> ProbabilisticTensorDictSequential:
        return self.ppo.actor_network

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._configure()

    def _configure(self) -> None:
        k = self.tensor_keys
        self.ppo.set_keys(
            action=k.action,
            sample_log_prob=k.sample_log_prob,
            value=k.value,
            advantage=k.lagrangian_advantage,
            value_target=k.value_target,
            reward=k.reward,
            done=k.done,
            terminated=k.terminated,
        )
        self.loss_mask_key = k.mask
        self.ppo.loss_mask_key = k.mask
        self.task_gae = GAE(gamma=self.gamma, lmbda=self.lmbda, value_network=self._critic_network)
        self.task_gae.set_keys(
            advantage=k.advantage,
            value_target=k.value_target,
            value=k.value,
            reward=k.reward,
            done=k.done,
            terminated=k.terminated,
        )
        self.cost_gae = GAE(gamma=self.gamma, lmbda=self.lmbda, value_network=self.cost_critic_network)
        self.cost_gae.set_keys(
            advantage=k.cost_advantage,
            value_target=k.cost_value_target,
            value=k.cost_value,
            reward=k.cost,
            done=k.done,
            terminated=k.terminated,
        )

    # ------------------------------------------------------------------ cost and advantages
    def compute_cost(self, tensordict: TensorDictBase) -> Tensor:
        """Writes and returns the per-step safety cost ``("next", cost)`` ``[..., A, 1]`` (see the module doc)."""
        k = self.tensor_keys
        nxt = check_rollout_keys("PPOLagrangianLoss", tensordict, {"reward": k.reward})
        collided = nxt.get(k.collided, None)
        if collided is None:
            raise KeyError(
                f"PPOLagrangianLoss needs the collision flag at ('next', {k.collided!r}) to compute the cost; the "
                "MASCS env writes it under ('agents', 'info'). Set it with loss.set_keys(collided=...)."
            )
        reward = nxt.get(k.reward)
        per_agent = (tuple(reward.shape), tuple(reward.shape[:-1]))  # [..., A, 1] or [..., A]
        if tuple(collided.shape) not in per_agent:
            raise wrong_shape("PPOLagrangianLoss", "collision flag", ("next", *_as_tuple(k.collided)), collided.shape,
                              f"{per_agent[1]} or {per_agent[0]} (one flag per step and agent, as the reward "
                              f"{k.reward!r})", "Write the env's per-agent collision flag there, or point "
                              "loss.set_keys(collided=...) at it.")
        cost = collided.to(reward.dtype).reshape(reward.shape)
        if self.ttc_threshold is not None:
            ttc = nxt.get(k.ttc, None)
            if ttc is None:
                raise KeyError(
                    f"PPOLagrangianLoss has ttc_threshold={self.ttc_threshold} but no TTC at ('next', {k.ttc!r}): add "
                    "drs_torchrl.transforms.DCZRiskAnnotator to the env, or pass ttc_threshold=None for a "
                    "collision-only cost."
                )
            if tuple(ttc.shape) not in per_agent:
                raise wrong_shape("PPOLagrangianLoss", "TTC", ("next", *_as_tuple(k.ttc)), ttc.shape,
                                  f"{per_agent[0]} (one minimum TTC per step and agent, as DCZRiskAnnotator writes "
                                  "it)", "Point loss.set_keys(ttc=...) at the annotator's TTC (not the per-node one), "
                                  "or pass ttc_threshold=None for a collision-only cost.")
            low = (ttc.reshape(reward.shape) < self.ttc_threshold).to(reward.dtype)
            cost = cost + self.ttc_cost_weight * low
        nxt.set(k.cost, cost)
        return cost

    @torch.no_grad()
    def compute_advantages(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the cost, the task GAE and the cost GAE in place on a whole rollout; returns it."""
        k = self.tensor_keys
        check_rollout_keys("PPOLagrangianLoss.compute_advantages", tensordict, {"reward": k.reward, "done": k.done})
        self.compute_cost(tensordict)
        for estimator in (self.task_gae, self.cost_gae):
            for key in (estimator.tensor_keys.advantage, estimator.tensor_keys.value_target):
                tensordict.pop(key, None)
            tensordict.get("next").pop(estimator.tensor_keys.value, None)
            estimator(tensordict)
        return tensordict

    def _alive(self, tensordict: TensorDictBase, like: Tensor) -> Tensor:
        mask = tensordict.get(self.tensor_keys.mask, None)
        if mask is None:
            return torch.ones_like(like, dtype=torch.bool)
        return self._expand_loss_mask(mask, like)

    def mean_cost(self, tensordict: TensorDictBase) -> Tensor:
        """Mean cost over the alive agent-steps of ``tensordict`` (computing the cost if absent)."""
        cost = tensordict.get(("next", *_as_tuple(self.tensor_keys.cost)), None)
        if cost is None:
            cost = self.compute_cost(tensordict)
        alive = self._alive(tensordict, cost)
        return (cost * alive).sum() / alive.sum().clamp_min(1)

    @torch.no_grad()
    def update_multiplier(self, tensordict_or_cost: TensorDictBase | Tensor | float) -> Tensor:
        """One projected dual-ascent step: ``lambda <- clip(lambda + lr (mean_cost - cost_limit), 0, lambda_max)``.

        Args:
            tensordict_or_cost: a rollout (its mean cost over alive agent-steps is used) or the mean cost itself.

        Returns:
            The new multiplier.
        """
        if isinstance(tensordict_or_cost, TensorDictBase):
            avg = self.mean_cost(tensordict_or_cost)
        else:
            avg = torch.as_tensor(tensordict_or_cost, dtype=torch.float32)
        if not torch.isfinite(avg):
            raise ValueError(f"update_multiplier got a non-finite mean cost {float(avg)}.")
        new = (self.lagrange_multiplier + self.lagrange_lr * (avg - self.cost_limit)).clamp_min(0.0)
        if self.lagrange_max is not None:
            new = new.clamp_max(self.lagrange_max)
        self.lagrange_multiplier.copy_(new)
        return self.lagrange_multiplier.clone()

    # ------------------------------------------------------------------ loss
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        adv = tensordict.get(k.advantage, None)
        cost_adv = tensordict.get(k.cost_advantage, None)
        cost_target = tensordict.get(k.cost_value_target, None)
        if adv is None or cost_adv is None or cost_target is None:
            raise RuntimeError(
                "PPOLagrangianLoss needs the task and cost advantages: call loss.compute_advantages(rollout) on the "
                f"whole rollout before drawing minibatches (missing {k.advantage!r}, {k.cost_advantage!r} or "
                f"{k.cost_value_target!r})."
            )
        for name, key, value in (("cost_advantage", k.cost_advantage, cost_adv),
                                 ("cost_value_target", k.cost_value_target, cost_target)):
            if value.shape != adv.shape:
                raise wrong_shape("PPOLagrangianLoss", name, key, value.shape, f"{tuple(adv.shape)}, the shape of the "
                                  f"task advantage {k.advantage!r}", "Compute both with loss.compute_advantages("
                                  f"rollout) on the whole rollout, or point loss.set_keys({name}=...) at its output.")
        lam = self.lagrange_multiplier.detach()
        td = tensordict.clone(False)
        td.set(k.lagrangian_advantage, (adv - lam * cost_adv) / (1.0 + lam))
        out = self.ppo(td)
        weights = tensordict.get(k.priority_weight, None) if self.use_prioritized_weights else None

        pred = self.cost_critic_network(tensordict.select(*self.cost_critic_network.in_keys).clone(False)).get(
            k.cost_value
        )
        loss_cost_critic = self.cost_critic_coeff * distance_loss(pred, cost_target.to(pred.dtype), "l2")

        result = TensorDict()
        for name, value in out.items():
            if name.startswith("loss_"):
                result.set(name, self._reduce_loss(value, tensordict, weights=weights).squeeze(-1))
            else:
                result.set(name, value)
        result.set("loss_cost_critic", self._reduce_loss(loss_cost_critic, tensordict, weights=weights))
        with torch.no_grad():
            cost = tensordict.get(("next", *_as_tuple(k.cost)), None)
            if cost is not None:
                alive = self._alive(tensordict, cost)
                result.set("cost_mean", (cost * alive).sum() / alive.sum().clamp_min(1))
        result.set("lagrange_multiplier", lam.clone())
        return result


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)
