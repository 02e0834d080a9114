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


# ------------------------------------------------------------------ the bounds of from_initial_norms (issue 24)
CONFIG_DIR = __import__("pathlib").Path(__file__).resolve().parents[1] / "recipes" / "config"


def _recipe(*overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="drs_ppo", overrides=list(overrides))


def _recipe_modules(cfg, seed=0):
    from drs_torchrl.training import build_policy

    torch.manual_seed(seed)
    return build_policy("drs_ppo", cfg)[1]


def test_from_initial_norms_puts_each_ball_at_its_headroom_times_the_initial_norm():
    """The recipe's networks at seed 0: ||theta_0|| = 11.752, ||phi_0|| = 8.353, so rho = 0.7108 (not 0.27)."""
    modules = _recipe_modules(_recipe())
    task, safe = modules["task_actor"], modules["safety_actor"]
    proj = ParameterNormProjection.from_initial_norms(task, safe, headroom=2.5, safety_headroom=None)
    assert proj.norms() == {"norm_task": pytest.approx(11.752, abs=1e-3), "norm_safe": pytest.approx(8.353, abs=1e-3)}
    assert proj.bounds == (pytest.approx(29.380, abs=1e-3), pytest.approx(20.882, abs=1e-3))
    assert proj.ratio == pytest.approx(0.7108, abs=1e-4)
    apart = ParameterNormProjection.from_initial_norms(task, safe, headroom=2.0, safety_headroom=3.0)
    assert apart.bounds == (pytest.approx(23.504, abs=1e-3), pytest.approx(25.059, abs=1e-3))
    # inactive at initialisation, even 1 % above the initial norms
    logs = ParameterNormProjection.from_initial_norms(task, safe, headroom=1.01, safety_headroom=1.01)()
    assert (logs["active_task"], logs["active_safe"]) == (0.0, 0.0)
    assert (logs["scale_task"], logs["scale_safe"]) == (pytest.approx(1.0), pytest.approx(1.0))


def test_recipe_default_bounds_and_the_paper_preset():
    """The recipe (seed 0): C = 2.4 x 11.752 = 28.20, rho C = 2.65 x 8.353 = 22.14 (rho 0.785); before issue 24
    C = 1.5 x 8.353 / 0.27 = 46.4 and rho C = 12.53, a ball the safety actor reached at iteration 11 of 80."""
    from drs_torchrl.objectives import DEFAULT_HEADROOM, DEFAULT_SAFETY_HEADROOM
    from drs_torchrl.training.updates import build_projection

    cfg = _recipe()
    assert (cfg.projection.headroom, cfg.projection.safety_headroom) == (DEFAULT_HEADROOM, DEFAULT_SAFETY_HEADROOM)
    modules = _recipe_modules(cfg)
    proj = build_projection(cfg, modules)
    assert proj.bounds == (pytest.approx(28.204, abs=1e-3), pytest.approx(22.135, abs=1e-3))
    assert proj.ratio == pytest.approx(0.7848, abs=1e-4)
    assert ParameterNormProjection.from_initial_norms(modules["task_actor"], modules["safety_actor"]).bounds == \
        pytest.approx(proj.bounds)  # the library's defaults are the recipe's
    paper = _recipe("+preset=paper")
    proj = build_projection(paper, _recipe_modules(paper))
    assert (proj.max_norm, proj.ratio) == (12.0, 0.27) and proj.bounds == (12.0, pytest.approx(3.24, abs=1e-12))
    assert proj()["active_safe"] == 1.0  # the paper's safety ball is below the initial norm (8.35 > 3.24)
    fixed = build_projection(_recipe("projection.max_norm=20"), modules)  # a fixed C alone: the paper's rho
    assert fixed.bounds == (20.0, pytest.approx(5.4))


