"""Figures of docs/risk.md: the DCZ quantities over one episode of every scenario, and the normalisations.

Run ``python docs/make_risk_figures.py`` (about 10 s). It writes

* ``docs/img/risk_episodes.png``: TTC, PET, events, risk and alpha of av_0 over the first evaluation seed of each
  scenario, played by a risk-triggered policy (brake at -5 m/s^2 while ``alpha = alpha0``, otherwise keep speed);
* ``docs/img/risk_norm.png``: ``TTC_norm`` / ``PET_norm`` as functions of TTC / PET, with the DCZ thresholds.
"""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from drs_torchrl.contract import EVENT_NAMES, Keys  # noqa: E402
from drs_torchrl.envs import SCENARIOS, eval_seeds, make_env  # noqa: E402
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator  # noqa: E402

IMG = pathlib.Path(__file__).resolve().parent / "img"
BRAKE = 10  # action 10: -5 m/s^2
CAP = 8.0  # TTC / PET drawn up to this many seconds (inf = no conflict, drawn at the top)


def episode(scenario: str, seed: int, steps: int = 120) -> dict[str, np.ndarray]:
    ann = DCZRiskAnnotator(ttc_mask_threshold=1.2)
    sched = AlphaScheduler(alpha0=0.8, tau_risk=0.5)
    env = make_env(scenario, n_av=2, horizon=steps, transforms=[ann, sched])
    rows = {k: [] for k in ("ttc", "pet", "events", "risk", "alpha")}
    try:
        td = env.reset(seed=seed)
        for _ in range(steps):
            for name, key in (("ttc", Keys.ttc), ("pet", Keys.pet), ("events", Keys.events), ("risk", Keys.risk),
                              ("alpha", Keys.alpha)):
                rows[name].append(td[key][0].clone())
            high = td[Keys.alpha][:, 0] > 0.5
            legal = td[Keys.action_mask]
            act = torch.where(high & legal[:, BRAKE], BRAKE, 0)
            act = torch.where(legal.gather(1, act[:, None])[:, 0], act, legal.float().argmax(1))
            td[Keys.action] = act
            td = env.step(td)
            if td["next", "done"].all() or not td["next", *Keys.mask][0]:
                break
            td = step_mdp(td)
    finally:
        env.close()
    return {k: torch.stack(v).squeeze(-1).numpy() if k != "events" else torch.stack(v).numpy() for k, v in rows.items()}


def main() -> None:
    IMG.mkdir(exist_ok=True)
    fig, axes = plt.subplots(4, len(SCENARIOS), figsize=(4.2 * len(SCENARIOS), 8.5), sharex="col")
    for j, sc in enumerate(SCENARIOS):
        seed = eval_seeds(sc, 1)[0]
        ep = episode(sc, seed)
        t = np.arange(len(ep["risk"])) * 0.1
        ax = axes[0, j]
        ax.plot(t, np.minimum(ep["ttc"], CAP), label="TTC (min over vehicles)")
        ax.plot(t, np.minimum(ep["pet"], CAP), label="PET (min over pedestrians)")
        ax.axhline(3.0, color="C0", ls=":", lw=0.8)
        ax.axhline(2.0, color="C1", ls=":", lw=0.8)
        ax.set_ylim(0, CAP + 0.3)
        ax.set_title(f"{sc.upper()} (eval seed {seed}), av_0")
        if j == 0:
            ax.set_ylabel(f"s (capped at {CAP:g})")
            ax.legend(fontsize=7, loc="lower left")
        ax = axes[1, j]
        for k, name in enumerate(EVENT_NAMES):
            ax.step(t, ep["events"][:, k] * (1 - 0.1 * k), where="post", label=name)
        ax.set_ylim(-0.05, 1.1)
        if j == 0:
            ax.set_ylabel("event")
            ax.legend(fontsize=7, loc="upper left")
        ax = axes[2, j]
        ax.plot(t, ep["risk"], color="k")
        ax.axhline(0.5, color="r", ls=":", lw=0.8)
        ax.set_ylim(0, 1.05)
        if j == 0:
            ax.set_ylabel("risk (tau_risk dotted)")
        ax = axes[3, j]
        ax.step(t, ep["alpha"], where="post", color="C2")
        ax.set_ylim(0, 1)
        ax.set_xlabel("t (s)")
        if j == 0:
            ax.set_ylabel("alpha")
    fig.suptitle("DCZ risk of av_0; policy: brake at -5 m/s^2 while alpha = alpha0, else keep speed", fontsize=10)
    fig.tight_layout()
    fig.savefig(IMG / "risk_episodes.png", dpi=110)
    plt.close(fig)

    ann = DCZRiskAnnotator()
    x = torch.linspace(0.05, 6.0, 300).unsqueeze(-1)
    inf = torch.full_like(x, torch.inf)
    none = torch.zeros(len(x), 3, dtype=torch.bool)
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    ax.plot(x, ann.risk_from(x, inf, none), label="risk from TTC alone")
    ax.plot(x, ann.risk_from(inf, x, none), label="risk from PET alone")
    ax.axvline(ann.tau_v2v, color="C0", ls=":", lw=0.8)
    ax.axvline(ann.tau_v2p, color="C1", ls=":", lw=0.8)
    ax.set_xlabel("TTC or PET (s)")
    ax.set_ylabel("risk")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    ax.set_title("defaults: f(x) = min(1, c / x) inside the DCZ, floor w0 = 0.1", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMG / "risk_norm.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
