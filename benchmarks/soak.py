"""Soak test: random legal play over every scenario x 1-4 AVs x both observation modes, resumable (issue 18).

Every agent plays :class:`~drs_torchrl.envs.MaskedRandomPolicy` (a uniform draw among its legal actions) in the
native TorchRL env built by :func:`~drs_torchrl.envs.make_env` with the project's ``DCZRiskAnnotator`` and
``AlphaScheduler`` transforms (the default action constraints ``a, b, c, d, f``). Episodes run to the env's own
horizon (the scenario's default, 250-300 steps of 0.1 s) unless ``--horizon`` shortens them; the horizon used is
written into every record.

The work is cut into chunks of ``--chunk-episodes`` episodes per cell (scenario, n_av, obs_mode). After each chunk
one JSON line is appended to ``<out>/soak.jsonl``; a rerun with the same ``--out`` skips the chunks already there,
so a longer soak is the same command with a larger ``--episodes-per-cell``. Each record counts, per chunk:

* ``errors``: exceptions raised by building, resetting, stepping or closing the env (or by the policy), each with
  its traceback text under ``error_tracebacks``. After an error the env is closed and rebuilt; nothing is swallowed.
* ``nonfinite``: steps (per agent) with NaN/inf in the observation (every float leaf under
  ``("agents", "observation")``), the reward, the safety reward, the risk or alpha.
* ``empty_mask_alive``: agent steps where an alive agent had no legal action at all.
* ``illegal_actions``: actions the policy chose outside the mask (must be 0; a check of the policy).
* ``off_road_legal``: agent steps where an agent took a legal action and the env then reported ``off_road``.
* ``av_av_contacts``: agent steps where an AV's first contact (``info.collided_with``, a ``NodeKind`` code) is
  another AV (``NodeKind.AV``), with the default mask (constraint (f) included). Both AVs of one contact count.
  ``av_av_where`` splits them by where the partner was one step before (the other AV nearest to touching in the
  AV's view, in its heading frame, the env's own ahead test): ``ahead``, ``behind`` or ``beside``; ``av_av_side`` is the
  ``beside`` count, the kind of contact constraint (f) is about (a rear-end under random braking is not).
  ``collisions_by_kind`` has every first contact.
* ``sumo_warnings`` / ``sumo_errors``: lines SUMO printed that start with ``Warning:`` / ``Error:``. The core starts
  SUMO with ``--no-warnings true``; unless ``--no-sumo-warnings`` is given, this script turns SUMO's warnings on by
  wrapping the core's ``sumo_args`` (only that flag changes) and captures the process's stdout/stderr file
  descriptors while the envs run. Collision warnings (expected: SUMO is told ``--collision.action warn``) are
  counted apart (``sumo_collision_warnings``) from the others (``sumo_other_warnings``, with up to 5 samples).
  Python warnings raised by the library are counted in ``python_warnings`` (with samples).
* ``rss_start_mib`` / ``rss_end_mib``: this process's resident memory (``VmRSS``) before building the chunk's env
  and after closing it; ``run_rss_start_mib`` the RSS when this invocation started its first chunk.
* ``steps``, ``agent_steps``, ``wall_s``, ``steps_per_s`` (env steps, every transform and check included).

Run:
``python benchmarks/soak.py --out soak_out --episodes-per-cell 10`` (all 32 cells), then
``python benchmarks/soak.py --out soak_out --figure docs/img/soak.png`` to draw the figure from the JSONL only
(``--episodes-per-cell 0`` or a finished soak runs nothing). ``--summary`` prints the per-cell markdown table.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterator

SCENARIOS = ("lveb", "opi", "rpc", "ij")
N_AVS = (1, 2, 3, 4)
OBS_MODES = ("fused", "local")
JSONL = "soak.jsonl"
#: the 20,000-episode target of issue 18
TARGET_EPISODES = 20_000


def rss_mib() -> float:
    """Resident memory (``VmRSS``) of this process in MiB, from ``/proc/self/status``.

    Returns:
        The RSS in MiB, or NaN where ``/proc`` is not available.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def git_commit() -> str:
    """The short commit hash of the checkout this script lives in (with ``+dirty`` for local changes)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def chunk_id(scenario: str, n_av: int, obs_mode: str, chunk: int) -> str:
    """The key of one chunk in the JSONL file, e.g. ``"lveb/2/fused/0"``."""
    return f"{scenario}/{n_av}/{obs_mode}/{chunk}"


def read_records(path: pathlib.Path) -> list[dict[str, Any]]:
    """The chunk records of a soak JSONL file (an empty list when it does not exist).

    A last line cut short (the process was killed while writing it) is ignored; its chunk is redone.
    """
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


# ---------------------------------------------------------------------------------------------------- SUMO output
class FdCapture:
    """Redirect this process's stdout and stderr file descriptors (what libsumo's C++ writes to) into a file.

    Python's own ``sys.stdout``/``sys.stderr`` writes land there too; the progress bar writes to a duplicate of the
    original stderr taken before (see :func:`original_stderr`). :meth:`read_new` returns the text written since the
    last call.
    """

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile(mode="w+b")
        self._saved: tuple[int, int] | None = None
        self._pos = 0

    def __enter__(self) -> "FdCapture":
        sys.stdout.flush()
        sys.stderr.flush()
        self._saved = (os.dup(1), os.dup(2))
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        return self

    def read_new(self) -> str:
        """The text written to the captured descriptors since the last call."""
        sys.stdout.flush()
        sys.stderr.flush()
        self._file.seek(self._pos)
        data = self._file.read()
        self._pos += len(data)
        self._file.seek(0, os.SEEK_END)
        return data.decode("utf-8", "replace")

    def __exit__(self, *exc: object) -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        if self._saved is not None:
            os.dup2(self._saved[0], 1)
            os.dup2(self._saved[1], 2)
            os.close(self._saved[0])
            os.close(self._saved[1])
            self._saved = None


_STDERR_DUP: Any = None


def original_stderr():
    """A text stream on a duplicate of the process's stderr, taken once (not redirected by :class:`FdCapture`)."""
    global _STDERR_DUP
    if _STDERR_DUP is None:
        _STDERR_DUP = os.fdopen(os.dup(2), "w", buffering=1)
    return _STDERR_DUP