@pytest.mark.parametrize(("overrides", "match"), [
    (["projection.safety_ratio=0.27"], r"projection.safety_ratio=0.27 is only used with a fixed projection.max_norm"),
    (["projection.headroom=0.9"], r"headroom must be a finite number >= 1 .* got 0.9"),
    (["projection.safety_headroom=0.5"], r"safety_headroom must be a finite number >= 1 .* got 0.5"),
    (["projection.headroom=inf"], r"headroom must be a finite number >= 1 .* got inf"),
])
def test_bad_bound_settings_are_named(overrides, match):
    from drs_torchrl.training.updates import build_projection

    cfg = _recipe(*overrides)
    with pytest.raises(ValueError, match=match):
        build_projection(cfg, _recipe_modules(cfg))


# ------------------------------------------------------------------ how often each ball acts (issue 24)
class _Push(torch.nn.Module):
    """A loss that moves the task parameter ``w`` by +1 per SGD step (lr 1) and leaves the safety one ``v`` alone."""

    def __init__(self, w0=0.0, v0=0.5):
        super().__init__()
        self.w, self.v = torch.nn.Parameter(torch.tensor([w0])), torch.nn.Parameter(torch.tensor([v0]))

    def forward(self, td):
        from tensordict import TensorDict

        return TensorDict({"loss_push": -self.w.sum() + 0.0 * self.v.sum()}, [])


def _iteration(loss, proj, steps):
    from tensordict import TensorDict

    from drs_torchrl.training import optimise_epochs

    batches = [TensorDict({}, [])] * steps
    return optimise_epochs(loss, batches, torch.optim.SGD(loss.parameters(), lr=1.0), epochs=1, max_grad_norm=10.0,
                           after_step=proj)


def test_the_share_of_steps_in_which_each_ball_acted_is_logged():
    """|w| goes 1, 2, 3 -> 2.5, 3.5 -> 2.5: the task ball (C = 2.5) acts in 2 of 4 steps; the safety ball (rho C =
    1.0 around |v| = 0.5) in none."""
    loss = _Push()
    proj = ParameterNormProjection([loss.w], [loss.v], max_norm=2.5, ratio=0.4)
    logs = _iteration(loss, proj, steps=4)
    assert logs["loss/proj_active_task"] == 0.5 and logs["loss/proj_active_safe"] == 0.0
    assert float(loss.w.detach()) == pytest.approx(2.5)
    assert _iteration(loss, proj, steps=3)["loss/proj_active_task"] == 1.0  # on the bound: every step
    loss.v.data.fill_(2.0)  # past the safety bound: the first step pulls it back, the others leave it there
    assert _iteration(loss, proj, steps=4)["loss/proj_active_safe"] == 0.25


def test_a_pinned_ball_warns_once_after_ten_iterations_in_a_row():
    from drs_torchrl.objectives import ProjectionPinMonitor

    loss = _Push(w0=3.0)  # outside the task ball from the start: it acts at every step of every iteration
    proj = ParameterNormProjection([loss.w], [loss.v], max_norm=2.5, ratio=0.4)
    monitor = ProjectionPinMonitor()
    with __import__("warnings").catch_warnings(record=True) as caught:
        __import__("warnings").simplefilter("always")
        for it in range(1, 16):
            logs = _iteration(loss, proj, steps=3)
            monitor.update(logs["loss/proj_active_task"], logs["loss/proj_active_safe"])
            assert len(caught) == (0 if it < 10 else 1), it  # at the 10th iteration in a row, then never again
    assert caught[0].category is RuntimeWarning
    assert "task actor acted in every optimiser step of 10 iterations in a row" in str(caught[0].message)
    assert monitor.warned == {"task"}


def test_an_iteration_with_room_ends_the_streak():
    from drs_torchrl.objectives import ProjectionPinMonitor

    monitor = ProjectionPinMonitor(patience=3)
    with pytest.warns(RuntimeWarning, match="safety actor") as caught:
        for share in (1.0, 1.0, 0.9, 1.0, 1.0, None, 1.0, 1.0, 1.0):  # streaks 2, 2, 3 (None: every step skipped)
            monitor.update(0.0, share)
            assert monitor.warned == (set() if len(caught) == 0 else {"safe"})
    assert len(caught) == 1 and monitor.streak == {"task": 0, "safe": 3}
    with pytest.raises(ValueError, match="patience must be an integer >= 1 .* got 0"):
        ProjectionPinMonitor(patience=0)
