"""The online update rules: exact closed forms, zero update on agreement, key remapping, bad inputs."""

import math

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl.objectives.online import (
    UPDATE_RULES,
    LogisticLoss,
    PerceptronLoss,
    make_online_loss,
    online_grad,
    sgd_step,
)
from paper_rules import logistic_update, perceptron_update

B, O, L = 32, 4, 6


def make_batch(seed=0, agree_every=4, occupied=True):
    """A random batch: theta_hat, objects, vacant masks, agent actions and corrections (both vacant)."""
    g = torch.Generator().manual_seed(seed)
    theta = torch.randn(B, O, L, generator=g)
    obj = torch.randint(O, (B,), generator=g)
    mask = torch.rand(B, L, generator=g) < 0.6 if occupied else torch.ones(B, L, dtype=torch.bool)
    mask[:, 0] = True
    scores = torch.rand(B, L, generator=g).masked_fill(~mask, -1.0)
    corr = scores.argmax(-1)
    action = torch.rand(B, L, generator=g).masked_fill(~mask, -1.0).argmax(-1)
    action[::agree_every] = corr[::agree_every]
    td = TensorDict(
        {"theta_hat": theta, "object": obj, "action_mask": mask, "action": action, ("next", "correction"): corr},
        batch_size=[B],
    )
    return td


def test_perceptron_step_equals_closed_form_exactly():
    td = make_batch()
    new, _ = sgd_step(PerceptronLoss(), td, 0.7)
    expected = perceptron_update(td["theta_hat"], td["object"], td["action"], td["next", "correction"], 0.7)
    assert torch.equal(new, expected)
    changed = (new != td["theta_hat"]).flatten(1).sum(1)
    disagree = td["action"] != td["next", "correction"]
    assert disagree.any() and (~disagree).any()
    assert torch.equal(changed, disagree.long() * 2)
    rows = torch.arange(B)
    obj, act, corr = td["object"], td["action"], td["next", "correction"]
    d = disagree
    assert torch.equal(new[rows, obj, act][d], td["theta_hat"][rows, obj, act][d] - 0.7)
    assert torch.equal(new[rows, obj, corr][d], td["theta_hat"][rows, obj, corr][d] + 0.7)


def test_perceptron_no_update_when_agent_was_right():
    td = make_batch()
    td["action"] = td["next", "correction"].clone()
    grad, metrics = online_grad(PerceptronLoss(), td)
    assert torch.equal(grad, torch.zeros_like(grad))
    new, metrics = sgd_step(PerceptronLoss(), td, 5.0)
    assert torch.equal(new, td["theta_hat"])
    assert metrics["accuracy"].item() == 1.0
    assert metrics["update_norm"].item() == 0.0


def test_logistic_step_matches_closed_form():
    td = make_batch(seed=1)
    new, _ = sgd_step(LogisticLoss(), td, 0.9)
    expected = logistic_update(td["theta_hat"], td["object"], td["action_mask"], td["next", "correction"], 0.9)
    assert torch.allclose(new, expected, atol=1e-6, rtol=0)
    step = new - td["theta_hat"]
    rows = torch.arange(B)
    other_rows = torch.ones(B, O, dtype=torch.bool)
    other_rows[rows, td["object"]] = False
    assert torch.equal(step[other_rows], torch.zeros_like(step[other_rows]))
    row_step = step[rows, td["object"]]
    assert torch.equal(row_step[~td["action_mask"]], torch.zeros_like(row_step[~td["action_mask"]]))
    assert torch.allclose(row_step.sum(-1), torch.zeros(B), atol=1e-6)


def test_each_element_gets_its_own_update():
    td = make_batch(seed=2)
    for rule in UPDATE_RULES:
        new, _ = sgd_step(make_online_loss(rule), td, 1.0)
        single, _ = sgd_step(make_online_loss(rule), td[3:4], 1.0)
        assert torch.allclose(new[3:4], single, atol=1e-7, rtol=0), rule


def test_metrics_report_accuracy_and_step_norm():
    td = make_batch(seed=3)
    agree = (td["action"] == td["next", "correction"]).float()
    _, metrics = sgd_step(PerceptronLoss(), td, 0.5)
    assert metrics["accuracy"].item() == pytest.approx(agree.mean().item())
    assert metrics["update_norm"].item() == pytest.approx(0.5 * math.sqrt(2) * (1 - agree.mean().item()))
    assert set(PerceptronLoss().out_keys) <= set(metrics.keys())


def test_set_keys_remaps_every_input():
    td = make_batch(seed=4)
    renamed = TensorDict(
        {
            "th": td["theta_hat"],
            "obj": td["object"],
            "vacant": td["action_mask"],
            "a_r": td["action"],
            ("next", "a_c"): td["next", "correction"],
        },
        batch_size=[B],
    )
    for rule in UPDATE_RULES:
        loss = make_online_loss(rule)
        loss.set_keys(theta_hat="th", object="obj", action_mask="vacant", action="a_r", correction=("next", "a_c"))
        assert loss.in_keys == ["th", "obj", "vacant", "a_r", ("next", "a_c")]
        new, _ = sgd_step(loss, renamed, 1.0)
        reference, _ = sgd_step(make_online_loss(rule), td, 1.0)
        assert torch.equal(new, reference)
        with pytest.raises(KeyError):
            make_online_loss(rule)(renamed)
    with pytest.raises(ValueError, match="not an accepted"):
        PerceptronLoss().set_keys(reward="r")


