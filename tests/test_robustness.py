"""Hardening (issue 11): tampered files, kills, two runs at once, changed configs and junk input, each through
the real recipe (a process of its own, :mod:`recipe_process`) or the API; every refusal names the field or file and what was expected."""

import json
import os
import random
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import NonTensorData, TensorDict

from blrhac_rl import keys, load_preset, make_env
from blrhac_rl.checkpoint import CheckpointError, load_model, model_signature, save_checkpoint
from blrhac_rl.data import DatasetError, DatasetScale, generate_dataset, load_dataset
from blrhac_rl.envs.gym_env import SurfaceRearrangementGymEnv
from blrhac_rl.errors import ConfigError, OutDirError
from blrhac_rl.locks import hold_out_dir, lock_path
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.population import make_population
from blrhac_rl.presets import PopulationConfig, Preset, PresetError
from blrhac_rl.studies.table1 import train_or_reuse
from blrhac_rl.training import LoggerConfig, OptimConfig, PretrainConfig, TrainConfig, pretrain
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[1]
TINY = DatasetScale.of("tiny", train=(12, 3), others=(4, 2))
TINY_TRAIN = [
    "train.max_steps=10", "train.eval_interval=10", "train.eval_windows=64", "logger.backends=[csv]", "progress=false", "workers=1",
]
QUIET = LoggerConfig(backends=["csv"], log_env_packages=False)


def run(recipe, *args, cwd):
    return run_recipe(recipe, *args, cwd=cwd, env={**os.environ, "WANDB_MODE": "offline"})


def one_line_error(proc) -> str:
    """The recipe failed with exactly one line on stderr, ``error: ...``, and no traceback."""
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "HYDRA_FULL_ERROR" not in proc.stderr
    return lines[0]


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate_dataset("small", TINY, 1, tmp_path_factory.mktemp("ds") / "small", chunk_size=64, progress=False)


def copy_of(dataset, tmp_path) -> Path:
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(dataset), str(copy)], check=True)
    return copy


def pretrain_cfg(data_dir, out_dir, **changes) -> PretrainConfig:
    fields = dict(
        env="small", scale=TINY, seed=1, device="cpu", progress=False, data_dir=str(data_dir), out_dir=str(out_dir),
        model=ModelConfig(backbone="mlp", head="prior", history=5, d_model=16), logger=QUIET,
        optim=OptimConfig(batch_size=16), train=TrainConfig(max_steps=6, eval_interval=2, eval_windows=16, log_interval=2),
    )
    return PretrainConfig(**{**fields, **changes})


# ---------------------------------------------------------------------------------------------- 1. no code on load
class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (str(self.marker),))


def plant_pickle(split_dir: Path, marker: Path) -> None:
    """Add a NonTensorData entry (``other/other.pickle`` + its line in ``meta.json``) as tensordict writes one."""
    scratch = split_dir.parent / "scratch"
    TensorDict({"other": NonTensorData(_Payload(marker), batch_size=[])}, []).memmap(str(scratch))
    os.replace(scratch / "other", split_dir / "other")
    meta = json.loads((split_dir / "meta.json").read_text())
    meta["other"] = json.loads((scratch / "meta.json").read_text())["other"]
    (split_dir / "meta.json").write_text(json.dumps(meta))
    shutil.rmtree(scratch)
    if marker.exists():
        os.rmdir(marker)  # tensordict ran the payload while writing; only loading matters here


@pytest.mark.parametrize("listed", [False, True], ids=["unlisted", "listed-in-manifest"])
def test_1_a_dataset_with_a_pickle_is_refused_and_never_runs_it(dataset, tmp_path, listed):
    copy, marker = copy_of(dataset, tmp_path), tmp_path / "pwned"
    t_dir = copy / "train" / "transitions"
    plant_pickle(t_dir, marker)
    if listed:  # the manifest lists the new files with their hashes: the memmap folder itself must refuse it
        from blrhac_rl.data.dataset import file_hashes
        manifest = json.loads((copy / "manifest.json").read_text())
        manifest["files"] = file_hashes(copy)
        (copy / "manifest.json").write_text(json.dumps(manifest))
    match = "expected exactly the fields" if listed else "unexpected file train/transitions/other"
    with pytest.raises(DatasetError, match=match):
        load_dataset(copy)
    assert not marker.exists(), "loading the dataset ran pickled code"


