"""A tiny pretrained transformer/prior model of the ``kitchen`` preset, shared by the assistant tests."""

from pathlib import Path

import pytest

from blrhac_rl.data import DatasetScale
from blrhac_rl.modules.model import ModelConfig
from tiny_models import train_tiny

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
TRANSFORMER = ModelConfig(backbone="transformer", head="prior", history=12, d_model=16, num_layers=1, num_heads=2)


@pytest.fixture(scope="session")
def kitchen_checkpoint(tmp_path_factory) -> Path:
    """best.pt of a transformer/prior model for ``kitchen`` (trained for 40 steps on a tiny dataset)."""
    return train_tiny("kitchen", TRANSFORMER, tmp_path_factory.mktemp("assistant-kitchen"), TINY, 40, eval_windows=64)
