"""Tiny pretrained checkpoints for tests that need a real psi (agents, the assistant)."""

from pathlib import Path

from blrhac_rl.data import DatasetScale
from blrhac_rl.modules.heads import default_loss
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain


def train_tiny(preset: str, model: ModelConfig, root: Path, scale: DatasetScale, max_steps: int, eval_windows: int,
               loss: str | None = None) -> Path:
    """best.pt of ``model`` pretrained with ``loss`` (its head's own by default) for ``max_steps`` on a ``scale``
    dataset of ``preset`` under ``root``."""
    out = root / "models" / f"{model.backbone}-{model.head}"
    pretrain(PretrainConfig(
        env=preset, model=model, loss=loss or default_loss(model.head), data_dir=str(root / "data"), out_dir=str(out), scale=scale, device="cpu",
        train=TrainConfig(max_steps=max_steps, eval_interval=max_steps // 2, eval_windows=eval_windows),
        logger=LoggerConfig(backends=["csv"]), progress=False,
    ))
    return out / "best.pt"
