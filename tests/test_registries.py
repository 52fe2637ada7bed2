"""Adding a backbone and an update rule is one registry entry each: a toy of each runs through the real paths,
with settings of its own too (a ``Settings`` dataclass: named, validated and recorded like every other field)."""

from dataclasses import dataclass

import pytest
import torch
from torch import nn

from blrhac_rl import make_population
from blrhac_rl.agents import AgentParams, make_agent
from blrhac_rl import checks
from blrhac_rl.checkpoint import load_model
from blrhac_rl.data import DatasetScale
from blrhac_rl.evaluation.adaptation import Protocol, run_protocol
from blrhac_rl.evaluation.zero_shot import zero_shot_scorer
from blrhac_rl.modules.backbones import BACKBONES
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.objectives.online import UPDATE_RULES, OnlineLoss, online_grad
from blrhac_rl.presets import load_preset
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain

from paper_rules import perceptron_update


class MeanPool(nn.Module):
    """A toy psi: the mean of the valid step features, then one linear map."""

    is_linear = True

    def __init__(self, in_dim, history, d_model, **_):
        super().__init__()
        self.out_dim = d_model
        self.linear = nn.Linear(in_dim, d_model)

    def forward(self, x, valid):
        w = valid.unsqueeze(-1).to(x.dtype)
        return self.linear((x * w).sum(1) / w.sum(1).clamp_min(1.0))


class HalfPerceptron(OnlineLoss):
    """A toy rule: the perceptron's loss at half weight on the corrected location."""

    @staticmethod
    def analytic_flops(num_vacant):
        return 2

    def per_element(self, theta, obj, mask, action, corr):
        rows = torch.arange(theta.shape[0])
        return theta[rows, obj, action] - 0.5 * theta[rows, obj, corr]

    def row_gradient(self, theta, obj, mask, action, corr):
        l = theta.shape[2]
        return (nn.functional.one_hot(action, l) - 0.5 * nn.functional.one_hot(corr, l)).to(theta.dtype)


class WeightedPerceptron(HalfPerceptron):
    """A toy rule with a setting: the perceptron's loss at ``weight`` on the corrected location."""

    @dataclass
    class Settings:
        weight: float = 0.5  #: the corrected location's weight

        def __post_init__(self):
            checks.number(self.weight, "weight", low=0.0, strict=True)

    def __init__(self, weight: float = 0.5):
        super().__init__()
        self.weight = weight

    def per_element(self, theta, obj, mask, action, corr):
        rows = torch.arange(theta.shape[0])
        return theta[rows, obj, action] - self.weight * theta[rows, obj, corr]

    def row_gradient(self, theta, obj, mask, action, corr):
        l = theta.shape[2]
        return (nn.functional.one_hot(action, l) - self.weight * nn.functional.one_hot(corr, l)).to(theta.dtype)


class ScaledMeanPool(MeanPool):
    """A toy psi with a setting of its own beside ModelConfig's: its features times ``scale``."""

    @dataclass
    class Settings:
        scale: float = 1.0  #: what the features are multiplied by

    def __init__(self, in_dim, history, d_model, scale: float = 1.0, **_):
        super().__init__(in_dim, history, d_model)
        self.scale = scale

    def forward(self, x, valid):
        return self.scale * super().forward(x, valid)


@pytest.fixture
def toy_components():
    BACKBONES.register("toy_scaled", ScaledMeanPool)
    UPDATE_RULES.register("toy_weighted", WeightedPerceptron)
    yield
    BACKBONES.unregister("toy_scaled")
    UPDATE_RULES.unregister("toy_weighted")


@pytest.fixture
def toy_backbone():
    BACKBONES.register("toy_mean", MeanPool)
    yield "toy_mean"
    BACKBONES.unregister("toy_mean")


@pytest.fixture
def toy_rule():
    UPDATE_RULES.register("toy_half", HalfPerceptron)
    yield "toy_half"
    UPDATE_RULES.unregister("toy_half")