_COLLISION_WARNING = re.compile(r"collision with (vehicle|person)")


def classify_sumo_output(text: str) -> dict[str, Any]:
    """Count SUMO's ``Warning:`` and ``Error:`` lines in ``text``.

    Returns:
        ``{"warnings", "collision_warnings", "other_warnings", "errors", "other_samples"}``; the samples are the
        first distinct non-collision warnings and errors, with digits replaced by ``#``.
    """
    out = {"warnings": 0, "collision_warnings": 0, "other_warnings": 0, "errors": 0, "other_samples": []}
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("Warning:"):
            out["warnings"] += 1
            if _COLLISION_WARNING.search(line):
                out["collision_warnings"] += 1
                continue
            out["other_warnings"] += 1
        elif line.startswith("Error:"):
            out["errors"] += 1
        else:
            continue
        sample = re.sub(r"\d+(\.\d+)?", "#", line)[:200]
        if sample not in out["other_samples"]:
            out["other_samples"].append(sample)
    return out


@contextlib.contextmanager
def sumo_warnings_on() -> Iterator[None]:
    """Start SUMO with warnings on: wraps ``drs_torchrl.envs.core.sumo_args`` to pass ``--no-warnings false``.

    Only that one option changes (warnings do not change the simulation); the wrapper is removed on exit.
    """
    from drs_torchrl.envs import core

    original = core.sumo_args

    def with_warnings(*args: Any, **kwargs: Any) -> list[str]:
        out = list(original(*args, **kwargs))
        if "--no-warnings" in out:
            out[out.index("--no-warnings") + 1] = "false"
        return out

    core.sumo_args = with_warnings
    try:
        yield
    finally:
        core.sumo_args = original


