"""Can the encoder represent a competent driver? Behaviour cloning of the scripted look-ahead rule.

The scripted :class:`~drs_torchrl.envs.reference.LookAheadDriver` (planning for the env's decision step) drives LVEB
crash-free. Its decisions on training-range seeds are cloned, by masked cross-entropy, into the kit's task actor
with the plain GCN (``ego_skip=0``, the paper's encoder) and with the ego skip (``ego_skip=64``, the default), and
into the safety actor (its own skip) on the same data; accuracy is measured on held-out validation seeds, and the
clones drive greedily on further validation seeds.

    python benchmarks/bc_encoders.py --train 150 --heldout 30 --drive 40 --epochs 40

Prints one JSON line per encoder (train / held-out accuracy, accuracy on the rule's braking decisions, greedy CR and
AS of the clone) and writes them to ``benchmarks/results/bc_encoders.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from drs_torchrl.contract import Keys
from drs_torchrl.envs import make_env
from drs_torchrl.envs.reference import LookAheadDriver
from drs_torchrl.modules import TaskActorNet, build_safety_actor_net

BRAKES = (6, 10)  # actions -1 .. -5 m/s^2


def collect(seeds, decision_interval):
    rows = {k: [] for k in ("nodes", "adj", "nm", "am", "a")}
    env = make_env("lveb", n_av=2, decision_interval=decision_interval)
    driver = LookAheadDriver.for_scenario("lveb", dt=env.sim.dt)
    crashes = 0
    try:
        for s in seeds:
            env.set_seed(int(s))
            with torch.no_grad():
                td = env.rollout(1000, driver, break_when_any_done=False, break_when_all_done=True)
            live = td[Keys.mask].reshape(-1)
            crashes += int(td["next", "agents", "info", "collided"].any())
            for k, key in (("nodes", Keys.nodes), ("adj", Keys.adjacency), ("nm", Keys.node_mask),
                           ("am", Keys.action_mask), ("a", Keys.action)):
                rows[k].append(td[key].flatten(0, 1)[live])
    finally:
        env.close()
    return {k: torch.cat(v) for k, v in rows.items()}, crashes / len(seeds)


class _Clone(nn.Module):
    """A task net, or a safety net fed uniform task probabilities (the state path alone)."""

    def __init__(self, net, safety=False):
        super().__init__()
        self.net, self.safety = net, safety

    def forward(self, nodes, adj, nm, am):
        if self.safety:
            return self.net(nodes, adj, nm, torch.zeros(*nodes.shape[:-2], 23), am)
        return self.net(nodes, adj, nm)


def fit(net, data, epochs, lr=1e-3, batch=256):
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n = data["a"].shape[0]
    gen = torch.Generator().manual_seed(0)
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, batch):
            b = perm[i:i + batch]
            logits = net(data["nodes"][b], data["adj"][b], data["nm"][b], data["am"][b]).masked_fill(~data["am"][b], -1e9)
            loss = nn.functional.cross_entropy(logits, data["a"][b])
            opt.zero_grad()
            loss.backward()
            opt.step()


@torch.no_grad()
def accuracy(net, data):
    logits = net(data["nodes"], data["adj"], data["nm"], data["am"]).masked_fill(~data["am"], -1e9)
    pred = logits.argmax(-1)
    brake = (data["a"] >= BRAKES[0]) & (data["a"] <= BRAKES[1])
    return float((pred == data["a"]).float().mean()), float((pred[brake] == data["a"][brake]).float().mean())


class _Greedy(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, td):
        with torch.no_grad():
            am = td[Keys.action_mask]
            logits = self.net(td[Keys.nodes], td[Keys.adjacency], td[Keys.node_mask], am).masked_fill(~am, -1e9)
        td.set(Keys.action, logits.argmax(-1))
        return td


def drive(net, seeds, decision_interval):
    env = make_env("lveb", n_av=2, decision_interval=decision_interval)
    cr, speed = [], []
    try:
        for s in seeds:
            env.set_seed(int(s))
            td = env.rollout(1000, _Greedy(net), break_when_any_done=False, break_when_all_done=True)
            cr.append(bool(td["next", "agents", "info", "collided"].any()))
            speed.append(float(td["next", "agents", "info", "speed"][td[Keys.mask]].mean()))
    finally:
        env.close()
    return 100.0 * float(np.mean(cr)), float(np.mean(speed))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", type=int, default=150, help="training episodes (seeds 800000+)")
    ap.add_argument("--heldout", type=int, default=30, help="held-out episodes (seeds 850000+)")
    ap.add_argument("--drive", type=int, default=40, help="greedy episodes of each clone (seeds 900000+)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--decision-interval", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "bc_encoders.json")
    a = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    train, cr_train = collect(range(800000, 800000 + a.train), a.decision_interval)
    held, _ = collect(range(850000, 850000 + a.heldout), a.decision_interval)
    print(f"{train['a'].shape[0]} training rows, {held['a'].shape[0]} held-out rows; the rule's CR {100 * cr_train:.1f} %"
          f" ({time.time() - t0:.0f} s)", flush=True)
    results = []
    for name, make in (("task actor, plain GCN (ego_skip=0)", lambda: _Clone(TaskActorNet(ego_skip=0))),
                       ("task actor, ego skip (ego_skip=64)", lambda: _Clone(TaskActorNet(ego_skip=64))),
                       ("safety actor (own skip), state path", lambda: _Clone(build_safety_actor_net(TaskActorNet()),
                                                                              safety=True))):
        torch.manual_seed(0)
        net = make()
        fit(net, train, a.epochs)
        (acc_tr, brake_tr), (acc_ho, brake_ho) = accuracy(net, train), accuracy(net, held)
        cr, speed = drive(net, range(900000, 900000 + a.drive), a.decision_interval)
        row = {"encoder": name, "params": sum(p.numel() for p in net.parameters()), "train_acc": round(acc_tr, 3),
               "heldout_acc": round(acc_ho, 3), "heldout_brake_acc": round(brake_ho, 3), "clone_cr": cr,
               "clone_as": round(speed, 2), "elapsed_s": round(time.time() - t0)}
        results.append(row)
        print(json.dumps(row), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"args": vars(a) | {"out": str(a.out)}, "results": results}, indent=1))


if __name__ == "__main__":
    main()