def test_sgd_step_leaves_input_untouched_and_works_without_grad_mode():
    td = make_batch(seed=5)
    before = td["theta_hat"].clone()
    with torch.no_grad():
        new, _ = sgd_step(LogisticLoss(), td, 1.0)
    assert torch.equal(td["theta_hat"], before)
    assert not td["theta_hat"].requires_grad and not new.requires_grad
    assert not torch.equal(new, before)


def test_zero_learning_rate_keeps_theta_exactly():
    td = make_batch(seed=6)
    for rule in UPDATE_RULES:
        new, metrics = sgd_step(make_online_loss(rule), td, 0.0)
        assert torch.equal(new, td["theta_hat"])
        assert metrics["update_norm"].item() == 0.0


@pytest.mark.parametrize("lr", [-0.1, float("nan"), float("inf"), True, "1.0"])
def test_bad_learning_rate_is_rejected(lr):
    with pytest.raises(ValueError, match="lr"):
        sgd_step(PerceptronLoss(), make_batch(), lr)


def test_unknown_rule_lists_the_valid_names():
    with pytest.raises(ValueError, match="perceptron.*logistic"):
        make_online_loss("hinge")


def test_bad_inputs_are_rejected():
    td = make_batch()
    before_step = td.clone()
    before_step["next", "correction"] = torch.full((B,), -1)
    with pytest.raises(ValueError, match="correction"):
        PerceptronLoss()(before_step)
    occupied = td.clone()
    occupied["action_mask"] = occupied["action_mask"].clone()
    occupied["action_mask"][torch.arange(B), occupied["next", "correction"]] = False
    with pytest.raises(ValueError, match="not vacant"):
        LogisticLoss()(occupied)
    bad_action = td.clone()
    bad_action["action"] = torch.full((B,), L)
    with pytest.raises(ValueError, match="action"):
        PerceptronLoss()(bad_action)
    flat = td.clone()
    flat["theta_hat"] = torch.zeros(B, O * L)
    with pytest.raises(ValueError, match="theta_hat"):
        PerceptronLoss()(flat)


@pytest.mark.parametrize("rule", UPDATE_RULES.names())
def test_closed_form_row_gradient_equals_autograd(rule):
    """Agents update with the rule's closed-form row gradient; it must be autograd's gradient exactly. Every
    registered rule is checked (the registry, read at collection, is the list)."""
    from blrhac_rl.objectives.online import make_online_loss, online_grad

    gen = torch.Generator().manual_seed(3)
    b, o, l = 16, 6, 7
    mask = torch.rand(b, l, generator=gen) > 0.4
    mask[:, 0] = True
    corr = torch.multinomial(mask.float(), 1, generator=gen).squeeze(1)
    action = torch.multinomial(mask.float(), 1, generator=gen).squeeze(1)
    td = TensorDict(
        {
            "theta_hat": torch.randn(b, o, l, generator=gen),
            "object": torch.randint(o, (b,), generator=gen),
            "action_mask": mask,
            "action": action,
            ("next", "correction"): corr,
        },
        batch_size=[b],
    )
    loss = make_online_loss(rule)
    dense, _ = online_grad(loss, td)
    obj, row = loss.gradient(td)
    closed = torch.zeros_like(dense)
    closed[torch.arange(b), obj] = row
    if rule == "perceptron":
        assert torch.equal(closed, dense)
    else:
        torch.testing.assert_close(closed, dense, atol=1e-6, rtol=0)
    assert (closed.abs().sum((1, 2)) > 0).any()


def test_laplace_curvature_is_autograds_hessian_diagonal_and_zero_off_the_vacant_row():
    """The Bayesian rule's precision update h is the diagonal of the softmax loss's Hessian in row a_h."""
    gen = torch.Generator().manual_seed(5)
    b, o, l = 6, 3, 5
    theta = torch.randn(b, o, l, generator=gen, dtype=torch.float64)
    obj = torch.randint(o, (b,), generator=gen)
    mask = torch.rand(b, l, generator=gen) > 0.3
    mask[:, 1] = True
    corr = torch.multinomial(mask.double(), 1, generator=gen).squeeze(1)
    loss = make_online_loss("laplace")
    curvature = loss.row_curvature(theta, obj, mask)
    for i in range(b):
        def one(row, i=i):
            full = theta[i : i + 1].clone()
            full[0, obj[i]] = row
            return loss.per_element(full, obj[i : i + 1], mask[i : i + 1], corr[i : i + 1], corr[i : i + 1]).sum()

        hessian = torch.autograd.functional.hessian(one, theta[i, obj[i]].clone())
        torch.testing.assert_close(curvature[i], hessian.diagonal(), atol=1e-12, rtol=0)
        assert bool((curvature[i][~mask[i]] == 0).all()) and bool((curvature[i][mask[i]] > 0).all() or mask[i].sum() == 1)