# ---------------------------------------------------------------------------------------------------- one chunk
@dataclass
class ChunkStats:
    """The counts of one chunk (see the module docstring for their meaning)."""

    episodes: int = 0
    steps: int = 0
    agent_steps: int = 0
    errors: int = 0
    error_tracebacks: list[str] = field(default_factory=list)
    nonfinite: Counter = field(default_factory=Counter)
    empty_mask_alive: int = 0
    illegal_actions: int = 0
    off_road_legal: int = 0
    av_av_contacts: int = 0
    av_av_where: Counter = field(default_factory=Counter)
    collisions_by_kind: Counter = field(default_factory=Counter)
    python_warnings: int = 0
    python_warning_samples: list[str] = field(default_factory=list)
    episode_seeds: list[int] = field(default_factory=list)

    def error(self, where: str) -> None:
        """Record the exception being handled, with its traceback text."""
        self.errors += 1
        if len(self.error_tracebacks) < 20:
            self.error_tracebacks.append(f"{where}\n{traceback.format_exc()}")


def _build(scenario: str, n_av: int, obs_mode: str, horizon: int | None):
    from drs_torchrl.envs import make_env
    from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

    kwargs = {} if horizon is None else {"horizon": horizon}
    return make_env(scenario, n_av=n_av, obs_mode=obs_mode, transforms=[DCZRiskAnnotator(), AlphaScheduler()],
                    **kwargs)


def _close(env, stats: ChunkStats) -> None:
    if env is None:
        return
    try:
        env.close()
    except Exception:  # noqa: BLE001 - recorded, with its traceback
        stats.error("close")


def _nonfinite_rows(t, n_av: int):
    """Per-agent ``[A]`` bool: the agent's row of ``t`` (``[A, ...]``) holds NaN/inf."""
    import torch

    if not t.is_floating_point():
        return torch.zeros(n_av, dtype=torch.bool)
    return ~torch.isfinite(t.reshape(n_av, -1)).all(-1)


def partner_side(kin) -> str:
    """Where the nearest other AV lies in one AV's view: ``"ahead"``, ``"behind"`` or ``"beside"``.

    Args:
        kin: the AV's own view of the raw kinematics ``[N, KIN_FEATURES]`` (node 0 is the AV itself, world frame).

    Returns:
        For the AV whose box is nearest to touching the AV's: ``"ahead"`` when the longitudinal offset (in the
        AV's heading frame) exceeds the lateral one (the env's ``collided_ahead`` test), ``"behind"`` for the
        mirror case, else ``"beside"``; ``"unknown"`` without another AV in the view.
    """
    import torch

    from drs_torchrl.contract import Kin, NodeKind

    others = (kin[1:, Kin.KIND] == int(NodeKind.AV)).nonzero().flatten() + 1
    if len(others) == 0:
        return "unknown"
    dx, dy = kin[others, Kin.X] - kin[0, Kin.X], kin[others, Kin.Y] - kin[0, Kin.Y]
    h = kin[0, Kin.HEADING]
    lon_all = dx * torch.cos(h) + dy * torch.sin(h)
    lat_all = -dx * torch.sin(h) + dy * torch.cos(h)
    # the partner is the AV whose box is nearest to touching (offsets over the half sums of lengths / widths), not
    # the nearest centre: an AV a lane over, level with the ego, can be nearer than the one touching it from behind
    half_l = 0.5 * (kin[0, Kin.LENGTH] + kin[others, Kin.LENGTH]).clamp_min(1e-3)
    half_w = 0.5 * (kin[0, Kin.WIDTH] + kin[others, Kin.WIDTH]).clamp_min(1e-3)
    j = int(torch.argmin(torch.maximum(lon_all.abs() / half_l, lat_all.abs() / half_w)))
    lon, lat = float(lon_all[j]), float(lat_all[j])
    if lon > abs(lat):
        return "ahead"
    if -lon > abs(lat):
        return "behind"
    return "beside"


