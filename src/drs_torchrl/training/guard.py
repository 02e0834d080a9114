"""Non-finite guards of the training loop: a bad optimiser step is skipped and logged, never applied silently.

:class:`StepGuard` is what :func:`~drs_torchrl.training.optimise_epochs` runs around every optimiser step:

* a non-finite loss (any ``loss_*`` term) skips the step before ``backward``;
* a non-finite gradient norm skips the step before ``optim.step()``;
* non-finite parameters after ``optim.step()`` or after the projection (``after_step``) restore the parameters and
  the optimiser state saved just before the step;
* ``max_bad_steps`` bad steps in a row raise :class:`NonFiniteError`, naming what was non-finite and the fix;
* a gradient norm (before clipping) above ``warn_grad_norm`` warns once per guard (the step is still taken: it is
  clipped) and is counted in ``loss/grad_norm_warnings``.

:func:`nonfinite_tensors` lists the non-finite floating tensors of a (nested) state, for the checkpoint refusal.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

import torch

__all__ = ["NonFiniteError", "StepGuard", "nonfinite_tensors"]


class NonFiniteError(FloatingPointError):
    """Training produced non-finite values (NaN/inf) too many times in a row, or a state to save holds them."""


def nonfinite_tensors(state: Any, prefix: str = "") -> list[str]:
    """Dotted names of the floating-point tensors in ``state`` (nested dicts/lists) holding NaN or inf.

    Examples:
        >>> import torch
        >>> from drs_torchrl.training.guard import nonfinite_tensors
        >>> nonfinite_tensors({"net": {"w": torch.tensor([1.0, float("nan")]), "b": torch.zeros(1)}})
        ['net.w']
    """
    bad: list[str] = []
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() and not bool(torch.isfinite(state).all()):
            bad.append(prefix or "<tensor>")
    elif isinstance(state, Mapping):
        for k, v in state.items():
            bad += nonfinite_tensors(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            bad += nonfinite_tensors(v, f"{prefix}.{i}" if prefix else str(i))
    return bad


def _finite_params(params: Iterable[torch.Tensor]) -> bool:
    """One check (and one host sync) over all of ``params``."""
    flat = [p.detach().reshape(-1) for p in params]
    return not flat or bool(torch.isfinite(torch.cat(flat)).all())


class StepGuard:
    """Checks loss, gradient norm and parameters around optimiser steps (see the module docstring).

    Args:
        optim: the optimiser whose parameters and state are guarded.
        max_bad_steps: bad steps in a row before :class:`NonFiniteError` (>= 1).
        warn_grad_norm: a gradient norm above this warns (``inf`` never warns).

    Examples:
        >>> import torch
        >>> from drs_torchrl.training.guard import StepGuard
        >>> w = torch.nn.Parameter(torch.ones(2)); opt = torch.optim.SGD([w], lr=1.0)
        >>> guard = StepGuard(opt, max_bad_steps=2)
        >>> guard.check_loss(torch.tensor(float("nan")), {"loss_x": torch.tensor(float("nan"))})
        False
        >>> guard.result()["loss/bad_steps"]
        1.0
    """

    def __init__(self, optim: torch.optim.Optimizer, *, max_bad_steps: int = 3, warn_grad_norm: float = 1e6) -> None:
        if isinstance(max_bad_steps, bool) or not isinstance(max_bad_steps, int) or max_bad_steps < 1:
            raise ValueError(f"optim.max_bad_steps must be an integer >= 1, got {max_bad_steps!r}.")
        if not warn_grad_norm > 0:  # also refuses NaN
            raise ValueError(f"warn_grad_norm must be > 0 (inf: never warn), got {warn_grad_norm!r}.")
        self.optim, self.max_bad_steps, self.warn_grad_norm = optim, max_bad_steps, float(warn_grad_norm)
        self.params = [p for g in optim.param_groups for p in g["params"]]
        self.in_a_row = 0
        self.bad_steps = 0
        self.grad_warnings = 0
        self.max_grad_norm_seen = 0.0
        self.last_reason = ""
        self._snapshot: tuple[list[torch.Tensor], dict] | None = None
        self._buffers: list[torch.Tensor] | None = None

    # ------------------------------------------------------------------ verdicts
    def _bad(self, reason: str) -> bool:
        self.bad_steps += 1
        self.in_a_row += 1
        self.last_reason = reason
        self.optim.zero_grad()
        warnings.warn(f"skipped a non-finite optimiser step ({reason}); {self.in_a_row} in a row of at most "
                      f"{self.max_bad_steps}", RuntimeWarning, stacklevel=3)
        if self.in_a_row >= self.max_bad_steps:
            norm = math.sqrt(sum(float(p.detach().double().pow(2).sum()) for p in self.params))
            lrs = sorted({g.get("lr") for g in self.optim.param_groups}, key=str)
            raise NonFiniteError(
                f"{self.in_a_row} optimiser steps in a row were non-finite (last: {reason}); training stopped before "
                f"applying any of them (parameter norm now {norm:.3g}, lr {lrs}). The update diverged: lower optim.lr, "
                "keep optim.max_grad_norm small, keep the projection on (DRS-PPO) and check the rewards for NaN/inf; "
                "resume from the last checkpoint (all of them are finite) with the fix, or raise optim.max_bad_steps "
                f"(now {self.max_bad_steps}) to tolerate more."
            )
        return False

    def good(self) -> None:
        """Marks a step as applied (ends a run of bad steps)."""
        self.in_a_row = 0
        self._snapshot = None

    def check_loss(self, total: torch.Tensor, out: Mapping[str, Any]) -> bool:
        """True if the summed loss is finite; else the step is skipped (False)."""
        if bool(torch.isfinite(total.detach()).all()):
            return True
        terms = [k for k, v in out.items() if isinstance(k, str) and k.startswith("loss_") and isinstance(v, torch.Tensor)
                 and not bool(torch.isfinite(v.detach()).all())]
        return self._bad(f"loss {float(total.detach()):.3g}, non-finite terms {terms}")

    def check_grad(self, grad_norm: torch.Tensor | float) -> bool:
        """True if the (pre-clip) gradient norm is finite; warns when it is above ``warn_grad_norm``."""
        g = float(grad_norm)
        if not math.isfinite(g):
            return self._bad(f"gradient norm {g}")
        self.max_grad_norm_seen = max(self.max_grad_norm_seen, g)
        if g > self.warn_grad_norm:
            if self.grad_warnings == 0:
                warnings.warn(f"gradient norm {g:.3g} before clipping is above {self.warn_grad_norm:.3g}: the update is "
                              "close to diverging (lower optim.lr or check the rewards' scale)", RuntimeWarning,
                              stacklevel=2)
            self.grad_warnings += 1
        return True

    def snapshot(self) -> None:
        """Saves the parameters and the optimiser state (call just before ``optim.step()``).

        The copies go into buffers kept from the previous step (one ``foreach`` copy, no allocation) while the
        optimiser's state keeps its layout; they are rebuilt when it changes (e.g. Adam creates its state at the
        first step).
        """
        tensors = [p.detach() for p in self.params]
        others: dict[int, dict] = {}
        for p in self.params:
            state = self.optim.state.get(p)
            if state is None:
                continue
            others[id(p)] = {}
            for k, v in state.items():
                if isinstance(v, torch.Tensor):
                    tensors.append(v)
                else:
                    others[id(p)][k] = v
        saved = self._buffers
        if saved is None or len(saved) != len(tensors) or any(
                s.shape != t.shape or s.dtype != t.dtype for s, t in zip(saved, tensors)):
            saved = self._buffers = [t.clone() for t in tensors]
        else:
            torch._foreach_copy_(saved, tensors)
        self._snapshot = (tensors, others)

    def check_params(self, where: str) -> bool:
        """True if every parameter is finite; else restores the snapshot and skips the step (False)."""
        if _finite_params(self.params):
            return True
        if self._snapshot is not None:
            tensors, others = self._snapshot
            with torch.no_grad():
                torch._foreach_copy_(tensors, self._buffers)  # the same tensors: params and state update in place
            for p in self.params:
                if id(p) not in others:
                    self.optim.state.pop(p, None)  # state created by the bad step
                else:
                    self.optim.state[p].update(others[id(p)])
            self._snapshot = None
        return self._bad(f"non-finite parameters after {where}; restored the parameters and optimiser state of "
                         "before the step")

    def result(self) -> dict[str, float]:
        """``loss/bad_steps``, ``loss/grad_norm_max`` and ``loss/grad_norm_warnings`` of this guard so far."""
        return {"loss/bad_steps": float(self.bad_steps), "loss/grad_norm_max": self.max_grad_norm_seen,
                "loss/grad_norm_warnings": float(self.grad_warnings)}
