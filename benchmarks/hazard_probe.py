"""What a DRS-PPO checkpoint's two heads see and learn at the hazard (issue 31, item 1a).

    python benchmarks/hazard_probe.py CKPT [--episodes 40] [--out probe.json]

Plays ``--episodes`` validation episodes (seeds 900000 upwards, never the evaluation seeds) with *sampled* actions,
as the collector does, computes both GAEs with the checkpoint's own critics and loss settings (reward scale,
gamma, lambda), and reports over the alive AV-steps at or above the alpha schedule's ``tau_risk`` (the DCZ's
warning) and, for contrast, below it:

* how often each action class was sampled there (hard brake -5, brake -4, mild brake -1..-3, hold, accelerate,
  steer), how often it is each head's arg-max (what the head does when it alone acts greedily), and the mean *raw*
  safety and task advantage of each class (the signal each head's surrogate gets);
* the mean probability each head gives the hard brake and any brake, each head's entropy, and alpha;
* the share of the rollout's steps at high risk, and the share the risk-prioritised sampler puts in a minibatch
  (``p_t = max_i risk_t,i`` floored, ``kappa``): what the safety head sees per update before the IS weights.

Prints a JSON report (and writes it to ``--out``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

CLASSES = {"hard_brake": [10], "brake_-4": [9], "mild_brake": [6, 7, 8], "hold": [0], "accelerate": [1, 2, 3, 4, 5],
           "steer": list(range(11, 23))}


def main() -> None:
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from drs_torchrl.contract import Keys
    from drs_torchrl.evaluation import play_episode
    from drs_torchrl.modules.distributions import masked_log_softmax
    from drs_torchrl.training import build_policy, load_checkpoint, make_env_factory
    from drs_torchrl.training.algorithms import get_algorithm
    from drs_torchrl.training.config import to_schema
    from drs_torchrl.training.targets import scale_rewards_

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--seed0", type=int, default=900000)
    p.add_argument("--out", type=Path)
    args = p.parse_args()

    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    algorithm, cfg = ckpt["algorithm"], ckpt["config"]
    if algorithm != "drs_ppo":
        raise SystemExit(f"{args.checkpoint} is a {algorithm} checkpoint: the probe reads DRS-PPO's two heads")
    env = make_env_factory(cfg, algorithm)()
    actor, modules = build_policy(algorithm, cfg, env.full_action_spec)
    load_checkpoint(args.checkpoint, algorithm=algorithm, components={f"model.{k}": m for k, m in modules.items()})
    scfg = to_schema(cfg)
    loss = get_algorithm(algorithm).build_loss(cfg, actor, modules)
    tau = float(scfg.alpha.get("tau_risk", 0.5))  # the AlphaScheduler kwargs (a mapping)
    kappa, floor = float(scfg.sampler.kappa), float(scfg.sampler.floor)

    rows: dict[str, list] = {k: [] for k in ("risk", "alpha", "action", "adv_s", "adv_t", "p_task_hb", "p_safe_hb",
                                             "p_task_brake", "p_safe_brake", "ent_task", "ent_safe",
                                             "argmax_task", "argmax_safe")}
    step_priority, step_high = [], []
    brake = torch.zeros(23, dtype=torch.bool)
    brake[6:11] = True
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for k in range(args.episodes):
            torch.manual_seed(k)
            tr = play_episode(env, actor, args.seed0 + k)
            scale_rewards_(tr, float(scfg.loss.reward_scale))
            loss.estimate_advantages(tr)
            alive = tr.get(Keys.mask).bool()
            risk = tr.get(Keys.risk).squeeze(-1)
            amask = tr.get(Keys.action_mask).bool()
            pt = masked_log_softmax(tr.get(Keys.logits_task), amask).exp()
            ps = masked_log_softmax(tr.get(Keys.logits_safe), amask).exp()
            ent = lambda q: -(q * q.clamp_min(1e-12).log()).sum(-1)  # noqa: E731
            vals = {"risk": risk, "alpha": tr.get(Keys.alpha).squeeze(-1), "action": tr.get(Keys.action),
                    "adv_s": tr.get(loss.tensor_keys.safety_advantage).squeeze(-1),
                    "adv_t": tr.get(loss.tensor_keys.advantage).squeeze(-1),
                    "p_task_hb": pt[..., 10], "p_safe_hb": ps[..., 10],
                    "p_task_brake": (pt * brake).sum(-1), "p_safe_brake": (ps * brake).sum(-1),
                    "ent_task": ent(pt), "ent_safe": ent(ps),
                    "argmax_task": pt.argmax(-1), "argmax_safe": ps.argmax(-1)}
            for name, v in vals.items():
                rows[name].append(v[alive])
            r = torch.where(alive, risk, torch.zeros_like(risk)).amax(-1)
            step_priority.append(r.clamp_min(floor) ** kappa)
            step_high.append(r >= tau)
    env.close()
    data = {k: torch.cat(v) for k, v in rows.items()}
    prio, high_step = torch.cat(step_priority), torch.cat(step_high)

    def report(sel: torch.Tensor) -> dict:
        out = {"av_steps": int(sel.sum()), "alpha": float(data["alpha"][sel].mean())}
        for name in ("p_task_hb", "p_safe_hb", "p_task_brake", "p_safe_brake", "ent_task", "ent_safe"):
            out[name] = round(float(data[name][sel].mean()), 4)
        classes = {}
        for cls, ids in CLASSES.items():
            m = sel & torch.isin(data["action"], torch.tensor(ids))
            ids_t, n = torch.tensor(ids), max(int(sel.sum()), 1)
            classes[cls] = {"sampled_share": round(float(m.sum()) / n, 4),
                            "task_argmax_share": round(float((sel & torch.isin(data["argmax_task"], ids_t)).sum()) / n, 4),
                            "safe_argmax_share": round(float((sel & torch.isin(data["argmax_safe"], ids_t)).sum()) / n, 4),
                            "adv_safe": round(float(data["adv_s"][m].mean()), 4) if m.any() else None,
                            "adv_task": round(float(data["adv_t"][m].mean()), 4) if m.any() else None}
        out["by_action"] = classes
        return out

    high = data["risk"] >= tau
    result = {"checkpoint": str(args.checkpoint), "episodes": args.episodes, "tau_risk": tau,
              "high_risk": report(high), "low_risk": report(~high),
              "high_risk_step_share": round(float(high_step.float().mean()), 4),
              "high_risk_minibatch_share": round(float(prio[high_step].sum() / prio.sum()), 4)}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
