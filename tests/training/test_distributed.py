"""Data-parallel pretraining under the real ``torchrun`` (gloo on CPU, 2 processes spawned by the test).

The exactness oracle: 2 ranks x batch B/2 give the parameters of 1 process x batch B (allclose) and the same
checkpoint (keys, signature, step), because every rank draws its share of the same global batch and DDP averages
the shares' gradients. Dropout is off here: under DDP each rank draws its own masks from (seed, step, rank).
"""

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
import torch.distributed.run

from blrhac_rl.checkpoint import load_checkpoint
from blrhac_rl.report.tables import read_csv
from parameters import assert_same_parameters
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[2]
PRETRAIN = str(ROOT / "recipes" / "pretrain.py")
TORCHRUN = torch.distributed.run.__file__
TINY = [
    "env=small", "scale=quick", "seed=3", "model.backbone=transformer", "model.head=prior", "model.head_dropout=0",
    "model.d_model=16", "model.history=8", "optim.batch_size=32", "train.max_steps=6", "train.eval_interval=2",
    "train.eval_windows=64", "train.log_interval=1", "logger.backends=[csv]", "progress=false",
]


def run(cmd, cwd, **extra_env):
    """A script ``[path, args...]`` (a recipe, or torchrun's own ``torch/distributed/run.py``) as a process of its
    own, forked from the warm recipe server (torchrun's ranks are fresh interpreters it starts, as always). Its
    temporary files (torchrun's ``torchelastic_*`` log folders, which it never removes) go into ``cwd``, the
    test's own folder, not the machine's ``/tmp``."""
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "TMPDIR": str(cwd), **extra_env}
    return run_recipe(str(cmd[0]), *cmd[1:], cwd=cwd, env=env, timeout=600)


#: The DDP runs also accumulate over 2 micro-batches per rank, so the oracle covers DDP's no_sync path too.
MICRO = "train.micro_batch=8"


def torchrun(nproc: int, *args, cwd):
    """``torchrun --standalone --nproc-per-node=<nproc> recipes/pretrain.py args...`` (the ``torchrun`` console
    script is ``torch.distributed.run:main``)."""
    return run([TORCHRUN, "--standalone", f"--nproc-per-node={nproc}", PRETRAIN, *args], cwd)


def weights(path: Path) -> dict:
    return load_checkpoint(path)


