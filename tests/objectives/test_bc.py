"""BCLoss: exact cross-entropy, key remapping, masked logits without NaN, registry, and a real training run."""

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, SplitScale, generate_dataset, load_dataset
from blrhac_rl.modules import ModelConfig, make_model
from blrhac_rl.checkpoint import CheckpointError, load_model
from blrhac_rl.modules.heads import HEADS
from blrhac_rl.objectives import BC_LOSSES, UPDATE_RULES, BCLoss, loss_fits, make_bc_loss, make_online_loss
from blrhac_rl.presets import load_preset
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain

K = 20
SCALE = DatasetScale(
    name="tiny",
    train=SplitScale(preferences=100, episodes=8),
    eval=SplitScale(preferences=20, episodes=4),
    test=SplitScale(preferences=2, episodes=1),
    test_far=SplitScale(preferences=2, episodes=1),
)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return load_dataset(generate_dataset("small", SCALE, 0, tmp_path_factory.mktemp("bc") / "d", progress=False))


def cfg(**kw):
    base = dict(backbone="transformer", head="prior", history=K, d_model=16, num_layers=1, num_heads=2)
    base.update(kw)
    return ModelConfig(**base)


def batch_of(split, n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return split.windows(torch.randint(len(split), (n,), generator=g), history=K)


def test_loss_is_the_masked_cross_entropy_and_leaves_the_input_alone(data):
    torch.manual_seed(0)
    model = make_model("small", cfg()).eval()
    loss = make_bc_loss("bc", model)
    batch = batch_of(data["train"])
    before = set(batch.keys(include_nested=True))
    out = loss(batch)
    assert set(out.keys()) == set(loss.out_keys) == {"loss_bc", "accuracy", "entropy", "nll"}
    assert torch.equal(out["nll"], out["loss_bc"].detach())  # BC's loss is its cross-entropy
    assert set(batch.keys(include_nested=True)) == before  # the model ran on a copy
    logits = model(batch.clone())["logits"]
    mask, corr = batch["action_mask"], batch["correction"]
    finite = logits.masked_fill(~mask, -1e9)
    expected = torch.nn.functional.cross_entropy(finite, corr)
    assert torch.allclose(out["loss_bc"], expected, atol=1e-6)
    assert out["accuracy"] == (finite.argmax(-1) == corr).float().mean()
    p = torch.softmax(finite, -1)
    assert torch.allclose(out["entropy"], -(p * p.clamp_min(1e-30).log()).sum(-1).mean(), atol=1e-5)
    assert not out["accuracy"].requires_grad and out["loss_bc"].requires_grad


def test_gradients_are_finite_with_many_occupied_locations():
    torch.manual_seed(0)
    logits = torch.randn(64, 6)
    mask = torch.rand(64, 6) < 0.3
    corr = torch.randint(6, (64,))
    mask[torch.arange(64), corr] = True
    assert (~mask).sum() > 100
    logits = logits.masked_fill(~mask, -torch.inf).requires_grad_(True)
    td = TensorDict({"logits": logits, "correction": corr, "action_mask": mask}, batch_size=[64])
    out = BCLoss(None)(td)
    out["loss_bc"].backward()
    assert torch.isfinite(out["loss_bc"]) and torch.isfinite(out["entropy"])
    assert torch.isfinite(logits.grad).all()
    assert logits.grad[~mask].eq(0).all()


def test_gradients_through_the_model_are_finite(data):
    torch.manual_seed(0)
    for head in ("prior", "no_prior"):
        model = make_model("small", cfg(head=head, backbone="mlp"))
        out = make_bc_loss("bc", model)(batch_of(data["train"], n=64))
        out["loss_bc"].backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)


def test_set_keys_remaps_what_the_loss_reads(data):
    model = make_model("small", cfg(), logits_key="my_logits")
    batch = batch_of(data["train"])
    batch["label"] = batch.pop("correction")
    with pytest.raises(KeyError, match="logits.*my_logits.*set_keys"):
        BCLoss(model)(batch)
    loss = BCLoss(model)
    loss.set_keys(logits="my_logits", correction="label")
    assert loss.tensor_keys.logits == "my_logits" and loss.tensor_keys.correction == "label"
    assert "label" in loss.in_keys
    out = loss(batch)
    assert torch.isfinite(out["loss_bc"])
    # It really reads the label key: a different label gives a different loss.
    other = batch.clone()
    other["label"] = torch.where(
        other["action_mask"].sum(-1) > 1, other["action_mask"].float().argmax(-1), other["label"]
    )
    model.eval()
    assert not torch.equal(loss(other)["loss_bc"], loss(batch)["loss_bc"])
    # Keys are per instance, and resetting restores the default.
    assert BCLoss(model).tensor_keys.correction == keys.CORRECTION
    loss.set_keys(correction=None)
    assert loss.tensor_keys.correction == keys.CORRECTION
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(labels="x")


def test_bad_labels_are_refused():
    logits = torch.zeros(2, 3)
    mask = torch.tensor([[True, False, True], [True, True, True]])
    td = TensorDict({"logits": logits, "correction": torch.tensor([1, 0]), "action_mask": mask}, batch_size=[2])
    with pytest.raises(ValueError, match="occupied"):
        BCLoss(None)(td)
    td["correction"] = torch.tensor([-1, 0])
    with pytest.raises(ValueError, match="correction.*locations"):
        BCLoss(None)(td)


