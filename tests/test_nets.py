"""The committed SUMO nets are exactly what `python -m drs_torchrl.sumo_nets.build` produces from the plain XML of
the top-level sumo_nets/, the package ships what runtime loads, and a built wheel runs a scenario with no source tree."""

import dataclasses
import os
import pathlib
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tomllib
import zipfile

import pytest

from drs_torchrl.envs.scenarios import get_scenario, register_scenario
from drs_torchrl.sumo_nets import SOURCES_DIR
from drs_torchrl.sumo_nets.build import NETS_DIR, SCENARIO_NETS, build_net, main, net_path

_HEADER = re.compile(r"<!--.*?-->", re.S)
REPO = pathlib.Path(__file__).resolve().parents[1]
RUNTIME = (".add.xml", ".net.xml")  # per scenario, in the package (+ the shared vtypes.add.xml)
SOURCES = (".nod.xml", ".edg.xml", ".con.xml")  # per scenario, in the top-level sumo_nets/


def _body(text: str) -> str:
    # netconvert writes a header comment (version, date, the options incl. file paths): ignore comments
    return _HEADER.sub("", text).strip()


@pytest.mark.parametrize("scenario", sorted(SCENARIO_NETS))
def test_net_rebuilds_identically(scenario, tmp_path):
    out = build_net(scenario, tmp_path / f"{scenario}.net.xml")
    committed = net_path(scenario).read_text()
    rebuilt = out.read_text()
    assert "<net " in committed and len(_body(committed)) > 500
    assert _body(rebuilt) == _body(committed)
    # the build read the top-level sources
    assert str(SOURCES_DIR / scenario / f"{scenario}.nod.xml") in rebuilt  # (netconvert's header names its inputs)


def test_sources_at_top_level_runtime_files_in_the_package():
    assert SOURCES_DIR == REPO / "sumo_nets" and (SOURCES_DIR / "README.md").is_file()
    for s in SCENARIO_NETS:
        for suffix in SOURCES:
            assert (SOURCES_DIR / s / f"{s}{suffix}").is_file()
        for suffix in RUNTIME:
            assert (NETS_DIR / s / f"{s}{suffix}").is_file()
        assert get_scenario(s).net_sources == SOURCES_DIR / s
        assert set(get_scenario(s).additional_files) == {NETS_DIR / "vtypes.add.xml", NETS_DIR / s / f"{s}.add.xml"}
    assert (NETS_DIR / "vtypes.add.xml").is_file()
    # no XML is kept in both places
    top = {p.relative_to(SOURCES_DIR) for p in SOURCES_DIR.rglob("*.xml")}
    pkg = {p.relative_to(NETS_DIR) for p in NETS_DIR.rglob("*.xml")}
    assert top and pkg and not top & pkg


def test_build_from_an_explicit_sources_folder(tmp_path):
    src = tmp_path / "nets"
    shutil.copytree(SOURCES_DIR / "lveb", src / "lveb")
    out = build_net("lveb", tmp_path / "lveb.net.xml", sources=src)
    assert str(src / "lveb" / "lveb.nod.xml") in out.read_text()
    assert _body(out.read_text()) == _body(net_path("lveb").read_text())
    with pytest.raises(FileNotFoundError, match="no opi.nod.xml in"):
        build_net("opi", tmp_path / "opi.net.xml", sources=src)


def test_no_sources_names_the_fix(capsys):
    spec = get_scenario("rpc")
    register_scenario(dataclasses.replace(spec, net_sources=None), replace=True)  # what a wheel install has
    try:
        with pytest.raises(SystemExit) as e:
            main(["rpc"])
        assert e.value.code == 2
    finally:
        register_scenario(spec, replace=True)
    err = capsys.readouterr().err
    assert "top-level sumo_nets/" in err and "git clone" in err and "--sources" in err


def test_unknown_scenario_net():
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        build_net("nope")


_RUN_FROM_WHEEL = """
import pathlib, sys
import drs_torchrl, drs_torchrl.sumo_nets as nets
from drs_torchrl.envs import make_env
env = make_env("lveb", n_av=2, seed=0)
td = env.reset()
print("FILE", drs_torchrl.__file__)
print("SOURCES", nets.SOURCES_DIR)
print("OBS", td["agents", "observation", "nodes"].shape[0], bool(td["done"].any()))
env.close()
"""