def play_episode(env, policy, seed: int, n_av: int, stats: ChunkStats) -> None:
    """Play one episode of random legal actions from ``env.reset(seed=seed)`` to the end, counting into ``stats``.

    Raises:
        Whatever the env or the policy raises (the caller records it).
    """
    import torch
    from torchrl.envs.utils import step_mdp

    from drs_torchrl.contract import Keys, NodeKind

    info = Keys.info
    td = env.reset(seed=seed)
    while True:
        mask = td[Keys.action_mask].bool()
        kin_before = td[Keys.kinematics]
        alive = td[Keys.mask].reshape(n_av).bool()
        empty = ~mask.any(-1)
        # counted here; the policy then raises for the empty row, which ends the episode with a recorded error
        stats.empty_mask_alive += int((empty & alive).sum())
        td = policy(td)
        action = td[Keys.action].reshape(n_av)
        legal = mask.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        stats.illegal_actions += int((~legal & alive).sum())
        td = env.step(td)
        nxt = td["next"]
        stats.steps += 1
        stats.agent_steps += int(alive.sum())
        for name, key in (("reward", Keys.reward), ("safety_reward", Keys.safety_reward), ("risk", Keys.risk),
                          ("alpha", Keys.alpha)):
            stats.nonfinite[name] += int((_nonfinite_rows(nxt[key], n_av) & alive).sum())
        obs = nxt[Keys.nodes[:2]]
        bad_obs = torch.zeros(n_av, dtype=torch.bool)
        for leaf in obs.values(True, True):
            bad_obs |= _nonfinite_rows(leaf, n_av)
        stats.nonfinite["observation"] += int((bad_obs & alive).sum())
        off = nxt[(*info, "off_road")].reshape(n_av).bool()
        stats.off_road_legal += int((off & legal & alive).sum())
        collided = nxt[(*info, "collided")].reshape(n_av).bool() & alive
        kind = nxt[(*info, "collided_with")].reshape(n_av)
        av_av = collided & (kind == int(NodeKind.AV))
        stats.av_av_contacts += int(av_av.sum())
        for i in av_av.nonzero().flatten().tolist():
            stats.av_av_where[partner_side(kin_before[i])] += 1
        for k in kind[collided].tolist():
            stats.collisions_by_kind[NodeKind(int(k)).name if int(k) in NodeKind._value2member_map_ else str(k)] += 1
        if bool(nxt["done"].all()):
            break
        td = step_mdp(td)
    stats.episodes += 1


def run_chunk(scenario: str, n_av: int, obs_mode: str, chunk: int, chunk_episodes: int, horizon: int | None,
              capture: FdCapture | None, on_episode=None, first_seed: int = 0) -> dict[str, Any]:
    """Play one chunk (episodes ``first_seed + chunk * chunk_episodes ...`` of the cell, seeded by their index) in a
    fresh env.

    Args:
        scenario, n_av, obs_mode: the cell.
        chunk: the chunk index within the cell.
        chunk_episodes: episodes per chunk.
        horizon: the env's horizon (steps), ``None`` for the scenario's default.
        capture: the descriptor capture whose new text is scanned for SUMO warnings, or ``None``.
        on_episode: called after every episode (the progress bar).
        first_seed: the seed of the cell's first episode (a fresh soak on seeds no earlier soak played).

    Returns:
        The chunk's JSON record (without the run-level fields).
    """
    from drs_torchrl.envs import MaskedRandomPolicy

    stats = ChunkStats()
    first = first_seed + chunk * chunk_episodes
    sumo = Counter()
    samples: list[str] = []
    if capture is not None:
        capture.read_new()  # drop what came before this chunk
    rss_start, t0, t_start = rss_mib(), time.perf_counter(), time.time()
    env = None
    policy = MaskedRandomPolicy(seed=first)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for seed in range(first, first + chunk_episodes):
            stats.episode_seeds.append(seed)
            try:
                if env is None:
                    env = _build(scenario, n_av, obs_mode, horizon)
                play_episode(env, policy, seed, n_av, stats)
            except Exception:  # noqa: BLE001 - recorded with its traceback, then a fresh env
                stats.error(f"{chunk_id(scenario, n_av, obs_mode, chunk)} episode seed {seed}")
                _close(env, stats)
                env = None
            if capture is not None:
                got = classify_sumo_output(capture.read_new())
                for k in ("warnings", "collision_warnings", "other_warnings", "errors"):
                    sumo[k] += got[k]
                samples += [s for s in got["other_samples"] if s not in samples][: 5 - len(samples)]
            if on_episode is not None:
                on_episode()
        _close(env, stats)
        env = None
    for w in caught:
        stats.python_warnings += 1
        text = f"{w.category.__name__}: {w.message}"[:200]
        if len(stats.python_warning_samples) < 5 and text not in stats.python_warning_samples:
            stats.python_warning_samples.append(text)
    if capture is not None:
        got = classify_sumo_output(capture.read_new())
        for k in ("warnings", "collision_warnings", "other_warnings", "errors"):
            sumo[k] += got[k]
    wall = time.perf_counter() - t0
    return {
        "chunk_id": chunk_id(scenario, n_av, obs_mode, chunk),
        "scenario": scenario, "n_av": n_av, "obs_mode": obs_mode, "chunk": chunk, "chunk_episodes": chunk_episodes,
        "horizon": horizon, "horizon_is_env_default": horizon is None, "first_seed": first_seed,
        "episode_seeds": [first, first + chunk_episodes - 1],
        "episodes": stats.episodes, "steps": stats.steps, "agent_steps": stats.agent_steps,
        "errors": stats.errors, "error_tracebacks": stats.error_tracebacks,
        "nonfinite": {k: stats.nonfinite[k] for k in ("observation", "reward", "safety_reward", "risk", "alpha")},
        "empty_mask_alive": stats.empty_mask_alive, "illegal_actions": stats.illegal_actions,
        "off_road_legal": stats.off_road_legal, "av_av_contacts": stats.av_av_contacts,
        "av_av_side": stats.av_av_where["beside"],
        "av_av_where": {k: stats.av_av_where[k] for k in ("ahead", "behind", "beside", "unknown")},
        "collisions_by_kind": dict(stats.collisions_by_kind),
        "sumo_captured": capture is not None,
        "sumo_warnings": sumo["warnings"], "sumo_collision_warnings": sumo["collision_warnings"],
        "sumo_other_warnings": sumo["other_warnings"], "sumo_errors": sumo["errors"],
        "sumo_warning_samples": samples,
        "python_warnings": stats.python_warnings, "python_warning_samples": stats.python_warning_samples,
        "rss_start_mib": round(rss_start, 2), "rss_end_mib": round(rss_mib(), 2),
        "time_start": t_start, "time_end": time.time(), "wall_s": round(wall, 3),
        "steps_per_s": round(stats.steps / wall, 2) if wall > 0 else None,
    }


