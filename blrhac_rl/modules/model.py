"""The pretrained model M = head(psi(phi(history))) as a TensorDict module (paper Fig. 2, Alg. 3).

``make_model(preset, ModelConfig(...))`` builds a :class:`PreferenceModel` that reads a history window (the
format of :func:`blrhac_rl.data.history_windows`) and writes location ``logits`` (B, L), occupied locations at
-inf, and, for the ``prior`` head, ``theta_hat`` (B, O, L), the estimate online adaptation starts from. Racks
have one cell per place of the preset (S cells, :class:`~blrhac_rl.presets.Places`; S = L with capacity 1),
and the model knows which location each cell belongs to (``model.places``).

in_keys (fixed order)::

    ("history", "object"), ("history", "correction"), ("history", "rack"), ("history", "remaining"),
    ("history", "valid"), "object", "action_mask", "rack", "remaining"

out_keys: ``["logits", "theta_hat"]`` (prior) or ``["logits"]`` (no_prior); both names can be changed with
``logits_key`` / ``theta_key``.

The model is a :class:`~tensordict.nn.TensorDictModule` around :class:`PreferenceNet`, a plain ``nn.Module``
on tensors (what ``torch.func``/``vmap`` and ``TensorDict.from_module`` work on). Checkpoints and their
signature live in :mod:`blrhac_rl.checkpoint`; :func:`config_from_dict` rebuilds a validated
:class:`ModelConfig` from a stored dict.
"""

from __future__ import annotations

import copy
import dataclasses
import weakref
from dataclasses import dataclass
from typing import Any, Mapping

import torch
from torch import nn
from tensordict.nn import TensorDictModule

from .. import checks, keys
from ..data.dataset import PADDINGS, RACKS
from ..presets import Places, Preset, load_preset
from .backbones import BACKBONES, make_backbone
from .heads import HEADS, make_head
from .tokens import StepEmbedding, Vocabulary

@dataclass
class ModelConfig:
    """Architecture of phi, psi and the head; defaults are a small model for quick CPU runs."""

    backbone: str = "transformer"  #: psi: one of BACKBONES (shallow_linear, deep_linear, mlp, transformer; authors_linear: their linear net on one-hot tokens)
    head: str = "prior"  #: pi: "prior" (theta_hat + bilinear policy, BLR-HAC) or "no_prior" (MLP to logits)
    history: int = 50  #: K, steps in the input window, the current one included (paper: 50)
    d_model: int = 32  #: width H of psi (transformer residual stream, hidden layers of the flat backbones); small for CPU quick runs
    num_layers: int = 2  #: transformer blocks / linear or hidden layers of deep_linear and mlp (shallow: 1)
    num_heads: int = 2  #: attention heads (transformer only; d_model must be a multiple)
    mlp_ratio: float = 4.0  #: transformer MLP width as a multiple of d_model
    dropout: float = 0.0  #: embedding/attention/residual dropout (transformer), hidden dropout (mlp); authors 0.1, 0 by default because CPU dropout masks cost more than the small model
    head_dropout: float = 0.25  #: dropout on psi's features before the head (paper: 0.25)
    token_dim: int | None = None  #: width of each phi part (step feature = 3 * token_dim); None = d_model
    history_padding: str = "left_pad"  #: left_pad (ours: PAD steps; training windows reach into earlier episodes) or first_step (the authors': windows stay in the episode, padded with its first step, whose label they hold at its first decision)
    rack: str = "episode"  #: the rack psi is shown: episode (ours: what this episode placed where) or first_sequence (the authors' generator: this episode's objects where the split's first episode placed its own, step by step; data.dataset.first_sequence_rack)
    mask_occupied: bool = True  #: no_prior head: occupied locations at -inf in training and scoring (ours); false: the authors' head, whose softmax and argmax span every location
    head_outputs: int = 0  #: no_prior head, unmasked: logits out (0 = the L locations, ours); N > L: the L locations then N - L outputs that are never a label, as the authors' head spans their 208 tokens (a decision there is wrong)

    def __post_init__(self):
        self.validate()

    @property
    def variant(self) -> str:
        """The fidelity fields that differ from ours, joined (``first_step``, ``first_sequence_rack``, ``unmasked``,
        ``<N>outputs``; "" for ours): the suffix of the model's folder in a study."""
        parts = [self.history_padding] if self.history_padding != "left_pad" else []
        parts += [] if self.rack == "episode" else [f"{self.rack}_rack"]
        parts += [] if self.mask_occupied else ["unmasked"]
        return "-".join(parts + ([f"{self.head_outputs}outputs"] if self.head_outputs else []))

    @property
    def cross_episode(self) -> bool:
        """Whether the model's training windows reach back into the person's earlier episodes (ours) or stop at
        the episode's start (the authors' ``get_batch``)."""
        return self.history_padding == "left_pad"

    @property
    def resolved_token_dim(self) -> int:
        return self.d_model if self.token_dim is None else self.token_dim

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> "ModelConfig":
        """Raise ``ValueError`` naming the first bad field; returns ``self``."""
        BACKBONES.check(self.backbone, "backbone")
        HEADS.check(self.head, "head")
        for name in ("history", "d_model", "num_layers", "num_heads"):
            checks.positive_int(getattr(self, name), name)
        if self.token_dim is not None:
            checks.positive_int(self.token_dim, "token_dim")
        checks.number(self.mlp_ratio, "mlp_ratio", low=0, strict=True)
        checks.choice(self.history_padding, "history_padding", PADDINGS)
        checks.choice(self.rack, "rack", RACKS)
        if not isinstance(self.mask_occupied, bool):
            raise ValueError(f"mask_occupied: expected true or false, got {self.mask_occupied!r}")
        if not self.mask_occupied and HEADS[self.head].produces_theta:
            raise ValueError(
                f"mask_occupied: false applies to the no-prior heads only; the {self.head} head's bilinear policy "
                "always masks occupied locations"
            )
        checks.integer(self.head_outputs, "head_outputs", low=0)
        if self.head_outputs and self.mask_occupied:
            raise ValueError(
                "head_outputs: outputs beyond the locations belong to the unmasked no-prior head (the authors'); "
                "set mask_occupied=false or head_outputs=0"
            )
        for name in ("dropout", "head_dropout"):
            checks.number(getattr(self, name), name, low=0.0, high=1.0)
        if self.backbone == "transformer" and self.d_model % self.num_heads:
            raise ValueError(
                f"d_model: expected a multiple of num_heads ({self.num_heads}) for the transformer, got {self.d_model}"
            )
        return self