# ---------------------------------------------------------------------------------------------- 2. one run per out_dir
@pytest.mark.parametrize("recipe", ["generate.py", "pretrain.py"])
def test_2_a_second_run_on_a_held_out_dir_is_refused_naming_the_holder(tmp_path, recipe):
    out = tmp_path / "out"
    args = [f"data_dir={tmp_path / 'data'}", *TINY_TRAIN] if recipe == "pretrain.py" else ["seed=0", "progress=false"]
    with hold_out_dir(out):  # this test process is the first run
        proc = run(recipe, "env=small", f"out_dir={out}", *args, cwd=tmp_path)
    line = one_line_error(proc)
    assert f"out_dir: {out} is in use by another run, PID {os.getpid()} on host {socket.gethostname()!r}" in line
    assert not out.exists() and not (tmp_path / "data").exists()
    assert not lock_path(out).exists(), "the lock outlived its holder"


def test_2_7_a_stale_lock_is_taken_over_and_stale_temp_folders_removed(tmp_path):
    out, pid = tmp_path / "data", dead_pid()
    lock_path(out).write_text(json.dumps({"pid": pid, "host": socket.gethostname(), "started": "earlier"}))
    leaked = tmp_path / f".data.tmp-{pid}-123"
    (leaked / "train").mkdir(parents=True)
    (leaked / "train" / "junk.memmap").write_bytes(b"x" * 100)
    proc = run("generate.py", "env=small", "seed=0", f"out_dir={out}", "progress=false", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"taking over the stale lock of {out}: PID {pid} on host" in proc.stderr
    assert f"removed {leaked}: a temporary folder left by PID {pid}, which is no longer running" in proc.stderr
    assert not leaked.exists() and not lock_path(out).exists() and (out / "manifest.json").is_file()


def test_2_a_lock_of_another_host_is_never_taken_over(tmp_path):
    out = tmp_path / "out"
    lock_path(out).write_text(json.dumps({"pid": dead_pid(), "host": "elsewhere", "started": "earlier"}))
    with pytest.raises(OutDirError, match=f"host 'elsewhere'.*remove {lock_path(out)}"):
        generate_dataset("small", TINY, 0, out, progress=False, wait_s=0)


# ---------------------------------------------------------------------------------------------- 3. resume
def test_3_resume_refuses_another_config_and_allows_a_longer_run(dataset, tmp_path):
    out = tmp_path / "run"
    assert pretrain(pretrain_cfg(dataset, out, train=TrainConfig(max_steps=6, eval_interval=2, eval_windows=16, interrupt_after=2)))["interrupted_at"] == 2
    before = (out / "last.pt").read_bytes()
    with pytest.raises(ConfigError, match=r"optim.lr: resume=true continues the run in .*, started with 0.001, but got 0.01"):
        pretrain(pretrain_cfg(dataset, out, resume=True, optim=OptimConfig(batch_size=16, lr=1e-2)))
    with pytest.raises(ConfigError, match=r"train.eval_interval: .*\(also differs: train.patience\)"):
        pretrain(pretrain_cfg(dataset, out, resume=True, train=TrainConfig(max_steps=6, eval_interval=3, patience=2, eval_windows=16)))
    other = generate_dataset("small", TINY, 2, tmp_path / "other", chunk_size=64, progress=False)
    with pytest.raises(ConfigError, match="seed: resume=true"):
        pretrain(pretrain_cfg(other, out, resume=True, seed=2))
    assert (out / "last.pt").read_bytes() == before, "a refused resume touched the run"
    result = pretrain(pretrain_cfg(dataset, out, resume=True, train=TrainConfig(max_steps=8, eval_interval=2, eval_windows=16, log_interval=2)))
    assert result["steps"] == 8 or result["stopped_early"]
    assert json.loads((out / "config.json").read_text())["train"]["max_steps"] == 8


# ---------------------------------------------------------------------------------------------- 4. data vs config
def test_4_pretraining_refuses_data_of_another_seed_scale_or_sigma(dataset, tmp_path):
    with pytest.raises(DatasetError, match="seed: .* already holds a dataset made with 1, expected 0"):
        pretrain(pretrain_cfg(dataset, tmp_path / "a", seed=0))
    with pytest.raises(DatasetError, match="scale: .* made with 'tiny', expected 'quick'"):
        pretrain(pretrain_cfg(dataset, tmp_path / "b", scale="quick"))
    sigma = tmp_path / "small.yaml"
    sigma.write_text((ROOT / "envs" / "small.yaml").read_text().replace("sigma: 0.25", "sigma: 0.5"))
    assert load_preset(sigma).population.sigma == 0.5
    with pytest.raises(DatasetError, match="preset.population.sigma: .* made with 0.25, expected 0.5"):
        pretrain(pretrain_cfg(dataset, tmp_path / "c", env=str(sigma)))
    assert not list(tmp_path.rglob("*.pt"))


def test_4_an_edited_manifest_does_not_make_other_data_reusable(dataset, tmp_path):
    copy = copy_of(dataset, tmp_path)
    manifest = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**manifest, "seed": 0}))
    with pytest.raises(DatasetError, match="seed: dataset .* the stored preferences are not those of the manifest's preset and seed 0"):
        generate_dataset("small", TINY, 0, copy, progress=False)


