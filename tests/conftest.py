"""Project-wide pytest settings: offline W&B, headless matplotlib, deterministic torch threads."""

import os

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)

# property-based tests: the suite's examples are fixed ("ci": derandomized, the same every run, so CI cannot flake);
# --hypothesis-profile=explore searches new ones (random, more examples)
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=20, derandomize=True)
settings.register_profile("explore", max_examples=300, derandomize=False)
settings.load_profile("ci")


# ---------------------------------------------------------------------------------------------- global registries
import contextlib  # noqa: E402

import pytest  # noqa: E402


def registry_state():
    """What the global registries hold: the scenario specs with the attributes registration binds on their classes,
    and the algorithm specs. Equal before and after every test module (:func:`_registries_as_found`)."""
    from drs_torchrl.envs.scenarios import registry
    from drs_torchrl.training import ALGORITHMS

    scenarios = tuple((name, spec, tuple(spec.scenario.__dict__.get(a, "<unset>") for a in registry._BOUND_ATTRS))
                      for name, spec in registry._REGISTRY.items())
    return scenarios, tuple(ALGORITHMS.items())


@contextlib.contextmanager
def registered_scenario(spec):
    """Registers ``spec`` for the block and unregisters it after (its class gets its attributes back)."""
    from drs_torchrl.envs.scenarios import register_scenario, unregister_scenario

    register_scenario(spec)
    try:
        yield spec
    finally:
        unregister_scenario(spec.name)


@contextlib.contextmanager
def registered_algorithm(spec):
    """Registers ``spec`` for the block and unregisters it after."""
    from drs_torchrl.training import register_algorithm, unregister_algorithm

    register_algorithm(spec)
    try:
        yield spec
    finally:
        unregister_algorithm(spec.name)


@pytest.fixture(scope="module", autouse=True)
def _registries_as_found():
    """Every test module leaves the scenario and algorithm registries as it found them (fails its teardown else)."""
    before = registry_state()
    yield
    assert registry_state() == before, "this test module left entries in (or changed) the global registries"
