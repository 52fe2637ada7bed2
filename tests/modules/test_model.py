"""The full model on real history windows: every backbone x head, masking, keys, padding, config, signature."""

import dataclasses

import pytest
import torch

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.modules import (
    AUTHORS,
    BACKBONES,
    HEADS,
    ModelConfig,
    config_from_dict,
    make_model,
)

from capacity_presets import SHELVES

TINY = DatasetScale.of("tiny", train=(12, 3), others=(2, 1))
K = 12
#: the presets by test id; shelves: 3 locations of 2 places (a rack of 6 cells)
PRESETS = {"small": "small", "kitchen": "kitchen", "shelves": SHELVES}


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    root = tmp_path_factory.mktemp("model-data")
    return {name: load_dataset(generate_dataset(preset, TINY, 0, root / name, progress=False))["train"]
            for name, preset in PRESETS.items()}


def windows(split, n=24, seed=0, history=K):
    g = torch.Generator().manual_seed(seed)
    return split.windows(torch.randint(len(split), (n,), generator=g), history=history)


def small_cfg(backbone, head, **kw):
    return ModelConfig(backbone=backbone, head=head, history=K, d_model=16, num_layers=2, num_heads=2, **kw)


@pytest.mark.parametrize("preset, dims", [("small", (5, 5)), ("kitchen", (12, 8)), ("shelves", (4, 3))])
@pytest.mark.parametrize("head", sorted(HEADS))
@pytest.mark.parametrize("backbone", sorted(BACKBONES))
def test_every_backbone_and_head_on_real_windows(splits, preset, dims, backbone, head):
    torch.manual_seed(0)
    o, l = dims
    model = make_model(PRESETS[preset], small_cfg(backbone, head)).eval()
    batch = windows(splits[preset])
    assert batch["action_mask"].logical_not().any()  # some locations are occupied
    out = model(batch.clone())
    logits = out[keys.LOGITS]
    assert logits.shape == (24, l)
    mask = batch["action_mask"]
    assert torch.isneginf(logits[~mask]).all() and torch.isfinite(logits[mask]).all()
    assert torch.softmax(logits, -1)[~mask].eq(0).all()
    if head in ("prior", "prior_bayes"):
        assert model.out_keys == [keys.LOGITS, keys.THETA_HAT]
        theta = out[keys.THETA_HAT]
        assert theta.shape == (24, o, l)
        rows = theta[torch.arange(24), batch["object"]]
        assert torch.equal(logits[mask], rows[mask])
    else:
        assert model.out_keys == [keys.LOGITS]
        assert keys.THETA_HAT not in out.keys()
    assert (model.num_objects, model.num_locations, model.vocab.size) == (o, l, 8 + o + l)


def test_in_keys_are_explicit_and_suffice(splits):
    model = make_model("small", small_cfg("transformer", "prior")).eval()
    h = keys.HISTORY
    assert model.in_keys == [
        (h, "object"), (h, "correction"), (h, "rack"), (h, "remaining"), (h, "valid"),
        "object", "action_mask", "rack", "remaining",
    ]
    batch = windows(splits["small"])
    minimal = batch.select(*model.in_keys)
    out = model(minimal)
    assert torch.equal(out["logits"], model(batch.clone())["logits"])
    with pytest.raises(KeyError, match="remaining"):
        model(batch.exclude("remaining"))


@pytest.mark.parametrize("backbone", sorted(BACKBONES))
def test_padding_entries_do_not_matter_valid_history_does(splits, backbone):
    torch.manual_seed(0)
    model = make_model("small", small_cfg(backbone, "prior")).eval()
    batch = windows(splits["small"], n=32, history=K)
    hist = batch["history"]
    padded = ~hist["valid"]
    assert padded.any()
    ref = model(batch.clone())["theta_hat"]
    noisy = batch.clone()
    nh = noisy["history"]
    nh["object"][padded] = torch.randint(5, (int(padded.sum()),))
    nh["correction"][padded] = torch.randint(5, (int(padded.sum()),))
    nh["rack"][padded] = torch.randint(6, (int(padded.sum()), 5))
    nh["remaining"][padded] = torch.randint(4, (int(padded.sum()), 5))
    assert torch.allclose(model(noisy)["theta_hat"], ref, atol=1e-5)
    # Alter a valid *past* step's correction where there is one: theta_hat changes there.
    has_past = hist["valid"][:, -2]
    assert has_past.any()
    changed = batch.clone()
    ch = changed["history"]
    ch["correction"][:, -2] = torch.where(has_past, (ch["correction"][:, -2] + 1) % 5, ch["correction"][:, -2])
    diff = (model(changed)["theta_hat"] - ref).flatten(1).abs().amax(1)
    assert diff[has_past].gt(1e-5).all() and diff[~has_past].le(1e-5).all()


def test_output_key_names_can_be_changed(splits):
    model = make_model((5, 5), small_cfg("mlp", "prior"), logits_key="q", theta_key=("agent", "theta0"))
    out = model(windows(splits["small"]))
    assert model.out_keys == ["q", ("agent", "theta0")]
    assert out["q"].shape == (24, 5) and out["agent", "theta0"].shape == (24, 5, 5)
    assert "logits" not in out.keys()


