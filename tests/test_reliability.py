"""Reliability (issue 12): nothing silent. One test per bad input; each must give a clear error or a documented,
safe behaviour. The table in docs/reliability.md lists every case of this file."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.contract import KIN_FEATURES, Keys, Kin, NodeKind
from drs_torchrl.data import RiskPrioritizedSampler, RiskRolloutMinibatcher
from drs_torchrl.training import (
    CheckpointError,
    NonFiniteError,
    ResumeError,
    RunLogger,
    check_resume,
    continue_history,
    iteration_seed,
    optimise_epochs,
    save_checkpoint,
    validate_run_config,
)
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------- non-finite guard
def _regression(lr, opt=torch.optim.SGD):
    torch.manual_seed(0)
    w = torch.nn.Linear(3, 1)

    def loss(td):
        return TensorDict({"loss_mse": (w(td["x"]) - 1).pow(2).mean()}, [])

    loss.parameters = w.parameters
    batches = [TensorDict({"x": torch.randn(8, 3) * 10}, [8]) for _ in range(4)]
    return w, loss, batches, opt(w.parameters(), lr=lr)


def test_huge_lr_stops_with_a_clear_error_and_finite_weights():
    w, loss, batches, optim = _regression(1e30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(NonFiniteError, match=r"3 optimiser steps in a row were non-finite.*lower optim.lr"):
            optimise_epochs(loss, batches, optim, epochs=3, max_grad_norm=1e30)
    assert all(torch.isfinite(p).all() for p in w.parameters())


def test_nan_loss_step_is_skipped_and_counted():
    w, loss, batches, optim = _regression(0.01)
    before = [p.detach().clone() for p in w.parameters()]
    batches[1] = TensorDict({"x": torch.full((8, 3), float("nan"))}, [8])
    with pytest.warns(RuntimeWarning, match="skipped a non-finite optimiser step"):
        logs = optimise_epochs(loss, batches[1:2], optim, epochs=2, max_grad_norm=1.0, max_bad_steps=3)
    assert logs["loss/bad_steps"] == 2.0 and "loss/loss_mse" not in logs  # nothing applied, nothing averaged
    assert all(torch.equal(a, b) for a, b in zip(before, w.parameters()))
    logs = optimise_epochs(loss, batches, optim, epochs=1, max_grad_norm=1.0)  # good and bad mixed: trains on
    assert logs["loss/bad_steps"] == 1.0 and math.isfinite(logs["loss/loss_mse"])


def test_nan_parameters_after_projection_are_restored():
    w, loss, batches, optim = _regression(0.01, torch.optim.Adam)
    optimise_epochs(loss, batches[:1], optim, epochs=1, max_grad_norm=1.0)  # Adam state exists now
    before = [p.detach().clone() for p in w.parameters()]
    state_before = {k: v.clone() for k, v in optim.state[w.weight].items()}

    def bad_projection():
        with torch.no_grad():
            w.weight.fill_(float("nan"))
        return {}

    with pytest.warns(RuntimeWarning, match="after the projection"):
        logs = optimise_epochs(loss, batches[:1], optim, epochs=1, max_grad_norm=1.0, after_step=bad_projection)
    assert logs["loss/bad_steps"] == 1.0
    assert all(torch.equal(a, b) for a, b in zip(before, w.parameters()))
    assert all(torch.equal(state_before[k], optim.state[w.weight][k]) for k in state_before)


def test_restore_uses_the_state_of_just_before_the_bad_step():
    """The guard's snapshot buffers are reused from step to step: a bad second step restores the parameters and the
    Adam state after the first (good) step, and a bad first step leaves no Adam state behind."""
    w, loss, batches, optim = _regression(0.01, torch.optim.Adam)
    seen = {}

    def projection_bad_on_second_call():
        seen["n"] = seen.get("n", 0) + 1
        if seen["n"] == 1:
            seen["params"] = [p.detach().clone() for p in w.parameters()]
            seen["state"] = {k: v.clone() for k, v in optim.state[w.weight].items()}
        else:
            with torch.no_grad():
                w.bias.fill_(float("inf"))
        return {}

    with pytest.warns(RuntimeWarning, match="after the projection"):
        logs = optimise_epochs(loss, batches[:1], optim, epochs=2, max_grad_norm=1.0,
                               after_step=projection_bad_on_second_call)
    assert logs["loss/bad_steps"] == 1.0
    assert all(torch.equal(a, b) for a, b in zip(seen["params"], w.parameters()))
    assert all(torch.equal(seen["state"][k], optim.state[w.weight][k]) for k in seen["state"])

    w, loss, batches, optim = _regression(0.01, torch.optim.Adam)

    def nan_projection():
        with torch.no_grad():
            w.weight.fill_(float("nan"))
        return {}

    with pytest.warns(RuntimeWarning, match="after the projection"):
        optimise_epochs(loss, batches[:1], optim, epochs=1, max_grad_norm=1.0, after_step=nan_projection)
    assert len(optim.state) == 0  # the state Adam created in the bad step is gone: the next step is a first step


def test_absurd_gradient_norm_warns():
    w, loss, batches, optim = _regression(1e-12)
    with pytest.warns(RuntimeWarning, match=r"gradient norm .* before clipping is above 1e\+06"):
        logs = optimise_epochs(loss, [TensorDict({"x": torch.full((8, 3), 1e5)}, [8])], optim, epochs=1,
                               max_grad_norm=1.0)
    assert logs["loss/grad_norm_warnings"] == 1.0 and logs["loss/grad_norm_max"] > 1e6


def test_max_bad_steps_is_validated():
    w, loss, batches, optim = _regression(0.01)
    with pytest.raises(ValueError, match="optim.max_bad_steps must be an integer >= 1, got 0"):
        optimise_epochs(loss, batches, optim, epochs=1, max_grad_norm=1.0, max_bad_steps=0)


def test_checkpoint_refuses_non_finite_weights(tmp_path):
    net = torch.nn.Linear(2, 2)
    with torch.no_grad():
        net.weight[0, 0] = float("nan")
    with pytest.raises(CheckpointError, match=r"Refusing to write checkpoint .*1 tensor\(s\) hold NaN/inf \(model.net.weight\)"):
        save_checkpoint(tmp_path / "c.pt", algorithm="cppo", iteration=1, frames=1, components={"model.net": net})
    # data may hold inf (TTC of no conflict): a replay component with inf is stored
    save_checkpoint(tmp_path / "d" / "c.pt", algorithm="cdqn", iteration=1, frames=1,
                    components={"replay": {"ttc": torch.tensor([math.inf])}})
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def _good_checkpoint(tmp_path, **kw):
    net = torch.nn.Linear(2, 2)
    path = save_checkpoint(tmp_path / "ok" / "ckpt.pt", algorithm="cppo", iteration=1, frames=10,
                           components={"model.net": net}, **kw)
    return path, net


def test_checkpoint_of_another_format_version_says_so(tmp_path):
    from drs_torchrl.training import load_checkpoint

    path, _ = _good_checkpoint(tmp_path)
    raw = torch.load(path, weights_only=True)
    raw["format"] = "drs_torchrl.checkpoint/0"
    torch.save(raw, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match=r"has format 'drs_torchrl.checkpoint/0', written by another version of "
                                              r"drs_torchrl; this version reads 'drs_torchrl.checkpoint/1'"):
        load_checkpoint(tmp_path / "old.pt", algorithm="cppo")


@pytest.mark.parametrize("damage", ["empty", "not_a_dict", "no_state", "a_folder"])
def test_damaged_checkpoints_are_named(tmp_path, damage):
    from drs_torchrl.training import load_checkpoint

    path, _ = _good_checkpoint(tmp_path)
    bad = tmp_path / "bad.pt"
    if damage == "empty":
        bad.write_bytes(b"")
        match = r"bad.pt.*is not a readable drs_torchrl checkpoint .*truncated, corrupt or not a checkpoint"
    elif damage == "not_a_dict":
        torch.save([1, 2, 3], bad)
        match = r"bad.pt.*is not a drs_torchrl checkpoint \(no format tag"
    elif damage == "no_state":
        raw = torch.load(path, weights_only=True)
        del raw["state"]
        torch.save(raw, bad)
        match = r"bad.pt.*has the format tag but lacks \['state'\]: it is damaged"
    else:
        bad = tmp_path / "ok"
        match = r"is a folder; pass the path of a ckpt_\*.pt file in it"
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(bad, algorithm="cppo")


def test_resuming_non_finite_weights_is_refused(tmp_path):
    from drs_torchrl.training import load_checkpoint

    net = torch.nn.Linear(2, 2)
    with torch.no_grad():
        net.bias[1] = float("inf")
    path = save_checkpoint(tmp_path / "pm.pt", algorithm="cppo", iteration=1, frames=10,
                           components={"model.net": net}, allow_nonfinite=True)  # a post-mortem save
    twin = torch.nn.Linear(2, 2)
    before = twin.bias.detach().clone()
    with pytest.raises(CheckpointError, match=r"holds NaN/inf in 1 tensor\(s\) \(model.net.bias\): resuming it would "
                                              r"train from diverged weights"):
        load_checkpoint(path, algorithm="cppo", components={"model.net": twin})
    assert torch.equal(twin.bias, before)  # nothing loaded
    assert load_checkpoint(path)["iteration"] == 1  # reading it for a post-mortem still works


def test_full_disk_says_so(tmp_path, monkeypatch):
    import drs_torchrl.training.checkpoint as ck

    real_save = torch.save
    monkeypatch.setattr(ck.torch, "save", lambda obj, f: real_save(obj, "/dev/full"))  # a real ENOSPC
    with pytest.raises(CheckpointError, match=r"Could not write checkpoint .*the disk is full.*No partial file"):
        save_checkpoint(tmp_path / "c.pt", algorithm="cppo", iteration=1, frames=1, components={"w": torch.ones(3)})
    assert not list(tmp_path.iterdir())


def test_history_keeps_nan_visible(tmp_path):
    log = RunLogger(tmp_path)
    log.log({"loss/x": float("nan"), "loss/y": float("inf"), "frames": 1}, step=1)
    text = (tmp_path / "history.jsonl").read_text()
    assert "NaN" in text and "Infinity" in text and "null" not in text
    row = json.loads(text)
    assert math.isnan(row["loss/x"]) and row["loss/y"] == math.inf


# ---------------------------------------------------------------------------------------------- alpha and DCZ
@pytest.mark.parametrize("mode", ["piecewise", "smooth"])
@pytest.mark.parametrize("grad", [False, True])
def test_alpha_nan_risk_fails_safe(mode, grad):
    sched = AlphaScheduler(alpha0=0.8, tau_risk=0.5, mode=mode)
    risk = torch.tensor([[0.1], [float("nan")]], requires_grad=grad)
    with pytest.warns(RuntimeWarning, match="NaN risk"):
        alpha = sched.alpha(risk).detach()
    assert alpha[1, 0].item() == pytest.approx(0.8) and alpha[0, 0].item() < 0.5


def test_alpha_without_risk_names_the_fix():
    with pytest.raises(KeyError, match="AlphaScheduler needs the risk .* Put DCZRiskAnnotator"):
        AlphaScheduler()(TensorDict({"agents": {"x": torch.zeros(2, 1)}}, []))


def _kin(n_agents=2):
    k = torch.zeros(n_agents, 2, KIN_FEATURES)
    k[:, :, Kin.LENGTH], k[:, :, Kin.WIDTH], k[:, :, Kin.SPEED] = 4.5, 1.8, 10.0
    k[:, :, Kin.KIND] = NodeKind.AV if hasattr(NodeKind, "AV") else 1
    k[:, 1, Kin.X] = 200.0  # far away: free driving
    return k


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_dcz_non_finite_kinematics_give_the_highest_risk(bad):
    k = _kin()
    k[1, 1, Kin.SPEED] = bad
    td = TensorDict({"agents": {"observation": {"kinematics": k}}}, [])
    with pytest.warns(RuntimeWarning, match="NaN/inf kinematics; their risk is set to 1"):
        out = DCZRiskAnnotator()(td)
    risk = out[Keys.risk].squeeze(-1)
    assert risk[1].item() == 1.0 and risk[0].item() < 0.5  # the healthy agent keeps its (free-driving) risk


def test_dcz_without_kinematics_names_the_fix():
    with pytest.raises(KeyError, match="DCZRiskAnnotator needs the raw kinematics"):
        DCZRiskAnnotator()(TensorDict({"agents": {"x": torch.zeros(2, 1)}}, []))


# ---------------------------------------------------------------------------------------------- samplers
@pytest.mark.parametrize("kw", [{"kappa": float("nan")}, {"kappa": float("inf")}, {"beta": float("nan")},
                                {"kappa": -1.0}])
def test_sampler_exponents_must_be_finite(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=f"{name} must be a finite number >= 0"):
        RiskPrioritizedSampler(10, **kw)
    with pytest.raises(ValueError, match=f"{name} must be a finite number >= 0"):
        RiskRolloutMinibatcher(8, **kw)


def test_kappa_setter_refuses_nan():
    s = RiskPrioritizedSampler(10)
    with pytest.raises(ValueError, match="kappa must be a finite number"):
        s.kappa = float("nan")


# ---------------------------------------------------------------------------------------------- run config
BASE = {"seed": 0, "collector": {"frames_per_batch": 600, "total_frames": 24000, "num_workers": 1},
        "env": {"horizon": None, "n_av": 2, "scenario": "lveb", "decision_interval": 5, "train_horizon": 140},
        "optim": {"max_bad_steps": 3, "lr": 7.5e-4, "epochs": 10, "minibatch_size": 64, "max_grad_norm": 1.0,
                  "updates_per_batch": 150},
        "loss": {"gamma": 0.9, "gamma_per_second": 0.9}, "buffer": {"size": 50000, "batch_size": 64},
        "checkpoint": {"interval": 10}, "eval": {"episodes": 20}, "logger": {"backend": "none"}, "torch_threads": 1}


def test_the_base_config_is_valid():
    validate_run_config(_cfg())  # so that every case below fails for its own key only


@pytest.mark.parametrize("recipe", ["drs_ppo", "ppo", "ppo_lag", "dqn"])
def test_every_shipped_recipe_config_is_valid(recipe):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        validate_run_config(compose(config_name=recipe))


@pytest.mark.parametrize(("override", "match"), [
    ("optim.lrr=1e-3", r"Key 'lrr' not in 'PPOOptimConfig'"),  # a typo in a key: Hydra names it (the schema's)
    ("optimm.lr=1e-3", r"Key 'optimm' not in 'DRSPPOConfig'"),
    ("env.n_av=[2]", r"full_key: env.n_av"),  # a list where a number goes: refused by the schema (config.py)
])
def test_unknown_key_or_wrong_type_in_a_recipe_override(override, match):
    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        with pytest.raises((ConfigCompositionException, ValueError)) as info:
            validate_run_config(compose(config_name="drs_ppo", overrides=[override]))
    text = str(info.value) + str(info.value.__cause__ or "")
    assert __import__("re").search(match, text), text


def _cfg(**dotted):
    cfg = json.loads(json.dumps(BASE))
    for key, value in dotted.items():
        node = cfg
        *parents, leaf = key.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return cfg


@pytest.mark.parametrize(("override", "match"), [
    ({"seed": -1}, r"seed=-1 is invalid: it must be a whole number >= 0"),
    ({"seed": 1.5}, r"seed=1.5 is invalid"),
    ({"collector__frames_per_batch": 0}, r"collector.frames_per_batch=0 is invalid"),
    ({"collector__total_frames": -600}, r"collector.total_frames=-600 is invalid.*>= 600"),
    ({"collector__total_frames": 100}, r"collector.total_frames=100 is invalid.*0 iterations"),
    ({"collector__num_workers": 0}, r"collector.num_workers=0 is invalid"),
    ({"collector__num_workers": 7}, r"not divisible by collector.num_workers=7"),
    ({"env__horizon": 1.5}, r"env.horizon must be a whole number of env steps >= 1.*horizon=1.5"),
    ({"env__horizon": 0}, r"env.horizon must be a whole number"),
    ({"optim__max_bad_steps": 0}, r"optim.max_bad_steps=0 is invalid"),
    # issue 18: the other values every recipe reads, each named with its fix
    ({"optim__lr": 0.0}, r"optim.lr=0.0 is invalid: it must be a finite number > 0; .*optim.lr=7.5e-4"),
    ({"optim__lr": float("nan")}, r"optim.lr=nan is invalid"),
    ({"optim__lr": "fast"}, r"optim.lr='fast' is invalid"),
    ({"optim__max_grad_norm": -1.0}, r"optim.max_grad_norm=-1.0 is invalid"),
    ({"optim__epochs": 0}, r"optim.epochs=0 is invalid: it must be a whole number >= 1"),
    ({"optim__epochs": 2.5}, r"optim.epochs=2.5 is invalid"),
    ({"optim__minibatch_size": 0}, r"optim.minibatch_size=0 is invalid"),
    ({"optim__minibatch_size": 601}, r"optim.minibatch_size=601 is larger than collector.frames_per_batch=600"),
    ({"optim__updates_per_batch": 0}, r"optim.updates_per_batch=0 is invalid"),
    ({"env__n_av": 5}, r"env.n_av=5 is invalid: it must be a whole number in 1..4"),
    ({"env__n_av": 0}, r"env.n_av=0 is invalid"),
    ({"env__n_av": "two"}, r"env.n_av='two' is invalid"),
    ({"env__decision_interval": 0}, r"env.decision_interval=0 is invalid"),
    ({"env__train_horizon": 0}, r"env.train_horizon=0 is invalid"),
    ({"env__scenario": "highway"}, r"env.scenario='highway' is invalid: unknown scenario 'highway'; expected one of"),
    ({"checkpoint__interval": -1}, r"checkpoint.interval=-1 is invalid: it must be a whole number >= 0"),
    ({"eval__episodes": -5}, r"eval.episodes=-5 is invalid"),
    ({"eval__episodes": 1.5}, r"eval.episodes=1.5 is invalid"),
    ({"buffer__size": 0}, r"buffer.size=0 is invalid"),
    ({"buffer__batch_size": 100_000}, r"buffer.batch_size=100000 is larger than buffer.size=50000"),
    ({"loss__gamma": 1.5}, r"loss.gamma=1.5 is invalid: it must be a finite number in \(0, 1\]"),
    ({"loss__gamma": 0.0}, r"loss.gamma=0.0 is invalid"),
    ({"loss__gamma_per_second": -0.9}, r"loss.gamma_per_second=-0.9 is invalid"),
    ({"logger__backend": "tensorboard"}, r"logger.backend='tensorboard' is invalid: it must be one of \('wandb'"),
    ({"torch_threads": 0}, r"torch_threads=0 is invalid"),
])
def test_bad_run_config_is_refused(override, match):
    with pytest.raises(ValueError, match=match):
        validate_run_config(_cfg(**override))


def test_total_frames_not_a_multiple_warns():
    with pytest.warns(UserWarning, match="stops after 1 iterations"):
        validate_run_config(_cfg(collector__total_frames=1000))


def test_negative_seed_in_iteration_seed():
    with pytest.raises(ValueError, match="seed and iteration must be non-negative"):
        iteration_seed(-1, 0)


# ---------------------------------------------------------------------------------------------- resume
def _ckpt(**cfg):
    config = {"algorithm": "drs_ppo", "seed": 0, "env": {"scenario": "lveb", "n_av": 2}, "optim": {"lr": 7.5e-4},
              "collector": {"frames_per_batch": 80, "total_frames": 160}, "progress": True}
    return {"config": config, "iteration": 2, "frames": 160}


def test_resume_refuses_another_n_av():
    ck = _ckpt()
    cfg = json.loads(json.dumps(ck["config"]))
    cfg["env"]["n_av"] = 3
    cfg["collector"]["total_frames"] = 320
    with pytest.raises(ResumeError, match=r"env.n_av: checkpoint 2, now 3.*env.n_av=2"):
        check_resume(cfg, ck, "x.pt", n_iters=4)


def test_resume_reports_changed_hyper_parameters():
    ck = _ckpt()
    cfg = json.loads(json.dumps(ck["config"]))
    cfg["optim"]["lr"], cfg["progress"], cfg["collector"]["total_frames"] = 1e-4, False, 320
    with pytest.warns(UserWarning, match=r"changed hyper-parameters .*optim.lr 0.00075 -> 0.0001"):
        assert check_resume(cfg, ck, "x.pt", n_iters=4) == ["optim.lr"]


def test_resume_of_a_finished_run_says_so():
    ck = _ckpt()
    with pytest.raises(ResumeError, match=r"Nothing to resume.*already finished.*collector.total_frames=320"):
        check_resume(ck["config"], ck, "last.pt", n_iters=2)


def test_continue_history_copies_the_rows_up_to_the_checkpoint(tmp_path):
    old = tmp_path / "old"
    (old / "checkpoints").mkdir(parents=True)
    (old / "history.jsonl").write_text("".join(json.dumps({"frames": f, "iteration": i}) + "\n"
                                               for i, f in ((1, 80), (2, 160), (3, 240))))
    new = tmp_path / "new" / "history.jsonl"
    assert continue_history(new, old / "checkpoints" / "ckpt_000002.pt", 160) == 2
    assert [json.loads(r)["iteration"] for r in new.read_text().splitlines()] == [1, 2]


# ---------------------------------------------------------------------------------------------- env (real SUMO)
@pytest.fixture
def env():
    from drs_torchrl.envs.torchrl_env import MASCSEnv

    e = MASCSEnv("lveb", n_av=2, horizon=10, seed=0)
    e.reset()
    yield e
    e.close()


@pytest.mark.parametrize(("actions", "match"), [
    ([0.5, 0.7], r"action 0.5 of av_0 is not an integer"),
    ([True, False], r"actions are booleans"),
    ([float("nan"), 0], r"action nan of av_0 is not finite"),
    ([0, float("inf")], r"action inf of av_1 is not finite"),
])
def test_core_refuses_coerced_actions(env, actions, match):
    with pytest.raises(ValueError, match=match):
        env.sim.step(np.array(actions))


def test_torchrl_env_refuses_float_action_tensor(env):
    td = env.reset()
    td[Keys.action] = torch.tensor([0.5, 0.7])
    with pytest.raises(ValueError, match="is not an integer"):
        env.step(td)


_BAD_ENV_ARGS = [
    ({"n_av": 0}, r"n_av must be an integer in 1..4, got 0"),
    ({"n_av": 5}, r"n_av must be an integer in 1..4, got 5"),
    ({"n_av": 2.5}, r"n_av must be an integer in 1..4, got 2.5"),
    ({"obs_mode": "global"}, r"unknown obs_mode 'global'; expected one of \('fused', 'local'\)"),
    ({"scenario": "highway"}, r"unknown scenario 'highway'; expected one of"),
    ({"max_nodes": 1}, r"max_nodes=1 must be at least n_av=2"),
    ({"backend": "sumo"}, r"unknown backend 'sumo'; expected one of \('libsumo', 'traci'\)"),
    ({"lead_gapp": (1.0, 2.0)}, r"unknown parameters \['lead_gapp'\] for scenario 'lveb'; valid: \[.*'lead_gap'"),
    ({"lead_gap": (5.0, 1.0)}, r"parameter 'lead_gap' of 'lveb' must be a range \(lo, hi\) with lo <= hi"),
    ({"gui": True}, r"gui=True needs backend='traci'"),
    ({"decision_interval": 0}, r"decision_interval must be an integer >= 1"),
    ({"horizon": -3}, r"horizon must be a whole number of env steps >= 1 .*horizon=-3"),
]


@pytest.mark.parametrize("face", ["torchrl", "pettingzoo"])
@pytest.mark.parametrize(("kwargs", "match"), _BAD_ENV_ARGS, ids=[next(iter(k)) + "=" + repr(next(iter(k.values())))
                                                                  for k, _ in _BAD_ENV_ARGS])
def test_bad_env_arguments_of_both_faces(face, kwargs, match):
    from drs_torchrl.envs import MASCSEnv, MASCSParallelEnv

    kwargs = dict(kwargs)
    scenario, n_av = kwargs.pop("scenario", "lveb"), kwargs.pop("n_av", 2)
    with pytest.raises(ValueError, match=match):
        (MASCSEnv if face == "torchrl" else MASCSParallelEnv)(scenario, n_av=n_av, **kwargs)


@pytest.mark.parametrize("seed", [-1, 1.5, "0"])
def test_bad_seed_of_the_torchrl_face_is_refused_when_built(seed):
    from drs_torchrl.envs import MASCSEnv

    with pytest.raises(ValueError, match=rf"seed must be a non-negative integer or None, got seed={seed!r}"):
        MASCSEnv("lveb", n_av=2, seed=seed)  # before: accepted, and the first reset failed


@pytest.mark.parametrize("what", ["reward", "safety_reward", "done", "terminated"])
def test_dual_ppo_gae_without_a_reward_or_done_key_names_it(what):
    from drs_torchrl.objectives import DualPPOLoss

    from drs_torchrl.training import build_policy

    T, A, N = 4, 2, 3
    cfg = {"env": {"n_av": A}, "model": {"gcn_hidden": [8], "mlp_hidden": [8]}}
    actor, modules = build_policy("drs_ppo", cfg)
    loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"), gamma=0.9, lmbda=0.95)
    loss.make_value_estimator(gamma=0.9, lmbda=0.95)

    def obs():
        return {"nodes": torch.randn(T, A, N, 22), "adjacency": torch.ones(T, A, N, N),
                "node_mask": torch.ones(T, A, N, dtype=torch.bool), "kinematics": torch.randn(T, A, N, KIN_FEATURES)}

    zeros = lambda *s: torch.zeros(*s, dtype=torch.bool)  # noqa: E731
    nxt = {"agents": {"observation": obs(), "reward": torch.randn(T, A, 1), "safety_reward": torch.randn(T, A, 1),
                      "done": zeros(T, A, 1), "terminated": zeros(T, A, 1)}}
    td = TensorDict({"agents": {"observation": obs()}, "next": nxt}, [T])
    del td["next", "agents", what]
    with pytest.raises(KeyError, match=rf"the rollout has no {what} under \('next', \*\('agents', '{what}'\)\)"):
        loss.estimate_advantages(td)


def test_integer_valued_float_actions_work(env):
    env.reset()
    legal = np.flatnonzero(env.sim._mask[0]) if hasattr(env.sim, "_mask") else [0]
    a = float(legal[0])
    env.sim.step(np.array([a, float(np.flatnonzero(env.sim._mask[1])[0])]))
    assert env.sim.t == 1


def test_horizon_fraction_is_refused():
    from drs_torchrl.envs.torchrl_env import MASCSEnv

    with pytest.raises(ValueError, match=r"horizon must be a whole number of env steps >= 1.*horizon=1.5"):
        MASCSEnv("lveb", n_av=2, horizon=1.5)


@pytest.mark.parametrize("horizon", [1.5, 0, True, float("nan")])
def test_core_horizon_is_checked_too(horizon):
    from drs_torchrl.envs.core import MASCSSimulation

    with pytest.raises(ValueError, match=r"horizon must be a whole number of env steps >= 1"):
        MASCSSimulation("lveb", n_av=2, horizon=horizon)  # before: 1.5 became 1, True became 1
    assert MASCSSimulation("lveb", n_av=2, horizon=40.0).horizon == 40


def test_reset_after_close_is_refused():
    from drs_torchrl.envs import make_env
    from drs_torchrl.envs.pettingzoo_env import MASCSParallelEnv

    e = make_env("lveb", n_av=2, seed=0, horizon=5)
    e.close()
    with pytest.raises(RuntimeError, match=r"reset\(\) after close\(\).*build a new env"):
        e.reset()
    pz = MASCSParallelEnv("lveb", n_av=2, horizon=5)
    pz.reset(seed=0)
    with pytest.raises(ValueError, match="action 0.5 of av_0 is not an integer"):
        pz.step({"av_0": 0.5, "av_1": 0})
    pz.close()
    with pytest.raises(RuntimeError, match=r"reset\(\) after close\(\)"):
        pz.reset()
    from drs_torchrl.envs.core import MASCSSimulation  # the core itself, called directly (issue 18)

    sim = MASCSSimulation("lveb", n_av=2, horizon=5)
    sim.reset(seed=0)
    sim.close()
    with pytest.raises(RuntimeError, match=r"reset\(\) after close\(\): .*build a new one \(MASCSSimulation"):
        sim.reset(seed=0)  # before: it quietly restarted SUMO
    assert not sim.backend.live


# ---------------------------------------------------------------------------------------------- dropped envs free SUMO
def _built_and_reset(face):
    """Builds and resets an env of ``face`` without closing it; returns a weak reference to its SUMO backend."""
    import weakref

    from drs_torchrl.envs import make_env
    from drs_torchrl.envs.pettingzoo_env import MASCSParallelEnv

    if face == "pettingzoo":
        env = MASCSParallelEnv("lveb", n_av=2, horizon=5)
        env.reset(seed=0)
    else:
        env = make_env("lveb", n_av=2, seed=0, horizon=5)
        env.reset()
    return weakref.ref(env.sim.backend)


@pytest.mark.parametrize("face", ["pettingzoo", "torchrl"])
def test_a_dropped_env_frees_libsumo_by_reference_count(face):
    import gc

    from drs_torchrl.envs.backends import LibsumoBusyError
    from drs_torchrl.envs.pettingzoo_env import MASCSParallelEnv

    gc.disable()  # the cyclic collector must not be what frees it
    try:
        backend = _built_and_reset(face)
        assert backend() is None  # freed (and closed) when the last reference went
        nxt = MASCSParallelEnv("lveb", n_av=2, horizon=5)
        nxt.reset(seed=1)  # raised LibsumoBusyError before issue 18
        # the test can fail: a live env still blocks a second one, naming the ways out
        with pytest.raises(LibsumoBusyError, match="one simulation per process"):
            MASCSParallelEnv("lveb", n_av=2, horizon=5).reset(seed=2)
        nxt.close()
    finally:
        gc.enable()


def test_a_dropped_transformed_env_frees_libsumo():
    """A TorchRL TransformedEnv around ours sits in TorchRL's own reference cycles: libsumo collects it before it
    calls the process busy."""
    from drs_torchrl.envs import make_env
    from drs_torchrl.training import make_env_factory

    def drop():
        env = make_env_factory({"env": {"scenario": "lveb", "n_av": 2, "horizon": 5}}, "drs_ppo")()
        env.reset()

    drop()
    env = make_env("lveb", n_av=2, seed=0, horizon=5)
    assert env.reset()["agents", "mask"].all()
    env.close()


def test_a_failed_reset_does_not_keep_libsumo():
    from drs_torchrl.envs.core import MASCSSimulation

    sim = MASCSSimulation("lveb", n_av=2, horizon=5)

    def broken_hook(api, variant):
        raise RuntimeError("scenario hook failed")

    sim.scenario.populate = broken_hook  # a scenario hook that raises after SUMO started
    with pytest.raises(RuntimeError, match="scenario hook failed"):
        sim.reset(seed=0)
    assert not sim.backend.live  # closed on the way out, though `sim` is still referenced
    other = MASCSSimulation("lveb", n_av=2, horizon=5)
    other.reset(seed=0)  # the next env starts (LibsumoBusyError before)
    other.close()
    del sim.scenario.populate
    assert sim.reset(seed=0)["action_mask"].any()  # and the failed one can reset again
    sim.close()


# ---------------------------------------------------------------------------------------------- Run leaves no traces
def _tiny_run_cfg(total_frames=20):
    return {"algorithm": "cppo", "seed": 0, "env": {"n_av": 2, "horizon": 10}, "progress": False,
            "collector": {"frames_per_batch": 10, "total_frames": total_frames, "num_workers": 1,
                          "reset_at_each_iter": True},
            "logger": {"backend": "none"}, "checkpoint": {"interval": 0}, "eval": {"episodes": 0}}


def _start_tiny_run(tmp_path, total_frames=20, num_workers=1, **collector):
    from drs_torchrl.training import Run, make_env_factory

    cfg = _tiny_run_cfg(total_frames)
    cfg["collector"].update(num_workers=num_workers, **collector)
    run = Run.start(cfg, recipe="ppo", run_dir=tmp_path)
    actor, modules = run.algorithm.build_policy(cfg)
    run.make_collector(make_env_factory(cfg, "cppo"), actor, {"model.critic": modules["critic"]})
    return run, actor


@pytest.fixture
def process_state():
    """The signal handlers and torch's thread count before the test (set to values Run.start does not use)."""
    def mine(signum, frame):  # a handler of the caller's, which Run must give back
        raise AssertionError("not called")

    before = {sig: signal.signal(sig, mine) for sig in (signal.SIGINT, signal.SIGTERM)}
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # Run.start sets cfg.torch_threads (1)
    yield mine
    for sig, prev in before.items():
        signal.signal(sig, prev)
    torch.set_num_threads(threads)


