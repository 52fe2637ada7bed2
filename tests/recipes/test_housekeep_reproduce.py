"""A Housekeep preset end to end: the real reproduce entry point with tiny overrides, Table 1's reference lines from
the data, and the report's section "Real preferences against the paper's population"."""

import os

import pytest

import recipe_process
from blrhac_rl.report.tables import read_csv

TINY = [
    "env=housekeep_bathroom", "scale=quick", "seed=0", "backbones=[shallow_linear,transformer]",
    "model.d_model=16", "model.history=8", "train.max_steps=20", "train.eval_interval=10", "train.eval_windows=64",
    "adapt.num_people=8", "adapt.episodes=4", "adapt.switch_episode=2", "adapt.ot_batch=4", "adapt.sweep_people=3",
    "logger.backends=[csv]", "progress=false", "workers=1",
]


@pytest.mark.cost(20)
def test_a_housekeep_reproduction_reports_real_preferences(tmp_path):
    out = tmp_path / "out"
    proc = recipe_process.run_recipe("reproduce.py", *TINY, f"out_dir={out}", cwd=tmp_path,
                                     env={**os.environ, "WANDB_MODE": "offline"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = {(r["backbone"], r["split"], r["regime"]): float(r["accuracy"]) for r in read_csv(out / "zero_shot.csv")}
    for split in ("test", "test_far"):
        assert rows[("oracle", split, "zero_shot")] > 0.9 > rows[("majority", split, "zero_shot")]
        assert rows[("random", split, "zero_shot")] < 0.2
    # the far people's first choices are minority ones: the train majority is mostly wrong for them
    assert rows[("majority", "test_far", "zero_shot")] < 0.5 * rows[("majority", "test", "zero_shot")]
    report = (out / "report.md").read_text()
    section = report[report.index("## Real preferences against the paper's population"):]
    for text in ("| housekeep_bathroom (12 objects) | 9 | 12 | 3 (3.1) |", "| small (synthetic", "Permutation tests",
                 "| bathroom | 22 |", "| housekeep_bathroom | test | 0.1", "The paper's claims on the Housekeep presets"):
        assert text in section, text
    assert "| oracle |" in (out / "zero_shot.md").read_text()