def _running_site_dirs() -> list[str]:
    # where this interpreter imports packages from: a virtualenv's site-packages (with the base's when it was made
    # with --system-site-packages), the system's site/dist-packages, the user site when it is on
    dirs = [*site.getsitepackages(), sysconfig.get_path("purelib"), sysconfig.get_path("platlib")]
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    return [d for d in dict.fromkeys(dirs) if os.path.isdir(d)]


def _venv_on_this_interpreter(venv: pathlib.Path) -> pathlib.Path:
    """A fresh venv (its own pip, from ensurepip) that also sees the running interpreter's packages (torch, SUMO...).

    ``--system-site-packages`` would not do: from inside a virtualenv it adds the *base* interpreter's packages, not
    the virtualenv's. A ``.pth`` in the new venv's site-packages adds the running interpreter's site dirs instead
    (with ``site.addsitedir``, so their own ``.pth`` files apply, as ``--system-site-packages`` does), after the
    venv's own site-packages: what is installed in the venv wins over the running environment's copy.
    """
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    purelib = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], check=True,
                             capture_output=True, text=True, timeout=60).stdout.strip()
    calls = "; ".join(f"site.addsitedir({d!r})" for d in _running_site_dirs())
    (pathlib.Path(purelib) / "_running_interpreter.pth").write_text(f"import site; {calls}\n")
    return py


def test_wheel_installs_and_runs_without_the_source_tree(tmp_path):
    # build the wheel from a copy of what the build reads (no build/ or egg-info left in the checkout), with the build
    # backend of pyproject.toml called directly (PEP 517): no pip needed in the running environment (a virtualenv
    # made with --without-pip, or by a tool that installs no pip), no network; the dev extra lists the backend
    tree = tmp_path / "tree"
    tree.mkdir()
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / f, tree / f)
    shutil.copytree(REPO / "src", tree / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    env = {**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, "OMP_NUM_THREADS": "1"}
    backend = tomllib.loads((REPO / "pyproject.toml").read_text())["build-system"]["build-backend"]
    build = f"import sys, {backend} as b; print(b.build_wheel(sys.argv[1]))"
    res = subprocess.run([sys.executable, "-c", build, str(wheels)], capture_output=True, text=True, env=env,
                         cwd=tree, timeout=180)
    assert res.returncode == 0, (f"building the wheel with {backend} of {sys.executable} failed (the dev extra "
                                 f"installs it: pip install -e '.[dev]'):\n{res.stderr[-3000:]}")
    (whl,) = wheels.glob("drs_torchrl-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    for s in SCENARIO_NETS:
        for suffix in RUNTIME:
            assert f"drs_torchrl/sumo_nets/{s}/{s}{suffix}" in names
    assert "drs_torchrl/sumo_nets/vtypes.add.xml" in names and "drs_torchrl/sumo_nets/build.py" in names
    assert not [n for n in names if n.endswith((".nod.xml", ".edg.xml", ".con.xml"))]

    # a venv on top of this interpreter's packages (torch, SUMO...), with the wheel, not the checkout, installed
    venv = tmp_path / "venv"
    py = _venv_on_this_interpreter(venv)
    subprocess.run([py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(whl)], check=True, env=env,
                   cwd=tmp_path, timeout=120)
    run = tmp_path / "elsewhere"
    run.mkdir()
    res = subprocess.run([py, "-c", _RUN_FROM_WHEEL], capture_output=True, text=True, env=env, cwd=run, timeout=120)
    assert res.returncode == 0, f"(the venv sees {_running_site_dirs()})\n{res.stderr[-3000:]}"
    out = dict(line.split(" ", 1) for line in res.stdout.splitlines() if line[:1].isupper() and " " in line)
    assert pathlib.Path(out["FILE"]).resolve().is_relative_to(venv.resolve()), out["FILE"]
    assert out["SOURCES"] == "None" and out["OBS"] == "2 False"
    # and the installed build command says what to do instead of failing obscurely
    res = subprocess.run([py, "-m", "drs_torchrl.sumo_nets.build", "lveb"], capture_output=True, text=True, env=env,
                         cwd=run, timeout=120)
    assert res.returncode == 2 and "top-level sumo_nets/" in res.stderr and "git clone" in res.stderr, res.stderr
