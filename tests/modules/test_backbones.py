"""The psi backbones: shapes, padding invariance, causality of the transformer, (non)linearity, registry."""

import pytest
import torch

from blrhac_rl.modules.backbones import BACKBONES, CausalSelfAttention, CausalTransformer, additive_mask, make_backbone

B, K, D, H = 5, 9, 12, 16


def features(seed=0, pad=4):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, K, D, generator=g)
    valid = torch.ones(B, K, dtype=torch.bool)
    for b in range(B):
        valid[b, : min(b, pad)] = False  # row 0 unpadded, the others left-padded by b steps
    return x, valid


def build(name, **kw):
    torch.manual_seed(0)
    args = dict(in_dim=D, history=K, d_model=H, num_layers=2, num_heads=2, mlp_ratio=2.0, dropout=0.0)
    args.update(kw)
    return make_backbone(name, **args).eval()


#: the backbones that read phi's step features (authors_linear reads the steps' tokens: tests below and in test_model)
FEATURE_BACKBONES = [name for name in sorted(BACKBONES) if not getattr(BACKBONES[name], "reads_tokens", False)]


@pytest.mark.parametrize("name", FEATURE_BACKBONES)
def test_output_shape_and_padding_invariance(name):
    psi = build(name)
    x, valid = features()
    out = psi(x, valid)
    assert out.shape == (B, H) and psi.out_dim == H
    assert torch.isfinite(out).all()
    noisy = x.clone()
    noisy[~valid] = torch.randn(int((~valid).sum()), D) * 100
    assert torch.allclose(psi(noisy, valid), out, atol=1e-5)
    changed = x.clone()
    changed[:, -2] += 1.0  # a valid history step (never padding here)
    assert not torch.allclose(psi(changed, valid), out, atol=1e-4)


def test_transformer_is_causal_and_reads_out_the_last_position():
    psi = build("transformer", num_layers=3)
    x, valid = features()
    seq = psi.forward_sequence(x, valid)
    assert seq.shape == (B, K, H)
    torch.testing.assert_close(psi(x, valid), seq[:, -1], rtol=1e-5, atol=1e-6)  # forward computes the last query only
    later = x.clone()
    later[:, 6:] = torch.randn(B, K - 6, D)
    seq2 = psi.forward_sequence(later, valid)
    assert torch.allclose(seq2[:, :6], seq[:, :6], atol=1e-6)  # positions before 6 do not see the future
    assert not torch.allclose(seq2[:, -1], seq[:, -1], atol=1e-4)


def test_transformer_position_matters_and_all_padding_but_current_is_finite():
    psi = build("transformer")
    x, valid = features()
    only_current = torch.zeros_like(valid)
    only_current[:, -1] = True
    out = psi(x, only_current)
    assert torch.isfinite(out).all()
    # With only the current step valid, the output is that step's alone.
    other = torch.randn(B, K, D)
    other[:, -1] = x[:, -1]
    assert torch.allclose(psi(other, only_current), out, atol=1e-5)
    # Swapping two valid steps changes the output (learned positions).
    swapped = x.clone()
    swapped[0, [4, 5]] = x[0, [5, 4]]
    assert not torch.allclose(psi(swapped, valid)[0], psi(x, valid)[0], atol=1e-5)


def test_transformer_masks_padding_in_training_mode_without_nan():
    psi = build("transformer", dropout=0.1).train()
    x, valid = features()
    out = psi(x, valid)
    out.sum().backward()
    assert torch.isfinite(out).all()
    assert all(torch.isfinite(p.grad).all() for p in psi.parameters() if p.grad is not None)


def test_deep_linear_is_linear_and_mlp_is_not():
    x, valid = features(0, pad=0)
    y, _ = features(1, pad=0)
    zero = torch.zeros_like(x)
    for name, linear in (("shallow_linear", True), ("deep_linear", True), ("mlp", False)):
        psi = build(name, num_layers=3)
        f = lambda v: psi(v, valid)  # noqa: E731
        additive = torch.allclose(f(x + y) - f(zero), (f(x) - f(zero)) + (f(y) - f(zero)), atol=1e-4)
        assert additive == linear, name
    assert len(build("deep_linear", num_layers=3).layers) == 3


