"""The task reward ranks the ways through a hazard: on every variant, every crash-free policy (keep speed, constant
brakes -1..-5 to a standstill, the scripted look-ahead rule, SUMO's driver) earns more discounted task return from
the hazard onset than every crashing one (:mod:`drs_torchrl.evaluation.ranking`).

The suite plays 4 training-range validation variants per scenario on a 14 s horizon (every hazard is over by then);
``benchmarks/reward_ranking.py`` plays 50 per scenario (docs/results.md). The controls are the paper's task terms on
LVEB under the two crash penalties: with the env's default severity-scaled penalty (a soft crash costs as little as
0.25 x 100) they pay a gentle brake that ends in a soft crash more than a full stop; with the paper's own flat -100
(``+preset=paper``) they rank these variants, but a crash costs the same at any impact speed.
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


@pytest.mark.parametrize("crash_penalty,ranks", [("severity", False), ("flat", True)],
                         ids=["paper_terms_severity_scaled_crash", "paper_flat_crash"])
def test_paper_task_terms_rank_lveb_only_with_the_flat_crash_penalty(crash_penalty, ranks):
    """The paper's task terms (``reward="paper"``): with the severity-scaled crash penalty (the env's default, not
    the paper's) a gentle brake that ends in a soft crash out-earns a full stop on some LVEB variant; with the paper's
    flat -100 every crash-free policy out-earns every crashing one on the same variants (measured: worst margins
    -8.4 and +19.5)."""
    rows = reward_ranking("lveb", SEEDS, policies=("keep", "brake1", "brake2", "brake3", "brake4", "brake5"),
                          horizon=140, reward="paper", crash_penalty=crash_penalty)
    margins = [m for r in rows for m in r.margins()]
    assert len(margins) >= 3, f"too few variants with both outcomes to rank ({len(margins)})"
    assert (min(margins) > 0.0) == ranks, [(r.seed, r.margins()) for r in rows]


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
