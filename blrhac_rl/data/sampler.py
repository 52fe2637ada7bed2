"""Pretraining batches through a TorchRL replay buffer over the memory-mapped dataset.

:func:`make_replay_buffer` pairs a :class:`WindowStorage` (the split's flat transitions on disk, whose items are
history windows) with a :class:`WindowSampler` (uniform flat indices, counter-based randomness). The batch of
step ``t`` depends only on ``(seed, t)``::

    torch.randint(len(split), (batch_size,), generator=torch.Generator().manual_seed(derive_seed(seed, "batch", t)))

so a run resumed at step ``t`` (``rb.sampler.set_step(t)``, or ``load_state_dict`` of a saved
``rb.sampler.state_dict()`` or ``rb.state_dict()``) draws exactly the batches the uninterrupted run would have.
Under data parallelism (``world_size`` N ranks) every rank draws that same global batch of N x its share and
keeps rank r's contiguous slice, so the ranks' shares are disjoint parts of the single-process batch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.samplers import Sampler

from .. import checks, keys
from ..seeding import derive_seed
from .dataset import PADDINGS, WINDOW_FIELDS, SplitData, episode_rest, gather_windows, window_block

_METADATA = "window_metadata.json"


class WindowSampler(Sampler):
    """Uniform flat transition indices (where windows end), drawn from a generator seeded by (seed, step).

    The sampler keeps the step counter and advances it by one per batch; its whole state is ``{seed, step}``.
    The replay buffer's own generator (``set_rng``) is ignored: a shared stream would make the batch of step t
    depend on every draw before it, and resuming would need to replay them. With ``world_size`` N, a call for
    ``batch_size`` b draws the global batch of N x b and returns rank ``rank``'s slice ``[rank b, (rank + 1) b)``.
    """

    def __init__(self, seed: int, step: int = 0, rank: int = 0, world_size: int = 1):
        self.seed = checks.integer(seed, "seed", low=0)
        self.step = checks.integer(step, "step", low=0)
        self.world_size = checks.positive_int(world_size, "world_size")
        self.rank = checks.integer(rank, "rank", low=0)
        if self.rank >= self.world_size:
            raise ValueError(f"rank: expected 0 <= rank < world_size ({self.world_size}), got {rank}")

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = len(storage)
        if n == 0:
            raise RuntimeError("WindowSampler: cannot sample from an empty storage")
        generator = torch.Generator().manual_seed(derive_seed(self.seed, "batch", self.step))
        index = torch.randint(n, (batch_size * self.world_size,), generator=generator)
        self.step += 1
        return index[self.rank * batch_size : (self.rank + 1) * batch_size], {}

    def set_step(self, step: int) -> None:
        """Make the next batch the one of step ``step`` (e.g. the step a resumed run restarts at)."""
        self.step = checks.integer(step, "step", low=0)

    def state_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "step": self.step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the step; a state saved under another seed is refused (it would replay another run)."""
        if state_dict.get("seed") != self.seed:
            raise ValueError(
                f"seed: the sampler state was saved with seed {state_dict.get('seed')!r}, this sampler has {self.seed}"
            )
        self.set_step(state_dict.get("step"))

    def _empty(self) -> None:
        """Nothing to forget: the step counts training steps, not stored data."""

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / "sampler_metadata.json").write_text(json.dumps(self.state_dict()))

    def loads(self, path) -> None:
        self.load_state_dict(json.loads((Path(path) / "sampler_metadata.json").read_text()))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(seed={self.seed}, step={self.step})"