def test_registry_and_errors():
    assert set(BACKBONES) == {"shallow_linear", "deep_linear", "mlp", "transformer", "authors_linear"}
    with pytest.raises(ValueError, match="backbone.*'gru'.*shallow_linear.*deep_linear.*mlp.*transformer"):
        make_backbone("gru", in_dim=D, history=K, d_model=H)
    with pytest.raises(ValueError, match="d_model"):
        CausalTransformer(D, K, d_model=15, num_layers=1, num_heads=2)
    psi = build("mlp")
    with pytest.raises(ValueError, match="history"):
        psi(torch.zeros(B, K + 1, D), torch.ones(B, K + 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="history"):
        psi(torch.zeros(B, K - 1, D), torch.ones(B, K - 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="history"):  # the transformer reads short windows, never longer ones
        build("transformer")(torch.zeros(B, K + 1, D), torch.ones(B, K + 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="history"):
        build("transformer")(torch.zeros(B, 0, D), torch.ones(B, 0, dtype=torch.bool))


def test_authors_linear_is_their_linear_layers_on_the_concatenated_one_hot_tokens():
    """Closed form against their formulation: nn.Linear over one 20-way one-hot vector per (step, slot), then the
    hidden Linear layers (dropout off in eval), no activation anywhere."""
    vocab, slots = 20, 4
    psi = build("authors_linear", num_layers=3, vocab_size=vocab, slots=slots, dropout=0.25)
    tokens = torch.randint(vocab, (B, K, slots), generator=torch.Generator().manual_seed(0))
    one_hot = torch.nn.functional.one_hot(tokens, vocab).flatten(1).float()  # (B, K * slots * vocab)
    first = torch.nn.Linear(K * slots * vocab, H)
    with torch.no_grad():
        first.weight.copy_(psi.first.weight.T)
        first.bias.copy_(psi.bias)
    expected = psi.layers(first(one_hot))
    torch.testing.assert_close(psi(tokens, torch.ones(B, K, dtype=torch.bool)), expected, rtol=1e-5, atol=1e-5)
    assert len(psi.layers) == 3 and not any(isinstance(m, (torch.nn.GELU, torch.nn.ReLU)) for m in psi.modules())
    psi.train()  # dropout after every hidden layer, as theirs
    assert not torch.equal(psi(tokens, torch.ones(B, K, dtype=torch.bool)), expected)
    with pytest.raises(ValueError, match="step tokens"):
        psi(tokens[:, :, :2], torch.ones(B, K, dtype=torch.bool))
    with pytest.raises(ValueError, match="vocabulary size"):
        build("authors_linear")


@pytest.mark.parametrize("fused", [True, False])
def test_a_short_window_is_the_padded_window_without_its_padding(fused):
    """The transformer reads the last L steps of a window whose first K - L are padding as the whole window:
    the same features and gradients (what the Online Transformer's fine-tuning of first decisions relies on)."""
    psi = build("transformer")
    for module in psi.modules():
        if hasattr(module, "fused"):
            module.fused = fused
    x, valid = features(pad=K)
    x.requires_grad_(True)
    for length in (1, 3, K - 4):
        padded = valid.clone()
        padded[:, : K - length] = False
        whole = psi(x, padded)
        (whole_grad,) = torch.autograd.grad(whole.sum(), x)
        short = psi(x[:, -length:], padded[:, -length:])
        (short_grad,) = torch.autograd.grad(short.sum(), x)
        torch.testing.assert_close(short, whole, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(short_grad, whole_grad, rtol=1e-5, atol=1e-6)
        assert short_grad[:, : K - length].abs().max() == 0  # padding never reaches the read-out


def test_unfused_attention_is_the_fused_kernel_and_vmaps():
    """The Online Transformer runs its per-person copies unfused (vmap has no batching rule for the fused CPU
    kernel): the same function, valid and padded positions alike."""
    torch.manual_seed(0)
    net = CausalTransformer(in_dim=12, history=7, d_model=16, num_layers=2, num_heads=2).eval()
    x = torch.randn(5, 7, 12)
    valid = torch.rand(5, 7) > 0.3
    valid[:, -1] = True
    fused = net(x, valid)
    for module in net.modules():
        if hasattr(module, "fused"):
            module.fused = False
    torch.testing.assert_close(net(x, valid), fused, rtol=1e-5, atol=1e-6)
    batched = torch.func.vmap(net)(x.unsqueeze(1), valid.unsqueeze(1)).squeeze(1)
    torch.testing.assert_close(batched, fused, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("last_only", [False, True])
def test_the_additive_mask_gives_the_boolean_masks_numbers_and_gradients_exactly(last_only):
    """The unfused blocks add 0 / -inf to the scores instead of ``masked_fill``ing them (a cheaper backward): the
    same outputs and the same gradients, bit for bit, also under ``vmap(grad)``, as the fine-tuning runs them;
    padded rows that may attend only themselves included."""
    torch.manual_seed(0)
    attn = CausalSelfAttention(d_model=16, num_heads=2, dropout=0.0).eval()
    attn.fused = False
    x = torch.randn(4, 3, 7, 16)  # 4 people, 3 windows each
    valid = torch.rand(4, 3, 7) > 0.4
    valid[..., -1] = True
    eye = torch.eye(7, dtype=torch.bool)
    mask = (torch.ones(7, 7, dtype=torch.bool).tril() & (valid.unsqueeze(-2) | eye)).unsqueeze(2)  # (4, 3, 1, 7, 7)
    weights = dict(attn.named_parameters())

    def loss(params, x, mask):
        out = torch.func.functional_call(attn, params, (x, mask, last_only))
        return (out * torch.linspace(-1, 1, out.numel()).view(out.shape)).sum()

    def grads(mask):
        return torch.func.vmap(torch.func.grad_and_value(loss), in_dims=(None, 0, 0))(weights, x, mask)

    (by_bool, loss_bool), (by_add, loss_add) = grads(mask), grads(additive_mask(mask, x.dtype))
    assert torch.equal(loss_bool, loss_add)
    assert set(by_bool) == set(by_add) and all(torch.equal(by_bool[n], by_add[n]) for n in by_bool)
    assert torch.equal(attn(x[0], additive_mask(mask[0], x.dtype), last_only), attn(x[0], mask[0], last_only))
    assert additive_mask(mask, x.dtype).unique().tolist() == [float("-inf"), 0.0]


def test_unfused_attention_drops_attention_weights_in_train_mode_only():
    """The authors' fine-tuning loss runs the per-person copies (unfused) in train mode: attention dropout is on
    there, as in the fused kernel, and off in eval mode."""
    torch.manual_seed(0)
    attn = CausalSelfAttention(d_model=8, num_heads=2, dropout=0.5)
    attn.fused = False
    x, mask = torch.randn(3, 6, 8), torch.ones(3, 1, 6, 6, dtype=torch.bool).tril()
    attn.resid_dropout.p = 0.0  # the attention weights' dropout alone
    attn.eval()
    plain = attn(x, mask)
    assert torch.equal(attn(x, mask), plain)
    attn.train()
    assert not torch.allclose(attn(x, mask), plain)
    attn.attn_dropout = 0.0
    torch.testing.assert_close(attn(x, mask), plain)


@pytest.mark.parametrize("fused", [True, False])
def test_the_last_position_read_out_skips_no_information(fused):
    """forward computes the last block for the last query only: the same features as the full sequence's last."""
    torch.manual_seed(1)
    net = CausalTransformer(in_dim=9, history=6, d_model=16, num_layers=3, num_heads=4).eval()
    for module in net.modules():
        if hasattr(module, "fused"):
            module.fused = fused
    x, valid = torch.randn(8, 6, 9), torch.rand(8, 6) > 0.4
    valid[:, -1] = True
    torch.testing.assert_close(net(x, valid), net.forward_sequence(x, valid)[:, -1], rtol=1e-5, atol=1e-6)
