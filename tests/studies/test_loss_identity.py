"""A model's pretraining loss is part of what it is: its signature, its folder, its rows. A store never scores a
model trained with one loss as another's row, whether the model was trained by this code or by an older one
whose signature names no loss (its run's config.json does)."""

import json

import pytest
import torch

from blrhac_rl.checkpoint import CheckpointError, load_model
from blrhac_rl.data import DatasetScale
from blrhac_rl.errors import OutDirError
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.presets import load_preset
from blrhac_rl.report.tables import read_csv
from blrhac_rl.studies.config import ZeroShotConfig
from blrhac_rl.studies.table1 import run_zero_shot_study
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain

TINY = DatasetScale.of("tiny", train=(20, 2), others=(6, 1))
MODEL = ModelConfig(history=6, d_model=8, num_layers=1, num_heads=2)
TRAIN = TrainConfig(max_steps=4, eval_interval=2, eval_windows=16)
SMOOTH = "bc_smooth@epsilon=0.1"


def study(out, losses):
    return ZeroShotConfig(env="small", scale=TINY, out_dir=str(out), backbones=["transformer"], heads=["prior"],
                          losses=losses, model=MODEL, train=TRAIN, progress=False, workers=1,
                          logger=LoggerConfig(backends=["csv"]))


def test_a_model_trained_with_one_loss_is_never_scored_as_another_losss_row(tmp_path):
    store = tmp_path / "study"
    folder = store / "small" / "models" / "transformer-prior"  # the folder of the bc model, Table 1's prior row
    pretrain(PretrainConfig(  # trained by hand with another loss into it: the hazard
        env="small", scale=TINY, model=MODEL, train=TRAIN, loss="bc_smooth", progress=False, device="cpu",
        data_dir=str(store / "small" / "data"), out_dir=str(folder), logger=LoggerConfig(backends=[]),
    ))
    assert json.loads((folder / "metrics.json").read_text())["signature"]["loss"] == SMOOTH
    with pytest.raises(OutDirError, match=f"loss is '{SMOOTH}' there, 'bc' here"):
        run_zero_shot_study(study(store, ["bc"]))
    with pytest.raises(CheckpointError, match=f"loss is '{SMOOTH}', expected 'bc'"):
        load_model(folder / "best.pt", load_preset("small"), loss="bc")

    # signed by an older blrhac-rl (no loss in the signature): its run's config.json says what it was trained with
    for name in ("best.pt", "last.pt"):
        payload = torch.load(folder / name, weights_only=True)
        del payload["signature"]["loss"]
        torch.save(payload, folder / name)
    metrics = json.loads((folder / "metrics.json").read_text())
    del metrics["signature"]["loss"]
    (folder / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(OutDirError, match=f"loss is '{SMOOTH}' there, 'bc' here"):
        run_zero_shot_study(study(store, ["bc"]))
    with pytest.raises(CheckpointError, match=f"loss is '{SMOOTH}', expected 'bc'"):
        load_model(folder / "best.pt", load_preset("small"), loss="bc")
    assert load_model(folder / "best.pt", load_preset("small"), loss=SMOOTH) is not None


def test_each_loss_trains_models_of_its_own_and_names_its_rows(tmp_path):
    out = tmp_path / "both"
    rows = run_zero_shot_study(study(out, ["bc", {"name": "bc_smooth", "epsilon": 0.1}]))
    models = out / "small" / "models"
    assert sorted(p.name for p in models.iterdir()) == ["transformer-prior", f"transformer-prior-{SMOOTH}"]
    assert "loss" not in json.loads((models / "transformer-prior" / "metrics.json").read_text())["signature"]
    assert json.loads((models / f"transformer-prior-{SMOOTH}" / "metrics.json").read_text())["signature"]["loss"] == SMOOTH
    table = read_csv(out / "zero_shot.csv")
    assert [r["loss"] for r in table if r["backbone"] == "transformer"] == ["bc"] * 4 + [SMOOTH] * 4
    assert {r["loss"] for r in table if r["head"] == "-"} == {"-"}
    assert [r for r in rows if r["loss"] == SMOOTH][0]["backbone"] == "transformer"
    md = (out / "zero_shot.md").read_text()
    assert "## Pretraining losses compared" in md and f"| `bc` | `{SMOOTH}` | Δ `{SMOOTH}` |" in md
    # run again (the loss now given as its spec): each model reused as it is, the same rows
    before = (models / f"transformer-prior-{SMOOTH}" / "best.pt").read_bytes()
    assert run_zero_shot_study(study(out, ["bc", SMOOTH])) == rows
    assert (models / f"transformer-prior-{SMOOTH}" / "best.pt").read_bytes() == before