def test_finish_restores_signal_handlers_and_threads(tmp_path, process_state):
    run, actor = _start_tiny_run(tmp_path)
    assert signal.getsignal(signal.SIGINT) is not process_state and torch.get_num_threads() == 1
    for _ in run.batches():
        run.end_iteration({})  # the log needs no particular key
    run.finish(actor)
    assert signal.getsignal(signal.SIGINT) is process_state and signal.getsignal(signal.SIGTERM) is process_state
    assert torch.get_num_threads() == 2


def test_an_error_in_the_loop_restores_signal_handlers_and_threads(tmp_path, process_state):
    from drs_torchrl.training import Run

    with pytest.raises(ZeroDivisionError):
        with Run.start(_tiny_run_cfg(), recipe="ppo", run_dir=tmp_path):
            assert signal.getsignal(signal.SIGTERM) is not process_state
            1 / 0
    assert signal.getsignal(signal.SIGINT) is process_state and signal.getsignal(signal.SIGTERM) is process_state
    assert torch.get_num_threads() == 2


def test_a_failed_start_restores_threads_and_handlers(tmp_path, process_state):
    from drs_torchrl.training import Run

    cfg = {**_tiny_run_cfg(), "resume": str(tmp_path / "missing.pt")}
    with pytest.raises(FileNotFoundError, match="missing.pt' does not exist"):
        Run.start(cfg, recipe="ppo", run_dir=tmp_path)
    assert torch.get_num_threads() == 2 and signal.getsignal(signal.SIGINT) is process_state