def test_outputs_beyond_the_locations_are_in_the_softmax_and_an_argmax_there_is_wrong():
    """A head with head_outputs (the authors' tokens): the cross-entropy over every output, closed form."""
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 7, generator=g, requires_grad=True)  # 3 locations, 4 outputs that are never a label
    mask = torch.tensor([[True, True, False], [True, False, True], [False, True, True], [True, True, True]])
    corr = torch.tensor([0, 2, 1, 1])
    with torch.no_grad():
        logits[3, 5] = 10.0  # its argmax names no location
    out = BCLoss(None)(TensorDict({"logits": logits, "correction": corr, "action_mask": mask}, batch_size=[4]))
    expected = -(logits.log_softmax(-1)[torch.arange(4), corr]).mean()
    torch.testing.assert_close(out["loss_bc"], expected)
    assert float(out["accuracy"]) == float((logits.argmax(-1) == corr).float().mean()) and logits.argmax(-1)[3] == 5
    assert torch.isfinite(out["entropy"])
    td = TensorDict({"logits": logits.detach(), "correction": torch.tensor([0, 2, 1, 3]), "action_mask": mask}, [4])
    with pytest.raises(ValueError, match="correction.*locations in \\[0, 3\\)"):
        BCLoss(None)(td)  # a label is a location, even where the head has more outputs


def test_registries():
    assert BC_LOSSES["bc"] is BCLoss
    with pytest.raises(ValueError, match="loss.*'dpo'.*bc"):
        make_bc_loss("dpo", None)
    for rule in UPDATE_RULES:
        assert isinstance(make_online_loss(rule), UPDATE_RULES[rule])


def test_label_smoothing_is_the_cross_entropy_with_the_smoothed_target_over_the_vacant_locations():
    """bc_smooth (the worked ablation's loss), closed form: (1 - eps) CE(a_c) + eps * mean over vacant of -log p."""
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(5, 4, generator=g)
    mask = torch.tensor([[True, True, False, True], [True, False, False, True], [True] * 4, [False, True, True, False],
                         [False, False, True, False]])
    corr = torch.tensor([1, 3, 2, 2, 2])
    td = TensorDict({"logits": logits.masked_fill(~mask, -torch.inf), "correction": corr, "action_mask": mask}, [5])
    out = make_bc_loss({"name": "bc_smooth", "epsilon": 0.2}, None)(td)
    log_p = logits.masked_fill(~mask, -torch.inf).log_softmax(-1)
    target = 0.2 * mask.float() / mask.sum(-1, keepdim=True)
    target[torch.arange(5), corr] += 0.8
    expected = -(target * log_p.masked_fill(~mask, 0.0)).sum(-1).mean()
    torch.testing.assert_close(out["loss_bc"], expected)
    torch.testing.assert_close(out["nll"], -log_p[torch.arange(5), corr].mean())  # plain BC's, to compare the two
    plain = make_bc_loss("bc_smooth@epsilon=0", None)(td)
    torch.testing.assert_close(plain["loss_bc"], make_bc_loss("bc", None)(td)["loss_bc"])
    with pytest.raises(ValueError, match=r"^loss\.epsilon: expected a finite number >= 0.0 and < 1.0, got 1.5"):
        make_bc_loss({"name": "bc_smooth", "epsilon": 1.5}, None)


def test_short_training_run_beats_random_on_held_out_people(data):
    """Alg. 3 in miniature: transformer + prior, 150 AdamW steps, accuracy on unseen eval people."""
    torch.manual_seed(0)
    train, held_out = data["train"], data["eval"]
    model = make_model("small", cfg(d_model=32, num_layers=2, dropout=0.0, head_dropout=0.0))
    loss = make_bc_loss("bc", model)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(150):
        batch = train.windows(torch.randint(len(train), (64,), generator=g), history=K)
        metrics = loss(batch)
        opt.zero_grad()
        metrics["loss_bc"].backward()
        opt.step()
    model.eval()
    windows = held_out.windows(torch.arange(len(held_out)), history=K)
    with torch.no_grad():
        result = loss(windows)
    random_baseline = (1.0 / windows["action_mask"].sum(-1).float()).mean().item()
    assert result["accuracy"].item() > random_baseline + 0.15, (result["accuracy"].item(), random_baseline)


@pytest.mark.parametrize("loss", BC_LOSSES.names())
def test_every_registered_loss_pretrains_a_model_it_fits_and_the_loop_logs_all_it_returns(loss, data, tmp_path):
    """Every loss of the registry (read at collection: a new entry is tested with no list to update) trains a
    model with a head it fits through the one BC loop; every metric it returns is logged as train/<name>; the
    checkpoint loads as that loss's model only."""
    head = "prior" if loss_fits(loss, "prior") else next(h for h in HEADS if loss_fits(loss, h))
    model = cfg(head=head, history=8, d_model=8)
    run = PretrainConfig(
        env="small", scale=SCALE, model=model, loss=loss, device="cpu", progress=False, data_dir=str(data.path),
        out_dir=str(tmp_path / "run"), logger=LoggerConfig(backends=["csv"]),
        train=TrainConfig(max_steps=4, eval_interval=2, eval_windows=16, log_interval=2),
    )
    assert pretrain(run)["steps"] == 4
    returned = set(make_bc_loss(run.loss, make_model("small", model)).out_keys)
    logged = {p.relative_to(next((tmp_path / "run").glob("pretrain-*")) / "scalars").with_suffix("").as_posix()
              for p in (tmp_path / "run").rglob("scalars/train/*.csv")}
    assert logged == {"train/loss" if k == "loss_bc" else f"train/{k}" for k in returned}
    assert load_model(tmp_path / "run" / "best.pt", load_preset("small"), model, loss=run.loss) is not None
    other = next(name for name in BC_LOSSES if BC_LOSSES.spec(name) != run.loss)
    with pytest.raises(CheckpointError, match="loss is"):
        load_model(tmp_path / "run" / "best.pt", load_preset("small"), model, loss=BC_LOSSES.spec(other))
