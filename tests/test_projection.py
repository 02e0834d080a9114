"""ParameterNormProjection: bounds hold after a step, nothing changes inside the bounds, the default C bites."""

import pytest
import torch
from drs_torchrl.contract import NODE_FEATURES

from drs_torchrl.modules import TaskActorNet, build_safety_actor_net
from drs_torchrl.objectives import DEFAULT_MAX_NORM, DEFAULT_NORM_RATIO, ParameterNormProjection


def _flat(m):
    return torch.cat([p.detach().flatten() for p in m.parameters()])


def test_bounds_hold_after_optimiser_steps():
    torch.manual_seed(0)
    task, safe = TaskActorNet(), build_safety_actor_net(TaskActorNet())
    proj = ParameterNormProjection(task, safe, max_norm=8.0, ratio=0.27)
    opt = torch.optim.SGD([*task.parameters(), *safe.parameters()], lr=0.5)
    x = torch.randn(4, 2, 5, NODE_FEATURES)
    adj, nm = torch.ones(4, 2, 5, 5), torch.ones(4, 2, 5, dtype=torch.bool)
    for _ in range(5):
        lt = task(x, adj, nm)
        ls = safe(x, adj, nm, lt, torch.ones_like(lt, dtype=torch.bool))
        opt.zero_grad()
        (-(lt**2).sum() - (ls**2).sum()).backward()  # pushes norms up
        opt.step()
        before = {"task": _flat(task), "safe": _flat(safe)}
        logs = proj()
        n = proj.norms()
        assert n["norm_task"] <= 8.0 * (1 + 1e-5) and n["norm_safe"] <= 0.27 * 8.0 * (1 + 1e-5)
        assert logs["norm_task"] == pytest.approx(before["task"].norm().item(), rel=1e-5)
        # the projection is a pure rescaling by min(1, bound / norm)
        for name, m, bound in (("task", task, 8.0), ("safe", safe, 2.16)):
            scale = min(1.0, bound / before[name].norm().item())
            assert logs[f"scale_{name}"] == pytest.approx(scale, rel=1e-5)
            torch.testing.assert_close(_flat(m), before[name] * scale)


def test_nothing_changes_inside_the_bounds():
    torch.manual_seed(0)
    task, safe = torch.nn.Linear(4, 4), torch.nn.Linear(4, 2)
    proj = ParameterNormProjection(task, safe, max_norm=100.0)
    t0, s0 = _flat(task).clone(), _flat(safe).clone()
    logs = proj()
    assert logs["scale_task"] == 1.0 and logs["scale_safe"] == 1.0
    assert torch.equal(_flat(task), t0) and torch.equal(_flat(safe), s0)


def test_default_bound_is_active_on_default_networks():
    """At the default C the safety bound is below the initial safety norm, the task bound just above the task's."""
    torch.manual_seed(0)
    task = TaskActorNet()
    safe = build_safety_actor_net(task)
    proj = ParameterNormProjection(task, safe)
    assert proj.bounds == (DEFAULT_MAX_NORM, pytest.approx(DEFAULT_NORM_RATIO * DEFAULT_MAX_NORM))
    n = proj.norms()
    assert n["norm_task"] < DEFAULT_MAX_NORM < 1.3 * n["norm_task"]
    assert n["norm_safe"] > DEFAULT_NORM_RATIO * DEFAULT_MAX_NORM
    assert proj()["scale_safe"] < 1.0


def test_bad_arguments():
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    with pytest.raises(ValueError, match="max_norm"):
        ParameterNormProjection(a, b, max_norm=0)
    with pytest.raises(ValueError, match="ratio"):
        ParameterNormProjection(a, b, ratio=-1)
    with pytest.raises(ValueError, match="share"):
        ParameterNormProjection(a, a)
    with pytest.raises(ValueError, match="without parameters"):
        ParameterNormProjection(a, [])
