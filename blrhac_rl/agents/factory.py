"""Build a test-time adaptation agent by name, loading (and checking) the pretrained models it needs.

==========================  ====================================  ===========================
name                        agent                                 checkpoint needed
==========================  ====================================  ===========================
``linear``                  :class:`LinearAgent`                  none (``init="zeros"``) or
                                                                  shallow_linear/prior
                                                                  (``init="population"``)
``blrhac``                  :class:`BLRHACAgent`                  transformer/prior
``online_transformer``      :class:`OnlineTransformerAgent`       transformer/prior
==========================  ====================================  ===========================

``checkpoints`` maps a model key to a ``best.pt`` written by :func:`~blrhac_rl.pretraining.pretrain`. The key
is ``"<backbone>-<head>"`` (``"transformer-prior"``, ``"shallow_linear-prior"``: the model directory names of
the recipes) or the agent's name (``"blrhac"``, ``"online_transformer"``, ``"linear"``), which wins when both
are given. A checkpoint of another backbone, head or preset is refused with a
:class:`~blrhac_rl.checkpoint.CheckpointError` naming the file, the expected and the found value.

Population initialisation of the linear learner (``init="population"``): theta_hat starts at what the
pretrained shallow_linear/prior model emits with an *empty history*, i.e. for the window of the very first
decision of an episode: no earlier step, an empty rack. A prior head's theta_hat still depends on that current
step (the object a_h being placed and the remaining counts), so :func:`population_theta` takes row o of
theta_hat from the window whose current object is o (row o is the only row the policy reads when a_h = o), with
``remaining`` = one of every type: phi_s normalises the remaining counts, so this is the embedding of the
expected composition of an episode whose instances are drawn uniformly over the types.
"""

from __future__ import annotations

import math
from numbers import Real
from pathlib import Path
from typing import Any, Mapping

import torch
from tensordict import TensorDict

from .. import keys
from ..checkpoint import CheckpointError, load_model
from ..data.live import LiveHistory
from ..presets import Preset, load_preset
from .blrhac import BLRHACAgent
from .linear import LinearAgent
from .online_transformer import OnlineTransformerAgent

#: agent name -> (backbone, head) of the checkpoint it loads (linear: only with init="population")
MODELS: dict[str, tuple[str, str]] = {
    "linear": ("shallow_linear", "prior"),
    "blrhac": ("transformer", "prior"),
    "online_transformer": ("transformer", "prior"),
}
AGENTS = tuple(MODELS)
#: learning rate used when ``lr`` is None (paper: 1 for the linear rules, swept 1e-2..1e-5 for the transformer)
DEFAULT_LR = {"linear": 1.0, "blrhac": 1.0, "online_transformer": 1e-3}
LINEAR_INITS = ("zeros", "population")


def check_positive_lr(lr, agent: str) -> float:
    """A user-facing learning rate: a finite real > 0 (the agent classes also accept 0, a frozen learner)."""
    if isinstance(lr, bool) or not isinstance(lr, Real) or not math.isfinite(lr) or lr <= 0:
        raise ValueError(f"lr: expected a finite learning rate > 0 for the {agent} agent, got {lr!r}")
    return float(lr)


def checkpoint_path(name: str, checkpoints: Mapping[str, Any] | None) -> Path:
    """The checkpoint the agent ``name`` needs, looked up by agent name, then by ``"<backbone>-<head>"``."""
    backbone, head = MODELS[name]
    model_key = f"{backbone}-{head}"
    for key in (name, model_key):
        if checkpoints and checkpoints.get(key) is not None:
            return Path(checkpoints[key])
    given = sorted(checkpoints) if checkpoints else []
    raise ValueError(
        f"checkpoints: the {name} agent needs a {backbone}/{head} checkpoint; pass checkpoints="
        f"{{{model_key!r}: path/to/best.pt}} (got keys {given})"
    )


