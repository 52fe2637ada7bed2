"""The shallow linear learner: theta_hat learned online from corrections only.

With ``init="zeros"`` this is the paper's "linear model that learns from scratch" baseline; given the theta_hat a
pretrained prior model emits with empty history it is the population-initialised linear learner.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch
from tensordict import TensorDictBase

from ..presets import Preset, load_preset
from .base import OnlineAgent

INITS = ("zeros",)


def _shape_of(preset) -> tuple[int, int, int | None]:
    """(O, L, S) from a preset (name, path, mapping or :class:`Preset`), or (O, L, None) from an explicit (O, L)
    pair (one place per location)."""
    if isinstance(preset, (tuple, list, torch.Size)):
        if len(preset) != 2 or not all(isinstance(n, int) and not isinstance(n, bool) for n in preset):
            raise ValueError(f"preset: expected a preset or an (O, L) pair of integers, got {preset!r}")
        return int(preset[0]), int(preset[1]), None
    preset = load_preset(preset)
    return preset.num_objects, preset.num_locations, preset.num_places


class LinearAgent(OnlineAgent):
    """theta_hat (B, O, L), one per person, moved by SGD on an online rule after every correction.

    Args:
        preset: the env's preset (name, path, :class:`~blrhac_rl.presets.Preset`) or an (O, L) pair.
        batch_size: B, the number of people served in parallel.
        update: ``"perceptron"`` (the paper's rule) or ``"logistic"``.
        lr: alpha >= 0; 0 keeps theta_hat at ``init`` forever.
        init: ``"zeros"`` (learn from scratch; the first actions are uniform among vacant locations), or a
            tensor of shape (O, L) shared by every person or (B, O, L) one per person.
        seed: seeds the tie-breaking stream.
        device: where theta_hat lives.
        theta_index: ``"person"`` or ``"step"`` (one theta_hat per step index, each starting at ``init``; see
            :class:`~blrhac_rl.agents.base.OnlineAgent`).

    ``act`` reads ``object`` and ``action_mask``; ``learn`` reads ``theta_hat``, ``object``, ``action_mask``,
    ``action`` and ``("next", "correction")``.
    """

    def __init__(
        self,
        preset: str | Path | Preset | Mapping[str, Any] | tuple[int, int],
        batch_size: int,
        update: str = "perceptron",
        lr: float = 1.0,
        init: str | torch.Tensor = "zeros",
        seed: int = 0,
        device: str | torch.device = "cpu",
        theta_index: str = "person",
    ):
        num_objects, num_locations, num_places = _shape_of(preset)
        super().__init__(num_objects, num_locations, batch_size, update=update, lr=lr, seed=seed, device=device,
                         theta_index=theta_index, num_places=num_places)
        self._init = self._check_init(init)
        self.theta_hat = self._init.clone()

    def _check_init(self, init) -> torch.Tensor:
        b, o, l = self.batch_size, self.num_objects, self.num_locations
        if isinstance(init, str):
            if init not in INITS:
                raise ValueError(f"init: expected one of {list(INITS)} or a tensor, got {init!r}")
            return torch.zeros(self.state_shape(), dtype=torch.float32, device=self.device)
        if not isinstance(init, torch.Tensor):
            raise ValueError(f"init: expected one of {list(INITS)} or a tensor, got {type(init).__name__}")
        if init.shape not in ((o, l), (b, o, l)):
            raise ValueError(f"init: expected shape ({o}, {l}) or ({b}, {o}, {l}), got {tuple(init.shape)}")
        if not init.is_floating_point() or not bool(torch.isfinite(init).all()):
            raise ValueError("init: expected finite floating-point values")
        init = init.detach().to(device=self.device, dtype=torch.float32).expand(b, o, l)
        if self.theta_index == "step":
            init = init.unsqueeze(1).expand(self.state_shape())
        return init.clone()

    def new_person(self, mask: torch.Tensor | None = None) -> None:
        rows = self._rows(mask)
        self.theta_hat = self.theta_hat.clone()
        self.theta_hat[rows] = self._init[rows]

    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self.at(self.theta_hat, self.slot(tensordict))

    def state_dict(self) -> dict[str, object]:
        """theta_hat (B, O, L; B, S, O, L with ``theta_index="step"``) and the decision count."""
        return {**super().state_dict(), "theta_hat": self.theta_hat}

    def load_state_dict(self, state: dict[str, object]) -> None:
        theta_hat = torch.as_tensor(state["theta_hat"], dtype=torch.float32, device=self.device)
        if theta_hat.shape != self.theta_hat.shape or not bool(torch.isfinite(theta_hat).all()):
            raise ValueError(f"theta_hat: expected finite values of shape {tuple(self.theta_hat.shape)}")
        super().load_state_dict(state)
        self.theta_hat = theta_hat.clone()

    def apply_step(self, step: torch.Tensor) -> None:
        self.theta_hat = self.minus_step(self.theta_hat, step)

    def apply_row_step(self, obj: torch.Tensor, row_step: torch.Tensor) -> None:
        self.theta_hat = self.minus_row_step(self.theta_hat, obj, row_step)
