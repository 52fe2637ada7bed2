"""The authors' zero-shot protocol (issue 16), checked against an independent reference evaluator.

The reference is written from the description of their evaluator (``evaluators.py`` as issue 16 and its fact
check state it), not from their code and not from ours: one person, one decision at a time, the K - 1 previous
steps of decision i are the episode's steps ``max(i - lag, 0)`` for lag = K - 1 .. 1 with their corrections
(so at i = 0 every previous step is step 0 itself, its correction the label), the current step's correction
unknown, no step of an earlier episode. A ``prior`` head is scored by the argmax over vacant locations, the
authors' ``no_prior`` head (``mask_occupied=False``) by the argmax over every location. ``pytest -k
reference_evaluator`` runs these tests.
"""

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.evaluation.zero_shot import evaluate_policy
from blrhac_rl.modules.model import ModelConfig, make_model

TINY = DatasetScale.of("tiny", train=(12, 3), others=(6, 2))
K = 8


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = generate_dataset("medium", TINY, 3, tmp_path_factory.mktemp("ref") / "medium", chunk_size=64, progress=False)
    return load_dataset(path)


def reference_decisions(model, split, masked: bool) -> torch.Tensor:
    """(P, N) locations chosen at every step of every person's first episode, one decision at a time."""
    people, horizon = split.num_preferences, split.horizon
    steps = split.transitions[:, 0]  # (P, N): the first episode
    out = torch.empty((people, horizon), dtype=torch.long)
    for person in range(people):
        episode = steps[person]
        for i in range(horizon):
            rows = [max(i - lag, 0) for lag in range(K - 1, 0, -1)] + [i]  # oldest first, the current step last
            correction = [int(episode[keys.CORRECTION][r]) for r in rows[:-1]] + [-1]
            window = TensorDict({
                keys.OBJECT: torch.tensor([int(episode[keys.OBJECT][r]) for r in rows]),
                keys.CORRECTION: torch.tensor(correction),
                keys.RACK: torch.stack([episode[keys.RACK][r].long() for r in rows]),
                keys.REMAINING: torch.stack([episode[keys.REMAINING][r].long() for r in rows]),
                keys.VALID: torch.ones(K, dtype=torch.bool),
            }, batch_size=[K])
            rack = episode[keys.RACK][i].long()
            vacant = rack == 0
            decision = TensorDict({
                keys.HISTORY: window, keys.OBJECT: torch.tensor(int(episode[keys.OBJECT][i])),
                keys.ACTION_MASK: vacant if masked else torch.ones_like(vacant), keys.RACK: rack,
                keys.REMAINING: episode[keys.REMAINING][i].long(),
            }, batch_size=[]).unsqueeze(0)
            logits = model(decision)[keys.LOGITS][0]
            best = logits.max()
            assert int((logits == best).sum()) == 1, "a tie: the reference would have to guess"
            out[person, i] = int(logits.argmax())
    return out


@pytest.mark.parametrize("backbone", ["transformer", "mlp"])
@pytest.mark.parametrize("head", ["prior", "no_prior"])
def test_reference_evaluator_equals_the_fast_one_under_the_authors_protocol(dataset, backbone, head):
    torch.manual_seed(0)
    masked = head == "prior"  # the authors score a theta head over vacant locations, a no-prior head over all
    cfg = ModelConfig(backbone=backbone, head=head, history=K, d_model=16, num_layers=1, num_heads=2,
                      head_dropout=0.0, history_padding="first_step", mask_occupied=masked)
    model = make_model(dataset.preset, cfg).eval()
    split = dataset["test"]
    with torch.no_grad():
        fast = evaluate_policy(lambda b: model(b)[keys.LOGITS], split, "zero_shot", K, batch_size=7, seed=0,
                               padding="first_step")
        slow = reference_decisions(model, split, masked)
    assert torch.equal(fast["action"], slow)
    correct = (slow == split.transitions[:, 0][keys.CORRECTION].long()).double().mean(1)
    assert torch.equal(fast["accuracy"], correct)


def test_reference_evaluator_equals_the_fast_one_for_a_head_over_their_tokens(dataset):
    """The authors' no-prior head over their 208 outputs (head_outputs): the argmax over all of them, a choice
    beyond the locations wrong, its regret that of the worst vacant location."""
    torch.manual_seed(0)
    cfg = ModelConfig(backbone="mlp", head="no_prior", history=K, d_model=16, num_layers=1, head_dropout=0.0,
                      history_padding="first_step", mask_occupied=False, head_outputs=208)
    model = make_model(dataset.preset, cfg).eval()
    split = dataset["test"]
    with torch.no_grad():
        fast = evaluate_policy(lambda b: model(b)[keys.LOGITS], split, "zero_shot", K, batch_size=7, seed=0,
                               padding="first_step")
        slow = reference_decisions(model, split, masked=False)
    assert torch.equal(fast["action"], slow)
    steps = split.transitions[:, 0]
    locations = dataset.preset.num_locations
    assert (slow >= locations).any(), "an untrained head over 208 outputs chose no non-location: a weak check"
    assert torch.equal(fast["accuracy"], (slow == steps[keys.CORRECTION].long()).double().mean(1))
    theta = split.theta[steps[keys.PREFERENCE_ID][:, 0]]  # (P, O, L)
    regret = torch.empty(slow.shape, dtype=torch.double)
    for person in range(slow.shape[0]):
        for i in range(slow.shape[1]):
            row = theta[person, int(steps[keys.OBJECT][person, i])]
            vacant = steps[keys.RACK][person, i] == 0
            chosen = int(slow[person, i])
            value = row[chosen] if chosen < locations else row[vacant].min()
            regret[person, i] = float(row[int(steps[keys.CORRECTION][person, i])] - value)
    torch.testing.assert_close(fast["regret"], regret.mean(1))


def test_reference_evaluator_sees_the_label_at_the_first_decision_only(dataset):
    """The leak the padding makes: a 'model' that copies the newest previous correction is right at every
    episode's first decision under first_step padding, and reads nothing there under ours."""
    split = dataset["test"]
    index = split.flat_index(torch.arange(split.num_preferences), torch.zeros(split.num_preferences, dtype=torch.long),
                             torch.zeros(split.num_preferences, dtype=torch.long))
    authors = split.windows(index, K, cross_episode=False, padding="first_step")
    ours = split.windows(index, K, cross_episode=False)
    label = authors[keys.CORRECTION]
    assert (authors[keys.HISTORY][keys.CORRECTION][:, :-1] == label.unsqueeze(1)).all()
    assert authors[keys.HISTORY][keys.VALID].all() and (authors[keys.HISTORY][keys.CORRECTION][:, -1] == -1).all()
    assert (ours[keys.HISTORY][keys.CORRECTION] == -1).all() and not ours[keys.HISTORY][keys.VALID][:, :-1].any()
    later = split.windows(index + 1, K, cross_episode=False, padding="first_step")
    assert (later[keys.HISTORY][keys.CORRECTION][:, :-1] == label.unsqueeze(1)).all(), "step 1 sees step 0 only"
    assert (later[keys.HISTORY][keys.CORRECTION][:, -1] == -1).all(), "step 1's own label stays hidden"
