"""Examples that cannot rot: every ```python block of README.md and docs/*.md runs, as written, so a renamed argument
or a stale key fails the suite. The blocks run one after the other in one Python process started for them (torch and
TorchRL are imported once), each in a fresh namespace, in its own temporary working folder, with W&B offline and a
time limit; what a block leaves behind (an open SUMO, a collector) is garbage-collected before the next.

A block that is not meant to run (an outline with ``...`` placeholders) says so on the line right before its fence:
``<!-- no-run: why -->`` (an HTML comment: invisible on GitHub and in the docs site). Nothing else is skipped: an
untagged fence that imports the package fails here too (tag it ```python, or ```text if it is not code).
"""

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
FILES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
_FENCE = re.compile(r"^```([\w+-]*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)
_NO_RUN = re.compile(r"<!--\s*no-run:\s*(\S.*?)\s*-->\s*$")
TIMEOUT_S = 150  # per block


def _blocks():
    """``(file, line, lang, code, no_run_reason)`` of every fenced block."""
    out = []
    for f in FILES:
        text = f.read_text()
        for m in _FENCE.finditer(text):
            before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
            no_run = _NO_RUN.search(before)
            line = text[:m.start()].count("\n") + 1
            out.append((f.relative_to(REPO).as_posix(), line, m.group(1), m.group(2), no_run.group(1) if no_run else None))
    return out


BLOCKS = _blocks()
RUN = [b for b in BLOCKS if b[2] in ("python", "py") and b[4] is None]


def test_the_extraction_finds_the_blocks():
    # the README's hand-composed DRS-PPO and the docs' examples are run, not marked away
    readme = [b for b in RUN if b[0] == "README.md"]
    assert len(readme) == 1 and "DualPPOLoss(" in readme[0][3] and "for batch in collector" in readme[0][3]
    assert len({b[0] for b in RUN}) >= 6 and len(RUN) >= 9
    for f, line, lang, code, no_run in BLOCKS:
        if no_run is not None:  # a marker belongs to a python block
            assert lang in ("python", "py"), f"{f}:{line}: a no-run marker before a {lang or 'plain'} fence"
        assert not lang.startswith("py") or lang in ("python", "py"), f"{f}:{line}: ```{lang} would not run: use ```python"
        if not lang:
            assert not re.search(r"^\s*(from|import) (drs_torchrl|torch|torchrl)\b", code, re.M), (
                f"{f}:{line}: untagged fence with Python code: tag it ```python (it then runs) or ```text")


_WORKER = r"""
import gc, json, os, pathlib, signal, sys, time, traceback

blocks, out, root = json.loads(pathlib.Path(sys.argv[1]).read_text()), pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
limit = int(sys.argv[4])

import torch  # as tests/conftest.py: one intra-op thread (the default oversubscribes shared cores ~100x slower)

torch.set_num_threads(1)


def _alarm(signum, frame):
    raise TimeoutError(f"the block ran past {limit} s")


signal.signal(signal.SIGALRM, _alarm)
results = {}
for i, (bid, code) in enumerate(blocks):
    d = root / f"block_{i}"
    d.mkdir()
    os.chdir(d)
    script = d / "example.py"
    script.write_text(code)
    ns = {"__name__": "__main__", "__file__": str(script)}
    t0 = time.perf_counter()
    signal.alarm(limit)
    try:
        exec(compile(code, str(script), "exec"), ns)
        ok, err = True, ""
    except BaseException:  # noqa: BLE001 - SystemExit and the time limit included
        ok, err = False, traceback.format_exc()
    finally:
        signal.alarm(0)
    ns.clear()
    gc.collect()
    results[bid] = {"ok": ok, "error": err, "seconds": round(time.perf_counter() - t0, 2)}
    out.write_text(json.dumps(results))
    print(f"{bid}: {'ok' if ok else 'FAILED'} in {results[bid]['seconds']} s", file=sys.stderr, flush=True)
"""


def _id(b) -> str:
    return f"{b[0]}:{b[1]}"


@pytest.fixture(scope="module")
def doc_results(tmp_path_factory):
    """Run every runnable block once; ``{block id: {"ok", "error", "seconds"}}`` plus the worker's stderr."""
    root = tmp_path_factory.mktemp("doc_examples")
    (root / "worker.py").write_text(_WORKER)
    (root / "blocks.json").write_text(json.dumps([(_id(b), b[3]) for b in RUN]))
    env = {**os.environ, "WANDB_MODE": "offline", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(REPO / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = root / "results.json"
    try:
        res = subprocess.run([sys.executable, str(root / "worker.py"), str(root / "blocks.json"), str(out), str(root),
                              str(TIMEOUT_S)], capture_output=True, text=True, cwd=root, env=env,
                             timeout=TIMEOUT_S * len(RUN) + 60)
        tail = res.stderr[-3000:]
    except subprocess.TimeoutExpired as e:
        tail = (e.stderr or b"")[-3000:].decode(errors="replace") if isinstance(e.stderr, bytes) else str(e.stderr)
    results = json.loads(out.read_text()) if out.is_file() else {}
    return results, tail


@pytest.mark.parametrize("block", RUN, ids=[_id(b) for b in RUN])
def test_doc_example_runs(block, doc_results, record_property):
    results, tail = doc_results
    r = results.get(_id(block))
    assert r is not None, f"{_id(block)} did not run: the worker died before it:\n{tail}"
    record_property("block_seconds", r["seconds"])  # the block's own time (the fixture's setup is all of them)
    print(f"{_id(block)}: {r['seconds']} s")
    assert r["ok"], f"{_id(block)} failed after {r['seconds']} s:\n{r['error'][-4000:]}"
