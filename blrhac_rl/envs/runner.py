"""The one episode runner: act -> step -> learn, used by data generation, the adaptation protocol, compute
accounting and the benchmarks.

It lives with the envs (below data and agents) so that every layer above can use it: the policy is any callable
that writes an ``action`` into the observation tensordict (an agent's ``act``, the expert), and ``learn`` is any
callable that reads the stepped tensordict (an agent's ``learn``).
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase

from .. import keys

StepHook = Callable[[int, TensorDictBase], object]

#: keys of the env's hidden state that a reset tensordict may carry in; agents never see them
HIDDEN = (keys.THETA, keys.PREFERENCE_ID)


def run_episode(
    env,
    act: Callable[[TensorDictBase], TensorDictBase],
    reset: TensorDictBase | None = None,
    learn: StepHook | None = None,
    on_step: StepHook | None = None,
) -> torch.Tensor:
    """One episode in every batch element of ``env``: returns the number of uncorrected placements (B,) as float64.

    ``reset`` is passed to ``env.reset`` (e.g. the people's theta). After each ``env.step``, ``learn(td)`` and
    then ``on_step(t, td)`` see the stepped tensordict (the observation acted on, with ``("next", ...)``).
    The hidden preference never reaches ``act`` or ``learn``: TorchRL's reset hands the input tensordict back,
    ``theta`` included, so it is dropped here.
    """
    td = env.reset(reset).exclude(*HIDDEN)
    correct = torch.zeros(env.batch_size[0], dtype=torch.float64)
    for t in range(env.preset.horizon):
        td = env.step(act(td))
        if learn is not None:
            learn(td)
        if on_step is not None:
            on_step(t, td)
        correct += td.get(("next", keys.REWARD)).squeeze(-1).double().cpu()
        td = td.get("next")
    return correct
