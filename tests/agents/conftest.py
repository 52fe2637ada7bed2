"""Tiny pretrained models shared by the agent tests (trained once per session on the ``small`` preset)."""

import dataclasses
from pathlib import Path

import pytest

from blrhac_rl.data import DatasetScale
from blrhac_rl.checkpoint import load_model
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.presets import load_preset
from tiny_models import train_tiny

TINY = DatasetScale.of("tiny", train=(60, 4), others=(10, 2))
TRANSFORMER = ModelConfig(backbone="transformer", head="prior", history=10, d_model=32, num_layers=1, num_heads=2)
SHALLOW = ModelConfig(backbone="shallow_linear", head="prior", history=10, d_model=32)


def _train(preset, cfg, root: Path, max_steps: int) -> Path:
    return train_tiny(preset, cfg, root, TINY, max_steps, eval_windows=128)


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    """``{"transformer-prior": ..., "shallow_linear-prior": ...}`` best.pt paths for ``small``."""
    root = tmp_path_factory.mktemp("agents-small")
    return {
        "transformer-prior": _train("small", TRANSFORMER, root, 60),
        "shallow_linear-prior": _train("small", SHALLOW, root, 60),
    }


@pytest.fixture(scope="session")
def method_checkpoints(tmp_path_factory, checkpoints) -> dict[str, Path]:
    """best.pt of every ``"<backbone>-<head>"`` a registered method needs (read from the methods registry), each
    trained with its head's own loss: ``checkpoints`` and whatever else a method added to the registry needs."""
    from blrhac_rl.agents.methods import METHODS, checkpoint_key

    root, out = tmp_path_factory.mktemp("agents-methods"), dict(checkpoints)
    for backbone, head in sorted({METHODS[m].checkpoint for m in METHODS} - {None}):
        if checkpoint_key(backbone, head) not in out:
            out[checkpoint_key(backbone, head)] = _train("small", dataclasses.replace(TRANSFORMER, backbone=backbone, head=head), root, 10)
    return out


@pytest.fixture(scope="session")
def transformer(checkpoints):
    """The tiny pretrained transformer/prior model (eval mode)."""
    return load_model(checkpoints["transformer-prior"], load_preset("small"))


@pytest.fixture(scope="session")
def shallow(checkpoints):
    """The tiny pretrained shallow_linear/prior model (eval mode)."""
    return load_model(checkpoints["shallow_linear-prior"], load_preset("small"))


@pytest.fixture(scope="session")
def bayes_checkpoint(tmp_path_factory) -> Path:
    """A transformer/prior_bayes checkpoint (the ALPaCA-style method's psi), trained with its own marginal loss, 10 steps."""
    model = dataclasses.replace(TRANSFORMER, head="prior_bayes")
    return train_tiny("small", model, tmp_path_factory.mktemp("agents-bayes"), TINY, 10, eval_windows=128, loss="marginal")


@pytest.fixture(scope="session")
def rack_checkpoint(tmp_path_factory) -> Path:
    """A transformer/prior checkpoint trained on the authors' rack (``model.rack=first_sequence``), 10 steps."""
    return _train("small", dataclasses.replace(TRANSFORMER, rack="first_sequence"), tmp_path_factory.mktemp("agents-rack"), 10)


@pytest.fixture(scope="session")
def medium_checkpoint(tmp_path_factory) -> Path:
    """A transformer/prior checkpoint made for another preset (``medium``), trained for 2 steps."""
    return _train("medium", TRANSFORMER, tmp_path_factory.mktemp("agents-medium"), 2)