def load_agent_model(path: str | Path, preset: Preset, backbone: str, head: str, agent: str, device="cpu"):
    """The model stored at ``path``, refusing one that is not ``backbone``/``head`` for ``preset``."""
    path = Path(path)
    try:
        return load_model(path, preset, device=device, backbone=backbone, head=head)
    except CheckpointError as err:
        raise CheckpointError(
            f"{agent} agent: expected a {backbone}/{head} checkpoint for preset {preset.name!r}: {err}"
        ) from None


@torch.no_grad()
def population_theta(model) -> torch.Tensor:
    """theta_hat (O, L) a ``prior``-head model emits with empty history (see the module doc)."""
    if not getattr(model, "produces_theta", False):
        raise ValueError("population_theta: expected a model with head='prior' (it must emit theta_hat)")
    o, l = model.num_objects, model.num_locations
    device = next(model.parameters()).device
    history = LiveHistory(o, model.config.history, o, l, device=device)
    obs = TensorDict(
        {
            keys.OBJECT: torch.arange(o, device=device),
            keys.RACK: torch.zeros((o, l), dtype=torch.long, device=device),
            keys.REMAINING: torch.ones((o, o), dtype=torch.long, device=device),
            keys.STEP_INDEX: torch.zeros(o, dtype=torch.long, device=device),
        },
        batch_size=[o],
        device=device,
    )
    was_training = model.training
    model.eval()
    theta = model(history.window(obs)).get(keys.THETA_HAT)  # (O, O, L): window of current object o
    model.train(was_training)
    rows = torch.arange(o, device=device)
    return theta[rows, rows].clone()


def make_agent(
    name: str,
    preset: str | Path | Preset,
    batch_size: int,
    *,
    checkpoints: Mapping[str, str | Path] | None = None,
    update: str = "perceptron",
    lr: float | None = None,
    schedule: str = "every_step",
    init: str | torch.Tensor = "zeros",
    sgd_steps: int = 5,
    batch_windows: int = 0,
    seed: int = 0,
    device: str | torch.device = "cpu",
):
    """The agent ``name`` (one of :data:`AGENTS`) for ``batch_size`` people of ``preset``.

    Args:
        checkpoints: model key -> checkpoint path (see the module doc); only the model the agent needs is read.
        update: the online rule of ``linear`` and ``blrhac`` (``"perceptron"`` or ``"logistic"``).
        lr: learning rate > 0; None = :data:`DEFAULT_LR` of the agent (1 for linear/blrhac, 1e-3 for
            online_transformer).
        schedule: ``blrhac`` only: ``"every_step"`` or ``"once"``.
        init: ``linear`` only: ``"zeros"`` (from scratch), ``"population"`` (theta_hat of the pretrained
            shallow_linear/prior model with empty history) or an explicit (O, L) / (B, O, L) tensor.
        sgd_steps: ``online_transformer`` only: SGD steps between episodes.
        batch_windows: ``online_transformer`` only: decisions per SGD step (0 = everything collected).
        seed, device: as the agent classes.

    Arguments an agent does not use are ignored.
    """
    if not isinstance(name, str) or name not in MODELS:
        raise ValueError(f"agent: unknown agent {name!r}; expected one of {list(AGENTS)}")
    preset = load_preset(preset)
    lr = check_positive_lr(DEFAULT_LR[name] if lr is None else lr, name)
    backbone, head = MODELS[name]
    if name == "linear":
        if isinstance(init, str):
            if init not in LINEAR_INITS:
                raise ValueError(f"init: expected one of {list(LINEAR_INITS)} or a tensor, got {init!r}")
            if init == "population":
                path = checkpoint_path(name, checkpoints)
                init = population_theta(load_agent_model(path, preset, backbone, head, name, device))
        return LinearAgent(preset, batch_size, update=update, lr=lr, init=init, seed=seed, device=device)
    model = load_agent_model(checkpoint_path(name, checkpoints), preset, backbone, head, name, device)
    if name == "blrhac":
        return BLRHACAgent(model, batch_size, update=update, lr=lr, schedule=schedule, seed=seed, device=device)
    return OnlineTransformerAgent(
        model, batch_size, lr=lr, sgd_steps=sgd_steps, batch_windows=batch_windows, seed=seed, device=device
    )
