"""A study's store (``store_dir``): where its datasets and models live, shared by the jobs of a sweep."""

import json
import time

import pytest

from blrhac_rl.data import DatasetScale
from blrhac_rl.errors import ConfigError
from blrhac_rl.locks import lock_path
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.presets import load_preset
from blrhac_rl.studies import layout
from blrhac_rl.studies.config import AdaptConfig, ScaleCurveConfig
from blrhac_rl.studies.table1 import pretrain_config, train_or_reuse
from blrhac_rl.training.config import LoggerConfig, TrainConfig
from recipe_process import StartedRecipe

TINY = DatasetScale.of("tiny", train=(20, 2), others=(6, 1))


def test_the_store_holds_data_and_models_and_is_no_result_field(tmp_path):
    cfg = AdaptConfig(env="small", out_dir=str(tmp_path / "job"), store_dir=str(tmp_path / "shared"))
    run = pretrain_config(cfg, load_preset("small"), "transformer", "prior")
    assert run.data_dir == str(tmp_path / "shared" / "small" / "data")
    assert run.out_dir == str(tmp_path / "shared" / "small" / "models" / "transformer-prior")
    assert layout.store(AdaptConfig(env="small", out_dir=str(tmp_path / "job"))) == tmp_path / "job"
    assert "store_dir" not in layout.result_fields(cfg)  # the same results wherever the models live
    with pytest.raises(ConfigError, match="store_dir: the curve keeps each budget"):
        ScaleCurveConfig(store_dir=str(tmp_path / "shared"))


def test_a_model_another_run_is_training_is_waited_for_then_reused(tmp_path):
    """Two jobs of a sweep need the same model: the second waits for the first's lock, then reuses its model."""
    cfg = AdaptConfig(
        env="small", scale=TINY, out_dir=str(tmp_path / "job"), store_dir=str(tmp_path / "shared"), progress=False,
        model=ModelConfig(history=6, d_model=8, num_layers=1, num_heads=2),
        train=TrainConfig(max_steps=4, eval_interval=2, eval_windows=16), logger=LoggerConfig(backends=["csv"]),
    )
    run = pretrain_config(cfg, load_preset("small"), "transformer", "prior")
    first = train_or_reuse(run)  # trained
    model = tmp_path / "shared" / "small" / "models" / "transformer-prior"
    before = (model / "best.pt").read_bytes()
    (model / "metrics.json").rename(model / "metrics.json.away")
    script = tmp_path / "hold.py"  # another job holds the model's lock for 1.5 s, then leaves its metrics back
    script.write_text(
        "import os, time\nfrom blrhac_rl.locks import hold_out_dir\n"
        f"with hold_out_dir({str(model)!r}):\n    print('held', flush=True)\n    time.sleep(1.5)\n"
        f"    os.rename({str(model / 'metrics.json.away')!r}, {str(model / 'metrics.json')!r})\n"
    )
    holder = StartedRecipe(str(script), cwd=tmp_path)
    assert holder.wait_for("held").strip() == "held"
    start = time.monotonic()
    again = train_or_reuse(run)
    assert time.monotonic() - start >= 1 and holder.wait(timeout=30) == 0
    assert again == first and (model / "best.pt").read_bytes() == before  # reused, not trained again
    assert not lock_path(model).exists()


def test_a_model_scored_before_a_column_existed_is_scored_again_and_kept(tmp_path):
    """A reused model whose metrics.json rows lack a column of today's Table 1 (accuracy_authors came later) is
    scored again from its best.pt, the rows rewritten in place; its weights are not touched."""
    cfg = AdaptConfig(
        env="small", scale=TINY, out_dir=str(tmp_path / "job"), progress=False,
        model=ModelConfig(history=6, d_model=8, num_layers=1, num_heads=2),
        train=TrainConfig(max_steps=4, eval_interval=2, eval_windows=16), logger=LoggerConfig(backends=["csv"]),
    )
    run = pretrain_config(cfg, load_preset("small"), "transformer", "prior")
    first = train_or_reuse(run)
    model = tmp_path / "job" / "small" / "models" / "transformer-prior"
    before = (model / "best.pt").read_bytes()
    old = json.loads((model / "metrics.json").read_text())
    for row in old["zero_shot"]:
        del row["accuracy_authors"]
    (model / "metrics.json").write_text(json.dumps(old))
    again = train_or_reuse(run)
    assert again == first and json.loads((model / "metrics.json").read_text()) == first
    assert (model / "best.pt").read_bytes() == before and not lock_path(model).exists()
