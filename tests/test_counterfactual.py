"""The counterfactual crash replay (issue 24 item 3): the warning, the classes, the exactness check of the replay."""

import pytest
import torch

from drs_torchrl.evaluation.counterfactual import CrashCase, classify, crash_table, warning_start


def test_warning_starts_where_the_last_high_risk_stretch_begins():
    risk = torch.tensor([0.9, 0.2, 0.6, 0.7, 0.8, 0.3])
    assert warning_start(risk, 4, 0.5) == 2  # 0.6, 0.7, 0.8: the stretch ending at the crash, not the early 0.9
    assert warning_start(risk, 5, 0.5) is None  # below tau at the crash step: no warning
    assert warning_start(risk, 0, 0.5) == 0


@pytest.mark.parametrize("avoided, label", [
    ({("hard_brake", "warning"): True, ("hard_brake", 3.0): True}, "brake_at_warning"),
    ({("hard_brake", "warning"): False, ("hard_brake", 3.0): True}, "only_earlier"),  # 3 s is before the 2 s warning
    ({("hard_brake", "warning"): False, ("scripted", 3.0): True}, "only_earlier"),
    ({("hard_brake", "warning"): False, ("hard_brake", 1.0): True}, "not_avoidable"),  # 1 s is after the warning
    ({("hard_brake", "warning"): False, ("hard_brake", 3.0): False}, "not_avoidable"),
])
def test_classes(avoided, label):
    case = CrashCase(seed=1, av=0, step=10, partner="BV ahead", warning=7, warning_s=2.0, avoided=avoided)
    assert classify(case, (0.5, 1.0, 2.0, 3.0)) == label


def test_without_a_warning_any_early_branch_counts_as_earlier():
    case = CrashCase(1, 0, 10, "pedestrian ahead", None, 0.0, {("hard_brake", 0.5): True})
    assert classify(case, (0.5,)) == "only_earlier"


def test_the_table_counts_classes_partners_and_branches():
    cases = [CrashCase(1, 0, 10, "BV ahead", 7, 2.0, {("hard_brake", "warning"): True, ("hard_brake", 1.0): False},
                       "brake_at_warning"),
             CrashCase(2, 1, 12, "AV side/behind", None, 0.0, {("hard_brake", 1.0): False}, "not_avoidable")]
    text = crash_table(cases, (1.0,), "t")
    assert "2 AV collisions." in text and "| brake_at_warning | 1 |" in text and "| not_avoidable | 1 |" in text
    assert "| hard_brake | 1 / 1 | 0 / 2 |" in text and "Warning before the contact: 1 of 2, mean 2.00 s." in text
