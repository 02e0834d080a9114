"""Counterfactual replay of collisions: was a crash avoidable, and by what?

For every AV collision of a policy's episode, the episode is replayed from its seed and its recorded actions (the env
is deterministic given both; SUMO's saved state alone would miss the Python side: the AVs' bicycle states, the
scenario's triggers, the transforms) up to a branch step ``k`` seconds before the contact, or at the DCZ's warning
(the start of the uninterrupted stretch of risk >= ``tau`` that ends at the crash), and continued with the crashing AV
driven by another controller while every other AV keeps the policy:

* ``policy``: the policy itself, from the earliest branch only (a control: it must crash again; every replay is also
  checked to reach the recorded state exactly);
* ``safety_head``: the safety head alone (alpha = 1), the arg-max of its masked logits (DRS actors only);
* ``hard_brake``: the hardest legal brake at every step;
* ``scripted``: :class:`~drs_torchrl.envs.reference.LookAheadDriver` for the crashing AV.

Each crash is then classified (:func:`classify`): ``brake_at_warning`` (the hard brake from the warning avoids it:
the missing piece is the reaction), ``only_earlier`` (braking or the scripted driver from a branch before the warning
avoids it, braking at the warning does not: too fast or too close), ``not_avoidable`` (no branch avoids it; the
crash is reported with who hit whom). SUMO's own driver model cannot take over mid-episode (``av_driver`` is chosen
when the simulation is built), so it is not a branch.

Examples:
    >>> from drs_torchrl.envs import make_env
    >>> from drs_torchrl.envs.reference import HoldPolicy
    >>> from drs_torchrl.evaluation.counterfactual import explain_crashes
    >>> from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator
    >>> env = make_env("lveb", n_av=2, decision_interval=5, transforms=[DCZRiskAnnotator(), AlphaScheduler()])
    >>> crashes = explain_crashes(env, HoldPolicy(), seeds=[900000], scenario="lveb", ks=(3.0,),
    ...                           controllers=("hard_brake",))
    >>> [(c.av, c.partner, c.warning_s, c.label) for c in crashes]  # keeping speed into the braking lead
    [(0, 'BV ahead', 2.0, 'brake_at_warning')]
    >>> env.close()
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from drs_torchrl.contract import Keys, NodeKind
from drs_torchrl.envs.actions import ACTION_TABLE
from drs_torchrl.evaluation.runner import env_step_length, play_episode

__all__ = ["CrashCase", "CONTROLLERS", "LABELS", "explain_crashes", "classify", "crash_table", "warning_start"]

#: the branch controllers, in the order of the table
CONTROLLERS = ("policy", "safety_head", "hard_brake", "scripted")
#: the classes of :func:`classify`
LABELS = ("brake_at_warning", "only_earlier", "not_avoidable")
_KIND = {int(NodeKind.AV): "AV", int(NodeKind.BV): "BV", int(NodeKind.PED): "pedestrian"}
_ACC = torch.tensor(ACTION_TABLE[:, 0].copy(), dtype=torch.float32)


def warning_start(risk: torch.Tensor, t: int, tau: float) -> int | None:
    """The first step of the uninterrupted stretch of ``risk >= tau`` (``risk [T]``, one AV) that ends at step
    ``t``; None when step ``t`` itself is below ``tau`` (no warning)."""
    if float(risk[t]) < tau:
        return None
    start = t
    while start > 0 and float(risk[start - 1]) >= tau:
        start -= 1
    return start


@dataclass
class CrashCase:
    """One AV's first collision in one episode and its counterfactual branches.

    Attributes:
        seed, av, step: the episode seed, the AV index and the env step whose transition has the contact.
        partner: what the AV hit, e.g. ``"BV ahead"``, ``"pedestrian side"`` (``ahead``: the contact is in front of
            the AV, the env's ``collided_ahead``).
        warning: the step where the DCZ's warning starts (None without one), ``warning_s`` its lead time (s).
        avoided: ``{(controller, branch): bool}`` with branch ``"warning"`` or a lead time in s (e.g. ``2.0``).
        label: the class of :func:`classify`.
    """

    seed: int
    av: int
    step: int
    partner: str
    warning: int | None
    warning_s: float
    avoided: dict = field(default_factory=dict)
    label: str = ""


def _controller(name: str, policy: Callable, av: int, scripted: Callable | None) -> Callable:
    """A policy for the branch: ``policy``'s actions, with AV ``av``'s replaced according to ``name``."""

    def act(td: TensorDictBase) -> TensorDictBase:
        td = policy(td)
        if name == "policy":
            return td
        action, mask = td.get(Keys.action).clone(), td.get(Keys.action_mask)
        legal = mask[..., av, :]
        if name == "safety_head":
            logits = td.get(Keys.logits_safe)[..., av, :]
            a = logits.masked_fill(~legal, float("-inf")).argmax(-1)
        elif name == "hard_brake":
            a = torch.where(legal, _ACC, torch.inf).argmin(-1)
        else:
            a = scripted(td.clone()).get(Keys.action)[..., av]
        action[..., av] = a
        return td.set(Keys.action, action)

    return act


def _branch(env: EnvBase, seed: int, actions: torch.Tensor, start: int, controller: Callable,
            reference: TensorDictBase, max_steps: int) -> TensorDictBase:
    """Replays ``actions[:start]`` from ``env.reset(seed)`` (checking the kinematics against ``reference`` at the
    branch step) and continues with ``controller``; the branch's ``[T']`` trajectory from ``start`` on."""
    td = env.reset(seed=int(seed))
    for t in range(start):
        td = env.step(td.set(Keys.action, actions[t]))
        td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys, action_keys=env.action_keys)
    kin = td.get(Keys.kinematics)
    if not torch.equal(kin, reference[start].get(Keys.kinematics)):
        raise RuntimeError(f"the replay of seed {seed} diverged from the recorded episode before step {start}: the env "
                           "is not deterministic given the seed and the actions (check its randomness)")
    steps = []
    for _ in range(max_steps):
        td = env.step(controller(td))
        steps.append(td.copy())
        if bool(td.get(("next", "done")).all()):
            break
        td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys, action_keys=env.action_keys)
    return torch.stack(steps, 0)


def classify(case: CrashCase, ks: Sequence[float]) -> str:
    """``brake_at_warning`` if the hard brake from the warning avoids the crash; else ``only_earlier`` if the hard
    brake or the scripted driver avoids it from a branch before the warning (or from any branch without one); else
    ``not_avoidable``."""
    if case.avoided.get(("hard_brake", "warning"), False):
        return "brake_at_warning"
    earlier = [k for k in ks if case.warning is None or k > case.warning_s]
    if any(case.avoided.get((c, k), False) for c in ("hard_brake", "scripted") for k in earlier):
        return "only_earlier"
    return "not_avoidable"


@torch.no_grad()
def explain_crashes(env: EnvBase, policy: Callable, seeds: Sequence[int], scenario: str,
                    ks: Sequence[float] = (0.5, 1.0, 2.0, 3.0), tau: float = 0.5,
                    controllers: Sequence[str] = CONTROLLERS, max_steps: int = 10_000,
                    progress: bool = False) -> list[CrashCase]:
    """Plays ``policy`` greedily on ``seeds`` and replays every AV collision with every controller from every branch.

    Args:
        env: the env the policy was trained on (transformed: the DCZ risk must be in it).
        policy: the actor; it acts deterministically (greedy).
        seeds: episode seeds (validation seeds, never the evaluation seeds, when the replay guides tuning).
        scenario: the env's scenario (for the scripted driver's settings).
        ks: the branch lead times (s) before the contact; a branch before step 0 is skipped.
        tau: the risk threshold of the warning.
        controllers: the branch controllers (a subset of :data:`CONTROLLERS`; ``safety_head`` is skipped for a
            policy without ``("agents","logits_safe")``).
        max_steps: cap on a branch's length.
        progress: a tqdm bar over the seeds.

    Returns:
        One :class:`CrashCase` per AV collision, classified.
    """
    from drs_torchrl.envs.reference import LookAheadDriver

    unknown = set(controllers) - set(CONTROLLERS)
    if unknown:
        raise ValueError(f"explain_crashes: unknown controllers {sorted(unknown)}; choose from {list(CONTROLLERS)}")
    dt = env_step_length(env)
    scripted = LookAheadDriver.for_scenario(scenario)
    cases = []
    it = seeds
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(seeds, desc="counterfactual", unit="ep")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for seed in it:
            tr = play_episode(env, policy, int(seed), max_steps)
            alive = tr.get(Keys.mask).bool()
            collided = tr.get(("next", *Keys.info, "collided")).bool() & alive
            actions, risk = tr.get(Keys.action), tr.get(Keys.risk).squeeze(-1)
            has_safe = Keys.logits_safe in tr.keys(True)
            for av in range(alive.shape[1]):
                hits = collided[:, av].nonzero()
                if not len(hits):
                    continue
                t = int(hits[0])
                kind = _KIND.get(int(tr.get(("next", *Keys.info, "collided_with"))[t, av]), "?")
                where = "ahead" if bool(tr.get(("next", *Keys.info, "collided_ahead"))[t, av]) else "side/behind"
                w = warning_start(risk[:, av], t, tau)
                case = CrashCase(int(seed), av, t, f"{kind} {where}", w, 0.0 if w is None else (t - w + 1) * dt)
                branches = {k: t - round(k / dt) + 1 for k in ks}  # the branch's first step acts k s before contact
                if w is not None:
                    branches["warning"] = w
                for c in controllers:
                    if c == "safety_head" and not has_safe:
                        continue
                    ctl = _controller(c, policy, av, scripted)
                    for name, start in branches.items():
                        if start < 0 or (c == "policy" and start != max(min(branches.values()), 0)):
                            continue
                        if hasattr(scripted, "reset"):
                            scripted.reset()
                        br = _branch(env, case.seed, actions, start, ctl, tr, max_steps)
                        hit = br.get(("next", *Keys.info, "collided"))[:, av].bool() & br.get(Keys.mask)[:, av].bool()
                        case.avoided[(c, name)] = not bool(hit.any())
                case.label = classify(case, ks)
                cases.append(case)
    return cases


def crash_table(cases: Sequence[CrashCase], ks: Sequence[float], title: str = "") -> str:
    """Markdown: the classes and partners of the crashes, and per controller how many crashes each branch avoids."""
    n = len(cases)
    lines = [f"### {title}" if title else "", f"{n} AV collisions."]
    if not n:
        return "\n".join(lines) + "\n"
    labels, partners = Counter(c.label for c in cases), Counter(c.partner for c in cases)
    lines += ["", "| class | crashes |", "|---|---|"] + [f"| {k} | {labels.get(k, 0)} |" for k in LABELS]
    lines += ["", "| partner | crashes |", "|---|---|"] + [f"| {k} | {v} |" for k, v in partners.most_common()]
    warned = [c.warning_s for c in cases if c.warning is not None]
    lines.append(f"\nWarning before the contact: {len(warned)} of {n}, mean {sum(warned) / max(len(warned), 1):.2f} s.")
    branches = ["warning", *ks]
    head = "| controller | " + " | ".join(f"{b} s before" if b != "warning" else "at the warning" for b in branches)
    lines += ["", "Crashes avoided (of those with the branch):", "", head + " |", "|---" * (len(branches) + 1) + "|"]
    for ctl in CONTROLLERS:
        cells = []
        for b in branches:
            got = [c.avoided[(ctl, b)] for c in cases if (ctl, b) in c.avoided]
            cells.append(f"{sum(got)} / {len(got)}" if got else "-")
        if any(x != "-" for x in cells):
            lines.append(f"| {ctl} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
