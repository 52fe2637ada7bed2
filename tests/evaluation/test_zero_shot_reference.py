"""The authors' zero-shot protocol (issue 16), checked against an independent reference evaluator.

The reference is written from the description of their evaluator (``evaluators.py`` as issue 16 and its fact
check state it), not from their code and not from ours: one person, one decision at a time, the K - 1 previous
steps of decision i are the episode's steps ``max(i - lag, 0)`` for lag = K - 1 .. 1 with their corrections
(so at i = 0 every previous step is step 0 itself, its correction the label), the current step's correction
unknown, no step of an earlier episode. A ``prior`` head is scored by the argmax over vacant locations, the
authors' ``no_prior`` head (``mask_occupied=False``) by the argmax over every location. Their generator's rack
(``rack=first_sequence``): each step's rack gains the object of the step before, at the location the split's first
episode filled at that step. Their episode accuracy: the last N entries of prediction and label buffers that run
across the episodes (people) in the order scored, the last step of each skipped, over N. ``pytest -k
reference_evaluator`` runs these tests.
"""

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.dataset import shown_rack
from blrhac_rl.evaluation.zero_shot import evaluate_policy, random_reference
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.seeding import generator

TINY = DatasetScale.of("tiny", train=(12, 3), others=(6, 2))
K = 8


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = generate_dataset("medium", TINY, 3, tmp_path_factory.mktemp("ref") / "medium", chunk_size=64, progress=False)
    return load_dataset(path)


def their_racks(split) -> torch.Tensor:
    """(P, N, L) the racks of every person's first episode as their generator writes them."""
    steps = split.transitions[:, 0]
    first = [int(c) for c in split.transitions[keys.CORRECTION][0, 0]]  # the split's first episode
    racks = torch.zeros(steps[keys.RACK].shape, dtype=torch.long)
    for person in range(split.num_preferences):
        rack = [0] * racks.shape[-1]
        for t in range(split.horizon):
            racks[person, t] = torch.tensor(rack)
            rack[first[t]] = int(steps[keys.OBJECT][person, t]) + 1
    return racks


def reference_decisions(model, split, masked: bool, racks: torch.Tensor | None = None) -> torch.Tensor:
    """(P, N) locations chosen at every step of every person's first episode, one decision at a time; the model
    is shown ``racks`` (P, N, L) (default: the true ones), the vacancy is the true one."""
    people, horizon = split.num_preferences, split.horizon
    steps = split.transitions[:, 0]  # (P, N): the first episode
    shown = steps[keys.RACK].long() if racks is None else racks
    out = torch.empty((people, horizon), dtype=torch.long)
    for person in range(people):
        episode = steps[person]
        for i in range(horizon):
            rows = [max(i - lag, 0) for lag in range(K - 1, 0, -1)] + [i]  # oldest first, the current step last
            correction = [int(episode[keys.CORRECTION][r]) for r in rows[:-1]] + [-1]
            window = TensorDict({
                keys.OBJECT: torch.tensor([int(episode[keys.OBJECT][r]) for r in rows]),
                keys.CORRECTION: torch.tensor(correction),
                keys.RACK: torch.stack([shown[person, r] for r in rows]),
                keys.REMAINING: torch.stack([episode[keys.REMAINING][r].long() for r in rows]),
                keys.VALID: torch.ones(K, dtype=torch.bool),
            }, batch_size=[K])
            rack = episode[keys.RACK][i].long()
            vacant = rack == 0
            decision = TensorDict({
                keys.HISTORY: window, keys.OBJECT: torch.tensor(int(episode[keys.OBJECT][i])),
                keys.ACTION_MASK: vacant if masked else torch.ones_like(vacant), keys.RACK: shown[person, i],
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


def reference_rolling_accuracy(decisions: torch.Tensor, labels: torch.Tensor, seed: int) -> torch.Tensor:
    """(P,) each person's episode accuracy from buffers that run across the people in the seeded order scored."""
    people, horizon = decisions.shape
    predicted, corrected = [], []
    accuracy = torch.empty(people, dtype=torch.double)
    for person in torch.randperm(people, generator=generator(seed, "zero_shot", "authors_order")).tolist():
        for i in range(horizon - 1):  # the last step (one location left) is not scored
            predicted.append(int(decisions[person, i]))
            corrected.append(int(labels[person, i]))
        window = list(zip(predicted, corrected))[-horizon:]
        accuracy[person] = sum(a == c for a, c in window) / horizon
    return accuracy


@pytest.mark.parametrize("head", ["prior", "no_prior"])
def test_reference_evaluator_equals_the_fast_one_with_their_rack_and_their_episode_accuracy(dataset, head):
    """protocol=authors for Table 1 in full: their padding, their generator's rack, the no-prior head unmasked,
    and their rolling-window episode accuracy."""
    torch.manual_seed(0)
    masked = head == "prior"
    cfg = ModelConfig(backbone="transformer", head=head, history=K, d_model=16, num_layers=1, num_heads=2,
                      head_dropout=0.0, history_padding="first_step", rack="first_sequence", mask_occupied=masked)
    model = make_model(dataset.preset, cfg).eval()
    split = dataset["test"]
    with torch.no_grad():
        fast = evaluate_policy(lambda b: model(b)[keys.LOGITS], shown_rack(split, "first_sequence"), "zero_shot", K,
                               batch_size=7, seed=5, padding="first_step")
        slow = reference_decisions(model, split, masked, their_racks(split))
        ours = reference_decisions(model, split, masked)
    assert torch.equal(fast["action"], slow)
    assert not torch.equal(slow, ours), "their rack changed no decision: a weak check"
    labels = split.transitions[:, 0][keys.CORRECTION].long()
    assert torch.equal(fast["accuracy"], (slow == labels).double().mean(1))
    torch.testing.assert_close(fast["accuracy_authors"], reference_rolling_accuracy(slow, labels, seed=5))
    assert not torch.equal(fast["accuracy_authors"], fast["accuracy_choice"])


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


def test_reference_evaluator_gives_random_its_episode_accuracy_in_closed_form(dataset):
    """A random vacant location, in their episode accuracy (medium, N = L = 10): the 9 counted decisions are right
    with probability 1/10, 1/9, ..., 1/2, and the window holds the previous person's last counted one (1/2), but
    for the first person scored."""
    split = dataset["test"]
    rows = random_reference(split, "zero_shot", seed=5)
    counted = sum(1 / k for k in range(2, 11))
    expected = torch.full((split.num_preferences,), (counted + 0.5) / 10, dtype=torch.double)
    expected[torch.randperm(split.num_preferences, generator=generator(5, "zero_shot", "authors_order"))[0]] = counted / 10
    torch.testing.assert_close(rows["accuracy_authors"], expected)
    torch.testing.assert_close(rows["accuracy_choice"], torch.full_like(expected, counted / 9))
