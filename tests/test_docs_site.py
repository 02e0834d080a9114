"""The docs site builds with `mkdocs build --strict`: every page in the nav, no broken link, the API reference of
every subpackage rendered from the docstrings; a documented parameter that is not in the signature fails it."""

import os
import pathlib
import subprocess
import sys
import textwrap

REPO = pathlib.Path(__file__).resolve().parents[1]
SUBPACKAGES = ("envs", "transforms", "modules", "objectives", "data", "evaluation", "training")
PAGES = ("design", "environment", "learner", "recipes", "results", "risk", "scenarios", "performance", "reliability",
         "extending", "replay_and_baselines", "results_founding")

def _mkdocs(config: pathlib.Path, site: pathlib.Path, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


def test_docs_site_builds_strict(tmp_path):
    site = tmp_path / "site"
    res = _mkdocs(REPO / "mkdocs.yml", site, REPO)
    assert res.returncode == 0, res.stderr[-4000:]
    for page in PAGES:
        assert (site / page / "index.html").is_file(), page
    index = (site / "index.html").read_text()
    assert "Composing DRS-PPO by hand" in index and "DCZRiskAnnotator" in index  # the README, included
    for sub in SUBPACKAGES:
        html = (site / "api" / sub / "index.html").read_text()
        assert f'id="drs_torchrl.{sub}"' in html and html.count('id="drs_torchrl.') > 20, sub
    dcz = (site / "api" / "transforms" / "index.html").read_text()
    # a grouped "Args" item is rendered as one row per parameter; Sphinx roles as code
    assert dcz.count("<code>node_mask_key</code>") >= 2
    assert ":class:" not in dcz and ":func:" not in (site / "api" / "envs" / "index.html").read_text()
    assert (site / "img" / "lveb_drs_vs_cppo.gif").is_file()
    assert not list(site.rglob("*.py"))  # the figure scripts are not part of the site


def test_a_documented_parameter_missing_from_the_signature_fails_the_build(tmp_path):
    # the site's own mkdocstrings options and extension, on a module whose docstring went stale
    pkg = tmp_path / "src" / "stale"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent('''\
        def f(x: int, new_name: int = 0) -> int:
            """Add.

            Args:
                x, old_name: the two numbers.
            """
            return x + new_name
        '''))
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# stale\n\n::: stale\n")
    cfg = (REPO / "mkdocs.yml").read_text()
    head, _, plugins = cfg.partition("\nplugins:")
    plugins = plugins.replace("paths: [src]", f"paths: [{tmp_path / 'src'}]").replace(
        "docs/_ext/", f"{REPO / 'docs' / '_ext'}/")
    (tmp_path / "mkdocs.yml").write_text(f"site_name: stale\nstrict: true\nplugins:{plugins}")
    res = _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site", tmp_path)
    assert res.returncode != 0 and "Parameter 'old_name' does not appear in the function signature" in res.stderr, \
        res.stderr[-3000:]
    # and with the docstring fixed it builds
    (pkg / "__init__.py").write_text((pkg / "__init__.py").read_text().replace("old_name", "new_name"))
    res = _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site", tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]


def test_grouped_args_are_split_one_item_per_name():
    sys.path.insert(0, str(REPO / "docs" / "_ext"))
    try:
        from griffe_grouped_args import rewrite, roles_to_code
    finally:
        sys.path.remove(str(REPO / "docs" / "_ext"))
    doc = "Args:\n    a, b_key,\n        c_key: shared.\n        more.\n    *_key: keys.\n    **kw: rest.\n\nReturns:\n    x, y: z."
    assert rewrite(doc, ["a", "b_key", "c_key", "d_key", "kw"]) == (
        "Args:\n    a: shared.\n        more.\n    b_key: shared.\n        more.\n    c_key: shared.\n        more.\n"
        "    b_key: keys.\n    c_key: keys.\n    d_key: keys.\n    **kw: rest.\n\nReturns:\n    x, y: z.")
    assert roles_to_code(":class:`~a.B` :meth:`.C.d` :data:`x.Y`") == "`B` `C.d` `x.Y`"
