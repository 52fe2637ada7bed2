"""Zero-shot coordination (paper Table 1): how well a policy places objects for people it has never met.

Two regimes over a split's people:

* ``zero_shot``: every decision of each person's first episode, history limited to that episode;
* ``with_history``: every decision of each person's last stored episode, history reaching back across the
  person's earlier episodes (up to K steps).

Accuracy and regret are averaged per person first; the table reports the mean over people with a 95% CI.
``accuracy`` counts every decision; ``accuracy_choice`` only those with at least two vacant locations, the
authors' zero-shot metric (their evaluator skips the last step, where one location is left and every agent is
right); it is the one to set beside the paper's Table 1. ``accuracy_authors`` is their per-episode number as
their evaluator computes it (issue 16, fact 5): the last N entries of rolling buffers that run across episodes,
so an episode's N - 1 counted decisions share the window with the last counted decision of the episode scored
before it (they score episodes in a random order; here the split's people in a seeded one), over N; the first
episode scored has no such decision.
Reference rows computed directly from theta: ``random`` (uniform over vacant locations, in expectation) and
``population_mean`` (argmax of the mean train theta).

A model is scored on windows made as its training windows were (``ModelConfig.history_padding``: ours, or the
authors' first-step padding of issue 16); a ``no_prior`` head trained without the vacancy mask
(``mask_occupied=False``, the authors') is scored by its argmax over every location, as it was trained; with
outputs beyond the locations (``head_outputs``, the authors' 208) by its argmax over all of them, a choice that
names no location being wrong, with the regret of the worst vacant location.
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict

from .. import keys
from ..data.dataset import SplitData, shown_rack
from ..modules.bilinear import bilinear_logits, greedy_action
from ..seeding import generator
from .stats import mean_ci

REGIMES = ("zero_shot", "with_history")
TEST_SPLITS = ("test", "test_far")
TABLE_COLUMNS = (
    "protocol", "env", "backbone", "head", "split", "regime", "accuracy", "ci_low", "ci_high", "accuracy_choice", "choice_ci_low",
    "choice_ci_high", "regret", "people", "accuracy_authors",
)

Policy = Callable[[TensorDict], torch.Tensor]  #: window batch -> location logits (B, L), -inf where occupied


def rolling_window_accuracy(correct: torch.Tensor, choice: torch.Tensor, seed: int) -> torch.Tensor:
    """The authors' per-episode accuracy (P,) from each person's per-decision ``correct`` and ``choice`` (P, N):
    (the counted decisions right + the last counted decision of the person scored before, in the seeded order of
    ``seed``) / N, as their rolling buffers give it (``acc = sum(action_r[-L:] == action_c[-L:]) / L``). Expected
    values (a random policy's probabilities) work too."""
    people, n = correct.shape
    last = (choice.sum(1).long() - 1).clamp_min(0).unsqueeze(1)  # counted decisions come first: vacancy only falls
    carried = correct.gather(1, last).squeeze(1) * choice.gather(1, last).squeeze(1)
    order = torch.randperm(people, generator=generator(seed, "zero_shot", "authors_order"))
    before = torch.zeros(people, dtype=correct.dtype)
    before[order[1:]] = carried[order[:-1]]
    return ((correct * choice).sum(1) + before) / n


def decision_indices(split: SplitData, regime: str) -> torch.Tensor:
    """Flat transition indices of the decisions a regime evaluates, person-major (P * N,)."""
    if regime not in REGIMES:
        raise ValueError(f"regime: expected one of {list(REGIMES)}, got {regime!r}")
    people = torch.arange(split.num_preferences)
    episode = 0 if regime == "zero_shot" else split.num_episodes - 1
    steps = torch.arange(split.horizon)
    return split.flat_index(people.unsqueeze(1), torch.full((1, 1), episode), steps.unsqueeze(0)).reshape(-1)


@torch.no_grad()
def evaluate_policy(
    policy: Policy,
    split: SplitData,
    regime: str,
    history: int,
    batch_size: int = 1024,
    device: str | torch.device = "cpu",
    *,
    seed: int,
    padding: str = "left_pad",
) -> dict[str, torch.Tensor]:
    """Per-person accuracy and regret (P,) of the greedy action of ``policy``, and those actions (P, N) (windows
    padded by ``padding``)."""
    index = decision_indices(split, regime)
    cross = regime == "with_history"
    ties = generator(seed, "zero_shot", "ties")
    correct, regret, choice, actions = [], [], [], []
    for start in range(0, len(index), batch_size):
        batch = split.windows(index[start : start + batch_size], history, cross, padding)
        logits = policy(batch.to(device)).cpu()
        action = greedy_action(logits, ties)
        actions.append(action)
        pref, obj, target = batch[keys.PREFERENCE_ID], batch[keys.OBJECT], batch[keys.CORRECTION]
        theta = split.theta[pref]
        rows = torch.arange(len(pref))
        correct.append((action == target).double())
        mask = batch[keys.ACTION_MASK]
        choice.append((mask.sum(-1) >= 2).double())
        placed = action < mask.shape[-1]  # a head with outputs beyond the locations may choose one: nothing placed
        value = theta[rows, obj, action.clamp(max=mask.shape[-1] - 1)]
        if not placed.all():  # the regret of placing nothing: that of the worst vacant location
            value = torch.where(placed, value, theta[rows, obj].masked_fill(~mask, torch.inf).amin(-1))
        regret.append((theta[rows, obj, target] - value).double())
    n = split.horizon
    correct, choice = torch.cat(correct).view(-1, n), torch.cat(choice).view(-1, n)
    return {
        "accuracy": correct.mean(1),
        "accuracy_choice": (correct * choice).sum(1) / choice.sum(1).clamp_min(1),
        "accuracy_authors": rolling_window_accuracy(correct, choice, seed),
        "regret": torch.cat(regret).view(-1, n).mean(1),
        "action": torch.cat(actions).view(-1, n),
    }


@torch.no_grad()
def random_reference(split: SplitData, regime: str, seed: int) -> dict[str, torch.Tensor]:
    """Expected per-person accuracy and regret of a uniformly random vacant location (exact, no sampling)."""
    index = decision_indices(split, regime)
    flat = split.flat
    vacant = split.places.vacant(flat[keys.RACK][index])
    obj, target = flat[keys.OBJECT][index].long(), flat[keys.CORRECTION][index].long()
    theta = split.theta[flat[keys.PREFERENCE_ID][index].long()]
    rows = torch.arange(len(index))
    values = theta[rows, obj]  # (D, L)
    count = vacant.sum(1).double()
    mean_value = (values.double() * vacant).sum(1) / count
    n = split.horizon
    real = (count >= 2).double().view(-1, n)
    right = (1.0 / count).view(-1, n)
    return {
        "accuracy": right.mean(1),
        "accuracy_choice": (right * real).sum(1) / real.sum(1).clamp_min(1),
        "accuracy_authors": rolling_window_accuracy(right, real, seed),
        "regret": (values[rows, target].double() - mean_value).view(-1, n).mean(1),
    }


def fixed_theta_policy(theta: torch.Tensor) -> Policy:
    """The bilinear argmax policy of one fixed theta (O, L) for everybody, e.g. the population mean."""

    def policy(batch: TensorDict) -> torch.Tensor:
        b = batch.batch_size[0]
        return bilinear_logits(theta.to(batch.device).expand(b, *theta.shape), batch[keys.OBJECT], batch[keys.ACTION_MASK])

    return policy


def zero_shot_rows(
    policy: Policy, dataset, env: str, model_cfg, seed: int, device="cpu", batch_size: int = 1024,
    protocol: str = "ours",
) -> list[dict]:
    """Table 1 rows of one model: both test splits x both regimes (ties broken by the run's seed), its windows
    padded, and shown the rack, as it was trained."""
    rows = []
    for split in TEST_SPLITS:
        shown = shown_rack(dataset[split], model_cfg.rack)  # made once for both regimes
        for regime in REGIMES:
            per_person = evaluate_policy(
                policy, shown, regime, model_cfg.history, batch_size, device=device, seed=seed,
                padding=model_cfg.history_padding,
            )
            rows.append(summary_row(env, model_cfg.backbone, model_cfg.head, split, regime, per_person, protocol))
    return rows


def zero_shot_scorer(env: str, model_cfg, seed: int, device="cpu", batch_size: int = 1024):
    """The scorer pretraining runs on its best checkpoint: Table 1 rows, logged as ``eval/<split>/<regime>/accuracy``
    (windows scored ``batch_size`` at a time: a training run passes its ``train.eval_batch``)."""

    def score(model, dataset):
        rows = zero_shot_rows(lambda b: model(b)[keys.LOGITS], dataset, env, model_cfg, seed, device, batch_size)
        return rows, {f"eval/{r['split']}/{r['regime']}/accuracy": r["accuracy"] for r in rows}

    return score


def summary_row(
    env: str, backbone: str, head: str, split: str, regime: str, per_person: dict, protocol: str = "ours"
) -> dict:
    """One row of ``zero_shot.csv``: mean accuracy with its 95% CI over people, mean regret."""
    mean, low, high = mean_ci(per_person["accuracy"])
    choice, choice_low, choice_high = mean_ci(per_person["accuracy_choice"])
    return {
        "protocol": protocol,
        "env": env,
        "backbone": backbone,
        "head": head,
        "split": split,
        "regime": regime,
        "accuracy": mean,
        "ci_low": low,
        "ci_high": high,
        "accuracy_choice": choice,
        "choice_ci_low": choice_low,
        "choice_ci_high": choice_high,
        "regret": float(per_person["regret"].mean()),
        "people": int(per_person["accuracy"].numel()),
        "accuracy_authors": float(per_person["accuracy_authors"].mean()),
    }
