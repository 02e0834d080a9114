"""RiskPrioritizedSampler and RiskRolloutMinibatcher: distributions, IS weights, floor, epochs, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.scheduler import LinearScheduler

from drs_torchrl.contract import Keys
from drs_torchrl.data import RiskPrioritizedSampler, RiskRolloutMinibatcher, make_risk_replay_buffer


def _batch(n: int, n_agents: int = 3, seed: int = 0, dead_frac: float = 0.3) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    risk = torch.rand(n, n_agents, 1, generator=g) * 0.9 + 0.1
    mask = torch.rand(n, n_agents, generator=g) > dead_frac
    return TensorDict(
        {"agents": {"risk": risk, "mask": mask, "obs": torch.randn(n, n_agents, 4, generator=g)}}, [n]
    )


def _expected_reduced(td: TensorDict, reduction: str, floor: float) -> torch.Tensor:
    risk = td.get(Keys.risk)[..., 0].double()
    mask = td.get(Keys.mask)
    if reduction == "max":
        out = risk.masked_fill(~mask, -np.inf).amax(1)
        out[~mask.any(1)] = 0.0
    else:
        total = (risk * mask).sum(1)
        out = total if reduction == "sum" else total / mask.sum(1).clamp_min(1)
    return out.clamp_min(floor)


@pytest.mark.parametrize("kappa", [1.0, 0.5, 2.0])
def test_sampling_frequencies_match_risk_power(kappa):
    n = 40
    td = _batch(n, seed=1)
    rb = make_risk_replay_buffer(n, kappa=kappa, generator=torch.Generator().manual_seed(123))
    rb.extend(td)
    idx, _ = rb.sampler.sample(rb.storage, 100_000)
    counts = torch.bincount(idx, minlength=n).numpy()
    p = _expected_reduced(td, "max", rb.sampler.floor).numpy() ** kappa
    expected = p / p.sum() * counts.sum()
    assert stats.chisquare(counts, expected).pvalue > 1e-3
    # and the test can fail: a wrong exponent is rejected
    wrong = p ** 2 / (p ** 2).sum() * counts.sum()
    assert stats.chisquare(counts, wrong).pvalue < 1e-3


def test_kappa_zero_is_uniform():
    n = 30
    rb = make_risk_replay_buffer(n, kappa=0.0, generator=torch.Generator().manual_seed(0))
    rb.extend(_batch(n))
    idx, info = rb.sampler.sample(rb.storage, 60_000)
    counts = torch.bincount(idx, minlength=n).numpy()
    assert stats.chisquare(counts).pvalue > 1e-3
    torch.testing.assert_close(info["priority_weight"], torch.ones(60_000))


@pytest.mark.parametrize("reduction", ["max", "mean", "sum"])
def test_priorities_at_extend_equal_reduced_risk(reduction):
    n = 64
    td = _batch(n, seed=2, dead_frac=0.5)
    td.get(Keys.mask)[:3] = False  # items with no alive agent get the floor
    rb = make_risk_replay_buffer(128, agent_reduction=reduction, kappa=1.0)
    index = rb.extend(td)
    got = rb.sampler.priorities(index).double()
    torch.testing.assert_close(got, _expected_reduced(td, reduction, 1e-3), rtol=1e-6, atol=1e-7)
    assert torch.all(got[:3] == torch.tensor(1e-3, dtype=torch.float32).double())
    # finished agents are excluded: a huge risk on a dead agent changes nothing
    td2 = td.clone()
    td2.get(Keys.risk)[~td2.get(Keys.mask)] = 50.0
    index2 = rb.extend(td2)
    torch.testing.assert_close(rb.sampler.priorities(index2), rb.sampler.priorities(index))


def test_scalar_risk_and_mask_key_none():
    rb = make_risk_replay_buffer(10, mask_key=None)
    td = TensorDict({"agents": {"risk": torch.tensor([[0.2, 0.7], [0.4, 0.1]]).unsqueeze(-1)}}, [2])
    rb.extend(td)
    torch.testing.assert_close(rb.sampler.priorities([0, 1]), torch.tensor([0.7, 0.4]))
    rb2 = make_risk_replay_buffer(10, risk_key="risk", mask_key=None)
    rb2.extend(TensorDict({"risk": torch.tensor([0.3, 0.0])}, [2]))
    torch.testing.assert_close(rb2.sampler.priorities([0, 1]), torch.tensor([0.3, 1e-3]))


def test_is_weights_equal_formula():
    n = 50
    beta = 0.6
    td = _batch(n, seed=3)
    rb = make_risk_replay_buffer(n, kappa=1.0, beta=beta, batch_size=512, generator=torch.Generator().manual_seed(1))
    rb.extend(td)
    sample = rb.sample()
    p = _expected_reduced(td, "max", 1e-3)
    prob = p / p.sum()
    w_all = (n * prob) ** (-beta)
    expected = w_all[sample["index"]] / w_all.max()
    torch.testing.assert_close(sample["priority_weight"].double(), expected, rtol=1e-5, atol=1e-6)
    assert sample["priority_weight"].max() <= 1.0 + 1e-6


def test_beta_is_schedulable_with_torchrl_scheduler():
    n = 20
    rb = make_risk_replay_buffer(n, beta=0.4, batch_size=64, generator=torch.Generator().manual_seed(0))
    rb.extend(_batch(n, seed=4))
    sched = LinearScheduler(rb, param_name="beta", final_value=1.0, num_steps=3)
    betas = []
    for _ in range(4):
        betas.append(rb.sampler.beta)
        sched.step()
    np.testing.assert_allclose(betas, [0.4, 0.6, 0.8, 1.0], atol=1e-6)
    s = rb.sample()
    p = rb.sampler.priorities(torch.arange(n))
    expected = (p[s["index"]] / p.min()) ** (-1.0)
    torch.testing.assert_close(s["priority_weight"], expected, rtol=1e-5, atol=1e-6)


def test_floor_keeps_zero_risk_items_reachable():
    n = 10
    risk = torch.zeros(n, 2, 1)
    risk[0] = 1.0
    td = TensorDict({"agents": {"risk": risk, "mask": torch.ones(n, 2, dtype=torch.bool)}}, [n])
    rb = make_risk_replay_buffer(n, floor=0.05, generator=torch.Generator().manual_seed(5))
    rb.extend(td)
    pr = rb.sampler.priorities(torch.arange(n))
    assert torch.all(pr[1:] == torch.tensor(0.05))
    idx, _ = rb.sampler.sample(rb.storage, 100_000)
    counts = torch.bincount(idx, minlength=n).numpy()
    assert (counts > 0).all()
    p = pr.double().numpy()
    assert stats.chisquare(counts, p / p.sum() * counts.sum()).pvalue > 1e-3


def test_without_replacement_covers_every_item_once_per_epoch():
    n, bs = 103, 16
    td = _batch(n, seed=6)
    rb = make_risk_replay_buffer(
        n, batch_size=bs, without_replacement=True, generator=torch.Generator().manual_seed(7)
    )
    rb.extend(td)
    first_positions = torch.zeros(n)
    epochs = 200
    for _ in range(epochs):
        batches = [b for b in rb]
        assert len(batches) == -(-n // bs)
        idx = torch.cat([b["index"] for b in batches])
        assert sorted(idx.tolist()) == list(range(n))
        assert all(torch.all(b["priority_weight"] == 1) for b in batches)
        first_positions[idx] += torch.arange(n, dtype=torch.float) / epochs
    # weighted: the riskiest decile comes earlier on average than the least risky decile
    p = rb.sampler.priorities(torch.arange(n))
    order = torch.argsort(p)
    assert first_positions[order[-10:]].mean() < first_positions[order[:10]].mean() - 10


def test_without_replacement_drop_last():
    n, bs = 50, 16
    rb = make_risk_replay_buffer(n, batch_size=bs, without_replacement=True)
    rb.sampler.drop_last = True
    rb.extend(_batch(n))
    sizes = [b.batch_size[0] for b in rb]
    assert sizes == [16, 16, 16]


@pytest.mark.parametrize("without_replacement", [False, True])
def test_dumps_loads_reproduces_next_samples(tmp_path, without_replacement):
    n = 200

    def build():
        return make_risk_replay_buffer(
            n,
            batch_size=32,
            beta=0.7,
            kappa=0.8,
            without_replacement=without_replacement,
            generator=torch.Generator().manual_seed(11),
        )

    rb = build()
    rb.extend(_batch(150, seed=8))
    for _ in range(2):
        rb.sample()  # advance the generator (and, in permutation mode, the epoch)
    rb.dumps(tmp_path / "rb")
    rb_loaded = build()
    rb_loaded.loads(tmp_path / "rb")
    for _ in range(5):
        a, b = rb.sample(), rb_loaded.sample()
        assert torch.equal(a["index"], b["index"])
        torch.testing.assert_close(a["priority_weight"], b["priority_weight"])
    assert rb_loaded.sampler.kappa == pytest.approx(0.8)
    if not without_replacement:  # the permutation sampler has no beta (its weights are 1)
        assert rb_loaded.sampler.beta == pytest.approx(0.7)

    # state_dict round trip too
    rb_sd = build()
    rb_sd.load_state_dict(rb.state_dict())
    for _ in range(3):
        assert torch.equal(rb.sample()["index"], rb_sd.sample()["index"])


def test_global_seed_reproducibility_without_generator():
    def draw():
        rb = make_risk_replay_buffer(100, batch_size=64)
        rb.extend(_batch(100))
        torch.manual_seed(3)
        return rb.sample()["index"]

    assert torch.equal(draw(), draw())


def test_missing_risk_raises_at_sample():
    sampler = RiskPrioritizedSampler(10)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler, batch_size=2)  # priority_key wrong
    rb.extend(_batch(5))
    with pytest.raises(RuntimeError, match="without a risk priority"):
        rb.sample()


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="floor"):
        RiskPrioritizedSampler(10, floor=0.0)
    with pytest.raises(ValueError, match=r"agent_reduction must be one of .*agent_reduction='median'"):
        RiskPrioritizedSampler(10, agent_reduction="median")
    with pytest.raises(ValueError, match="kappa"):
        RiskPrioritizedSampler(10, kappa=-1.0)
    rb = make_risk_replay_buffer(10)
    td = _batch(4)
    td.get(Keys.risk)[1, 0] = float("nan")
    td.get(Keys.mask)[1, 0] = True
    with pytest.raises(RuntimeError) as err:
        rb.extend(td)
    assert "NaN" in str(err.value.__cause__)
    td = _batch(4)
    del td["agents", "mask"]
    with pytest.raises(RuntimeError) as err:
        make_risk_replay_buffer(10).extend(td)
    assert "mask_key" in str(err.value.__cause__)


def test_rollout_minibatcher_with_replacement():
    rollout = _batch(40, seed=9).reshape(4, 10)
    mb = RiskRolloutMinibatcher(8, beta=1.0, generator=torch.Generator().manual_seed(0))
    mb.set_rollout(rollout)
    batches = list(mb)
    assert len(batches) == len(mb) == 5
    assert all(b.batch_size == torch.Size([8]) for b in batches)
    p = mb.sampler.priorities(torch.arange(40))
    for b in batches:
        torch.testing.assert_close(b["priority_weight"], p.min() / p[b["index"]], rtol=1e-5, atol=1e-6)
    # a new rollout of the same size reuses the buffer with the new priorities
    rollout2 = _batch(40, seed=10).reshape(4, 10)
    buffer = mb.buffer
    mb.set_rollout(rollout2)
    assert mb.buffer is buffer and len(mb.buffer) == 40
    torch.testing.assert_close(
        mb.sampler.priorities(torch.arange(40)).double(), _expected_reduced(rollout2.reshape(-1), "max", 1e-3)
    )
    mb_fixed = RiskRolloutMinibatcher(8, num_minibatches=3)
    mb_fixed.set_rollout(rollout)
    assert len(list(mb_fixed)) == 3


def test_rollout_minibatcher_without_replacement_epochs():
    rollout = _batch(30, seed=12).reshape(3, 10)
    mb = RiskRolloutMinibatcher(7, without_replacement=True, generator=torch.Generator().manual_seed(0))
    mb.set_rollout(rollout)
    for _ in range(3):
        idx = torch.cat([b["index"] for b in mb])
        assert sorted(idx.tolist()) == list(range(30))
    first = list(mb)[0]
    torch.testing.assert_close(first.get(Keys.risk), rollout.reshape(-1)[first["index"]].get(Keys.risk))


def test_multi_dim_and_list_storages():
    from torchrl.data import ListStorage

    # [n_envs, T] batches into a 2-dim storage (TorchRL flattens the per-agent priority; we re-split it)
    sampler = RiskPrioritizedSampler(40)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(40, ndim=2), sampler=sampler, priority_key=Keys.risk, batch_size=8
    )
    rb.extend(_batch(40, seed=13).reshape(4, 10))
    stored = rb.storage._storage.reshape(-1)
    torch.testing.assert_close(
        sampler.priorities(torch.arange(40)).double(), _expected_reduced(stored, "max", 1e-3)
    )
    sample = rb.sample()
    assert sample["index"].shape == (8, 2) and sample["priority_weight"].shape == (8,)
    # a list storage: the mask is read item by item
    sampler = RiskPrioritizedSampler(10)
    rb = TensorDictReplayBuffer(storage=ListStorage(10), sampler=sampler, priority_key=Keys.risk, batch_size=4)
    td = _batch(6, seed=14)
    rb.extend(td)
    torch.testing.assert_close(sampler.priorities(torch.arange(6)).double(), _expected_reduced(td, "max", 1e-3))


@pytest.mark.parametrize("without_replacement", [False, True])
def test_floor_and_is_weights_are_the_papers(without_replacement):
    """The paper: risk(s) in [w_0, 1], p_i = risk_i / sum_j risk_j, IS weights (N p_i)^-beta / max_j (N p_j)^-beta.

    Measured on draws: with replacement, item frequencies follow p_i and each draw carries its IS weight; without
    replacement (one weighted permutation per epoch), the item drawn first in an epoch is i with probability p_i
    (Efraimidis-Spirakis) and the IS weights are 1 (every item is used once per epoch, so nothing to correct).
    """
    n, floor, beta = 12, 0.05, 0.6
    risk = torch.linspace(0.0, 1.0, n)  # two items under the floor w_0
    risk[3] = 0.0
    td = TensorDict({"agents": {"risk": torch.stack([risk, risk / 2], -1).unsqueeze(-1),  # max over agents = risk
                                "mask": torch.ones(n, 2, dtype=torch.bool)}}, [n])
    rb = make_risk_replay_buffer(n, batch_size=n if without_replacement else 4096, floor=floor, beta=beta,
                                 without_replacement=without_replacement, generator=torch.Generator().manual_seed(0))
    rb.extend(td)
    p = risk.double().clamp_min(floor)
    p = p / p.sum()  # the paper's p_i on floored risks
    torch.testing.assert_close(rb.sampler.priorities(torch.arange(n)).double() / rb.sampler.priorities(torch.arange(n)).double().sum(), p)
    if without_replacement:
        draws = 20_000
        first = torch.tensor([int(next(iter(rb))["index"][0]) for _ in range(draws)])
        weights = torch.cat([b["priority_weight"] for b in rb])
        torch.testing.assert_close(weights, torch.ones(n))
    else:
        draws = 5
        batches = [rb.sample() for _ in range(draws)]
        first = torch.cat([b["index"] for b in batches])
        w = (n * p) ** (-beta)
        for b in batches:
            torch.testing.assert_close(b["priority_weight"].double(), w[b["index"]] / w.max(), rtol=1e-5, atol=1e-6)
    counts = torch.bincount(first, minlength=n).numpy()
    assert counts[0] > 0 and counts[3] > 0  # items under the floor stay reachable, with probability w_0 / sum
    assert stats.chisquare(counts, p.numpy() * counts.sum()).pvalue > 1e-3
    wrong = risk.double().clamp_min(1e-3) / risk.double().clamp_min(1e-3).sum()  # a floor of 1e-3 is rejected
    assert stats.chisquare(counts, wrong.numpy() * counts.sum()).pvalue < 1e-3


# ---------------------------------------------------------------------------------------------- review (issue 18)
@pytest.mark.parametrize("without_replacement", [False, True], ids=["prioritized", "permutation"])
@pytest.mark.parametrize("agent_reduction", ["max", "mean", "sum"])
def test_extend_and_update_tensordict_priority_give_the_same_priorities(agent_reduction, without_replacement):
    """The issue's case: risk [0.1, 0.9] with AV 1 finished is 0.1 through extend; TorchRL's
    update_tensordict_priority reduced over both agents (0.9 for max) before the sampler saw the data."""
    n = 64
    td = _batch(n, seed=21)
    td.get(Keys.risk)[0] = torch.tensor([[0.1], [0.9], [0.5]])
    td.get(Keys.mask)[0] = torch.tensor([True, False, False])
    rb = make_risk_replay_buffer(n, agent_reduction=agent_reduction, batch_size=n,
                                 without_replacement=without_replacement)
    rb.extend(td)
    at_extend = rb.sampler.priorities(torch.arange(n)).clone()
    torch.testing.assert_close(at_extend.double(), _expected_reduced(td, agent_reduction, 1e-3), rtol=1e-6,
                               atol=1e-7)
    assert at_extend[0] == pytest.approx(0.1)
    rb.sampler.update_priority(torch.arange(n), torch.full((n,), 0.5))  # something else in between
    batch = rb.storage[torch.arange(n)]
    batch["index"] = torch.arange(n)
    rb.update_tensordict_priority(batch)
    torch.testing.assert_close(rb.sampler.priorities(torch.arange(n)), at_extend)
    # add() goes through the same path, one item at a time
    one = td[0].clone()
    one["index"] = torch.tensor(0)
    rb.sampler.update_priority(torch.tensor([0]), torch.tensor([0.5]))
    rb.update_tensordict_priority(one)
    assert rb.sampler.priorities([0])[0] == pytest.approx(0.1)


def test_a_plain_buffer_cannot_bypass_the_agent_mask():
    """A plain TensorDictReplayBuffer reduces over every agent with sampler.reduction: refused, naming the fix."""
    sampler = RiskPrioritizedSampler(10)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler, priority_key=Keys.risk, batch_size=2)
    td = TensorDict({"agents": {"risk": torch.tensor([[0.1, 0.9]]).unsqueeze(-1),
                                "mask": torch.tensor([[True, False]])}}, [1])
    rb.extend(td)  # extend hands the per-agent risk over: fine
    assert sampler.priorities([0])[0] == pytest.approx(0.1)
    with pytest.raises(RuntimeError, match="RiskReplayBuffer"):
        rb.update_tensordict_priority(rb.sample())
    assert sampler.priorities([0])[0] == pytest.approx(0.1)  # not 0.9


def test_agent_reduction_is_not_torchrls_reduction():
    from drs_torchrl.data import RiskPermutationSampler

    for build in (lambda **kw: RiskPrioritizedSampler(10, **kw), lambda **kw: RiskPermutationSampler(10, **kw),
                  lambda **kw: make_risk_replay_buffer(10, **kw), lambda **kw: RiskRolloutMinibatcher(8, **kw)):
        with pytest.raises(TypeError, match=r"reduction='sum'.*pass agent_reduction='sum'"):
            build(reduction="sum")
        with pytest.raises(ValueError, match=r"agent_reduction='median'"):
            build(agent_reduction="median")
    s = RiskPrioritizedSampler(10, agent_reduction="sum")
    assert s.agent_reduction == "sum" and "agent_reduction='sum'" in repr(s)


def test_permutation_sampler_has_no_beta():
    from drs_torchrl.data import RiskPermutationSampler

    with pytest.raises(TypeError, match=r"no beta \(got beta=0.5\).*IS weights are 1"):
        RiskPermutationSampler(10, beta=0.5)
    assert not hasattr(RiskPermutationSampler(10), "beta")
    assert "beta" not in RiskPermutationSampler(10).state_dict()


def test_old_sampler_state_with_reduction_key_loads():
    s = RiskPrioritizedSampler(10)
    state = s.state_dict()
    state["_risk"] = {"floor": 0.01, "reduction": "mean", "awaiting_risk": False}  # as written before issue 18
    s.load_state_dict(state)
    assert s.agent_reduction == "mean" and s.floor == 0.01


# TorchRL internals the samplers touch (no public API): each pinned, so a TorchRL change fails here, not silently.
def test_priorities_read_torchrls_sum_tree():
    rb = make_risk_replay_buffer(40, kappa=0.5, generator=torch.Generator().manual_seed(0))
    td = _batch(40, seed=3)
    rb.extend(td)
    tree = rb.sampler.state_dict()["_sum_tree"]
    got = rb.sampler.priorities(torch.arange(40))
    torch.testing.assert_close(got, torch.as_tensor([tree[i] for i in range(40)]))
    torch.testing.assert_close(got.double(), _expected_reduced(td, "max", 1e-3) ** 0.5, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("without_replacement", [False, True], ids=["prioritized", "permutation"])
def test_sampler_rng_is_the_buffers_generator(without_replacement):
    def draws(seed):
        g = torch.Generator().manual_seed(seed)
        rb = make_risk_replay_buffer(50, batch_size=10, generator=g, without_replacement=without_replacement)
        assert rb.sampler._rng is g  # ReplayBuffer.set_rng puts the buffer's generator there; the sampler reads it
        rb.extend(_batch(50, seed=4))
        torch.manual_seed(99)  # the global generator must not matter when the buffer has one
        first = rb.sample()["index"]
        torch.manual_seed(7)
        return torch.cat([first, rb.sample()["index"]])

    assert torch.equal(draws(4), draws(4)) and not torch.equal(draws(4), draws(5))


@pytest.mark.parametrize("without_replacement", [False, True], ids=["prioritized", "permutation"])
def test_empty_buffer_resets_the_risk_state(without_replacement):
    rb = make_risk_replay_buffer(20, batch_size=4, without_replacement=without_replacement)
    rb.extend(_batch(20, seed=5))
    assert bool((rb.sampler.priorities(torch.arange(20)) > 0).all())
    rb.empty()  # TorchRL calls the sampler's _empty hook
    assert bool((rb.sampler.priorities(torch.arange(20)) == 0).all()) and not rb.sampler._awaiting_risk
    with pytest.raises(RuntimeError, match="empty storage"):
        rb.sampler.sample(rb.storage, 4)