def test_a_registered_backbone_pretrains_and_reloads(toy_backbone, tmp_path):
    model = ModelConfig(backbone=toy_backbone, head="prior", history=8, d_model=16)
    cfg = PretrainConfig(
        env="small", model=model, scale=DatasetScale.of("tiny", train=(40, 3), others=(10, 2)), device="cpu",
        train=TrainConfig(max_steps=30, eval_interval=10, eval_windows=64), logger=LoggerConfig(backends=[]),
        progress=False, data_dir=str(tmp_path / "data"), out_dir=str(tmp_path / "run"),
    )
    result = pretrain(cfg, score=zero_shot_scorer("small", model, cfg.seed))
    assert {r["backbone"] for r in result["zero_shot"]} == {toy_backbone}
    loaded = load_model(tmp_path / "run" / "best.pt", load_preset("small"), model)
    assert isinstance(loaded.module.backbone, MeanPool)


def test_a_registered_update_rule_matches_autograd_and_adapts(toy_rule):
    preset = load_preset("small")
    population = make_population(preset, 0)
    agent = make_agent("linear", preset, 16, params=AgentParams(update=toy_rule, lr=1.0))
    assert agent.update_rule == toy_rule
    assert "toy_half" in str(pytest.raises(ValueError, AgentParams, update="nope").value)
    accuracy = run_protocol(agent, population, "test", Protocol("stationary", 6, 3), seed=0, num_people=16).accuracy
    assert accuracy[:, -1].mean() > accuracy[:, 0].mean()

    from tensordict import TensorDict

    g = torch.Generator().manual_seed(0)
    b, o, l = 8, 5, 5
    td = TensorDict(
        {
            "theta_hat": torch.randn(b, o, l, generator=g),
            "object": torch.randint(o, (b,), generator=g),
            "action_mask": torch.ones(b, l, dtype=torch.bool),
            "action": torch.randint(l, (b,), generator=g),
            ("next", "correction"): torch.randint(l, (b,), generator=g),
        },
        batch_size=[b],
    )
    rule = UPDATE_RULES[toy_rule]()
    grad, _ = online_grad(rule, td)
    obj, row = rule.gradient(td)
    dense = torch.zeros(b, o, l)
    dense[torch.arange(b), obj] = row
    torch.testing.assert_close(dense, grad, rtol=0, atol=0)
    # and it is not the perceptron: the corrected location moves by half as much
    assert not torch.equal(td["theta_hat"] - dense, perceptron_update(td["theta_hat"], td["object"], td["action"], td["next", "correction"], 1.0))


def test_components_with_settings_of_their_own_are_built_with_them_and_recorded_by_their_spec(toy_components, tmp_path):
    model = ModelConfig(backbone={"name": "toy_scaled", "scale": 3}, head="prior", history=8, d_model=16)
    assert model.backbone == "toy_scaled@scale=3.0"
    cfg = PretrainConfig(
        env="small", model=model, scale=DatasetScale.of("tiny", train=(40, 3), others=(10, 2)), device="cpu",
        train=TrainConfig(max_steps=4, eval_interval=2, eval_windows=32), logger=LoggerConfig(backends=[]),
        progress=False, data_dir=str(tmp_path / "data"), out_dir=str(tmp_path / "run"),
    )
    assert pretrain(cfg)["signature"]["backbone"] == "toy_scaled@scale=3.0"
    loaded = load_model(tmp_path / "run" / "best.pt", load_preset("small"), model)
    assert loaded.module.backbone.scale == 3.0
    with pytest.raises(Exception, match="backbone is 'toy_scaled@scale=3.0', expected 'toy_scaled@scale=1.0'"):
        load_model(tmp_path / "run" / "best.pt", load_preset("small"), ModelConfig(backbone="toy_scaled", head="prior",
                                                                               history=8, d_model=16))
    params = AgentParams(update={"name": "toy_weighted", "weight": 0.25}, lr=1.0)
    agent = make_agent("linear", load_preset("small"), 4, params=params)
    assert params.update == "toy_weighted@weight=0.25" and agent.loss.weight == 0.25
    with pytest.raises(ValueError, match=r"^adapt.update.weight: expected a finite number > 0.0, got -1"):
        AgentParams(update="toy_weighted@weight=-1")
