"""Parameter-norm projection of DRS-RL (Algorithm 1, last step of each update).

After every optimiser step the task parameters are projected onto the ball ``||theta|| <= C`` and the safety
parameters onto ``||phi|| <= rho * C`` (``rho = 0.27`` in the paper), each as one flat vector:
``theta <- theta * min(1, C / ||theta||)``, ``phi <- phi * min(1, rho C / ||phi||)``.

Default ``C`` (:data:`DEFAULT_MAX_NORM` = 12.0, what ``+preset=paper`` fixes): measured on the default-sized
networks of :mod:`drs_torchrl.modules` with the paper's plain GCN (``ego_skip=0``, as that preset builds them;
PyTorch default init), the task actor starts at ``||theta|| ~= 10.8`` (seeds 0-2: 10.78, 10.79, 10.75) and the
safety actor (27 % of the parameters) at ``||phi|| ~= 7.5`` (with the default ``ego_skip=64``: 11.7-11.8 and 8.4).
With ``C = 12`` the task bound sits about 11 % above the plain GCN's initial norm, while the safety bound
``0.27 * 12 = 3.24`` is active from the first step: it keeps the safety model "weak" in norm as the paper intends,
but so weak that it stays near uniform (the measured failure of docs/results.md).
:meth:`ParameterNormProjection.from_initial_norms` sets each ball at a multiple (the headroom) of its actor's initial
norm instead, so ``rho = ||phi_0|| / ||theta_0||`` comes from the two networks' initial norms rather than their
parameter counts and neither ball is active at initialisation; the recipes use it unless ``projection.max_norm`` is
given (docs/learner.md has the measured choice of the headroom). Networks of other sizes need their own ``C``:
:meth:`ParameterNormProjection.norms` measures the current norms.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable

import torch
from torch import Tensor, nn

__all__ = ["ParameterNormProjection", "ProjectionPinMonitor", "DEFAULT_MAX_NORM", "DEFAULT_NORM_RATIO",
           "DEFAULT_HEADROOM", "DEFAULT_SAFETY_HEADROOM", "DEFAULT_PIN_PATIENCE"]

#: Default ``C`` for the default-sized task actor with the plain GCN (initial norm ~10.8); see the module docstring.
DEFAULT_MAX_NORM = 12.0
#: The paper's safety/task norm ratio ``rho``.
DEFAULT_NORM_RATIO = 0.27
#: Default task bound over the task actor's initial norm in :meth:`ParameterNormProjection.from_initial_norms`:
#: the unprojected task actor reaches 2.4x at ~90 % of the recipe's budget on LVEB (2.5x at its end), so the ball
#: acts late, without pinning (docs/learner.md, "Projection bounds").
DEFAULT_HEADROOM = 2.4
#: Default safety bound over the safety actor's initial norm: the unprojected safety actor grows faster (2.65x at
#: ~95 % of the budget on LVEB, 2.69x at its end).
DEFAULT_SAFETY_HEADROOM = 2.65
#: Iterations in a row with the projection acting in every optimiser step before :class:`ProjectionPinMonitor` warns.
DEFAULT_PIN_PATIENCE = 10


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


def _headroom(name: str, value) -> float:
    """A finite number >= 1 (below 1 the ball would be active at initialisation)."""
    try:
        number = None if isinstance(value, (bool, str, bytes)) else float(value)
    except (TypeError, ValueError):
        number = None
    if number is None or not math.isfinite(number) or number < 1.0:
        raise ValueError(f"{name} must be a finite number >= 1 (the bound over the actor's initial norm; below 1 the "
                         f"projection would shrink the actor at the first step), got {value!r}; e.g. {name}="
                         f"{DEFAULT_HEADROOM}, or a fixed C through max_norm.")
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
    projection), ``scale_task``/``scale_safe`` (the factors applied, 1.0 when inside the ball),
    ``active_task``/``active_safe`` (1.0 when that ball acted, i.e. its scale was < 1, else 0.0: averaged over an
    iteration's optimiser steps they are the share of steps in which it acted) and ``bound_task``/``bound_safe``.

    Examples:
        >>> import torch
        >>> task, safe = torch.nn.Linear(10, 10), torch.nn.Linear(10, 3)
        >>> proj = ParameterNormProjection(task, safe, max_norm=1.0, ratio=0.27)
        >>> logs = proj()
        >>> n = proj.norms()
        >>> bool(n["norm_task"] <= 1.0 + 1e-6 and n["norm_safe"] <= 0.27 + 1e-6)
        True
        >>> logs["active_task"], logs["active_safe"], proj()["active_task"]  # inside the balls after the first call
        (1.0, 1.0, 0.0)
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
        headroom: float = DEFAULT_HEADROOM,
        safety_headroom: float | None = DEFAULT_SAFETY_HEADROOM,
    ) -> ParameterNormProjection:
        """Each ball at a multiple of its actor's initial norm: ``C = headroom * ||theta_0||`` and
        ``rho * C = safety_headroom * ||phi_0||``, so ``rho = (safety_headroom / headroom) ||phi_0|| / ||theta_0||``.

        The paper ties the safety bound to the task bound by ``rho = 0.27``, the safety actor's share of the
        parameters. With default init a network with 27 % of the parameters has ~70 % of the norm, so one ``C`` with
        that ``rho`` cannot treat both actors alike: a ``C`` near the task actor's norm crushes the safety actor from
        the first step (the paper preset's ``C = 12``: 3.24 against ~7.5), and the earlier rule ``C = 1.5 max(
        ||theta_0||, ||phi_0|| / rho)`` gave the task actor 4x its initial norm (a ball it never reached) and the
        safety actor 1.5x (a ball it reached at iteration 11 of 80 and stayed on, in every scenario). Taking ``rho``
        from the two initial norms keeps the paper's mechanism (one ball per actor, the safety one ``rho`` times the
        task one) and gives both actors the same room to grow; ``safety_headroom`` sets the safety ball apart when
        needed. Both headrooms must be >= 1, so neither ball is active at initialisation.

        Args:
            task_model: the task actor ``theta`` (module or iterable of parameters).
            safety_model: the safety actor ``phi`` (module or iterable of parameters).
            headroom: the task bound over the task actor's initial norm (default :data:`DEFAULT_HEADROOM`).
            safety_headroom: the safety bound over the safety actor's initial norm (default
                :data:`DEFAULT_SAFETY_HEADROOM`); ``None`` = ``headroom``, i.e. ``rho = ||phi_0|| / ||theta_0||``.

        Raises:
            ValueError: a headroom that is not a finite number >= 1.

        Examples:
            >>> import torch
            >>> _ = torch.manual_seed(0)
            >>> task, safe = torch.nn.Linear(10, 10), torch.nn.Linear(10, 3)
            >>> proj = ParameterNormProjection.from_initial_norms(task, safe, headroom=2.0, safety_headroom=None)
            >>> n = proj.norms()
            >>> c_task, c_safe = proj.bounds
            >>> round(c_task / n["norm_task"], 6), round(c_safe / n["norm_safe"], 6)
            (2.0, 2.0)
            >>> round(proj.ratio, 6) == round(n["norm_safe"] / n["norm_task"], 6)
            True
            >>> proj()["scale_task"], proj()["active_safe"]
            (1.0, 0.0)
            >>> apart = ParameterNormProjection.from_initial_norms(task, safe, headroom=2.0, safety_headroom=3.0)
            >>> round(apart.bounds[1] / n["norm_safe"], 6)
            3.0
        """
        headroom = _headroom("headroom", headroom)
        safety_headroom = headroom if safety_headroom is None else _headroom("safety_headroom", safety_headroom)
        task_model, safety_model = _params(task_model, "task_model"), _params(safety_model, "safety_model")
        with torch.no_grad():
            n_t = float(_global_norm(task_model))
            n_s = float(_global_norm(safety_model))
        if not (math.isfinite(n_t) and math.isfinite(n_s) and n_t > 0 and n_s > 0):
            raise ValueError(f"from_initial_norms needs finite, non-zero initial norms, got ||theta_0|| = {n_t} and "
                             f"||phi_0|| = {n_s}: initialise the networks first, or give a fixed C "
                             "(ParameterNormProjection(task, safe, max_norm=..., ratio=...)).")
        max_norm = headroom * n_t
        return cls(task_model, safety_model, max_norm=max_norm, ratio=safety_headroom * n_s / max_norm)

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
        """Project both parameter sets in place; return norms (before), scales, whether each acted, and bounds."""
        c_task, c_safe = self.bounds
        n_t, s_t = self._project(self.task_params, c_task)
        n_s, s_s = self._project(self.safety_params, c_safe)
        return {
            "norm_task": n_t,
            "norm_safe": n_s,
            "scale_task": s_t,
            "scale_safe": s_s,
            "active_task": float(s_t < 1.0),
            "active_safe": float(s_s < 1.0),
            "bound_task": c_task,
            "bound_safe": c_safe,
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}(max_norm={self.max_norm}, ratio={self.ratio})"


class ProjectionPinMonitor:
    """Warns once per actor when its norm ball acted in every optimiser step of ``patience`` iterations in a row.

    An actor whose ball acts at every step is pinned to its bound: each Adam step pushes it out and the projection
    pulls it back, so its norm no longer moves (the safety actor under the earlier ``from_initial_norms`` rule, from
    iteration 11 of 80). Feed it each iteration's share of optimiser steps in which each ball acted (the
    projection's ``active_task`` / ``active_safe`` averaged over the iteration, logged as ``loss/proj_active_*``);
    an iteration without a share (every step skipped) ends a streak.

    Args:
        patience: iterations in a row (default :data:`DEFAULT_PIN_PATIENCE`).

    Examples:
        >>> import warnings
        >>> monitor = ProjectionPinMonitor(patience=2)
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     for _ in range(5):
        ...         monitor.update(active_task=0.3, active_safe=1.0)
        >>> len(caught), monitor.warned
        (1, {'safe'})
    """

    _ACTORS = {"task": ("task actor", "theta", "projection.headroom"),
               "safe": ("safety actor", "phi", "projection.safety_headroom, or projection.headroom for both")}

    def __init__(self, patience: int = DEFAULT_PIN_PATIENCE) -> None:
        if isinstance(patience, bool) or not isinstance(patience, int) or patience < 1:
            raise ValueError(f"patience must be an integer >= 1 (iterations in a row), got {patience!r}; e.g. "
                             f"patience={DEFAULT_PIN_PATIENCE}.")
        self.patience = patience
        self.streak = {name: 0 for name in self._ACTORS}
        self.warned: set[str] = set()

    def update(self, active_task: float | None, active_safe: float | None) -> None:
        """Counts one iteration: each actor's share of optimiser steps in which its ball acted (``None``: no step)."""
        for name, share in (("task", active_task), ("safe", active_safe)):
            self.streak[name] = self.streak[name] + 1 if share is not None and share >= 1.0 else 0
            if self.streak[name] >= self.patience and name not in self.warned:
                self.warned.add(name)
                actor, sym, key = self._ACTORS[name]
                warnings.warn(f"the norm projection of the {actor} acted in every optimiser step of {self.patience} "
                              f"iterations in a row: ||{sym}|| is pinned to its bound (each step pushes it out, the "
                              f"projection pulls it back). Give it more room ({key} in the recipes; a larger "
                              "projection.max_norm where C is fixed) or turn the projection off "
                              "(projection.enabled=false). Warned once per run.", RuntimeWarning, stacklevel=2)
