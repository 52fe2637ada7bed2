"""A tiny pretrained transformer/prior model of the ``kitchen`` preset, shared by the assistant tests."""

from pathlib import Path

import pytest

from blrhac_rl.data import DatasetScale
from blrhac_rl.modules.model import ModelConfig
from tiny_models import train_tiny

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
TRANSFORMER = ModelConfig(backbone="transformer", head="prior", history=12, d_model=16, num_layers=1, num_heads=2)


@pytest.fixture(scope="session")
def shelves_preset(tmp_path_factory) -> Path:
    """The SHELVES preset (3 locations of 2 places, 5 objects) as a YAML file, as serve.py reads one."""
    from capacity_presets import SHELVES_YAML

    path = tmp_path_factory.mktemp("assistant-shelves-preset") / "shelves.yaml"
    path.write_text(SHELVES_YAML)
    return path


@pytest.fixture(scope="session")
def shelves_checkpoint(tmp_path_factory, shelves_preset) -> Path:
    """best.pt of a transformer/prior model for the SHELVES preset file (20 steps on a tiny dataset)."""
    from blrhac_rl.presets import load_preset

    scale = DatasetScale.of("tiny", train=(40, 4), others=(8, 2))  # its splits hold 8 people
    return train_tiny(load_preset(shelves_preset), TRANSFORMER, tmp_path_factory.mktemp("assistant-shelves"), scale, 20,
                      eval_windows=64)


@pytest.fixture(scope="session")
def kitchen_checkpoint(tmp_path_factory) -> Path:
    """best.pt of a transformer/prior model for ``kitchen`` (trained for 40 steps on a tiny dataset)."""
    return train_tiny("kitchen", TRANSFORMER, tmp_path_factory.mktemp("assistant-kitchen"), TINY, 40, eval_windows=64)