def test_4_9_corrupted_codes_are_caught_by_the_content_hash(dataset, tmp_path):
    copy = copy_of(dataset, tmp_path)
    with open(copy / "test" / "transitions" / "object.memmap", "r+b") as f:
        f.write(bytes([200]))
    with pytest.raises(DatasetError, match="test/transitions/object.memmap does not match its sha256 in manifest.json"):
        load_dataset(copy)


# ---------------------------------------------------------------------------------------------- 5. checkpoints
def test_5_a_reused_model_dir_with_another_configs_best_pt_is_refused(dataset, tmp_path):
    cfg = pretrain_cfg(dataset, tmp_path / "models" / "mlp-prior")
    train_or_reuse(cfg)
    preset, other = load_preset("small"), ModelConfig(backbone="mlp", head="prior", history=5, d_model=8)
    save_checkpoint(Path(cfg.out_dir) / "best.pt", {"signature": model_signature(preset, other), "model": make_model(preset, other).state_dict()})
    with pytest.raises(CheckpointError, match=r"best.pt: model.d_model is 8, expected 16"):
        train_or_reuse(cfg)


def test_5_weights_that_do_not_fit_their_signature_are_a_checkpoint_error(tmp_path):
    preset, cfg = load_preset("small"), ModelConfig(backbone="mlp", head="prior", history=5, d_model=16)
    other = ModelConfig(backbone="mlp", head="prior", history=5, d_model=8)
    path = save_checkpoint(tmp_path / "best.pt", {"signature": model_signature(preset, cfg), "model": make_model(preset, other).state_dict()})
    with pytest.raises(CheckpointError, match="model weights do not fit its model config"):
        load_model(path, preset)


# ---------------------------------------------------------------------------------------------- 6, 9, 10. recipes
def test_6_a_config_that_fails_in_a_later_stage_never_touches_the_out_dir(tmp_path):
    out = tmp_path / "zs"
    proc = run("zero_shot.py", "env=small", "model.backbone=mlp", "model.d_model=30", "model.num_heads=4",
               "backbones=[mlp,transformer]", "heads=[prior]", *TINY_TRAIN, f"out_dir={out}", cwd=tmp_path)
    assert one_line_error(proc) == "error: d_model: expected a multiple of num_heads (4) for the transformer, got 30"
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_9_10_a_recipe_error_is_one_line_naming_the_field(tmp_path):
    proc = run("generate.py", "env=small", "seed=-1", f"out_dir={tmp_path / 'd'}", cwd=tmp_path)
    assert one_line_error(proc) == "error: seed: expected an integer >= 0, got -1"
    assert not (tmp_path / "d").exists()


def test_9_api_errors_name_their_field(tmp_path):
    with pytest.raises(ConfigError, match=r"^seed: expected an integer >= 0, got -1$"):
        make_env("small", seed=-1)
    env = make_env("small", batch_size=3, seed=0)
    env.reset()
    with pytest.raises(PresetError, match=r"action: expected 3 integer locations, a tensor of shape \(3,\), got torch.bool"):
        env.step(TensorDict({keys.ACTION: torch.ones(3, dtype=torch.bool)}, [3]))
    binary = tmp_path / "house.yaml"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(PresetError, match="house.yaml'?: expected a UTF-8 YAML text file"):
        load_preset(binary)
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutDirError, match="out_dir: expected a directory .* is a file"):
        generate_dataset("small", TINY, 0, tmp_path / "file", progress=False)
    with pytest.raises(OutDirError, match="lies under .*file, which is a file"):
        generate_dataset("small", TINY, 0, tmp_path / "file" / "data", progress=False)