def test_wrong_window_length_or_preset_is_refused(splits):
    model = make_model("small", small_cfg("transformer", "prior"))
    with pytest.raises(ValueError, match="history"):
        model(windows(splits["small"], history=K + 1))
    with pytest.raises(ValueError, match="rack/remaining"):
        model(windows(splits["kitchen"]))
    shelves = make_model(SHELVES, small_cfg("transformer", "prior"))
    assert shelves.places == SHELVES.places and "capacity=[2, 2, 2]" in shelves.extra_repr()
    with pytest.raises(ValueError, match="S = 6 places"):
        shelves(windows(splits["kitchen"]))
    flat = make_model((4, 3), small_cfg("transformer", "prior"))  # (O, L) alone: one place per location
    with pytest.raises(ValueError, match="rack/remaining"):
        flat(windows(splits["shelves"]))


def test_authors_config_and_defaults():
    assert (AUTHORS.backbone, AUTHORS.head, AUTHORS.d_model, AUTHORS.num_layers) == ("transformer", "prior", 256, 10)
    assert (AUTHORS.num_heads, AUTHORS.mlp_ratio, AUTHORS.dropout, AUTHORS.head_dropout, AUTHORS.history) == (
        2, 4, 0.1, 0.25, 50
    )
    default = ModelConfig()
    assert default.history == 50 and default.head_dropout == 0.25 and default.d_model <= 64
    assert default.num_layers <= 3
    model = make_model("large", AUTHORS)
    assert model.backbone.out_dim == 256 and len(model.backbone.blocks) == 10
    assert model.head.linear.out_features == 25 * 25


BAD = [
    ("backbone", "lstm"),
    ("head", "bilinear"),
    ("history", 0),
    ("d_model", -4),
    ("num_layers", 0),
    ("num_heads", 0),
    ("num_layers", 2.0),
    ("mlp_ratio", 0),
    ("dropout", 1.0),
    ("dropout", -0.1),
    ("head_dropout", 1.5),
    ("token_dim", 0),
]


@pytest.mark.parametrize("field, value", BAD)
def test_bad_config_values_raise_named_errors(field, value):
    with pytest.raises(ValueError, match=f"^{field}:"):
        ModelConfig(**{field: value})


def test_transformer_width_must_split_into_heads_but_not_for_other_backbones():
    with pytest.raises(ValueError, match="^d_model:.*num_heads"):
        ModelConfig(backbone="transformer", d_model=30, num_heads=4)
    ModelConfig(backbone="mlp", d_model=30, num_heads=4)
    with pytest.raises(ValueError, match="^backbone:.*shallow_linear"):
        make_model("small", {"backbone": "rnn"})
    with pytest.raises(ValueError, match="unknown field.*'width'"):
        config_from_dict({"width": 3})


def test_checkpoint_round_trip_and_signature_mismatch(tmp_path):
    from blrhac_rl.checkpoint import CheckpointError, load_model, model_signature, save_checkpoint
    from blrhac_rl.presets import load_preset

    cfg = small_cfg("transformer", "prior")
    small = load_preset("small")
    model = make_model(small, cfg)
    sig = model_signature(small, cfg)
    assert sig["num_objects"] == 5 and sig["num_locations"] == 5
    assert sig["backbone"] == "transformer" and sig["head"] == "prior"
    assert config_from_dict(sig["model"]) == cfg == model.config
    path = save_checkpoint(tmp_path / "best.pt", {"signature": sig, "model": model.state_dict()})
    rebuilt = load_model(path, small)
    for (name, a), b in zip(model.state_dict().items(), rebuilt.state_dict().values()):
        assert torch.equal(a, b), name
    with pytest.raises(CheckpointError, match="head is 'prior', expected 'no_prior'"):
        load_model(path, small, dataclasses.replace(cfg, head="no_prior"))
    with pytest.raises(CheckpointError, match="preset is 'small', expected 'kitchen'"):
        load_model(path, load_preset("kitchen"))
    assert "capacity" not in sig  # a preset without capacities signs as before they existed


def test_a_checkpoint_records_the_capacity_and_loads_into_that_preset_only(tmp_path, splits):
    from blrhac_rl.checkpoint import CheckpointError, load_model, model_signature, save_checkpoint

    cfg = small_cfg("authors_linear", "no_prior_linear")  # its weights depend on the rack's cells
    model = make_model(SHELVES, cfg)
    sig = model_signature(SHELVES, cfg)
    assert sig["capacity"] == [2, 2, 2]
    path = save_checkpoint(tmp_path / "best.pt", {"signature": sig, "model": model.state_dict()})
    rebuilt = load_model(path, SHELVES)
    batch = windows(splits["shelves"])
    assert torch.equal(rebuilt(batch.clone())[keys.LOGITS], model.eval()(batch.clone())[keys.LOGITS])
    with pytest.raises(CheckpointError, match=r"capacity is \[2, 2, 2\], expected \[3, 3, 3\]"):
        load_model(path, SHELVES.replace(capacity=3))
    with pytest.raises(CheckpointError, match=r"capacity is \[2, 2, 2\], expected None"):
        load_model(path, SHELVES.replace(capacity=1, num_instances=3))
