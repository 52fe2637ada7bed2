"""A tiny pretrained transformer/prior model of the ``kitchen`` preset, shared by the assistant tests."""

from pathlib import Path

import pytest

from blrhac_rl.data import DatasetScale
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
TRANSFORMER = ModelConfig(backbone="transformer", head="prior", history=12, d_model=16, num_layers=1, num_heads=2)


def train_tiny(preset: str, root: Path, max_steps: int = 40) -> Path:
    out = root / "models" / "transformer-prior"
    pretrain(PretrainConfig(
        env=preset, model=TRANSFORMER, data_dir=str(root / "data"), out_dir=str(out), scale=TINY, device="cpu",
        train=TrainConfig(max_steps=max_steps, eval_interval=max_steps // 2, eval_windows=64),
        logger=LoggerConfig(backends=["csv"]), progress=False,
    ))
    return out / "best.pt"


@pytest.fixture(scope="session")
def kitchen_checkpoint(tmp_path_factory) -> Path:
    """best.pt of a transformer/prior model for ``kitchen`` (trained for 40 steps on a tiny dataset)."""
    return train_tiny("kitchen", tmp_path_factory.mktemp("assistant-kitchen"))
