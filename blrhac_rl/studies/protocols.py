"""Evaluation protocols: ours, the authors' (read in facebookresearch/blr-hac), and each of their options alone.

Issue 16 asks where our numbers differ from the paper's because the authors measured differently. Each
:class:`ProtocolOptions` field is one difference found in their code, switchable on its own:

* ``history_padding`` (model field ``history_padding``): ours ``left_pad``; theirs ``first_step``: ψ's windows
  stay in the episode and the positions before its start are copies of its first step, correction included, so
  at an episode's first decision the window holds that decision's label (``trainers.py`` ``get_batch``,
  ``evaluators.py`` ``ind = max(i - (pid + 1), 0)``). It changes the training windows, so it is a model of its
  own, trained into ``models/<backbone>-<head>-first_step``.
* ``bc_scoring``: heads without a theta prior are scored by an argmax over every location, occupied ones
  included (``eval_prefs`` takes the argmax of ``action_r_preds`` with no vacancy mask); ours masks. A scoring
  option: the same models, scored again.

``protocol=both`` runs :data:`BOTH`: ours, the authors' (every option), and each option alone, so every
difference between the two is attributed to an option (``zero_shot.csv``'s ``protocol`` column).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .. import checks
from ..data.dataset import PADDINGS
from ..registry import Registry

BC_SCORINGS = ("masked", "unmasked")


@dataclass(frozen=True)
class ProtocolOptions:
    """How the models are trained and scored (see the module doc); the defaults are ours."""

    history_padding: str = "left_pad"  #: left_pad (ours) or first_step (the authors'): the models' windows
    bc_scoring: str = "masked"  #: masked (ours) or unmasked (the authors'): no_prior heads' argmax in Table 1

    def __post_init__(self):
        checks.choice(self.history_padding, "protocol.history_padding", PADDINGS)
        checks.choice(self.bc_scoring, "protocol.bc_scoring", BC_SCORINGS)

    @property
    def masked(self) -> bool:
        return self.bc_scoring == "masked"


#: Protocols by name: ``ours``, ``authors`` (every option), then one per option alone (``authors_<field>``).
PROTOCOLS: Registry[ProtocolOptions] = Registry("protocol")
PROTOCOLS.register("ours", ProtocolOptions())
AUTHORS = ProtocolOptions(history_padding="first_step", bc_scoring="unmasked")
PROTOCOLS.register("authors", AUTHORS)
for _field in dataclasses.fields(ProtocolOptions):
    PROTOCOLS.register(
        f"authors_{_field.name}", ProtocolOptions(**{_field.name: getattr(AUTHORS, _field.name)})
    )
#: ``protocol=both``: ours, the authors', and each of their options alone.
BOTH = "both"


def expand_protocol(name: str) -> list[str]:
    """The protocols a ``protocol=`` value runs, ours first (``both``: every registered one)."""
    if name == BOTH:
        return PROTOCOLS.names()
    PROTOCOLS.check(name, "protocol")
    return [name]