def test_sigterm_in_process_raises_training_interrupted_not_system_exit(tmp_path, process_state):
    from drs_torchrl.training import TrainingInterrupted

    run, _ = _start_tiny_run(tmp_path, total_frames=40)
    with pytest.raises(TrainingInterrupted) as info:
        for it, _batch in run.batches():
            if it == 1:
                os.kill(os.getpid(), signal.SIGTERM)  # caught by Run's handler: stop after this iteration
            run.end_iteration({})
    stop = info.value
    assert stop.exit_code == 128 + signal.SIGTERM and stop.signum == signal.SIGTERM
    assert stop.checkpoint == tmp_path / "checkpoints" / "ckpt_000002.pt" and stop.checkpoint.is_file()
    assert f"resume={stop.checkpoint}" in stop.resume and "resume with:" in str(stop)
    assert torch.load(stop.checkpoint, weights_only=True)["iteration"] == 2
    assert signal.getsignal(signal.SIGTERM) is process_state and torch.get_num_threads() == 2


def test_a_killed_collection_worker_stops_the_run_with_its_name_and_a_checkpoint(tmp_path, process_state):
    """A worker killed from outside (SIGKILL, as the out-of-memory killer does) between two batches: the run writes
    the checkpoint of its completed iterations and raises CollectorWorkerDied naming the worker, how it ended and
    the resume command; before, TorchRL's "At least one process failed: worker 1 (exit code -9)" and no checkpoint
    (checkpoint.interval=0 here)."""
    from drs_torchrl.training import CollectorWorkerDied

    run, _ = _start_tiny_run(tmp_path, total_frames=60, num_workers=2)
    with pytest.raises(CollectorWorkerDied) as info:
        for it, _batch in run.batches():
            run.end_iteration({})
            if it == 1:
                victim = run.collector.procs[1]
                os.kill(victim.pid, signal.SIGKILL)
                victim.join(30)
    died = info.value
    assert died.workers[0] == (1, -signal.SIGKILL) and died.exit_code == 1
    msg = str(died)
    assert "collection worker 1 of 2 was killed by SIGKILL (exit code -9" in msg and "out-of-memory" in msg
    assert "during iteration 3; the 2 completed iterations are kept" in msg
    assert died.checkpoint == tmp_path / "checkpoints" / "ckpt_000002.pt" and died.checkpoint.is_file()
    assert f"resume={died.checkpoint}" in died.resume and "resume with:" in msg
    head = torch.load(died.checkpoint, weights_only=True)
    assert head["iteration"] == 2 and head["frames"] == 20
    assert "At least one process failed: worker 1" in str(died.__cause__)  # TorchRL's error is kept as the cause
    assert signal.getsignal(signal.SIGINT) is process_state and torch.get_num_threads() == 2  # the run is closed


