"""Shared fixtures: the shipped worlds and tiny worlds with known answers."""

import os
import tempfile
from pathlib import Path

# the tests keep their on-disk cache (cirl_rl/cache.py) to themselves, not in the user's ~/.cache
os.environ.setdefault("CIRL_RL_CACHE", tempfile.mkdtemp(prefix="cirl_rl_test_cache_"))

import pytest
import torch
from learning_checks import TINY_GRID as TINY  # the tiny world with a known answer, written once

from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.world import load_world, world_from_dict

ROOT = Path(__file__).resolve().parent.parent


#: the torch thread count the whole suite runs at: 1, or CIRL_TEST_THREADS (2 changes the summation order of torch's
#: kernels, as another CPU's would). With the variable set, the count is held for every test: the trainers' own
#: ``torch.set_num_threads(cfg.threads)`` is a no-op then, so each test computes at that count.
TEST_THREADS = int(os.environ.get("CIRL_TEST_THREADS", "1"))
torch.set_num_threads(TEST_THREADS)
if "CIRL_TEST_THREADS" in os.environ:
    torch.set_num_threads = lambda n: None


@pytest.fixture(autouse=True)
def _test_threads():
    torch.set_num_threads(TEST_THREADS)


@pytest.fixture(scope="session")
def world6():
    return load_world(ROOT / "envs" / "gridworld_6x6.json")


@pytest.fixture(scope="session")
def cmdp6(world6):
    return TabularCMDP.from_world(world6)


@pytest.fixture(scope="session")
def lab_world():
    return load_world(ROOT / "envs" / "lab_maze.json")



@pytest.fixture(scope="session")
def tiny_world():
    return world_from_dict(TINY, source="tests/conftest.py:TINY")


@pytest.fixture(scope="session")
def tiny_cmdp(tiny_world):
    return TabularCMDP.from_world(tiny_world)


@pytest.fixture(scope="session")
def tiny_setup(tiny_cmdp):
    """The tiny world's exact expert (beta 0.1) and 3000 demonstrations per run for 2 runs."""
    from cirl_rl.app.experiment import make_expert, sample_demonstrations

    expert = make_expert(tiny_cmdp, beta=0.1)
    demos = sample_demonstrations(tiny_cmdp, expert.pi, 3000, horizon=60, seed=0, runs=2)
    return tiny_cmdp, expert, demos


def pytest_collection_modifyitems(config, items):
    """The slow tier (``@pytest.mark.slow``) runs only with CIRL_RUN_SLOW=1 (CI runs it if time allows)."""
    import os

    if os.environ.get("CIRL_RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow tier: run with CIRL_RUN_SLOW=1 python -m pytest -m slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
