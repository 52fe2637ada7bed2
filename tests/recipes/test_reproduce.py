"""End to end: the real recipes with tiny overrides, the report, the notebook, reuse and refusal."""

import json
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from blrhac_rl.studies.accounting import COMPUTE_COLUMNS
from blrhac_rl.evaluation.adaptation import ADAPTATION_COLUMNS
from blrhac_rl.evaluation.zero_shot import TABLE_COLUMNS
from blrhac_rl.report.tables import read_csv

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "env=small", "scale=quick", "seed=0", "backbones=[shallow_linear,transformer]",
    "train.max_steps=20", "train.eval_interval=10", "train.eval_windows=64",
    "adapt.num_people=12", "adapt.episodes=4", "adapt.switch_episode=2", "adapt.ot_batch=4",
    "logger.backends=[wandb,csv]", "logger.log_env_packages=false", "progress=false",
]


def run_recipe(name, *args, cwd):
    env = {**os.environ, "WANDB_MODE": "offline"}
    return subprocess.run([sys.executable, str(ROOT / "recipes" / name), *args], capture_output=True, text=True, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce")
    out = tmp / "out"
    proc = run_recipe("reproduce.py", *TINY, f"out_dir={out}", cwd=tmp)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out, proc


def test_reproduce_writes_every_artifact(reproduced):
    out, proc = reproduced
    for name in ("report.md", "zero_shot.csv", "zero_shot.md", "adaptation.csv", "adaptation_switch.csv",
                 "compute.csv", "adaptation_stationary.png", "adaptation_nonstationary.png", "config.json"):
        assert (out / name).is_file(), name
    zero_shot = read_csv(out / "zero_shot.csv")
    assert set(TABLE_COLUMNS) <= set(zero_shot[0])
    assert {(r["backbone"], r["head"]) for r in zero_shot} >= {("transformer", "prior"), ("shallow_linear", "no_prior"), ("random", "-"), ("population_mean", "-")}
    assert {r["split"] for r in zero_shot} == {"test", "test_far"}
    adaptation = read_csv(out / "adaptation.csv")
    assert list(adaptation[0])[: len(ADAPTATION_COLUMNS)] == list(ADAPTATION_COLUMNS)
    assert {r["method"] for r in adaptation} == {"linear", "blrhac", "online_transformer"}
    assert {r["setting"] for r in adaptation} == {"stationary", "nonstationary"}
    assert sorted({int(r["episode"]) for r in adaptation}) == [1, 2, 3, 4]
    compute = {r["method"]: r for r in read_csv(out / "compute.csv")}
    assert set(COMPUTE_COLUMNS) <= set(next(iter(compute.values())))
    assert float(compute["online_transformer"]["flops_update"]) > 1e5 * max(1.0, float(compute["blrhac"]["flops_update"]))
    assert float(compute["blrhac"]["flops_update_dense"]) == 2 * 5 * 5
    report = (out / "report.md").read_text()
    for needle in ("Table 1", "adaptation_nonstationary.png", "At the switch BLR-HAC drops least", "FlopCounterMode"):
        assert needle in report
    assert list(out.rglob("offline-run-*")), "no wandb offline run written"
    empty = [p for p in out.rglob("*") if p.name in ("scalars", "texts", "videos") and not any(p.iterdir())]
    assert not empty, f"the csv logger left empty folders: {empty}"
    assert "wrote" in proc.stdout


def test_rerun_reuses_and_other_config_is_refused(reproduced, tmp_path):
    out, _ = reproduced
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")}
    again = run_recipe("reproduce.py", *TINY, f"out_dir={out}", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")} == before, "models were retrained"
    other = run_recipe("reproduce.py", *[a for a in TINY if not a.startswith("seed=")], "seed=1", f"out_dir={out}", cwd=tmp_path)
    assert other.returncode != 0 and "another config" in other.stderr
    assert json.loads((out / "config.json").read_text())["seed"] == 0


@pytest.mark.parametrize("args, match", [
    (["adapt.lr=0"], "adapt.lr"),
    (["adapt.switch_episode=4"], "switch_episode"),
    (["env=attic"], "unknown preset"),
    (["adapt.methods=[linear,oracle]"], "adapt.methods"),
])
def test_bad_input_fails_before_writing(tmp_path, args, match):
    out = tmp_path / "out"
    proc = run_recipe("reproduce.py", *TINY, *args, f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode != 0 and match in proc.stderr, proc.stderr[-2000:]
    assert not out.exists()


def test_notebook_runs_on_the_reproduction(reproduced, monkeypatch):
    out, _ = reproduced
    monkeypatch.setenv("BLRHAC_RESULTS", str(out))
    nb = nbformat.read(ROOT / "notebooks" / "results.ipynb", as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "figures were not shown"
    assert any("zero-shot rows" in "".join(o.get("text", "")) for o in outputs)