@pytest.mark.parametrize("when", ["batch", "seed", "weights"])
def test_a_stopped_collection_worker_stops_the_run_with_its_name_and_a_checkpoint(tmp_path, process_state, when):
    """A worker that stops answering (SIGSTOP here; a deadlock in SUMO alike) while the main process waits for its
    batch, its reply to the per-iteration seed, or its acknowledgement of the new policy weights (which the recipes
    send after every update): within collector.worker_timeout_s the run writes the checkpoint of its completed
    iterations, kills the worker and raises CollectorWorkerHung naming it, its pid and its state. Before: TorchRL
    waited forever (no timeout on the reply or the acknowledgement; "Failed to gather all collector output" only
    after MAX_IDLE_COUNT seconds, 2**63 by default, naming no worker)."""
    from drs_torchrl.training import CollectorWorkerHung

    run, _ = _start_tiny_run(tmp_path, total_frames=60, num_workers=2, worker_timeout_s=3)
    victim = run.collector.procs[1]
    stop = lambda: os.kill(victim.pid, signal.SIGSTOP)  # noqa: E731
    waited = None
    with pytest.raises(CollectorWorkerHung) as info:
        for it, _batch in run.batches():
            run.end_iteration({})
            if it == 1 and when == "seed":
                stop()  # the next batch's seed gets no reply
            elif it == 1 and when == "weights":
                stop()
                t0 = time.monotonic()
                run.collector.update_policy_weights_()  # TorchRL's waits for the acknowledgement forever
                waited = time.monotonic() - t0
            elif it == 1 and when == "batch":
                seed = run.collector.set_seed  # the next batch is asked for right after its seed: stop in between

                def set_seed_then_stop(*args, **kwargs):
                    out = seed(*args, **kwargs)
                    stop()
                    return out
                run.collector.set_seed = set_seed_then_stop
    hung = info.value
    what = {"batch": "deliver its batch", "seed": "reply to a command (seed, reset)",
            "weights": "acknowledge the new policy weights"}[when]
    msg = str(hung)
    assert hung.workers == [(1, victim.pid)] and hung.exit_code == 1 and hung.timeout_s == 3.0
    assert (f"collection worker 1 of 2 (pid {victim.pid}) did not {what} within collector.worker_timeout_s=3 s: its "
            "process is stopped (SIGSTOP" in msg), msg
    assert "during iteration 3; it was killed and the 2 completed iterations are kept" in msg
    assert waited is None or 3 <= waited < 10  # the acknowledgement is waited for the timeout, then the next call says
    assert hung.checkpoint == tmp_path / "checkpoints" / "ckpt_000002.pt" and hung.checkpoint.is_file()
    assert f"resume={hung.checkpoint}" in hung.resume and "resume with:" in msg
    head = torch.load(hung.checkpoint, weights_only=True)
    assert head["iteration"] == 2 and head["frames"] == 20
    assert victim.exitcode == -signal.SIGKILL  # killed: a stopped process would never end on the collector's close
    assert signal.getsignal(signal.SIGINT) is process_state and torch.get_num_threads() == 2  # the run is closed


