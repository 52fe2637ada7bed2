"""The preference estimators psi: step features (B, K, D) + valid mask (B, K) -> a feature vector (B, H).

Four levels of model complexity (paper Sec. "Zero-Shot Coordination"):

* ``shallow_linear``: one linear map of the flattened K * D window (left padding zeroed first).
* ``deep_linear``: ``num_layers`` linear maps of the flattened window, no nonlinearity (more width and depth,
  still a linear function of the window).
* ``mlp``: ``num_layers`` hidden layers with GELU and dropout over the flattened window.
* ``authors_linear``: the authors' Linear / ShallowLinear (their ``PreferenceMLP`` without an activation): one
  linear map of the one-hot raw tokens of every step (rack cells, a_h, a_c), full rank and not factored through
  phi, then ``num_layers`` linear layers with dropout. It reads tokens, not phi's features (``reads_tokens``).
* ``transformer``: a decoder-only causal Transformer in the style of Decision Transformer (GPT-2 blocks):
  input projection + learned position embedding + dropout, ``num_layers`` pre-LayerNorm blocks (causal
  multi-head self-attention, MLP of width ``mlp_ratio * d_model``), final LayerNorm, read out at the last
  (current) position. Padding keys are masked out, so the output does not depend on padded steps.

Every backbone has ``out_dim`` (= ``d_model``), ``is_linear`` and ``forward(x, valid)`` (x: phi's step features,
or the steps' tokens (B, K, slots) for a backbone with ``reads_tokens``); build one by name with
:func:`make_backbone`. All H = ``d_model``. A new backbone is one class with ``@BACKBONES.register(name)``; settings
of its own beside ``ModelConfig``'s (a ``Settings`` dataclass, ``registry``'s module doc) come as keyword arguments
(``model.backbone={name:...,<setting>:...}``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.checkpoint import checkpoint

from ..registry import Registry

#: psi by name (paper: ShallowLinear, DeepLinear, Multi-Layer Perceptron, Causal Transformer). Each class says
#: whether it is a linear function of the window (``is_linear``), which Table 1's claims group by.
BACKBONES: Registry[type[nn.Module]] = Registry("backbone")


def _zero_padding(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    return x * valid.unsqueeze(-1).to(x.dtype)


class FlatBackbone(nn.Module):
    """Shared shape handling of the backbones that read the flattened window (B, K * D)."""

    def __init__(self, in_dim: int, history: int, d_model: int):
        super().__init__()
        self.in_dim, self.history, self.out_dim = in_dim, history, d_model

    def flatten(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        if x.shape[-2:] != (self.history, self.in_dim):
            raise ValueError(
                f"{type(self).__name__}: expected step features (B, {self.history}, {self.in_dim}), "
                f"got {tuple(x.shape)} (history length must equal the model's `history`)"
            )
        return _zero_padding(x, valid).flatten(-2)


@BACKBONES.register("shallow_linear")
class ShallowLinear(FlatBackbone):
    """psi(x) = W vec(x) + b, one linear map of the whole (zero-padded) window."""

    is_linear = True

    def __init__(self, in_dim: int, history: int, d_model: int, **_):
        super().__init__(in_dim, history, d_model)
        self.linear = nn.Linear(history * in_dim, d_model)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        return self.linear(self.flatten(x, valid))


@BACKBONES.register("deep_linear")
class DeepLinear(FlatBackbone):
    """``num_layers`` stacked linear maps, K * D -> d_model -> ... -> d_model, no nonlinearity."""

    is_linear = True

    def __init__(self, in_dim: int, history: int, d_model: int, num_layers: int, **_):
        super().__init__(in_dim, history, d_model)
        widths = [history * in_dim] + [d_model] * num_layers
        self.layers = nn.Sequential(*(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:])))

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        return self.layers(self.flatten(x, valid))


@BACKBONES.register("mlp")
class MLP(FlatBackbone):
    """``num_layers`` hidden layers Linear -> GELU -> Dropout over the flattened window."""

    is_linear = False

    def __init__(self, in_dim: int, history: int, d_model: int, num_layers: int, dropout: float = 0.0, **_):
        super().__init__(in_dim, history, d_model)
        widths = [history * in_dim] + [d_model] * num_layers
        layers = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.GELU(), nn.Dropout(dropout)]
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        return self.layers(self.flatten(x, valid))


@BACKBONES.register("authors_linear")
class AuthorsLinear(nn.Module):
    """The authors' linear psi: ``W onehot(tokens) + b``, then ``num_layers`` x (Linear -> Dropout), no activation.

    Their first layer is a Linear over the concatenated one-hot vectors of every token of the window; a linear map
    of a one-hot vector is one column of its weight, so here it is one ``embedding_bag`` (sum) over a table of
    K x slots x vocab rows, each (position, slot) with rows of its own: the same function, without the
    K x slots x vocab input. Their sizes: width 256, 10 hidden layers, dropout 0.25 (``model=authors_linear``).
    """

    is_linear = True
    reads_tokens = True
    in_table1 = False  #: a fidelity variant (model=authors_linear), not one of the paper's four default rows

    def __init__(self, history: int, d_model: int, num_layers: int, vocab_size: int, slots: int, dropout: float = 0.0, **_):
        super().__init__()
        if vocab_size < 1 or slots < 1:
            raise ValueError(f"authors_linear: expected the vocabulary size and the tokens per step, got {vocab_size}, {slots}")
        self.history, self.out_dim, self.vocab_size, self.slots = history, d_model, vocab_size, slots
        rows = history * slots * vocab_size
        self.first = nn.EmbeddingBag(rows, d_model, mode="sum")
        bound = rows ** -0.5  # nn.Linear's default init for their one-hot input of `rows` features
        nn.init.uniform_(self.first.weight, -bound, bound)
        self.bias = nn.Parameter(torch.empty(d_model).uniform_(-bound, bound))
        self.layers = nn.Sequential(*(nn.Sequential(nn.Linear(d_model, d_model), nn.Dropout(dropout)) for _ in range(num_layers)))
        self.register_buffer("offsets", torch.arange(history * slots).view(history, slots) * vocab_size, persistent=False)

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        if tokens.shape[-2:] != (self.history, self.slots):
            raise ValueError(
                f"AuthorsLinear: expected step tokens (B, {self.history}, {self.slots}), got {tuple(tokens.shape)}"
            )
        index = (tokens + self.offsets).flatten(-2)
        return self.layers(self.first(index) + self.bias)


def additive_mask(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """A boolean attention mask (True = may attend) as 0 / -inf to add to the scores. Softmax gives the same
    numbers as after ``masked_fill(~mask, -inf)``, and the backward is cheaper: an addition passes the gradient on
    as it is, where ``masked_fill`` copies it to zero the masked positions, whose gradient softmax has already made
    0 (its output there is 0). In the Online Transformer's fine-tuning (the unfused attention, under vmap)
    ``masked_fill`` and its copies were ~5% of the samples."""
    return torch.where(mask, torch.zeros((), dtype=dtype, device=mask.device), float("-inf"))


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention under a boolean mask (B, 1, K, K), True = may attend.

    ``fused`` (default) uses PyTorch's fused ``scaled_dot_product_attention``; ``fused = False`` spells the same
    softmax(q k^T / sqrt(d)) v out in matmuls, which ``torch.func.vmap`` batches (the fused CPU kernel has no
    batching rule, so under vmap it would loop over the batch). Both apply attention dropout in train mode (the
    unfused one runs in train mode only under the authors' fine-tuning loss, issue 16 fact 13). The unfused form
    also takes the mask as an additive float mask, 0 where it may attend and -inf elsewhere
    (:func:`additive_mask`): the same softmax, and a cheaper backward (see there).
    """

    fused = True

    def __init__(self, d_model: int, num_heads: int, dropout: float):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.proj = nn.Linear(d_model, d_model)
        self.attn_dropout = dropout
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """(B, K, d) -> (B, K, d), or (B, 1, d) for the last query alone (``last_only``: keys and values of every
        position, one query row: what the read-out at the last position needs)."""
        b, k, d = x.shape
        if not self.fused:
            return self.resid_dropout(self.proj(self._unfused(x, mask, last_only)))
        q, kk, v = self.qkv(x).view(b, k, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        if last_only:
            q, mask, k = q[:, :, -1:], mask[:, :, -1:], 1
        y = F.scaled_dot_product_attention(q, kk, v, attn_mask=mask, dropout_p=self.attn_dropout if self.training else 0.0)
        return self.resid_dropout(self.proj(y.transpose(1, 2).reshape(b, k, d)))

    def _unfused(self, x: torch.Tensor, mask: torch.Tensor, last_only: bool) -> torch.Tensor:
        """softmax(q k^T / sqrt(d_head)) v in matmuls, heads merged: (B, k or 1, d). With ``last_only`` the
        query is projected for the last position alone (keys and values for all), and the scale is applied to
        q, the smaller tensor (the same numbers where it is a power of two, as at d_head 16)."""
        b, k, d = x.shape
        heads, width = self.num_heads, d // self.num_heads
        if last_only:
            q = F.linear(x[:, -1:], self.qkv.weight[:d], self.qkv.bias[:d]).view(b, 1, heads, width).transpose(1, 2)
            kk, v = F.linear(x, self.qkv.weight[d:], self.qkv.bias[d:]).view(b, k, 2, heads, width).permute(2, 0, 3, 1, 4)
            mask, k = mask[:, :, -1:], 1
        else:
            q, kk, v = self.qkv(x).view(b, k, 3, heads, width).permute(2, 0, 3, 1, 4)
        scores = (q * width ** -0.5) @ kk.transpose(-2, -1)
        weights = (scores + mask if mask.is_floating_point() else scores.masked_fill(~mask, float("-inf"))).softmax(-1)
        if self.training and self.attn_dropout:
            weights = F.dropout(weights, self.attn_dropout)
        y = weights @ v
        return y.transpose(1, 2).reshape(b, k, d)


class Block(nn.Module):
    """Pre-LN transformer block: x + attn(LN(x)), then x + mlp(LN(x))."""

    def __init__(self, d_model: int, num_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        hidden = max(1, int(round(mlp_ratio * d_model)))
        self.ln1 = nn.LayerNorm(d_model)
        self.attn = CausalSelfAttention(d_model, num_heads, dropout)
        self.ln2 = nn.LayerNorm(d_model)
        self.mlp = nn.Sequential(
            nn.Linear(d_model, hidden), nn.GELU(), nn.Linear(hidden, d_model), nn.Dropout(dropout)
        )

    def forward(self, x: torch.Tensor, mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """``last_only``: the block's output at the last position alone (B, 1, d), the same numbers as
        ``forward(x, mask)[:, -1:]`` without the work for the other positions."""
        if last_only:
            x = x[:, -1:] + self.attn(self.ln1(x), mask, last_only=True)
        else:
            x = x + self.attn(self.ln1(x), mask)
        return x + self.mlp(self.ln2(x))


@BACKBONES.register("transformer")
class CausalTransformer(nn.Module):
    """Decision-Transformer-style decoder-only causal Transformer over the K window steps (plain torch).

    Attention mask: query i may attend key j iff j <= i and step j is valid; every position may also attend
    itself, so a padded query never sees an all-masked row (no NaN), while no valid query ever sees padding.
    """

    is_linear = False
    #: It also reads a window of L < K steps, as the last L positions of a K window whose first K - L steps are
    #: padding (what a person's first decisions have): no valid query attends padding and the read-out is the
    #: last position, so the features are those of the padded window, without the work for the padding.
    short_windows = True
    #: Recompute each block's activations in the backward pass instead of storing them
    #: (:func:`torch.utils.checkpoint.checkpoint`, RNG state preserved: the same numbers, ~1/3 more block
    #: FLOPs, and only the blocks' inputs kept: at the authors' size 10 x 32 MB instead of ~6 GB). Set by
    #: training (``train.activation_checkpointing``); it does not change the model, only how it is trained.
    checkpoint = False

    def __init__(
        self,
        in_dim: int,
        history: int,
        d_model: int,
        num_layers: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        **_,
    ):
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model: expected a multiple of num_heads ({num_heads}), got {d_model}")
        self.in_dim, self.history, self.out_dim = in_dim, history, d_model
        self.embed = nn.Linear(in_dim, d_model)
        self.position = nn.Parameter(torch.zeros(1, history, d_model))
        nn.init.normal_(self.position, std=0.02)
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList(Block(d_model, num_heads, mlp_ratio, dropout) for _ in range(num_layers))
        self.ln_f = nn.LayerNorm(d_model)
        self.register_buffer("causal", torch.ones(history, history, dtype=torch.bool).tril(), persistent=False)

    def attention_mask(self, valid: torch.Tensor) -> torch.Tensor:
        k = valid.shape[-1]
        eye = torch.eye(k, dtype=torch.bool, device=valid.device)
        return (self.causal[-k:, -k:] & (valid.unsqueeze(-2) | eye)).unsqueeze(1)  # (B, 1, k, k)

    def block_mask(self, valid: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """The blocks' mask, made once for all of them: :meth:`attention_mask`, additive (:func:`additive_mask`)
        where the attention runs unfused."""
        mask = self.attention_mask(valid)
        return mask if not self.blocks or self.blocks[0].attn.fused else additive_mask(mask, dtype)

    def _check(self, x: torch.Tensor) -> None:
        if not (1 <= x.shape[-2] <= self.history and x.shape[-1] == self.in_dim):
            raise ValueError(
                f"CausalTransformer: expected step features (B, {self.history}, {self.in_dim}), "
                f"got {tuple(x.shape)} (history length must equal the model's `history`)"
            )

    def forward_sequence(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Features at every position (B, K, d_model); position i depends on valid steps <= i only."""
        self._check(x)
        h = self.drop(self.embed(x) + self.position[:, -x.shape[-2]:])
        mask = self.block_mask(valid, h.dtype)
        for block in self.blocks:
            h = self._run(block, h, mask)
        return self.ln_f(h)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Features at the last position (B, d_model): the last block computes that query only."""
        self._check(x)
        return self.forward_embedded(self.embed_steps(x), valid)

    def embed_steps(self, x: torch.Tensor) -> torch.Tensor:
        """The input projection, step by step (..., in_dim) -> (..., d_model): it sees no position, so windows
        that share steps can share it (:meth:`~blrhac_rl.modules.model.PreferenceNet.forward_shared`)."""
        return self.embed(x)

    def forward_embedded(self, h: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` from the projected steps (B, k, d_model), ``embed_steps``' output."""
        if not (1 <= h.shape[-2] <= self.history and h.shape[-1] == self.out_dim):
            raise ValueError(f"CausalTransformer: expected projected steps (B, <= {self.history}, {self.out_dim}), got {tuple(h.shape)}")
        mask = self.block_mask(valid, h.dtype)
        h = self.drop(h + self.position[:, -h.shape[-2]:])
        for block in self.blocks[:-1]:
            h = self._run(block, h, mask)
        if len(self.blocks):
            h = self._run(self.blocks[-1], h, mask, True)
        return self.ln_f(h[:, -1])

    def _run(self, block: Block, h: torch.Tensor, mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        if self.checkpoint and torch.is_grad_enabled():
            return checkpoint(block, h, mask, last_only, use_reentrant=False)
        return block(h, mask, last_only)


def set_activation_checkpointing(module: nn.Module, enabled: bool) -> int:
    """Turn activation checkpointing on or off in every backbone of ``module`` that supports it; returns how
    many did (0: the model has none, e.g. a flat backbone, whose activations are small anyway)."""
    count = 0
    for sub in module.modules():
        if isinstance(sub, CausalTransformer):
            sub.checkpoint = bool(enabled)
            count += 1
    return count


def table1_backbones() -> list[str]:
    """The backbones Table 1 trains by default (registry order): those not marked ``in_table1 = False``."""
    return [name for name in BACKBONES.names() if getattr(BACKBONES[name], "in_table1", True)]


def make_backbone(
    name: str,
    in_dim: int,
    history: int,
    d_model: int,
    num_layers: int = 1,
    num_heads: int = 1,
    mlp_ratio: float = 4.0,
    dropout: float = 0.0,
    vocab_size: int = 0,
    slots: int = 0,
) -> nn.Module:
    """The backbone registered as ``name`` (see :data:`BACKBONES`); unused arguments are ignored (``vocab_size``
    and ``slots``, the tokens per step, are read by the backbones that read tokens)."""
    return BACKBONES.build(
        name,
        in_dim=in_dim,
        history=history,
        d_model=d_model,
        num_layers=num_layers,
        num_heads=num_heads,
        mlp_ratio=mlp_ratio,
        dropout=dropout,
        vocab_size=vocab_size,
        slots=slots,
    )
