"""The heads: prior = bilinear policy on theta_hat, no_prior = masked MLP logits; masking and registry."""

import pytest
import torch

from blrhac_rl.modules.bilinear import bilinear_logits
from blrhac_rl.checkpoint import model_signature
from blrhac_rl.modules.heads import HEADS, make_head
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.presets import load_preset
from blrhac_rl.errors import ConfigError
from blrhac_rl.training.config import ExperimentConfig

B, H, C, O, L = 7, 10, 6, 12, 8


def inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(B, H, generator=g)
    current = torch.randn(B, C, generator=g)
    obj = torch.randint(O, (B,), generator=g)
    mask = torch.rand(B, L, generator=g) < 0.5
    mask[:, 3] = True
    return feats, current, obj, mask


def test_prior_head_outputs_theta_and_bilinear_logits():
    torch.manual_seed(0)
    head = make_head("prior", H, C, O, L, dropout=0.25).eval()
    feats, current, obj, mask = inputs()
    logits, theta = head(feats, current, obj, mask)
    assert theta.shape == (B, O, L) and logits.shape == (B, L)
    assert torch.equal(logits, bilinear_logits(theta, obj, mask))
    assert torch.equal(theta, head.linear(feats).view(B, O, L))
    assert torch.isneginf(logits[~mask]).all() and torch.isfinite(logits[mask]).all()
    assert torch.softmax(logits, -1)[~mask].eq(0).all()
    # The current-step embedding does not enter theta_hat (it only depends on psi's features).
    assert torch.equal(head(feats, current * 0, obj, mask)[1], theta)


def test_prior_head_dropout_is_active_in_training():
    torch.manual_seed(0)
    head = make_head("prior", H, C, O, L, dropout=0.25)
    feats, current, obj, mask = inputs()
    a = head(feats, current, obj, mask)[1]
    b = head(feats, current, obj, mask)[1]
    assert not torch.equal(a, b)


def test_no_prior_head_masks_and_uses_the_current_step():
    torch.manual_seed(0)
    head = make_head("no_prior", H, C, O, L, dropout=0.0, hidden=16).eval()
    feats, current, obj, mask = inputs()
    logits, theta = head(feats, current, obj, mask)
    assert theta is None and logits.shape == (B, L)
    assert torch.isneginf(logits[~mask]).all() and torch.isfinite(logits[mask]).all()
    assert not torch.allclose(head(feats, current + 1, obj, mask)[0][mask], logits[mask])


def test_the_authors_no_prior_head_is_the_same_mlp_without_the_mask():
    """mask_occupied=False (issue 16): the same logits at vacant locations, finite ones at occupied locations,
    so its softmax and argmax span every location, as the authors' head does; the prior head refuses it."""
    torch.manual_seed(0)
    masked = make_head("no_prior", H, C, O, L, dropout=0.0, hidden=16).eval()
    unmasked = make_head("no_prior", H, C, O, L, dropout=0.0, hidden=16, mask_occupied=False).eval()
    unmasked.load_state_dict(masked.state_dict())
    feats, current, obj, mask = inputs()
    plain, ours = unmasked(feats, current, obj, mask)[0], masked(feats, current, obj, mask)[0]
    assert torch.isfinite(plain).all() and torch.equal(plain[mask], ours[mask])
    assert torch.equal(plain, unmasked(feats, current, obj, torch.ones_like(mask))[0])
    with pytest.raises(ValueError, match="mask_occupied: false applies to the no-prior heads only"):
        ModelConfig(head="prior", mask_occupied=False)


def test_the_fidelity_fields_leave_earlier_signatures_unchanged():
    """A model with our defaults signs as before the fields existed; one with an option records it."""
    preset = load_preset("small")
    ours = model_signature(preset, ModelConfig())["model"]
    assert "history_padding" not in ours and "mask_occupied" not in ours
    theirs = model_signature(preset, ModelConfig(head="no_prior", history_padding="first_step", mask_occupied=False))
    assert theirs["model"]["history_padding"] == "first_step" and theirs["model"]["mask_occupied"] is False
    assert ModelConfig(head="no_prior", history_padding="first_step", mask_occupied=False).variant == "first_step-unmasked"


def test_registry_and_unknown_head():
    assert set(HEADS) == {"prior", "no_prior", "no_prior_linear", "prior_bayes"}
    linear, plain = make_head("no_prior_linear", H, C, O, L), make_head("no_prior", H, C, O, L)
    assert [type(m) for m in linear.mlp] == [torch.nn.Dropout, torch.nn.Linear, torch.nn.Linear]  # no activation
    assert any(isinstance(m, torch.nn.GELU) for m in plain.mlp) and linear.state_dict().keys() != plain.state_dict().keys()
    assert HEADS["prior"].produces_theta and not HEADS["no_prior"].produces_theta
    with pytest.raises(ValueError, match="head.*'linear'.*no_prior.*prior"):
        make_head("linear", H, C, O, L)


def test_outputs_beyond_the_locations_are_the_authors_head_over_their_tokens():
    """head_outputs N > L (issue 16, fact 2): N logits, the L locations first; only the unmasked head has them."""
    torch.manual_seed(0)
    head = make_head("no_prior", H, C, O, L, dropout=0.0, hidden=16, mask_occupied=False, outputs=208).eval()
    feats, current, obj, mask = inputs()
    logits, theta = head(feats, current, obj, mask)
    assert theta is None and logits.shape == (B, 208) and torch.isfinite(logits).all()
    with pytest.raises(ValueError, match="head_outputs: expected 0 or at least the 8 locations, got 5"):
        make_head("no_prior", H, C, O, L, mask_occupied=False, outputs=5)
    with pytest.raises(ValueError, match="head_outputs: outputs beyond the locations"):
        ModelConfig(head="no_prior", head_outputs=208)
    with pytest.raises(ValueError, match="head_outputs: expected an integer >= 0"):
        ModelConfig(head="no_prior", mask_occupied=False, head_outputs=-1)
    cfg = ModelConfig(head="no_prior", mask_occupied=False, head_outputs=208)
    assert cfg.variant == "unmasked-208outputs"
    with pytest.raises(ConfigError, match="model.head_outputs: expected 0 or at least the 5 locations of small, got 3"):
        ExperimentConfig(env="small", model=ModelConfig(head="no_prior", mask_occupied=False, head_outputs=3))
    preset = load_preset("small")
    assert "head_outputs" not in model_signature(preset, ModelConfig())["model"]
    assert model_signature(preset, cfg)["model"]["head_outputs"] == 208