# ---------------------------------------------------------------------------------------------------- the soak
def plan(scenarios, n_avs, obs_modes, episodes_per_cell: int, chunk_episodes: int) -> list[tuple[str, int, str, int]]:
    """Every chunk ``(scenario, n_av, obs_mode, chunk)`` of the soak, cell by cell, chunk 0 of every cell first.

    Going round the cells chunk by chunk (not cell after cell) keeps a soak stopped early spread over all cells.
    """
    n_chunks = math.ceil(episodes_per_cell / chunk_episodes) if episodes_per_cell > 0 else 0
    cells = list(itertools.product(scenarios, n_avs, obs_modes))
    return [(s, n, o, c) for c in range(n_chunks) for (s, n, o) in cells]


def run_soak(out: pathlib.Path, scenarios=SCENARIOS, n_avs=N_AVS, obs_modes=OBS_MODES, episodes_per_cell: int = 10,
             chunk_episodes: int = 5, horizon: int | None = None, sumo_warnings: bool = True,
             progress: bool = True, first_seed: int = 0) -> list[dict[str, Any]]:
    """Run every chunk of the soak not yet in ``out/soak.jsonl``; append one record per finished chunk.

    Args:
        out: output folder (created).
        scenarios, n_avs, obs_modes: the cells.
        episodes_per_cell: episodes per cell in total (rounded up to whole chunks).
        chunk_episodes: episodes per chunk (the unit of resumption). Must match the records already in ``out``.
        horizon: env horizon in steps; ``None`` keeps each scenario's own.
        sumo_warnings: turn SUMO's warnings on and capture SUMO's console output.
        progress: show a tqdm bar of the episodes still to run.
        first_seed: the seed of every cell's first episode (must match the records already in ``out``).

    Returns:
        The records written by this call.

    Raises:
        ValueError: ``chunk_episodes`` or ``horizon`` differs from the records already in ``out`` (the chunks would
            not line up), or a count is not a positive integer.
    """
    from tqdm import tqdm

    if chunk_episodes < 1 or episodes_per_cell < 0:
        raise ValueError(f"chunk_episodes must be >= 1 and episodes_per_cell >= 0, got {chunk_episodes}, "
                         f"{episodes_per_cell}")
    out.mkdir(parents=True, exist_ok=True)
    path = out / JSONL
    done = {}
    for r in read_records(path):
        if (r.get("chunk_episodes") != chunk_episodes or r.get("horizon") != horizon
                or r.get("first_seed", 0) != first_seed):
            raise ValueError(
                f"{path} holds chunks of {r.get('chunk_episodes')} episodes with horizon {r.get('horizon')} from seed "
                f"{r.get('first_seed', 0)}; this run asks for --chunk-episodes {chunk_episodes} --horizon {horizon} "
                f"--first-seed {first_seed}. Resume with the same values, or use another --out.")
        done[r["chunk_id"]] = r
    todo = [c for c in plan(scenarios, n_avs, obs_modes, episodes_per_cell, chunk_episodes)
            if chunk_id(*c) not in done]
    commit = git_commit()
    import drs_torchrl.envs  # noqa: F401 - the run's starting RSS includes torch, torchrl and the env modules
    import drs_torchrl.transforms  # noqa: F401

    run_rss = rss_mib()
    written = []
    bar = tqdm(total=len(todo) * chunk_episodes, desc="soak episodes", unit="ep", disable=not progress,
               file=original_stderr(), dynamic_ncols=True)
    if done:
        bar.write(f"resuming: {len(done)} chunk(s) already in {path}, {len(todo)} to run")
    capture_cm = FdCapture() if sumo_warnings else contextlib.nullcontext()
    warn_cm = sumo_warnings_on() if sumo_warnings else contextlib.nullcontext()
    try:
        with warn_cm, capture_cm as capture:
            for scenario, n_av, obs_mode, chunk in todo:
                bar.set_postfix_str(chunk_id(scenario, n_av, obs_mode, chunk))
                rec = run_chunk(scenario, n_av, obs_mode, chunk, chunk_episodes, horizon, capture,
                                on_episode=lambda: bar.update(1), first_seed=first_seed)
                rec.update({"commit": commit, "pid": os.getpid(), "run_rss_start_mib": round(run_rss, 2)})
                with open(path, "a") as f:
                    f.write(json.dumps(rec) + "\n")
                written.append(rec)
                if rec["errors"]:
                    bar.write(f"{rec['chunk_id']}: {rec['errors']} error(s); first:\n{rec['error_tracebacks'][0]}")
    finally:
        bar.close()
    return written


