"""Why does (or doesn't) a policy avoid collisions? Risk, alpha, actions and safety reward before each collision.

    python recipes/diagnose.py checkpoint=outputs/<run>/checkpoints/last.pt episodes=50

Plays evaluation episodes with deterministic actions and reports, over the `window` steps before each AV's
collision: mean risk and the share of steps at or above `tau_risk` (does the DCZ see the hazard coming?), the
warning time (first high-risk step to the crash), mean alpha (does the safety head get control?), the share of
braking actions taken, of the safety head's and the task head's arg-max being braking (DRS-PPO), and the
safety-minus-task reward (does the safety reward carry an avoidance signal?). Also the same step statistics over
all alive AV-steps, as a baseline. Prints a JSON report and writes diagnose.json.
"""

from __future__ import annotations

import json

import hydra
import torch
from omegaconf import DictConfig

BRAKING = list(range(6, 11))  # actions 6..10: -1..-5 m/s^2 (drs_torchrl.envs.actions)


@hydra.main(config_path="config", config_name="diagnose", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from tqdm.auto import tqdm

    from drs_torchrl.contract import Keys
    from drs_torchrl.evaluation import env_step_length, evaluation_seeds, play_episode
    from drs_torchrl.evaluation.counterfactual import warning_start
    from drs_torchrl.training import hydra_run_dir, load_policy

    torch.set_num_threads(int(cfg.torch_threads))
    env, actor, ckpt = load_policy(cfg.checkpoint)
    algorithm, run_cfg = ckpt["algorithm"], ckpt["config"]
    dt = env_step_length(env)  # the decision step (s): windows and warning times are in env steps
    seeds = evaluation_seeds(run_cfg["env"]["scenario"], int(cfg.episodes))
    w, tau = int(cfg.window), float(cfg.tau_risk)
    braking = torch.zeros(23, dtype=torch.bool)
    braking[BRAKING] = True

    pre, every = [], []  # per-step rows: before collisions / all alive steps
    lead_times, n_coll, n_av_eps = [], 0, 0
    mode = ExplorationType.DETERMINISTIC if cfg.deterministic else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(mode):
        for s in tqdm(seeds, disable=not cfg.progress, desc="diagnose"):
            tr = play_episode(env, actor, s)
            alive = tr.get(Keys.mask).bool()  # [T, A]
            risk = tr.get(Keys.risk).squeeze(-1)
            alpha = tr.get(Keys.alpha, torch.full_like(risk, float("nan"))).squeeze(-1)
            act = tr.get(Keys.action)
            gap = (tr.get(("next", *Keys.safety_reward)) - tr.get(("next", *Keys.reward))).squeeze(-1)
            heads = {}
            for name, key in (("task", Keys.logits_task), ("safe", Keys.logits_safe)):
                logits = tr.get(key, None)
                if logits is not None:
                    masked = logits.masked_fill(~tr.get(Keys.action_mask), float("-inf"))
                    heads[name] = braking[masked.argmax(-1)]
            rows = {"risk": risk, "high": (risk >= tau).float(), "alpha": alpha, "brake": braking[act].float(),
                    "safety_minus_task_reward": gap, **{f"{k}_head_brakes": v.float() for k, v in heads.items()}}
            every.append({k: v[alive] for k, v in rows.items()})
            collided = tr.get(("next", *Keys.info, "collided")).bool() & alive
            n_av_eps += int(alive.any(0).sum())
            for a in range(alive.shape[1]):
                hits = collided[:, a].nonzero()
                if not len(hits):
                    continue
                n_coll += 1
                t = int(hits[0])
                sl = slice(max(0, t - w + 1), t + 1)
                pre.append({k: v[sl, a] for k, v in rows.items()})
                # warning time: start of the last uninterrupted high-risk stretch ending at the crash
                start = warning_start(risk[:, a], t, tau)
                lead_times.append(0.0 if start is None else (t - start + 1) * dt)
    env.close()

    def agg(rows):
        if not rows:
            return {}
        out = {}
        for k in rows[0]:
            v = torch.cat([r[k] for r in rows]).float()
            v = v[~v.isnan()]
            out[k] = float(v.mean()) if v.numel() else None
            if k == "safety_minus_task_reward" and v.numel():
                out["share_steps_with_safety_signal"] = float((v.abs() > 1e-6).float().mean())
        return out

    report = {
        "checkpoint": str(cfg.checkpoint), "algorithm": algorithm, "episodes": len(seeds),
        "av_episodes": n_av_eps, "av_collisions": n_coll,
        "window_s": w * dt, "tau_risk": tau,
        "before_collisions": agg(pre),
        "all_alive_steps": agg(every),
        "warning_time_s": {"mean": sum(lead_times) / len(lead_times) if lead_times else None,
                           "share_no_warning": (sum(1 for x in lead_times if x == 0) / len(lead_times))
                           if lead_times else None},
    }
    text = json.dumps(report, indent=2)
    print(text, flush=True)
    (hydra_run_dir() / "diagnose.json").write_text(text + "\n")


if __name__ == "__main__":
    main()
