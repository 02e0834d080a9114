"""The task reward ranks the ways through a hazard: on every variant, every crash-free policy (keep speed, constant
brakes -1..-5 to a standstill, the scripted look-ahead rule, SUMO's driver) earns more discounted task return from
the hazard onset than every crashing one (:mod:`drs_torchrl.evaluation.ranking`).

The suite plays 4 training-range validation variants per scenario on a 14 s horizon (every hazard is over by then);
``benchmarks/reward_ranking.py`` plays 50 full-length variants per scenario (docs/results.md). The paper's reward is
the negative control: it pays a gentle brake that ends in a soft crash more than a full stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from drs_torchrl.envs.scenarios import SCENARIOS
from drs_torchrl.evaluation.ranking import ConstantBrake, reward_ranking

SEEDS = range(900000, 900004)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_kit_reward_ranks_crash_free_above_crashing(scenario):
    rows = reward_ranking(scenario, SEEDS, horizon=140)
    margins = [m for r in rows for m in r.margins()]
    assert sum(r.onset is not None for r in rows) >= len(rows) // 2, "hazard events must fire in most variants"
    assert len(margins) >= 3, f"too few variants with both outcomes to rank ({len(margins)})"
    assert min(margins) > 10.0, [(r.seed, r.margins()) for r in rows]
    assert not any(r.crashed["scripted"].any() for r in rows)  # the scripted rule plans for the 0.5 s decisions


def test_paper_reward_ranks_a_soft_crash_above_a_stop():
    rows = reward_ranking("lveb", SEEDS, policies=("keep", "brake1", "brake2", "brake3", "brake4", "brake5"),
                          horizon=140, reward="paper")
    margins = [m for r in rows for m in r.margins()]
    assert min(margins) < 0.0, "the paper's reward was expected to mis-rank at least one LVEB variant"


def test_constant_brake_brakes_from_the_onset_and_stops():
    import torch
    from tensordict import TensorDict

    pol = ConstantBrake(5)
    mask = torch.ones(2, 23, dtype=torch.bool)
    quiet = TensorDict({"agents": {"action_mask": mask, "events": torch.zeros(2, 3, dtype=torch.bool)}}, [])
    assert pol(quiet.clone())["agents", "action"].tolist() == [0, 0]
    hazard = quiet.clone()
    hazard["agents", "events"][1, 0] = True
    assert pol(hazard)["agents", "action"].tolist() == [10, 10]
    assert pol.onset == 1
    stopped = quiet.clone()
    stopped["agents", "action_mask"][:, 6:11] = False  # braking at a standstill is masked: the nearest legal action
    assert pol(stopped)["agents", "action"].tolist() == [0, 0]
    with pytest.raises(ValueError, match="decel"):
        ConstantBrake(6)
