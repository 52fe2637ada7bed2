"""Independent, reproducible random streams derived from one user seed.

Each consumer (population, a split's episodes, the env) names its stream, so adding a consumer never shifts the
numbers another one draws.
"""

from __future__ import annotations

import numbers
import zlib

import numpy as np
import torch

from .errors import ConfigError


def derive_seed(seed: int, *names: str | int) -> int:
    """A 63-bit seed for the stream ``names`` under ``seed`` (stable across runs and platforms)."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ConfigError(f"seed: expected an integer >= 0, got {seed!r}")
    key = [zlib.crc32(str(n).encode()) for n in names]
    state = np.random.SeedSequence(entropy=int(seed), spawn_key=key).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def generator(seed: int, *names: str | int, device: str | torch.device = "cpu") -> torch.Generator:
    """A torch generator for the stream ``names`` under ``seed``."""
    return torch.Generator(device=device).manual_seed(derive_seed(seed, *names))


def seed_device(seed: int, device: str | torch.device = "cpu") -> None:
    """``torch.manual_seed(seed)`` for what dropout on ``device`` draws from. On the CPU only the CPU generator is
    seeded: ``torch.manual_seed`` also walks every other backend, ~135 us, 1% of a quick model's training step."""
    if torch.device(device).type == "cpu":
        torch.default_generator.manual_seed(seed)
    else:
        torch.manual_seed(seed)