#: The tests of the module fixture ``runs`` run in one pytest-xdist worker, so it is built once.
ONE_WORKER = pytest.mark.xdist_group("ddp-runs")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One single-process run and one 2-rank torchrun run of the same config on the same data."""
    tmp = tmp_path_factory.mktemp("ddp")
    data = tmp / "data"
    single = run([PRETRAIN, *TINY, f"data_dir={data}", f"out_dir={tmp / 'single'}"], tmp)
    assert single.returncode == 0, single.stderr[-3000:]
    ddp = torchrun(2, *TINY, MICRO, f"data_dir={data}", f"out_dir={tmp / 'ddp'}", cwd=tmp)
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    return tmp


@ONE_WORKER
def test_two_ranks_with_half_batches_equal_one_process_with_the_whole_batch(runs):
    single, ddp = weights(runs / "single" / "last.pt"), weights(runs / "ddp" / "last.pt")
    assert single["signature"] == ddp["signature"] and single["step"] == ddp["step"] == 6
    assert single["model"].keys() == ddp["model"].keys()  # the unwrapped model's keys: no "module." prefix
    assert_same_parameters(ddp["model"], single["model"])
    # The optimiser states (AdamW moments) agree too: the same averaged gradient reached both.
    for a, b in zip(single["optimizer"]["state"].values(), ddp["optimizer"]["state"].values()):
        torch.testing.assert_close(a["exp_avg"], b["exp_avg"], rtol=1e-4, atol=1e-7)


@ONE_WORKER
def test_rank_zero_alone_writes_into_the_one_out_dir(runs):
    out = runs / "ddp"
    metrics = json.loads((out / "metrics.json").read_text())
    single = json.loads((runs / "single" / "metrics.json").read_text())
    assert metrics["world_size"] == 2 and single["world_size"] == 1
    assert metrics["best_eval_accuracy"] == pytest.approx(single["best_eval_accuracy"])  # eval shards summed
    assert json.loads((out / "config.json").read_text())["world_size"] == 2
    # One csv log (rank 0's), no per-rank folders, no lock left behind.
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == sorted(p.name for p in (runs / "single").iterdir() if p.is_dir())
    assert not (runs / ".ddp.lock").exists()
    logged = [p for p in out.rglob("*.csv")]
    assert logged, "rank 0 logs csv metrics"


@ONE_WORKER
def test_resume_under_torchrun_continues_exactly(runs):
    out = runs / "resumed"
    first = torchrun(2, *TINY, MICRO, f"data_dir={runs / 'data'}", f"out_dir={out}", "train.interrupt_after=2", cwd=runs)
    assert first.returncode == 0, first.stderr[-3000:]
    assert load_checkpoint(out / "last.pt")["step"] == 2
    second = torchrun(2, *TINY, MICRO, f"data_dir={runs / 'data'}", f"out_dir={out}", "resume=true", cwd=runs)
    assert second.returncode == 0, second.stderr[-3000:]
    resumed, straight = weights(out / "last.pt"), weights(runs / "ddp" / "last.pt")
    for name, value in straight["model"].items():
        torch.testing.assert_close(resumed["model"][name], value, rtol=0, atol=0, msg=name)  # resume is exact
    # A resume with another world size is another run: refused, naming the field.
    third = run([PRETRAIN, *TINY, MICRO, f"data_dir={runs / 'data'}", f"out_dir={out}", "resume=true",
                 "train.max_steps=8"], runs)
    assert third.returncode == 2 and "world_size: resume=true continues the run" in third.stderr


def test_a_world_size_that_does_not_divide_the_batch_is_refused_before_any_work(tmp_path):
    proc = run([PRETRAIN, *TINY, "optim.batch_size=33", f"data_dir={tmp_path / 'data'}",
                f"out_dir={tmp_path / 'out'}"], tmp_path, RANK="0", WORLD_SIZE="2", LOCAL_RANK="0")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: optim.batch_size: the global batch 33 must be divisible by the world size 2 "
        "(torchrun --nproc-per-node x --nnodes); choose a multiple of 2"
    )
    assert not (tmp_path / "data").exists() and not (tmp_path / "out").exists()


def test_studies_refuse_torchrun_and_say_how(tmp_path):
    proc = run([str(ROOT / "recipes" / "zero_shot.py"), "env=small", f"out_dir={tmp_path / 'zs'}"],
               tmp_path, RANK="0", WORLD_SIZE="2", LOCAL_RANK="0")
    assert proc.returncode == 2 and "torchrun: ZeroShotRecipe runs in one process" in proc.stderr
    assert not (tmp_path / "zs").exists()


@ONE_WORKER
def test_a_study_reuses_a_model_pretrained_with_torchrun(runs):
    """The README's route: torchrun pretrain.py into the study's models/<backbone>-<head> folder, then the study."""
    study = runs / "zs"
    shutil.copytree(runs / "data", study / "small" / "data")
    shutil.copytree(runs / "ddp", study / "small" / "models" / "transformer-prior")
    best = study / "small" / "models" / "transformer-prior" / "best.pt"
    before = best.stat().st_mtime_ns
    tiny = [a for a in TINY if not a.startswith(("model.backbone", "model.head="))]
    proc = run([str(ROOT / "recipes" / "zero_shot.py"), *tiny, "backbones=[transformer]", "heads=[prior]",
                f"out_dir={study}"], runs)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert best.stat().st_mtime_ns == before  # reused, not retrained
    reused = json.loads((study / "small" / "models" / "transformer-prior" / "metrics.json").read_text())["zero_shot"]
    rows = [r for r in read_csv(study / "zero_shot.csv") if r["backbone"] == "transformer"]
    assert sorted(float(r["accuracy"]) for r in rows) == pytest.approx(sorted(r["accuracy"] for r in reused), abs=1e-3)
    # A folder holding anything else is still refused.
    other = runs / "zs-other"
    shutil.copytree(study / "small", other / "small")
    (other / "notes.txt").write_text("mine")
    proc = run([str(ROOT / "recipes" / "zero_shot.py"), *tiny, f"out_dir={other}"], runs)
    assert proc.returncode == 2 and "is not empty and has no config.json" in proc.stderr