#: Model fields added after checkpoints were first signed, with the value every earlier model had: a signature
#: (and a study's config.json) leaves them out at that value, so earlier checkpoints and out_dirs still match.
LATER_FIELDS = {"history_padding": "left_pad", "rack": "episode", "mask_occupied": True, "head_outputs": 0}

#: The paper's (authors') configuration: causal transformer, theta prior, 10 layers of width 256, 2 heads.
AUTHORS = ModelConfig(
    backbone="transformer",
    head="prior",
    d_model=256,
    num_layers=10,
    num_heads=2,
    mlp_ratio=4,
    dropout=0.1,
    head_dropout=0.25,
    history=50,
)


#: The authors' Linear / ShallowLinear: their PreferenceMLP without an activation, width 256, 10 hidden layers with
#: dropout 0.25 after each (so no dropout again before the head); ``model.head=no_prior_linear`` for their BC head.
AUTHORS_LINEAR = dataclasses.replace(AUTHORS, backbone="authors_linear", dropout=0.25, head_dropout=0.0)


def config_from_dict(data: Mapping[str, Any] | ModelConfig) -> ModelConfig:
    """A validated :class:`ModelConfig` from a mapping (hydra/omegaconf node, checkpoint); unknown fields raise."""
    if isinstance(data, ModelConfig):
        return data.validate()
    if hasattr(data, "items") and not isinstance(data, Mapping):  # omegaconf DictConfig
        data = dict(data.items())
    if not isinstance(data, Mapping):
        raise ValueError(f"model config: expected a mapping of ModelConfig fields, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"model config: unknown field(s) {sorted(unknown)}; expected some of {sorted(known)}")
    return ModelConfig(**dict(data))


def _dims(spec) -> tuple[int, int, Places | None]:
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        o, l = spec
        checks.positive_int(o, "num_objects")
        checks.positive_int(l, "num_locations")
        return o, l, None
    preset = load_preset(spec)
    return preset.num_objects, preset.num_locations, preset.places


class PreferenceNet(nn.Module):
    """M on plain tensors: phi (:class:`StepEmbedding`) -> psi (a backbone) -> head.

    ``forward`` takes the inputs in :data:`IN_KEYS` order and returns ``(logits, theta_hat)`` for the prior
    head, ``logits`` alone for no_prior. ``places``: the preset's (None: one per location); racks have a cell
    per place.
    """

    def __init__(self, num_objects: int, num_locations: int, config: ModelConfig, places: Places | None = None):
        super().__init__()
        self.config = cfg = config
        self.vocab = Vocabulary(num_objects, num_locations, places)
        self.places = self.vocab.places
        self.num_objects, self.num_locations = num_objects, num_locations
        self.embed = StepEmbedding(self.vocab, cfg.resolved_token_dim)
        self.backbone = make_backbone(
            cfg.backbone,
            in_dim=self.embed.out_dim,
            history=cfg.history,
            d_model=cfg.d_model,
            num_layers=cfg.num_layers,
            num_heads=cfg.num_heads,
            mlp_ratio=cfg.mlp_ratio,
            dropout=cfg.dropout,
            vocab_size=self.vocab.size,
            slots=self.places.size + 2,
        )
        self.head = make_head(
            cfg.head,
            in_dim=self.backbone.out_dim,
            current_dim=2 * self.embed.token_dim,
            num_objects=num_objects,
            num_locations=num_locations,
            dropout=cfg.head_dropout,
            hidden=cfg.d_model,
            mask_occupied=cfg.mask_occupied,
            outputs=cfg.head_outputs,
        )

    def forward(
        self,
        hist_object: torch.Tensor,
        hist_correction: torch.Tensor,
        hist_rack: torch.Tensor,
        hist_remaining: torch.Tensor,
        hist_valid: torch.Tensor,
        obj: torch.Tensor,
        action_mask: torch.Tensor,
        rack: torch.Tensor,
        remaining: torch.Tensor,
    ):
        batch = obj.shape
        k, o, l, s = hist_object.shape[-1] if hist_object.dim() else 0, self.num_objects, self.num_locations, self.places.size
        short = getattr(self.backbone, "short_windows", False) and 1 <= k <= self.config.history
        if hist_object.shape != (*batch, k) or not (k == self.config.history or short):
            raise ValueError(
                f"history: expected a window of K = {self.config.history} steps, shape {(*batch, self.config.history)}, "
                f"got {tuple(hist_object.shape)} (make the windows with history=config.history)"
            )
        dims = (rack.shape[-1], hist_rack.shape[-1], action_mask.shape[-1], remaining.shape[-1], hist_remaining.shape[-1])
        if dims != (s, s, l, o, o):
            cells = "" if self.places.single else f" with S = {s} places (rack cells)"
            raise ValueError(
                f"rack/remaining: expected L = {l} locations{cells} and O = {o} object types, got rack {tuple(rack.shape)}, "
                f"action_mask {tuple(action_mask.shape)}, remaining {tuple(remaining.shape)} "
                "(is this data from another preset?)"
            )
        if action_mask.shape != (*batch, l) or action_mask.dtype != torch.bool:
            raise ValueError(
                f"action_mask: expected a bool tensor of shape {(*batch, l)}, got {action_mask.dtype} "
                f"{tuple(action_mask.shape)}"
            )
        n = obj.numel()
        window = (hist_object.reshape(n, k).long(), hist_correction.reshape(n, k).long(), hist_rack.reshape(n, k, s).long())
        valid = hist_valid.reshape(n, k).bool()
        if getattr(self.backbone, "reads_tokens", False):
            steps = self.vocab.step_tokens(*window, valid)
        else:
            steps = self.embed(*window, hist_remaining.reshape(n, k, o).long(), valid)
        return self._decide(self.backbone(steps, valid), obj, action_mask, rack, remaining)

    def forward_shared(
        self,
        step_object: torch.Tensor,
        step_correction: torch.Tensor,
        step_rack: torch.Tensor,
        step_remaining: torch.Tensor,
        step_valid: torch.Tensor,
        index: torch.Tensor,
        obj: torch.Tensor,
        action_mask: torch.Tensor,
        rack: torch.Tensor,
        remaining: torch.Tensor,
    ):
        """:meth:`forward` on T windows made of one sequence's S steps: window t is the steps ``index[t]``
        (index (T, k) into the steps (S,), (S,), (S, cells), (S, O), (S,); the current decisions (T, ...)).

        phi, and the backbone's step projection where it has one (``embed_steps``), run once per step of the
        sequence instead of once per window position: the Online Transformer fine-tunes on 50 windows of 50
        steps made of 99 steps and 50 current ones (:meth:`~blrhac_rl.agents.per_person.PersonModels.shared_steps`),
        a 17x smaller share of the work. Backbones that read tokens use :meth:`forward`."""
        if getattr(self.backbone, "reads_tokens", False):
            raise ValueError(f"forward_shared: the {self.config.backbone} backbone reads tokens; use forward")
        valid = step_valid.bool()
        table = self.embed(step_object.long(), step_correction.long(), step_rack.long(), step_remaining.long(), valid)
        embed_steps = getattr(self.backbone, "embed_steps", None)
        if embed_steps is None:
            features = self.backbone(table[index], valid[index])
        else:
            features = self.backbone.forward_embedded(embed_steps(table)[index], valid[index])
        return self._decide(features, obj, action_mask, rack, remaining)

    def _decide(self, features, obj, action_mask, rack, remaining):
        """The head on psi's features (n, H) of the decisions ``obj`` (batch shape ...): logits (..., L) and
        theta_hat (..., O, L) for the prior head, logits alone for no_prior (..., head_outputs when set)."""
        batch, n, o, l = obj.shape, obj.numel(), self.num_objects, self.num_locations
        obj_flat = obj.reshape(n).long()
        current = None
        if self.head.reads_current:
            current = self.embed.current(obj_flat, rack.reshape(n, self.places.size).long(), remaining.reshape(n, o).long())
        logits, theta_hat = self.head(features, current, obj_flat, action_mask.reshape(n, l))
        logits = logits.reshape(*batch, logits.shape[-1])  # L, or more for a head with head_outputs
        if theta_hat is None:
            return logits
        return logits, theta_hat.reshape(*batch, o, l)


#: What the model reads, in :meth:`PreferenceNet.forward` order: the history window and the current decision.
IN_KEYS = [
    (keys.HISTORY, keys.OBJECT),
    (keys.HISTORY, keys.CORRECTION),
    (keys.HISTORY, keys.RACK),
    (keys.HISTORY, keys.REMAINING),
    (keys.HISTORY, keys.VALID),
    keys.OBJECT,
    keys.ACTION_MASK,
    keys.RACK,
    keys.REMAINING,
]


class PreferenceModel(TensorDictModule):
    """M as a TensorDictModule: reads :data:`IN_KEYS`, writes ``logits`` (and ``theta_hat`` for the prior head).

    ``model.module`` is the :class:`PreferenceNet`; ``config``, ``num_objects``, ``num_locations``, ``places``,
    ``vocab`` and ``produces_theta`` are read through from it.
    """

    def __init__(
        self,
        num_objects: int,
        num_locations: int,
        config: ModelConfig | None = None,
        logits_key: str = keys.LOGITS,
        theta_key: str = keys.THETA_HAT,
        places: Places | None = None,
    ):
        net = PreferenceNet(
            num_objects, num_locations, config_from_dict(config if config is not None else ModelConfig()), places
        )
        out_keys = [logits_key] + ([theta_key] if net.head.produces_theta else [])
        super().__init__(net, in_keys=list(IN_KEYS), out_keys=out_keys)

    @property
    def config(self) -> ModelConfig:
        return self.module.config

    @property
    def num_objects(self) -> int:
        return self.module.num_objects

    @property
    def num_locations(self) -> int:
        return self.module.num_locations

    @property
    def places(self) -> Places:
        return self.module.places

    @property
    def vocab(self) -> Vocabulary:
        return self.module.vocab

    @property
    def produces_theta(self) -> bool:
        return self.module.head.produces_theta

    def extra_repr(self) -> str:
        c = self.config
        cells = "" if self.places.single else f", capacity={list(self.places.capacity)}"
        return f"O={self.num_objects}, L={self.num_locations}{cells}, backbone={c.backbone}, head={c.head}, K={c.history}"


def make_model(
    spec: Preset | str | tuple[int, int],
    config: ModelConfig | Mapping[str, Any] | None = None,
    logits_key: str = keys.LOGITS,
    theta_key: str = keys.THETA_HAT,
) -> PreferenceModel:
    """The model for a preset (object, name or YAML path: its places too) or an explicit ``(num_objects,
    num_locations)`` pair (one place per location)."""
    o, l, places = _dims(spec)
    cfg = config_from_dict(config if config is not None else ModelConfig())
    return PreferenceModel(o, l, cfg, logits_key, theta_key, places)


_FROZEN: "weakref.WeakSet[torch.nn.Module]" = weakref.WeakSet()


def frozen_copy(model: torch.nn.Module, device) -> torch.nn.Module:
    """A deep copy of ``model`` on ``device``, in eval mode, every parameter with ``requires_grad=False``.

    The caller's model is left as it was (mode and ``requires_grad`` included). A model this function made is
    returned as it is when already on ``device``: it is read-only, so agents built from it (the assistant's
    many one-person agents) share one copy instead of holding one each.
    """
    if model in _FROZEN and next(model.parameters()).device == torch.device(device):
        return model
    frozen = copy.deepcopy(model).to(device).eval()
    frozen.requires_grad_(False)
    _FROZEN.add(frozen)
    return frozen
