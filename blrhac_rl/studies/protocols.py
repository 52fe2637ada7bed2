"""Evaluation protocols: ours, the authors' (read in facebookresearch/blr-hac), and each of their options alone.

Issue 16 asks where our numbers differ from the paper's because the authors measured differently. Each
:class:`ProtocolOptions` field is one difference found in their code, switchable on its own; both change what
the models are trained on, so a model with an option is a model of its own (``models/<backbone>-<head>-<variant>``,
``ModelConfig.variant``):

* ``history_padding`` (model field ``history_padding``): ours ``left_pad``; theirs ``first_step``: ψ's windows
  stay in the episode and the positions before its start are copies of its first step, correction included, so
  at an episode's first decision the window holds that decision's label (``trainers.py`` ``get_batch``,
  ``evaluators.py`` ``ind = max(i - (pid + 1), 0)``).
* ``bc_mask`` (model field ``mask_occupied`` of the ``no_prior`` head): ours ``masked``; theirs ``unmasked``: the
  head without a theta prior is trained by a cross-entropy over every token and scored by the argmax over every
  token, with no vacancy mask (``trainers.py``'s BC loss over ``action_r_preds``, ``eval_prefs``'s argmax); ours
  masks occupied locations in both. (Their logits also span the non-location tokens; ours span the L locations.)
  Theta heads are masked under every protocol, as theirs are at evaluation.

``protocol=both`` runs every registered protocol: ours, the authors' (every option), and each option alone, so
every difference between the two is attributed to an option (``zero_shot.csv``'s ``protocol`` column).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .. import checks
from ..data.dataset import PADDINGS
from ..modules.model import ModelConfig
from ..registry import Registry

BC_MASKS = ("masked", "unmasked")


@dataclass(frozen=True)
class ProtocolOptions:
    """How the models are trained and scored (see the module doc); the defaults are ours."""

    history_padding: str = "left_pad"  #: left_pad (ours) or first_step (the authors'): the models' windows
    bc_mask: str = "masked"  #: masked (ours) or unmasked (the authors'): the no_prior head's softmax and argmax

    def __post_init__(self):
        checks.choice(self.history_padding, "protocol.history_padding", PADDINGS)
        checks.choice(self.bc_mask, "protocol.bc_mask", BC_MASKS)

    def model(self, model: ModelConfig) -> ModelConfig:
        """``model`` trained and scored under these options."""
        masked = self.bc_mask == "masked" or model.head != "no_prior"
        return dataclasses.replace(model, history_padding=self.history_padding, mask_occupied=masked)


#: Protocols by name: ``ours``, ``authors`` (every option), then one per option alone (``authors_<field>``).
PROTOCOLS: Registry[ProtocolOptions] = Registry("protocol")
PROTOCOLS.register("ours", ProtocolOptions())
AUTHORS = ProtocolOptions(history_padding="first_step", bc_mask="unmasked")
PROTOCOLS.register("authors", AUTHORS)
for _field in dataclasses.fields(ProtocolOptions):
    PROTOCOLS.register(f"authors_{_field.name}", ProtocolOptions(**{_field.name: getattr(AUTHORS, _field.name)}))
#: ``protocol=both``: ours, the authors', and each of their options alone.
BOTH = "both"


def expand_protocol(name: str) -> list[str]:
    """The protocols a ``protocol=`` value runs, ours first (``both``: every registered one)."""
    if name == BOTH:
        return PROTOCOLS.names()
    PROTOCOLS.check(name, "protocol")
    return [name]
