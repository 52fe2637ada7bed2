"""Lets tests import the shared oracles in ``tests/paper_rules.py``; one intra-op thread per test process.

The suite runs in two pytest-xdist workers (pyproject's addopts), one per core of the CI machine. Two workers of
two intra-op threads each would fight over the cores at every op (a tiny training loop ran 13x slower), so each
worker and the processes it starts use one thread, as the studies' own worker processes do
(:mod:`blrhac_rl.parallel`)."""

import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OMP_NUM_THREADS", "1")
# Bytecode caches, as Python writes them by default: under PYTHONDONTWRITEBYTECODE (which some images set, this
# machine's among them) each of the suite's ~50 fresh interpreters would compile the package's modules again,
# and each worker would rewrite every test module's asserts again.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
torch.set_num_threads(1)


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "cost(seconds): about how long the test takes on the CI machine; the costliest start first")


def pytest_collection_modifyitems(items):
    """The costliest tests first, the rest in their order. pytest-xdist hands each test to whichever worker is
    free next (groups of ``xdist_group`` go before single tests), so a long test collected last would run alone
    on one core at the end: the compile test did, for 30 of the suite's 207 s."""
    def cost(item):
        marker = item.get_closest_marker("cost")
        return marker.args[0] if marker else 0

    items.sort(key=lambda item: -cost(item))