def test_worker_timeout_is_checked():
    from drs_torchrl.training import make_collector

    for bad in (0, -1.0, float("nan"), float("inf"), "30", True):
        with pytest.raises(ValueError, match=r"collector.worker_timeout_s=.* is invalid: .*> 0.*or null"):
            make_collector(None, None, frames_per_batch=10, total_frames=10, num_workers=2, worker_timeout_s=bad)
    cfg = _tiny_run_cfg()
    cfg["collector"]["worker_timeout_s"] = 0
    with pytest.raises(ValueError, match=r"collector.worker_timeout_s=0 is invalid: .*e.g. 300, or null"):
        validate_run_config(cfg)
    cfg["collector"]["worker_timeout_s"] = None  # wait forever
    validate_run_config(cfg)


_RO_START = """
import sys
from drs_torchrl.training import Run
cfg = {"algorithm": "cppo", "seed": 0, "env": {"n_av": 2, "horizon": 10}, "progress": False,
       "collector": {"frames_per_batch": 10, "total_frames": 20, "num_workers": 1},
       "logger": {"backend": "none"}, "checkpoint": {"interval": 0}, "eval": {"episodes": 0}}
try:
    Run.start(cfg, recipe="ppo", run_dir=sys.argv[1])
except OSError as err:
    print(type(err).__name__, err.errno, err)
    sys.exit(3)
"""


