"""The run config's schema (src/drs_torchrl/training/config.py, sections.py): the recipes' YAML compose onto it, the
documented overrides are accepted, typos / wrong types / missing and out-of-range values are refused by name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import MissingMandatoryValue

from drs_torchrl.training.config import SCHEMA_VERSION, SCHEMAS, to_plain, to_schema

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = str(ROOT / "recipes" / "config")
RECIPES = {"drs_ppo": "drs_ppo", "ppo": "cppo", "ppo_lag": "ppo_lag", "dqn": "cdqn"}


def _compose(recipe: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name=recipe, overrides=overrides)


def _documented_command_lines() -> list[tuple[str, list[str]]]:
    """``(recipe, overrides)`` of every training command line in README.md and docs/*.md (continuation lines
    joined; placeholders, sweeps' extra values, resume= and hydra.* left out: they are not the schema's)."""
    out = set()
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = re.sub(r"\\\n\s*", " ", path.read_text())
        for m in re.finditer(r"python recipes/(drs_ppo|ppo|ppo_lag|dqn)\.py([^\n`|#]*)", text):
            args = []
            for tok in m.group(2).split():
                if tok.startswith("-") or "=" not in tok or tok.startswith(("resume=", "hydra.")):
                    continue
                key, value = tok.split("=", 1)
                if any(c in value for c in "<>$") or value in ("S", "D") or key == "algorithm" and value == "cppo":
                    continue  # a placeholder; dqn.py algorithm=cppo is the documented refusal (test_algorithms.py)
                args.append(f"{key}={value.split(',')[0] if key == 'seed' else value}")
            out.add((m.group(1), tuple(args)))
    return sorted((r, list(a)) for r, a in out)


DOCUMENTED = _documented_command_lines()


def test_the_docs_hold_the_overrides_this_file_is_about():
    flat = {a for _, args in DOCUMENTED for a in args}
    for needed in ("+preset=paper", "collector.num_workers=2", "projection.enabled=false", "algorithm=cd3qn"):
        assert needed in flat, sorted(flat)
    assert any(a.startswith("+env.kwargs.safety_reward=") for a in flat)


@pytest.mark.parametrize(("recipe", "overrides"), DOCUMENTED, ids=[f"{r}:{' '.join(a)}" for r, a in DOCUMENTED])
def test_every_documented_command_line_composes_onto_the_schema(recipe, overrides):
    cfg = _compose(recipe, overrides)
    typed = to_schema(cfg, recipe=recipe)
    assert type(typed) is SCHEMAS[cfg.algorithm]


@pytest.mark.parametrize("overrides", [["projection.headroom=4"], ["+env.kwargs.lead_gap=[10,22]"],
                                       ["+alpha.temperature=0.02"], ["env.constraints=[a,b,c,d]"],
                                       ["+preset=paper", "projection.max_norm=28"]])
def test_more_overrides_of_the_docs(overrides):
    typed = to_schema(_compose("drs_ppo", overrides))
    assert typed.alpha["alpha0"] == 0.8


@pytest.mark.parametrize("recipe", ["ppo", "ppo_lag"])
def test_the_paper_preset_reaches_every_ppo_recipe(recipe):
    typed = to_schema(_compose(recipe, ["+preset=paper"]))
    assert typed.projection.max_norm == 12.0 and typed.loss.ratio_mode == "paper" and typed.optim.epochs == 3


@pytest.mark.parametrize(("recipe", "algorithm"), [*RECIPES.items(), ("dqn", "cd3qn")])
def test_the_schema_defaults_are_the_shipped_yaml(recipe, algorithm):
    """``to_schema({})`` is the recipe's YAML: a partial dict means "the recipe with these values"."""
    composed = OmegaConf.to_container(_compose(recipe, [f"algorithm={algorithm}"]), resolve=True)
    assert to_plain(to_schema({}, algorithm)) == {**composed, "schema_version": SCHEMA_VERSION}


@pytest.mark.parametrize(("override", "match"), [
    ("optim.lrr=1e-3", r"Key 'lrr' not in 'PPOOptimConfig'[\s\S]*full_key: optim.lrr"),  # a typo, named by Hydra
    ("optimm.lr=1e-3", r"Key 'optimm' not in 'DRSPPOConfig'"),
    ("optim.lr=fast", r"Value 'fast' of type 'str' could not be converted to Float[\s\S]*full_key: optim.lr"),
    ("env.n_av=[2]", r"full_key: env.n_av"),
    ("collector.total_frames=1.5", r"full_key: collector.total_frames"),
])
def test_a_typo_or_a_wrong_type_is_refused_by_hydra_with_its_path(override, match):
    with pytest.raises(ConfigCompositionException) as info:
        _compose("drs_ppo", [override])
    text = str(info.value) + str(info.value.__cause__ or "")
    assert re.search(match, text), text


def test_an_appended_unknown_key_is_refused_before_the_run():
    cfg = _compose("drs_ppo", ["+optim.lrr=1e-3"])  # Hydra lets "+" add to a structured node; the recipe's to_schema
    with pytest.raises(KeyError, match=r"Key 'lrr' not in 'PPOOptimConfig'[\s\S]*full_key: optim.lrr"):
        to_schema(cfg, recipe="drs_ppo")


def test_a_typo_in_a_yaml_file_is_refused(tmp_path):
    (tmp_path / "typo.yaml").write_text("defaults:\n  - ppo_schema\n  - _self_\noptim:\n  learning_rate: 0.1\n")
    with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
        with pytest.raises(ConfigCompositionException, match="learning_rate"):
            compose(config_name="typo")


@pytest.mark.parametrize(("recipe", "override", "match"), [
    ("drs_ppo", "alpha.alpha0=0.4", r"alpha.alpha0=0.4 is invalid: it must lie in the open interval \(0.5, 1\)"),
    ("drs_ppo", "alpha.mode=linear", r"alpha.mode='linear' is invalid: it must be one of \('piecewise', 'smooth'\)"),
    ("drs_ppo", "optim.lr=0", r"optim.lr=0.0 is invalid: it must be a finite number > 0; .*optim.lr=7.5e-4"),
    ("ppo", "collector.total_frames=100", r"collector.total_frames=100 is invalid.*0 iterations"),
    ("ppo", "optim.minibatch_size=601", r"optim.minibatch_size=601 is larger than collector.frames_per_batch=600"),
    ("ppo_lag", "loss.gamma=1.5", r"loss.gamma=1.5 is invalid: it must be a finite number in \(0, 1\]"),
    ("dqn", "buffer.batch_size=100000", r"buffer.batch_size=100000 is larger than buffer.size=50000"),
    ("dqn", "env.n_av=5", r"env.n_av=5 is invalid: it must be a whole number in 1..4"),
    ("dqn", "env.scenario=highway", r"env.scenario='highway' is invalid: unknown scenario"),
    ("drs_ppo", "projection.headroom=0.5", r"projection.headroom=0.5 is invalid"),
    ("ppo", "logger.backend=tensorboard", r"logger.backend='tensorboard' is invalid"),
    ("ppo", "seed=-1", r"seed=-1 is invalid: it must be a whole number >= 0"),
])
def test_a_value_out_of_range_is_refused_with_key_value_and_fix(recipe, override, match):
    cfg = _compose(recipe, [override])  # the type is right: Hydra composes it, the schema's __post_init__ refuses it
    with pytest.raises(ValueError, match=match):
        to_schema(cfg, recipe=recipe)


def test_a_missing_value_is_refused_with_its_path():
    with pytest.raises(MissingMandatoryValue, match="seed"):
        to_schema(_compose("ppo", ["seed=???"]))


def test_an_algorithm_of_another_recipe_is_refused_by_name():
    with pytest.raises(ValueError, match=r"recipes/dqn.py trains algorithm=cdqn or algorithm=cd3qn, got "
                                         r"algorithm='cppo' \(trained by recipes/ppo.py\)"):
        to_schema({"algorithm": "cppo"}, recipe="dqn")
    with pytest.raises(ValueError, match=r"algorithm='sac' is invalid: it must be one of"):
        to_schema({"algorithm": "sac"})


def test_plain_dict_entry_fills_sections_and_refuses_unknown_keys():
    typed = to_schema({"algorithm": "cppo", "seed": 3, "collector": {"frames_per_batch": 10, "total_frames": 20},
                       "optim": {"minibatch_size": 5}})
    assert (typed.seed, typed.collector.num_workers, typed.optim.lr, typed.env.scenario) == (3, 1, 1.5e-3, "lveb")
    with pytest.raises(KeyError, match="full_key: env.nav"):
        to_schema({"algorithm": "cppo", "env": {"nav": 2}})
    with pytest.raises(KeyError, match="full_key: buffer"):  # a DQN section in a PPO config
        to_schema({"algorithm": "cppo", "buffer": {"size": 10}})


def test_to_plain_round_trips_with_a_schema_version():
    typed = to_schema(_compose("drs_ppo", ["+preset=paper"]))
    plain = to_plain(typed)
    assert plain["schema_version"] == SCHEMA_VERSION and plain["projection"]["max_norm"] == 12.0
    assert to_schema(plain) == typed
    assert to_plain(_compose("ppo", []))["schema_version"] == SCHEMA_VERSION  # a DictConfig too


def test_the_keys_of_the_branches_in_progress_are_in_the_schema():
    typed = to_schema({"algorithm": "drs_ppo", "projection": {"safety_headroom": 2.65, "safety_ratio": None,
                                                              "warn_pinned_iterations": 10, "headroom": 2.4}})
    assert typed.projection.safety_headroom == 2.65 and typed.projection.safety_ratio is None