# ---------------------------------------------------------------------------------------------- 8. finiteness
def test_8_nan_and_inf_are_refused_in_presets_and_after_every_cast(tmp_path):
    text = (ROOT / "envs" / "small.yaml").read_text()
    for value in (".nan", ".inf", "1e300"):
        path = tmp_path / "p.yaml"
        path.write_text(text.replace("sigma: 0.25", f"sigma: {value}"))
        with pytest.raises(PresetError, match="population.sigma: expected a (finite number >= 0|number small enough)"):
            load_preset(path)
    env = make_env("small", batch_size=2, seed=0)
    with pytest.raises(PresetError, match=r"theta: expected finite values \(in float32\)"):
        env.reset(TensorDict({keys.THETA: torch.full((2, 5, 5), 1e300, dtype=torch.float64)}, [2]))
    unchecked = Preset("raw", 5, 5, population=PopulationConfig(sigma=1e300))  # a dataclass built without validation
    with pytest.raises(PresetError, match="population.sigma: expected a value that keeps every theta finite"):
        make_population(unchecked, 0)


# ---------------------------------------------------------------------------------------------- fuzz
JUNK = [None, -1, 0, 1, 3, 2.5, 1e300, float("nan"), float("inf"), "x", "", "../up", True, [], [1, "a"], {}, {"a": 1}, 10**12]
FIELDS = [
    "name", "num_objects", "num_locations", "num_instances", "replacement", "object_names", "location_names",
    "population", "person", "population.num_modes", "population.sigma", "population.train", "population.eval",
    "population.test", "population.test_far", "person.pick", "person.temperature", "extra_field",
]


def test_fuzz_preset_fields_give_a_preset_error_or_a_working_preset():
    rng = random.Random(11)
    base = json.loads(json.dumps(load_preset("small").to_dict()))
    for _ in range(150):
        data = json.loads(json.dumps(base))
        for field in rng.sample(FIELDS, rng.randint(1, 3)):
            value, parts = rng.choice(JUNK), field.split(".")
            target = data
            if len(parts) == 2:
                if not isinstance(data.get(parts[0]), dict):
                    continue
                target = data[parts[0]]
            target[parts[-1]] = value
        try:
            preset = load_preset(data)
        except PresetError as err:
            assert str(err).strip() and "\n" not in str(err)
            continue
        if preset.num_objects * preset.num_locations * (preset.population.num_modes + sum(preset.population.split_size(s) for s in ("train", "eval", "test", "test_far"))) > 1e7:
            continue
        env = make_env(preset, batch_size=2, seed=0)
        td = env.rollout(preset.horizon, break_when_any_done=False)
        assert torch.isfinite(env.last_regret).all()


def test_fuzz_env_actions_give_a_clear_error_or_a_legal_step():
    rng = np.random.default_rng(11)
    env, gym_env = make_env("small", batch_size=2, seed=0), SurfaceRearrangementGymEnv("small", seed=0)
    torch_junk = [
        torch.tensor([0, 1]), torch.tensor([1.0, 2.0]), torch.tensor([True, False]), torch.tensor([5, 0]), torch.tensor([-1, 0]),
        torch.tensor([[0, 1], [1, 0]]), torch.tensor([0, 1], dtype=torch.uint8), torch.tensor([2**40, 0]),
        torch.tensor([0, 1], dtype=torch.complex64), "a", None,
    ]
    gym_junk = [0, 1, 4, 5, -1, 2.0, 2.5, True, "1", None, np.int8(2), np.array(3), np.array([1]), np.float32(1), [1]]
    for _ in range(60):
        env.reset()
        gym_env.reset()
        for _ in range(3):
            action = torch_junk[rng.integers(len(torch_junk))]
            try:
                env.step(TensorDict({keys.ACTION: action} if action is not None else {}, [2]))
            except PresetError as err:
                assert str(err).startswith("action: ")
            g = gym_junk[rng.integers(len(gym_junk))]
            try:
                gym_env.step(g)
            except ValueError as err:
                assert str(err).startswith("action: ")
