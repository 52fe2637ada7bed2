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
from blrhac_rl.studies.scale_curve import budget_config
from blrhac_rl.training.config import AUTHORS_OPTIM

register_configs()


def config(name, overrides):
    with initialize(version_base="1.3", config_path=None):
        return OmegaConf.to_object(compose(config_name=name, overrides=overrides))


def test_every_recipe_registers_its_own_config_and_an_unknown_name_is_refused():
    """Each recipe script registers the config its ``hydra.main`` composes, by that name, and nothing else."""
    recipes = Path(__file__).resolve().parents[2] / "recipes"
    mains = [script for script in recipes.glob("*.py") if "@hydra.main" in script.read_text()]  # docs_tables.py: a tool
    for script in mains:
        text = script.read_text()
        name = re.search(r'config_name="(\w+)"', text).group(1)
        assert name in RECIPE_CONFIGS and f'register_configs("{name}")' in text, script.name
    assert len(RECIPE_CONFIGS) == len(mains)
    with pytest.raises(ValueError, match=r"register_configs: expected recipe names among \[.*'reproduce'.*\], got \['nope'\]"):
        register_configs("nope")


def test_groups_then_overrides():
    cfg = config("pretrain", ["model=authors", "optim=authors", "model.backbone=mlp", "env=kitchen"])
    assert cfg.model.backbone == "mlp" and cfg.model.d_model == AUTHORS.d_model and cfg.optim == AUTHORS_OPTIM
    assert cfg.out_dir == "results/kitchen-quick-seed0/models/mlp-prior" and cfg.preset.name == "kitchen"
    small = config("pretrain", [])
    assert small.model.d_model == 32 and small.optim.batch_size == 128


def test_a_component_is_named_with_its_settings_the_same_way_everywhere():
    """A loss, a rule, a method: its name, or {name: ..., setting: value}, or the spec the outputs write
    (name@setting=value, quoted on a command line); each canonical, so one component has one identity."""
    smooth = config("pretrain", ["loss={name:bc_smooth,epsilon:0.05}"])
    assert smooth.loss == "bc_smooth@epsilon=0.05" == config("pretrain", ["loss='bc_smooth@epsilon=0.05'"]).loss
    assert smooth.out_dir == "results/small-quick-seed0/models/transformer-prior-bc_smooth@epsilon=0.05"
    assert smooth.run_name == "pretrain-small-transformer-prior-bc_smooth@epsilon=0.05-seed0"
    assert config("pretrain", ["loss=bc_smooth"]).loss == "bc_smooth@epsilon=0.1"  # every setting, at its default
    default = config("pretrain", [])  # the default run's names are what they were
    assert (default.loss, default.out_dir, default.run_name) == (
        "bc", "results/small-quick-seed0/models/transformer-prior", "pretrain-small-transformer-prior-seed0")
    assert config("pretrain", ["loss=authors_future"]).out_dir.endswith("/transformer-prior-authors_future")
    study = config("zero_shot", ["losses=[bc,{name:bc_smooth,epsilon:0.2}]"])
    assert study.losses == ["bc", "bc_smooth@epsilon=0.2"]
    adapt = config("adapt", ["adapt.methods=[linear,blrhac,{name:blrhac,update:normalised},'linear@update=logistic']",
                             "adapt.update=perceptron", "adapt.psi_pretraining={name:bc_smooth}"]).adapt
    assert adapt.methods == ["linear", "blrhac", "blrhac@update=normalised", "linear@update=logistic"]
    assert adapt.psi_pretraining == "bc_smooth@epsilon=0.1" and adapt.update == "perceptron"
    assert config("pretrain", ["model.backbone=mlp"]).model.backbone == "mlp"
    curve = config("scale_curve", ["losses=[bc,bc_smooth]", "budgets=[quick,wide]"])  # every budget's study takes them
    assert budget_config(curve, "wide").losses == ["bc", "bc_smooth@epsilon=0.1"] == curve.losses


@pytest.mark.parametrize("recipe, overrides, match", [
    ("pretrain", ["loss={name:bc_smooth,epsilon:2}"], r"^loss\.epsilon: expected a finite number >= 0.0 and < 1.0, got 2"),
    ("pretrain", ["loss={name:bc_smooth,eps:0.1}"], r"^loss\.eps: the pretraining loss 'bc_smooth' has no such setting; expected some of \['epsilon'\]"),
    ("pretrain", ["loss={name:bc,epsilon:0.1}"], r"^loss\.epsilon: the pretraining loss 'bc' has no settings"),
    ("pretrain", ["loss=marginal"], r"^loss=marginal: cannot train model.head=prior"),
    ("zero_shot", ["losses=[bc,{name:bc_smooth,epsilon:-1}]"], r"^losses\[1\]\.epsilon: expected a finite number"),
    ("zero_shot", ["losses=[bc,bc]"], r"^losses: expected distinct losses"),
    ("adapt", ["adapt.methods=[blrhac,{name:blrhac,update:hinge}]"], r"^adapt\.methods\[1\]\.update: unknown update rule 'hinge'"),
    ("adapt", ["adapt.methods=[{name:linear,schedule:once}]"], r"^adapt\.methods\[0\]\.schedule: the method 'linear' does not read schedule"),
    ("adapt", ["adapt.update={name:normalised,scale:2}"], r"^adapt\.update\.scale: the update rule 'normalised' has no settings"),
    ("adapt", ["adapt.psi_pretraining=marginal"], r"^adapt\.psi_pretraining: marginal cannot train psi's theta head"),
])
def test_a_bad_setting_is_one_error_naming_the_field(recipe, overrides, match):
    with pytest.raises(ValueError, match=match):
        config(recipe, overrides)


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
    assert "losses" not in stored  # at its default, as an out_dir made before it existed records it
    with pytest.raises(FileExistsError, match=r"differs in \['losses'\]"):
        layout.claim_out_dir(cfg.out_dir, ReproduceConfig(out_dir=cfg.out_dir, losses=["bc", "bc_smooth"]))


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