class WindowStorage(TensorStorage):
    """A read-only :class:`~torchrl.data.TensorStorage` over a split's flat transitions whose items are windows.

    ``get(index)`` of flat indices (B,) returns ``split.windows(index, history, cross_episode, padding)``
    (:func:`~blrhac_rl.data.dataset.history_windows`). Only the fields a window reads are held, as views of the
    memory-mapped files, so nothing is copied into RAM. The data belong to the dataset on disk: writes are
    refused, and the storage's state (``state_dict``/``dumps``) is its shape and window settings, not a copy of
    the data. ``device``: copy the window fields there once (the GPU path: windows are then gathered on the GPU, with no
    host round trip per batch); None keeps the memory-mapped views. ``future``: each window also carries
    ``future`` [B, N], its decision's and the episode's later decisions' objects and corrections
    (:func:`~blrhac_rl.data.dataset.episode_rest`), for a loss that reads them.
    """

    def __init__(
        self, split: SplitData, history: int, cross_episode: bool = True, device: torch.device | None = None,
        padding: str = "left_pad", future: bool = False,
    ):
        fields = split.flat.select(*WINDOW_FIELDS, keys.OCCUPANCY, strict=False)  # occupancy: first_sequence_rack
        super().__init__(fields if device is None else fields.to(device))
        self.history = checks.integer(history, "history", low=1)
        self.block = window_block(split, cross_episode)
        self.padding = checks.choice(padding, "padding", PADDINGS)
        self.device = torch.device("cpu") if device is None else torch.device(device)
        if not isinstance(future, bool):
            raise ValueError(f"future: expected a bool, got {future!r}")
        self.future, self.horizon = future, split.horizon
        self.places = split.places

    def get(self, index) -> TensorDict:
        index = torch.as_tensor(index).to(self.device, non_blocking=True)
        if index.ndim != 1 or index.is_floating_point():
            raise ValueError(
                f"index: expected a 1-D integer tensor of flat transition indices, "
                f"got {index.dtype} of shape {tuple(index.shape)}"
            )
        windows = gather_windows(self._storage, index, self.history, self.block, self.padding, self.places)
        if self.future:
            windows.set(keys.FUTURE, episode_rest(self._storage, index, self.horizon))
        return windows

    def set(self, *args, **kwargs):
        raise RuntimeError("WindowStorage is read-only: datasets are written by generate_dataset, not a replay buffer")

    def _empty(self) -> None:
        raise RuntimeError("WindowStorage is read-only: it cannot be emptied")

    def _metadata(self) -> dict[str, int | str]:
        """Shape and window settings (``padding`` and ``future`` only when not the default, so older states
        still load)."""
        extra = {} if self.padding == "left_pad" else {"padding": self.padding}
        extra.update({"future": True} if self.future else {})
        return {"len": len(self), "history": self.history, "block": self.block, **extra}

    def state_dict(self) -> dict[str, Any]:
        return self._metadata()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Check that a saved state describes this storage (same split size and window settings)."""
        for name, value in self._metadata().items():
            if state_dict.get(name) != value:
                raise ValueError(
                    f"{name}: the saved storage state has {state_dict.get(name)!r}, this WindowStorage has {value!r}"
                )

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / _METADATA).write_text(json.dumps(self._metadata()))

    def loads(self, path) -> None:
        self.load_state_dict(json.loads((Path(path) / _METADATA).read_text()))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(len={len(self)}, history={self.history}, block={self.block})"


def make_replay_buffer(
    split: SplitData,
    batch_size: int,
    history: int,
    seed: int,
    cross_episode: bool = True,
    rank: int = 0,
    world_size: int = 1,
    device: torch.device | None = None,
    padding: str = "left_pad",
    future: bool = False,
) -> TensorDictReplayBuffer:
    """The pretraining replay buffer of ``split``: its t-th ``sample()`` is the batch of (seed, t).

    Each sample is ``split.windows(index, history, cross_episode, padding)`` for that step's ``index`` (B,) (see the module
    docstring), plus the ``index`` entry that :class:`~torchrl.data.TensorDictReplayBuffer` adds. The sampler
    starts at step 0; resume with ``rb.sampler.set_step(t)``. ``batch_size`` is the global batch: with
    ``world_size`` N each sample is rank ``rank``'s share of batch_size / N. ``device`` and ``future``: see
    :class:`WindowStorage`.
    """
    checks.integer(batch_size, "batch_size", low=1)
    checks.integer(history, "history", low=1)
    checks.integer(seed, "seed", low=0)
    if not isinstance(cross_episode, bool):
        raise ValueError(f"cross_episode: expected a bool, got {cross_episode!r}")
    checks.positive_int(world_size, "world_size")
    if batch_size % world_size:
        raise ValueError(f"batch_size: the global batch {batch_size} must be divisible by world_size {world_size}")
    return TensorDictReplayBuffer(
        storage=WindowStorage(split, history, cross_episode, device, padding, future),
        sampler=WindowSampler(seed, rank=rank, world_size=world_size),
        batch_size=batch_size // world_size,
    )