# ---------------------------------------------------------------------------------------------------- reporting
COUNT_FIELDS = ("errors", "nonfinite", "empty_mask_alive", "off_road_legal", "av_av_contacts", "sumo_other_warnings",
                "sumo_errors")


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per-cell totals of the chunk records (in scenario, n_av, obs_mode order)."""
    cells: dict[tuple, dict[str, Any]] = {}
    for r in records:
        key = (r["scenario"], r["n_av"], r["obs_mode"])
        c = cells.setdefault(key, {"scenario": key[0], "n_av": key[1], "obs_mode": key[2], "chunks": 0, "episodes": 0,
                                   "steps": 0, "agent_steps": 0, "wall_s": 0.0, "errors": 0, "nonfinite": 0,
                                   "empty_mask_alive": 0, "illegal_actions": 0, "off_road_legal": 0,
                                   "av_av_contacts": 0, "av_av_side": 0, "collisions": 0, "sumo_collision_warnings": 0,
                                   "sumo_other_warnings": 0, "sumo_errors": 0, "python_warnings": 0,
                                   "rss_first_mib": r["rss_start_mib"], "rss_last_mib": r["rss_end_mib"],
                                   "_t0": r["time_start"], "_t1": r["time_end"]})
        c["chunks"] += 1
        for k in ("episodes", "steps", "agent_steps", "wall_s", "errors", "empty_mask_alive", "illegal_actions",
                  "off_road_legal", "av_av_contacts", "av_av_side", "sumo_collision_warnings", "sumo_other_warnings",
                  "sumo_errors",
                  "python_warnings"):
            c[k] += r[k]
        c["nonfinite"] += sum(r["nonfinite"].values())
        c["collisions"] += sum(r["collisions_by_kind"].values())
        if r["time_start"] < c["_t0"]:
            c["_t0"], c["rss_first_mib"] = r["time_start"], r["rss_start_mib"]
        if r["time_end"] > c["_t1"]:
            c["_t1"], c["rss_last_mib"] = r["time_end"], r["rss_end_mib"]
    order = {s: i for i, s in enumerate(SCENARIOS)}
    out = sorted(cells.values(), key=lambda c: (order.get(c["scenario"], 99), c["scenario"], c["n_av"],
                                                OBS_MODES.index(c["obs_mode"]) if c["obs_mode"] in OBS_MODES else 9))
    for c in out:
        c["steps_per_s"] = c["steps"] / c["wall_s"] if c["wall_s"] > 0 else float("nan")
        del c["_t0"], c["_t1"]
    return out


def markdown_table(records: list[dict[str, Any]]) -> str:
    """The per-cell table (markdown) of the records, with a total row."""
    cells = summarise(records)
    cols = ["scenario", "AVs", "obs", "episodes", "steps", "errors", "non-finite", "empty mask", "off-road (legal)",
            "AV-AV contacts (beside)", "collisions", "SUMO coll. warn.", "SUMO other warn.", "SUMO errors", "steps/s",
            "RSS first/last MiB"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for c in cells:
        lines.append("| " + " | ".join(str(v) for v in (
            c["scenario"], c["n_av"], c["obs_mode"], c["episodes"], c["steps"], c["errors"], c["nonfinite"],
            c["empty_mask_alive"], c["off_road_legal"], f"{c['av_av_contacts']} ({c['av_av_side']})", c["collisions"],
            c["sumo_collision_warnings"], c["sumo_other_warnings"], c["sumo_errors"], f"{c['steps_per_s']:.0f}",
            f"{c['rss_first_mib']:.0f} / {c['rss_last_mib']:.0f}")) + " |")
    if cells:
        t = {k: sum(c[k] for c in cells) for k in ("episodes", "steps", "errors", "nonfinite", "empty_mask_alive",
                                                   "off_road_legal", "av_av_contacts", "av_av_side", "collisions",
                                                   "sumo_collision_warnings", "sumo_other_warnings", "sumo_errors",
                                                   "wall_s")}
        recs = sorted(records, key=lambda r: r["time_start"])
        lines.append("| " + " | ".join(str(v) for v in (
            "**all**", "", "", t["episodes"], t["steps"], t["errors"], t["nonfinite"], t["empty_mask_alive"],
            t["off_road_legal"], f"{t['av_av_contacts']} ({t['av_av_side']})", t["collisions"],
            t["sumo_collision_warnings"],
            t["sumo_other_warnings"], t["sumo_errors"], f"{t['steps'] / t['wall_s']:.0f}",
            f"{recs[0]['rss_start_mib']:.0f} / {recs[-1]['rss_end_mib']:.0f}")) + " |")
    return "\n".join(lines)


def make_figure(records: list[dict[str, Any]], path: pathlib.Path) -> None:
    """Draw the soak figure from the records: per-cell counts, steps/s per cell, and RSS over time.

    Args:
        records: chunk records (``read_records``).
        path: the image file to write (its folder is created).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cells = summarise(records)
    if not cells:
        raise ValueError("no soak records to draw")
    labels = [f"{c['scenario']} {c['n_av']} {c['obs_mode'][0]}" for c in cells]
    x = np.arange(len(cells))
    fig, axes = plt.subplots(3, 1, figsize=(13, 10.5), constrained_layout=True)
    ax = axes[0]
    series = [("episodes", "episodes"), ("collisions", "collisions (all kinds)"), ("av_av_contacts", "AV-AV contacts"),
              ("av_av_side", "AV-AV contacts, partner beside"),
              ("off_road_legal", "off-road after a legal action"), ("errors", "errors"),
              ("nonfinite", "non-finite values"), ("empty_mask_alive", "all-False masks (alive)"),
              ("sumo_other_warnings", "SUMO non-collision warnings"), ("sumo_errors", "SUMO errors")]
    w = 0.9 / len(series)
    for i, (k, name) in enumerate(series):
        vals = np.array([c[k] for c in cells], dtype=float)
        ax.bar(x - 0.45 + (i + 0.5) * w, np.maximum(vals, 0), w, label=f"{name} (total {int(vals.sum())})")
    ax.set_yscale("symlog", linthresh=1)
    ax.set_ylim(0, 30 * max(max(c[k] for c in cells) for k, _ in series) + 10)  # room for the legend
    ax.set_xticks(x, labels, rotation=90, fontsize=7)
    ax.set_ylabel("count per cell")
    ax.set_title(f"Random legal play: {sum(c['episodes'] for c in cells)} episodes, "
                 f"{sum(c['steps'] for c in cells)} env steps (issue 18 target: {TARGET_EPISODES} episodes)")
    ax.legend(fontsize=7, ncol=3)
    ax = axes[1]
    ax.bar(x, [c["steps_per_s"] for c in cells], color="tab:gray")
    ax.set_xticks(x, labels, rotation=90, fontsize=7)
    ax.set_ylabel("env steps/s (checks included)")
    ax.set_title("Throughput per cell (scenario, AVs, obs mode f=fused l=local); 2 shared CPU cores")
    ax = axes[2]
    recs = sorted(records, key=lambda r: r["time_start"])
    t0 = recs[0]["time_start"]
    for pid in dict.fromkeys(r["pid"] for r in recs):
        rs = [r for r in recs if r["pid"] == pid]
        ts = [v for r in rs for v in ((r["time_start"] - t0) / 60, (r["time_end"] - t0) / 60)]
        ms = [v for r in rs for v in (r["rss_start_mib"], r["rss_end_mib"])]
        ax.plot(ts, ms, marker=".", lw=1, label=f"process {pid} ({len(rs)} chunks)")
    ax.set_xlabel("minutes since the first chunk")
    ax.set_ylabel("RSS (MiB)")
    ax.set_title("Resident memory at the start and end of every chunk")
    ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring. Returns the exit status (1 when any error was recorded)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--out", type=pathlib.Path, required=True, help="output folder (soak.jsonl is appended there)")
    p.add_argument("--episodes-per-cell", type=int, default=10)
    p.add_argument("--chunk-episodes", type=int, default=5, help="episodes per chunk (the unit of resumption)")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    p.add_argument("--n-av", nargs="+", type=int, default=list(N_AVS))
    p.add_argument("--obs-modes", nargs="+", default=list(OBS_MODES))
    p.add_argument("--horizon", type=int, default=None,
                   help="env horizon in steps (default: each scenario's own, 250-300 steps)")
    p.add_argument("--no-sumo-warnings", action="store_true",
                   help="keep the core's --no-warnings and do not capture SUMO's console output")
    p.add_argument("--figure", type=pathlib.Path, default=None, help="draw the figure of out/soak.jsonl here")
    p.add_argument("--summary", action="store_true", help="print the per-cell markdown table of out/soak.jsonl")
    p.add_argument("--first-seed", type=int, default=0,
                   help="seed of every cell's first episode (a fresh soak: seeds no earlier soak played)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    horizon_note = "the env's own horizon per scenario" if a.horizon is None else f"episodes cut at horizon={a.horizon}"
    print(f"soak: {len(a.scenarios) * len(a.n_av) * len(a.obs_modes)} cells x {a.episodes_per_cell} episodes "
          f"({horizon_note}), out {a.out}", flush=True)
    written = run_soak(a.out, a.scenarios, a.n_av, a.obs_modes, a.episodes_per_cell, a.chunk_episodes, a.horizon,
                       sumo_warnings=not a.no_sumo_warnings, progress=not a.no_progress, first_seed=a.first_seed)
    records = read_records(a.out / JSONL)
    print(f"soak: {len(written)} chunk(s) run now, {len(records)} in {a.out / JSONL}", flush=True)
    if a.summary:
        print(markdown_table(records))
    if a.figure is not None:
        make_figure(records, a.figure)
        print(f"figure: {a.figure}")
    return 1 if any(r["errors"] for r in written) else 0


if __name__ == "__main__":
    sys.exit(main())