@pytest.mark.parametrize("sub", ["", "run"], ids=["existing", "new"])
def test_a_read_only_run_folder_is_named_before_anything_runs(tmp_path, sub):
    """A read-only output folder (a real read-only mount: as root, a bind mount remounted read-only in a private
    mount namespace; otherwise chmod 0555) gets an OSError naming the folder, the reason and the fix from
    Run.start, before an env or a network is built. Before: an existing read-only folder passed Run.start and the
    first write after the first trained iteration failed; a new one gave "[Errno 30] Read-only file system: '<dir>'"
    alone."""
    ro = tmp_path / "ro"
    ro.mkdir()
    target = str(ro / sub) if sub else str(ro)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])}
    if os.geteuid() == 0:  # root writes through chmod: make the file system itself read-only
        cmd = ["unshare", "-m", "sh", "-c", 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$1" -c "$2" "$3"',
               str(ro), sys.executable, _RO_START, target]
    else:
        ro.chmod(0o555)
        cmd = [sys.executable, "-c", _RO_START, target]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    if proc.returncode != 3 and ("unshare:" in proc.stderr or "mount:" in proc.stderr):
        pytest.skip(f"no private read-only mount here: {proc.stderr.strip()[:200]}")
    assert proc.returncode == 3, proc.stdout + proc.stderr[-2000:]
    reason = "Read-only file system" if os.geteuid() == 0 else "Permission denied"
    assert f"the run folder '{target}' cannot be written" in proc.stdout and reason in proc.stdout
    assert "Pass a writable folder: hydra.run.dir=<folder>" in proc.stdout


