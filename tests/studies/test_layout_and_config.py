"""The out_dir layout, claiming an out_dir, and the hydra configs: defaults, groups, validation before work."""

import json
import re
from pathlib import Path

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

from blrhac_rl.config import RECIPE_CONFIGS, register_configs
from blrhac_rl.modules.model import AUTHORS
from blrhac_rl.studies import layout
from blrhac_rl.studies.config import ReproduceConfig
from blrhac_rl.training.config import AUTHORS_OPTIM

register_configs()


def config(name, overrides):
    with initialize(version_base="1.3", config_path=None):
        return OmegaConf.to_object(compose(config_name=name, overrides=overrides))


def test_every_recipe_registers_its_own_config_and_an_unknown_name_is_refused():
    """Each recipe script registers the config its ``hydra.main`` composes, by that name, and nothing else."""
    recipes = Path(__file__).resolve().parents[2] / "recipes"
    for script in recipes.glob("*.py"):
        text = script.read_text()
        name = re.search(r'config_name="(\w+)"', text).group(1)
        assert name in RECIPE_CONFIGS and f'register_configs("{name}")' in text, script.name
    assert len(RECIPE_CONFIGS) == len(list(recipes.glob("*.py")))
    with pytest.raises(ValueError, match=r"register_configs: expected recipe names among \[.*'reproduce'.*\], got \['nope'\]"):
        register_configs("nope")


def test_groups_then_overrides():
    cfg = config("pretrain", ["model=authors", "optim=authors", "model.backbone=mlp", "env=kitchen"])
    assert cfg.model.backbone == "mlp" and cfg.model.d_model == AUTHORS.d_model and cfg.optim == AUTHORS_OPTIM
    assert cfg.out_dir == "results/kitchen-quick-seed0/models/mlp-prior" and cfg.preset.name == "kitchen"
    small = config("pretrain", [])
    assert small.model.d_model == 32 and small.optim.batch_size == 128


@pytest.mark.parametrize("overrides, match", [
    (["optim.lr=0"], "optim.lr"),
    (["train.max_steps=0"], "train.max_steps"),
    (["model.backbone=rnn"], "backbone"),
    (["loss=mse"], "loss"),
    (["scale=huge"], "scale"),
    (["env=all"], "one preset"),
    (["logger.backends=[neptune]"], "logger.backends"),
])
def test_bad_values_are_refused_by_the_config(overrides, match):
    with pytest.raises(Exception, match=match):
        config("pretrain", overrides)


def test_study_configs_read_the_registries():
    cfg = config("reproduce", ["env=all"])
    assert [p.name for p in cfg.presets] == ["small", "medium", "large"]
    assert cfg.backbones == ["shallow_linear", "deep_linear", "mlp", "transformer"] and cfg.heads == ["no_prior", "prior"]
    with pytest.raises(Exception, match="adapt.methods"):
        config("reproduce", ["adapt.methods=[linear,oracle]"])


def test_layout_and_claim(tmp_path):
    assert layout.best_checkpoint(tmp_path, "small", "mlp", "prior") == tmp_path / "small" / "models" / "mlp-prior" / "best.pt"
    cfg = ReproduceConfig(out_dir=str(tmp_path / "out"))
    layout.claim_out_dir(cfg.out_dir, cfg)
    stored = json.loads((tmp_path / "out" / "config.json").read_text())
    assert stored["seed"] == 0 and "out_dir" not in stored and stored["adapt"]["methods"] == cfg.adapt.methods
    layout.claim_out_dir(cfg.out_dir, ReproduceConfig(out_dir=cfg.out_dir, progress=False))
    with pytest.raises(FileExistsError, match=r"differs in \['seed'\]"):
        layout.claim_out_dir(cfg.out_dir, ReproduceConfig(out_dir=cfg.out_dir, seed=1))


def test_adaptation_protocol_fields_and_the_default_out_dir_names_the_seeds():
    cfg = config("reproduce", ["seeds=[2,0,1]"])
    assert cfg.seeds == [2, 0, 1] and cfg.out_dir == "results/reproduce-small-quick-seeds2-0-1"
    assert config("reproduce", []).out_dir == "results/reproduce-small-quick-seed0"
    adapt = config("adapt", []).adapt
    assert (adapt.schedule, adapt.warmup_episodes, adapt.switch, adapt.ot_batch, adapt.ot_lr) == ("warm_start", 1, "random", 0, None)
    assert config("adapt", ["adapt.switch=cross_mode", "adapt.splits=[test]"]).adapt.switch == "cross_mode"
    with pytest.raises(Exception, match="adapt.switch: cross_mode.*test_far holds the far mode only"):
        config("adapt", ["adapt.switch=cross_mode"])
    with pytest.raises(Exception, match="adapt.warm_start_init"):
        config("adapt", ["adapt.warm_start_init=first"])
