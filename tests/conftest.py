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
torch.set_num_threads(1)