# ---------------------------------------------------------------------------------------------- recipes (subprocess)
TINY = ["env.horizon=40", "collector.frames_per_batch=80", "collector.num_worlds=1", "eval.episodes=0", "progress=false",
        "logger.backend=none", "optim.epochs=1", "optim.minibatch_size=40", "checkpoint.interval=100",
        "optim.lr_schedule=constant"]  # the resumes below extend the budget, which re-times a linear schedule


def _recipe(run_dir, *overrides, **kw):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "PYTHONWARNINGS": "ignore",
           # this checkout's package, not whichever one is installed
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])}
    if not any(o.startswith("collector.num_workers=") for o in overrides):
        overrides = ("collector.num_workers=1", *overrides)  # in process unless the test asks for workers
    cmd = [sys.executable, str(ROOT / "recipes" / "drs_ppo.py"), f"hydra.run.dir={run_dir}", *TINY, *overrides]
    return subprocess.Popen(cmd, cwd=run_dir.parent, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def _rows(run_dir):
    p = run_dir / "history.jsonl"
    return [json.loads(r) for r in p.read_text().splitlines()] if p.exists() else []


def _collection_workers(pid):
    """The process ids of the collection workers of the recipe process ``pid`` (its children started by
    multiprocessing's spawn, not its resource tracker), in start order."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmd = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmd:
            pids.append(int(stat.parent.name))
    return sorted(pids)


def _last_iteration(run_dir):
    return max((int(r["iteration"]) for r in _rows(run_dir) if "iteration" in r), default=0)


def _model_state(path):
    ckpt = torch.load(path, weights_only=True)
    return {f"{name}.{k}": v for name, sd in ckpt["state"].items() if name.startswith("model.") for k, v in sd.items()}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT-to-the-group", "SIGTERM"])
def test_signal_checkpoints_and_resume_is_checked(tmp_path, sig):
    """A real recipe with 2 collection workers. SIGINT goes to the whole process group, as Ctrl-C in a terminal does
    (the workers start with SIGINT blocked, so the main process alone finishes the iteration; before, the workers
    ended at once and the run died with an EOFError from TorchRL's pipe, without a checkpoint); SIGTERM to the main process
    alone, as ``kill`` does. The SIGINT run is then refused with another n_av and with a finished budget, and
    resumed: the resumed run ends with parameters bit-identical to an uninterrupted run of the same length."""
    run_dir = tmp_path / "run"
    workers = "collector.num_workers=2"
    proc = _recipe(run_dir, "collector.total_frames=8000", workers, start_new_session=True)
    deadline = time.time() + 240
    while not _rows(run_dir) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    expected = None
    if sig == signal.SIGINT:
        # The workers are stopped (SIGSTOP) right after an iteration's row is written, so in the middle of the next
        # batch, which the main process then waits for (the rows stay put; an iteration whose batch had come and
        # been acknowledged just before the stop would still be written: the wait below lets it). The iteration in
        # progress can only be finished if the workers outlive the SIGINT: blocked in them, it is, and the run stops
        # with its checkpoint; not blocked, they end on the SIGINT once continued and the run stops with the
        # checkpoint of the iteration before. The expectation is fixed here, before the signal, not read back.
        pids = _collection_workers(proc.pid)
        assert len(pids) == 2, pids
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        seen, still = _last_iteration(run_dir), time.time()
        while time.time() - still < 2:
            time.sleep(0.1)
            if _last_iteration(run_dir) != seen:
                seen, still = _last_iteration(run_dir), time.time()
        expected = seen + 1
        os.killpg(proc.pid, sig)  # the main process handles it now; the stopped workers hold it pending
        for pid in pids:
            os.kill(pid, signal.SIGCONT)
    else:
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err[-3000:]  # 130 for SIGINT, 143 for SIGTERM: the recipe's exit
    assert f"{sig.name} received" in err and f"stopped by {sig.name}" in out and "resume with:" in out
    assert "Traceback" not in err  # TrainingInterrupted is handled by the recipe, not printed as a crash
    done = _last_iteration(run_dir)
    if expected is not None:
        assert done == expected, (f"the run stopped at iteration {done}, not at the iteration in progress when SIGINT "
                                  f"reached the process group ({expected}): the workers ended on it and that "
                                  f"iteration was lost.\n{out[-1500:]}")
    ckpt = run_dir / "checkpoints" / f"ckpt_{done:06d}.pt"
    assert ckpt.is_file() and f"resume={ckpt}" in out
    state = torch.load(ckpt, weights_only=True)
    assert state["iteration"] == done
    if sig == signal.SIGTERM:  # the checks below are about resume, not the signal: once is enough
        return

    # an incompatible config is refused, naming the key
    bad = _recipe(tmp_path / "bad", "collector.total_frames=8000", workers, "env.n_av=3", f"resume={ckpt}")
    _, err = bad.communicate(timeout=120)
    assert bad.returncode != 0 and "env.n_av: checkpoint 2, now 3" in err
    # a budget the checkpoint already reached: "already finished"
    fin = _recipe(tmp_path / "fin", f"collector.total_frames={80 * done}", workers, f"resume={ckpt}")
    _, err = fin.communicate(timeout=120)
    assert fin.returncode != 0 and "already finished" in err
    # the real resume (one more iteration) into a new folder: one continuous history, and exactly the parameters of
    # an uninterrupted 2-worker run of done + 1 iterations (the workers are reseeded from (seed, iteration) at every
    # batch, so their RNG needs no checkpoint)
    budget = f"collector.total_frames={80 * (done + 1)}"
    new, full = tmp_path / "resumed", tmp_path / "full"
    ok = _recipe(new, budget, workers, f"resume={ckpt}")
    ref = _recipe(full, budget, workers)
    for p in (ok, ref):
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err[-3000:]
    assert [r["iteration"] for r in _rows(new) if "iteration" in r] == list(range(1, done + 2))
    a, b = _model_state(full / "checkpoints" / "last.pt"), _model_state(new / "checkpoints" / "last.pt")
    assert a.keys() == b.keys() and len(a) > 10
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    assert any(not torch.equal(a[k], v) for k, v in _model_state(ckpt).items())  # the last iteration trained


def test_a_stopped_worker_stops_a_recipe_named_and_resume_continues(tmp_path):
    """A real recipe with 2 collection workers, one stopped (SIGSTOP) after the first iteration: the recipe exits
    with status 1 within collector.worker_timeout_s (plus the shut-down) and prints CollectorWorkerHung naming the
    worker's pid and that it is stopped, with the checkpoint of the last completed iteration and the resume command;
    the stopped worker is killed, not left behind; the resume trains on from that checkpoint."""
    from drs_torchrl.training.collector import describe_process

    run_dir = tmp_path / "run"
    workers = ("collector.num_workers=2", "collector.worker_timeout_s=10")
    proc = _recipe(run_dir, "collector.total_frames=8000", *workers)
    deadline = time.time() + 240
    while not _rows(run_dir) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    pids = _collection_workers(proc.pid)
    assert len(pids) == 2, pids
    victim = pids[1]
    os.kill(victim, signal.SIGSTOP)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=180)
    took = time.monotonic() - t0
    assert proc.returncode == 1, err[-3000:]
    assert "Traceback" not in err  # TrainingStopped is handled by the recipe
    pattern = (rf"collection worker [01] of 2 \(pid {victim}\) did not (deliver its batch|reply to a command "
               r"\(seed, reset\)|acknowledge the new policy weights) within collector.worker_timeout_s=10 s: its "
               r"process is stopped \(SIGSTOP, a debugger or job control\) during iteration \d+; it was killed")
    assert re.search(pattern, out), out[-3000:]
    assert 10 <= took < 10 + 60, took  # the timeout, then the checkpoint, the kill and the shut-down
    assert describe_process(victim) in ("", "its process has ended (a zombie)")  # not left stopped
    done = _last_iteration(run_dir)
    ckpt = run_dir / "checkpoints" / f"ckpt_{done:06d}.pt"
    assert done >= 1 and ckpt.is_file() and f"resume={ckpt}" in out and "resume with:" in out
    assert torch.load(ckpt, weights_only=True)["iteration"] == done
    new = tmp_path / "resumed"
    ok = _recipe(new, f"collector.total_frames={80 * (done + 1)}", *workers, f"resume={ckpt}")
    _, err = ok.communicate(timeout=240)
    assert ok.returncode == 0, err[-3000:]
    assert [r["iteration"] for r in _rows(new) if "iteration" in r] == list(range(1, done + 2))
