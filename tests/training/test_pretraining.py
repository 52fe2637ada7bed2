"""BC pretraining: a real tiny run beats random, exact resume, checkpoints, loggers, bad input."""

import json
import subprocess
from pathlib import Path

import pytest
import torch

from blrhac_rl.checkpoint import CheckpointError, load_checkpoint, load_model
from blrhac_rl.data import DatasetError, DatasetScale, generate_dataset
from blrhac_rl.evaluation.zero_shot import zero_shot_scorer
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.training import LoggerConfig, OptimConfig, PretrainConfig, TrainConfig, pretrain
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[2]
TINY = DatasetScale.of("tiny", train=(80, 6), others=(20, 2))
MODEL = ModelConfig(backbone="transformer", head="prior", history=15, d_model=32, num_layers=1, num_heads=2)
TRAIN = TrainConfig(max_steps=120, eval_interval=40, eval_windows=256, patience=10)
OPTIM = OptimConfig(lr=3e-3, batch_size=64)
CSV = LoggerConfig(backends=["csv"])


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return generate_dataset("small", TINY, 0, tmp_path_factory.mktemp("data") / "small", progress=False)


def config(data_dir, out, **kw):
    args = dict(env="small", model=MODEL, scale=TINY, optim=OPTIM, train=TRAIN, logger=CSV, progress=False, device="cpu")
    return PretrainConfig(**{**args, **kw}, data_dir=str(data_dir), out_dir=str(out))


def run(data_dir, out, **kw):
    cfg = config(data_dir, out, **kw)
    return pretrain(cfg, score=zero_shot_scorer(cfg.preset.name, cfg.model, cfg.seed))


def test_tiny_training_beats_random_and_writes_artifacts(data_dir, tmp_path):
    result = run(data_dir, tmp_path / "run")
    rows = {(r["split"], r["regime"]): r for r in result["zero_shot"]}
    # random over vacant locations on small: E[1/#vacant] over the 5 steps = (1/5+1/4+1/3+1/2+1)/5 = 0.457
    assert rows[("test", "with_history")]["accuracy"] > 0.457 + 0.15
    assert rows[("test", "zero_shot")]["accuracy"] > 0.457 + 0.05
    for name in ("best.pt", "last.pt", "metrics.json"):
        assert (tmp_path / "run" / name).is_file()
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["zero_shot"] == result["zero_shot"]
    payload = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert payload["signature"]["backbone"] == "transformer"
    csv_files = list((tmp_path / "run").rglob("*.csv"))
    assert any(f.parts[-2:] == ("eval", "accuracy.csv") for f in csv_files), csv_files


def test_resume_gives_the_same_final_metrics(data_dir, tmp_path):
    full = run(data_dir, tmp_path / "full")
    first = run(data_dir, tmp_path / "split", train=TrainConfig(**{**TRAIN.__dict__, "interrupt_after": 70}))
    assert first == {"interrupted_at": 70}
    with pytest.raises(FileExistsError, match="resume=true"):
        run(data_dir, tmp_path / "split")
    resumed = run(data_dir, tmp_path / "split", resume=True)
    assert resumed["zero_shot"] == full["zero_shot"]
    assert resumed["best_eval_accuracy"] == full["best_eval_accuracy"] and resumed["steps"] == full["steps"]


def test_checkpoint_errors(data_dir, tmp_path):
    run(data_dir, tmp_path / "run", train=TrainConfig(max_steps=20, eval_interval=20, eval_windows=64))
    best = tmp_path / "run" / "best.pt"
    with pytest.raises(CheckpointError, match="backbone is 'transformer', expected 'mlp'"):
        load_model(best, __import__("blrhac_rl").load_preset("small"), ModelConfig(backbone="mlp", head="prior", history=15, d_model=32))
    with pytest.raises(CheckpointError, match="preset is 'small', expected 'medium'"):
        load_model(best, __import__("blrhac_rl").load_preset("medium"))
    broken = tmp_path / "broken.pt"
    broken.write_bytes(best.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupted or truncated"):
        load_checkpoint(broken)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")


def test_bad_input_is_refused_before_work(data_dir, tmp_path):
    with pytest.raises(ValueError, match="backbone"):
        run(data_dir, tmp_path / "a", model=ModelConfig(backbone="resnet", head="prior"))
    with pytest.raises(ValueError, match="head"):
        run(data_dir, tmp_path / "b", model=ModelConfig(backbone="mlp", head="maybe"))
    with pytest.raises(ValueError, match="loss"):
        run(data_dir, tmp_path / "c", loss="mse")
    with pytest.raises(ValueError, match="optim.lr"):
        run(data_dir, tmp_path / "d", optim=OptimConfig(lr=0))
    with pytest.raises(DatasetError, match="preset.name: .* already holds a dataset made with 'small', expected 'medium'"):
        run(data_dir, tmp_path / "e", env="medium")
    with pytest.raises(DatasetError, match="seed: .* already holds a dataset made with 0, expected 1"):
        run(data_dir, tmp_path / "f", seed=1)
    for name in "abcdef":
        assert not list((tmp_path / name).glob("*.pt")) if (tmp_path / name).exists() else True


def test_the_authors_rack_is_refused_for_a_preset_with_capacities(tmp_path):
    """Their generator's rack has one cell per location: a preset whose locations hold several objects cannot be
    shown it, and the config says so before any work (the studies' authors_rack protocols too)."""
    from blrhac_rl.errors import ConfigError
    from capacity_presets import SHELVES

    with pytest.raises(ConfigError, match="model.rack: first_sequence .* capacity 1.* capacities \\[2, 2, 2\\]"):
        config(tmp_path / "data", tmp_path / "out", env=SHELVES, model=ModelConfig(rack="first_sequence"))
    assert config(tmp_path / "data", tmp_path / "out", env=SHELVES).presets == [SHELVES]
    assert not (tmp_path / "data").exists()


def test_missing_split_is_a_clear_error(data_dir, tmp_path):
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(data_dir), str(copy)], check=True)
    subprocess.run(["rm", "-r", str(copy / "eval")], check=True)
    with pytest.raises(DatasetError, match="eval"):
        run(copy, tmp_path / "run")


def test_recipe_with_wandb_offline(data_dir, tmp_path, monkeypatch):
    out = tmp_path / "run"
    env = {**__import__("os").environ, "WANDB_MODE": "offline"}
    proc = run_recipe(
        "pretrain.py", "env=small", "model.backbone=mlp", "model.head=no_prior", "scale=quick",
        f"data_dir={tmp_path / 'data'}", f"out_dir={out}", "train.max_steps=20", "train.eval_interval=10",
        "train.eval_windows=64", "model.history=15", "logger.backends=[wandb,csv,tensorboard]",
        "logger.log_env_packages=false", "progress=false", "device=auto", env=env, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list((out / "wandb").glob("offline-run-*")), "wandb offline run directory not written"
    assert list(out.rglob("events.out.tfevents*")), "tensorboard events not written"
    assert json.loads((out / "metrics.json").read_text())["signature"]["head"] == "no_prior"
