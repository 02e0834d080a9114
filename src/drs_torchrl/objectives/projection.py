"""Parameter-norm projection of DRS-RL (Algorithm 1, last step of each update).

After every optimiser step the task parameters are projected onto the ball ``||theta|| <= C`` and the safety
parameters onto ``||phi|| <= rho * C`` (``rho = 0.27`` in the paper), each as one flat vector:
``theta <- theta * min(1, C / ||theta||)``, ``phi <- phi * min(1, rho C / ||phi||)``.

Default ``C`` (:data:`DEFAULT_MAX_NORM` = 12.0, what ``+preset=paper`` fixes): measured on the default-sized
networks of :mod:`drs_torchrl.modules` with the paper's plain GCN (``ego_skip=0``, as that preset builds them;
PyTorch default init), the task actor starts at ``||theta|| ~= 10.8`` (seeds 0-2: 10.78, 10.79, 10.75) and the
safety actor (27 % of the parameters) at ``||phi|| ~= 7.5`` (with the default ``ego_skip=64``: 11.7-11.8 and 8.4).
With ``C = 12`` the task bound sits about 11 % above the plain GCN's initial norm, so it becomes active once training
has grown the weights by that much (see docs/learner.md for the measured growth), while the safety bound
``0.27 * 12 = 3.24`` is active from the first step: it keeps the safety model "weak" in norm as the paper intends,
but so weak that it stays near uniform (the measured failure of docs/results.md).
:meth:`ParameterNormProjection.from_initial_norms` derives ``C`` from the initial norms instead, so neither bound is
active at initialisation; the recipes use it unless ``projection.max_norm`` is given. Networks of other sizes need
their own ``C``: :meth:`ParameterNormProjection.norms` measures the current norms.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor, nn

__all__ = ["ParameterNormProjection", "DEFAULT_MAX_NORM", "DEFAULT_NORM_RATIO", "DEFAULT_HEADROOM"]

#: Default ``C`` for the default-sized task actor with the plain GCN (initial norm ~10.8); see the module docstring.
DEFAULT_MAX_NORM = 12.0
#: The paper's safety/task norm ratio ``rho``.
DEFAULT_NORM_RATIO = 0.27
#: Default factor between the initial norms and the bounds of :meth:`ParameterNormProjection.from_initial_norms`.
DEFAULT_HEADROOM = 1.5


def _params(obj: nn.Module | Iterable[Tensor], name: str = "model") -> list[Tensor]:
    if isinstance(obj, Tensor):  # iterating a tensor gives its rows: each would be projected as a parameter
        raise TypeError(f"ParameterNormProjection got a single tensor of shape {tuple(obj.shape)} as the {name}: pass "
                        "the network (an nn.Module) or a list of its parameters, e.g. [weight] for one tensor.")
    params = list(obj.parameters()) if isinstance(obj, nn.Module) else list(obj)
    if not params:
        raise ValueError(f"ParameterNormProjection got a {name} without parameters ({type(obj).__name__}): pass the "
                         f"{name.replace('_', ' ')}'s network itself (e.g. the actor's task or safety net), not a "
                         "parameter-free wrapper or an empty list.")
    bad = [type(p).__name__ if not isinstance(p, Tensor) else str(p.dtype) for p in params
           if not (isinstance(p, Tensor) and p.is_floating_point())]
    if bad:
        raise TypeError(f"ParameterNormProjection: the {name} holds {len(bad)} entries that are not floating-point "
                        f"tensors (first: {bad[0]}); pass the module or its .parameters().")
    return params


def _bound(name: str, value) -> float:
    """A finite number > 0 (an inf bound would never project, silently)."""
    try:
        number = None if isinstance(value, (bool, str, bytes)) else float(value)
    except (TypeError, ValueError):
        number = None
    if number is None or not math.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}; " + (
            "C is the task bound, e.g. max_norm=12.0, or use ParameterNormProjection.from_initial_norms"
            if name.startswith("max_norm") else "rho is the safety/task norm ratio, e.g. ratio=0.27 (the paper)"
        ) + ".")
    return number


def _global_norm(params: list[Tensor]) -> Tensor:
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(params)))


class ParameterNormProjection:
    """Project task and safety parameters onto L2 balls of radius ``C`` and ``rho * C`` (in place).

    Args:
        task_model: the task actor (module or iterable of parameters), ``theta``.
        safety_model: the safety actor (module or iterable of parameters), ``phi``.
        max_norm: ``C`` (default :data:`DEFAULT_MAX_NORM`).
        ratio: ``rho`` (default 0.27).

    Calling the object projects and returns a dict of floats for logging: ``norm_task``/``norm_safe`` (before the
    projection), ``scale_task``/``scale_safe`` (the factors applied, 1.0 when inside the ball) and
    ``bound_task``/``bound_safe``.

    Examples:
        >>> import torch
        >>> task, safe = torch.nn.Linear(10, 10), torch.nn.Linear(10, 3)
        >>> proj = ParameterNormProjection(task, safe, max_norm=1.0, ratio=0.27)
        >>> logs = proj()
        >>> n = proj.norms()
        >>> bool(n["norm_task"] <= 1.0 + 1e-6 and n["norm_safe"] <= 0.27 + 1e-6)
        True
    """

    def __init__(
        self,
        task_model: nn.Module | Iterable[Tensor],
        safety_model: nn.Module | Iterable[Tensor],
        max_norm: float = DEFAULT_MAX_NORM,
        ratio: float = DEFAULT_NORM_RATIO,
    ) -> None:
        max_norm, ratio = _bound("max_norm (C)", max_norm), _bound("ratio (rho)", ratio)
        self.task_params = _params(task_model, "task_model")
        self.safety_params = _params(safety_model, "safety_model")
        shared = {id(p) for p in self.task_params} & {id(p) for p in self.safety_params}
        if shared:
            raise ValueError(f"task and safety models share {len(shared)} parameter tensors; they must be disjoint")
        self.max_norm = float(max_norm)
        self.ratio = float(ratio)

    @classmethod
    def from_initial_norms(
        cls,
        task_model: nn.Module | Iterable[Tensor],
        safety_model: nn.Module | Iterable[Tensor],
        *,
        ratio: float = DEFAULT_NORM_RATIO,
        headroom: float = DEFAULT_HEADROOM,
    ) -> ParameterNormProjection:
        """A projection that is inactive at initialisation: ``C = headroom * max(||theta_0||, ||phi_0|| / rho)``.

        With the paper's ``rho = 0.27`` and a fixed ``C`` near the task actor's initial norm, the safety bound
        ``rho * C`` lies far below the safety actor's initial norm (3.2 vs 7.4 at the default sizes), so the very
        first projection shrinks every safety weight by more than half and keeps the safety head close to uniform
        for the whole run. Deriving ``C`` from the initial norms keeps both balls' meaning (a trust region around
        the scale the networks start at, the safety one ``rho`` times the task one) without crushing either head.

        Examples:
            >>> import torch
            >>> task, safe = torch.nn.Linear(10, 10), torch.nn.Linear(10, 3)
            >>> proj = ParameterNormProjection.from_initial_norms(task, safe, headroom=1.5)
            >>> proj()["scale_task"], proj()["scale_safe"]
            (1.0, 1.0)
        """
        if not headroom >= 1.0:
            raise ValueError(f"headroom must be >= 1 (the projection must not be active at initialisation), got {headroom}")
        ratio = _bound("ratio (rho)", ratio)  # checked here too: the bound below divides by it
        task_model, safety_model = _params(task_model, "task_model"), _params(safety_model, "safety_model")
        with torch.no_grad():
            n_t = float(_global_norm(task_model))
            n_s = float(_global_norm(safety_model))
        return cls(task_model, safety_model, max_norm=headroom * max(n_t, n_s / ratio), ratio=ratio)

    @property
    def bounds(self) -> tuple[float, float]:
        """``(C, rho * C)``."""
        return self.max_norm, self.ratio * self.max_norm

    @torch.no_grad()
    def norms(self) -> dict[str, float]:
        """Current global L2 norms of both parameter sets."""
        return {
            "norm_task": float(_global_norm(self.task_params)),
            "norm_safe": float(_global_norm(self.safety_params)),
        }

    @staticmethod
    @torch.no_grad()
    def _project(params: list[Tensor], bound: float) -> tuple[float, float]:
        norm = _global_norm(params)
        scale = torch.clamp(bound / norm.clamp_min(torch.finfo(norm.dtype).tiny), max=1.0)
        if scale < 1.0:
            torch._foreach_mul_(params, scale)
        return float(norm), float(scale)

    def __call__(self) -> dict[str, float]:
        """Project both parameter sets in place; return norms (before), scales and bounds."""
        c_task, c_safe = self.bounds
        n_t, s_t = self._project(self.task_params, c_task)
        n_s, s_s = self._project(self.safety_params, c_safe)
        return {
            "norm_task": n_t,
            "norm_safe": n_s,
            "scale_task": s_t,
            "scale_safe": s_s,
            "bound_task": c_task,
            "bound_safe": c_safe,
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}(max_norm={self.max_norm}, ratio={self.ratio})"
