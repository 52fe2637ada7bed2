"""The authors' switching loop (issue 16, facts 3, 4, 6 and 7) and their stationary loop (facts 3, 11 and 12)
against independent reference evaluators.

The reference follows the description of ``eval_online_switching`` (issue 16 and its fact check), one person
and one decision at a time, replaying what the fast batched protocol recorded (a person's corrections do not
depend on the agent's placements, so an open-loop replay sees what the live run saw): during the warm-up episode
the agent acts with psi's output of that decision, no online step, and sums psi's outputs over the decisions with
a choice; then theta_hat = that sum / (their number - 1), and every later decision is the argmax over vacant
locations of theta_hat's row, followed by the rank-one update with no step size (alpha = 1), through the switch
without a reset. psi's window is built here from the recorded steps, then the current one with its correction
unknown: for a psi of ours the last K - 1 steps of the person across episodes, left-padded; for a psi trained with
their padding (fact 1) the last K - 1 steps of this episode, padded with its first step, which at the episode's
first decision is the current step with its correction, the label. The episode accuracy (fact 5) is kept in their
rolling buffers, restarted with every person. ``pytest -k reference_evaluator``.
"""

import copy
import dataclasses

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys, load_preset
from blrhac_rl.agents import BLRHACAgent
from blrhac_rl.evaluation.adaptation import Protocol, person_blocks, run_protocol
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.population import make_population
from blrhac_rl.seeding import derive_seed
from blrhac_rl.studies.config import AdaptParams
from blrhac_rl.studies.protocols import AUTHORS

K, PEOPLE = 6, 5


def window(past: list[dict], now: dict, episode: list[dict], correction: int, padding: str) -> TensorDict:
    """psi's input, written out: K - 1 past steps, then the current one. ``left_pad``: the person's last steps
    (``past``), PAD before them; ``first_step``: this ``episode``'s, its first step before them (the current step
    with its ``correction`` while the episode has none)."""
    o, l = now["remaining"].numel(), now["rack"].numel()
    if padding == "left_pad":
        pad = {"object": torch.tensor(-1), "correction": torch.tensor(-1), "rack": torch.zeros(l, dtype=torch.long),
               "remaining": torch.zeros(o, dtype=torch.long), "valid": torch.tensor(False)}
    else:
        past = episode
        pad = {**(episode[0] if episode else {**now, "correction": torch.tensor(correction)}), "valid": torch.tensor(True)}
    steps = [pad] * (K - 1 - len(past[-(K - 1):])) + [{**s, "valid": torch.tensor(True)} for s in past[-(K - 1):]]
    steps.append({**now, "correction": torch.tensor(-1), "valid": torch.tensor(True)})
    history = TensorDict({key: torch.stack([s[key] for s in steps]) for key in pad}, batch_size=[K])
    return TensorDict({
        keys.HISTORY: history, keys.OBJECT: now["object"], keys.ACTION_MASK: now["rack"] == 0, keys.RACK: now["rack"],
        keys.REMAINING: now["remaining"],
    }, batch_size=[]).unsqueeze(0)


def unique_argmax(logits: torch.Tensor) -> int:
    assert int((logits == logits.max()).sum()) == 1, "a tie: the reference would have to guess"
    return int(logits.argmax())


class Reference:
    """Their switching loop for one batch element (one person, or one block of people), one decision at a time."""

    def __init__(self, model, preset):
        self.model, self.past, self.episode, self.theta_hat = model, [], [], None
        self.psi_sum, self.counted = torch.zeros(preset.num_objects, preset.num_locations), 0

    def decide(self, warm_up: bool, now: dict, correction: int, first: bool) -> int:
        """The placement of this decision (``first``: the episode's first): psi's argmax in the warm-up (its
        outputs summed over the decisions with a choice), then theta_hat = that sum / (their number - 1) with the
        rank-one update, alpha = 1."""
        vacant = now["rack"] == 0
        if first:
            self.episode = []
        if warm_up:
            with torch.no_grad():
                inputs = window(self.past, now, self.episode, correction, self.model.config.history_padding)
                psi = self.model(inputs)[keys.THETA_HAT][0]
            if int(vacant.sum()) >= 2:
                self.psi_sum, self.counted = self.psi_sum + psi, self.counted + 1
            action = unique_argmax(psi[now["object"]].masked_fill(~vacant, -torch.inf))
        else:
            if self.theta_hat is None:
                self.theta_hat = self.psi_sum / (self.counted - 1)
            row = int(now["object"])
            action = unique_argmax(self.theta_hat[row].masked_fill(~vacant, -torch.inf))
            if action != correction:  # the rank-one update, no step size
                self.theta_hat[row, correction] += 1.0
                self.theta_hat[row, action] -= 1.0
        self.past.append({**now, "correction": torch.tensor(correction)})
        self.episode.append(self.past[-1])
        return action


class RollingScore:
    """Their episode accuracy in ``eval_online_switching`` (fact 5), written out: buffers of the placements and
    the corrections of every decision but an episode's last, restarted with every person; at an episode's end
    ``sum(action_r[-L:] == action_c[-L:]) / L``."""

    def __init__(self, locations: int):
        self.locations, self.placed, self.wanted = locations, [], []

    def new_person(self):
        self.placed, self.wanted = [], []

    def decision(self, action: int, correction: int, last: bool):
        if not last:
            self.placed.append(action)
            self.wanted.append(correction)

    def episode_accuracy(self) -> float:
        recent = zip(self.placed[-self.locations:], self.wanted[-self.locations:])
        return sum(a == c for a, c in recent) / self.locations


def tiny_model(preset, padding: str):
    config = ModelConfig(history=K, d_model=16, num_layers=1, num_heads=2, head_dropout=0.0, history_padding=padding)
    return make_model(preset, config).eval()


@pytest.mark.parametrize("padding", ["left_pad", "first_step"])
def test_reference_evaluator_of_the_authors_switching_loop_equals_the_fast_protocol(padding):
    preset = load_preset("small")
    torch.manual_seed(0)
    model = tiny_model(preset, padding)
    params = AUTHORS.params(AdaptParams(lr=10.0), "nonstationary")
    assert (params.lr, params.warm_start_init) == (1.0, "authors_sum")
    agent = BLRHACAgent(model, PEOPLE, update=params.update, lr=params.lr, init=params.warm_start_init, seed=3)
    protocol = Protocol("nonstationary", episodes=4, switch_after=2, warmup_episodes=1)
    recorded = []
    result = run_protocol(agent, make_population(preset, 2), "test", protocol, seed=5, num_people=PEOPLE,
                          on_step=lambda e, t, td: recorded.append((e, td.clone())))
    assert len(recorded) == protocol.total_episodes * preset.horizon

    switch = protocol.warmup_episodes + protocol.switch_after
    for person in range(PEOPLE):
        reference, score = Reference(model, preset), RollingScore(preset.num_locations)
        for t, (episode, td) in enumerate(recorded):
            if episode == switch and t % preset.horizon == 0:
                score.new_person()  # their loop meets the partner's preference as another person
            now = {"object": td[keys.OBJECT][person].long(), "rack": td[keys.RACK][person].long(),
                   "remaining": td[keys.REMAINING][person].long()}
            correction = int(td["next", keys.CORRECTION][person])
            action = reference.decide(episode < protocol.warmup_episodes, now, correction, t % preset.horizon == 0)
            assert action == int(td[keys.ACTION][person]), (person, episode)
            score.decision(action, correction, last=t % preset.horizon == preset.horizon - 1)
            if t % preset.horizon == preset.horizon - 1:
                assert float(result.accuracy_authors[person, episode]) == pytest.approx(score.episode_accuracy()), (person, episode)
    assert reference.theta_hat is not None and reference.counted == preset.horizon - 1
    # a person's first episode counts L - 1 decisions over L; the later ones carry one from the episode before
    assert (result.accuracy_authors[:, [0, switch]] <= (preset.horizon - 1) / preset.horizon).all()
    assert not torch.equal(result.accuracy_authors, result.accuracy)


@pytest.mark.parametrize("padding", ["left_pad", "first_step"])
def test_reference_evaluator_of_the_authors_blocks_equals_the_fast_protocol(padding):
    """Their blocks (facts 4 and 7): a block's people in turn, ``switch_after`` episodes each, warm-up and reset
    only at the block's start; every change of person is one unit of the result (outgoing, then incoming)."""
    preset = load_preset("small")
    torch.manual_seed(1)
    model = tiny_model(preset, padding)
    params = AUTHORS.params(AdaptParams(lr=10.0), "nonstationary")
    assert (params.lr, params.warm_start_init, params.switch_schedule) == (1.0, "authors_sum", "blocks")
    protocol = Protocol("nonstationary", episodes=4, switch_after=2, warmup_episodes=1, block=2)
    population = make_population(preset, 2)
    blocks = person_blocks(PEOPLE, 2, derive_seed(5, "blocks"))
    assert sorted(len(b) for b in blocks) == [2, 3] and sorted(torch.cat(blocks).tolist()) == list(range(PEOPLE))
    agent = BLRHACAgent(model, len(blocks), update=params.update, lr=params.lr, init=params.warm_start_init, seed=3)
    recorded = []
    result = run_protocol(agent, population, "test", protocol, seed=5, num_people=PEOPLE,
                          on_step=lambda e, t, td: recorded.append((e, td.clone())))
    theta = population["test"].theta
    hits, rolling, first = {}, {}, {}
    for b, block in enumerate(blocks):
        reference, score, previous = Reference(model, preset), RollingScore(preset.num_locations), None
        for t, (episode, td) in enumerate(recorded):
            turn = max(0, episode - protocol.warmup_episodes) // protocol.switch_after
            person = int(block[min(turn, len(block) - 1)])
            if previous is not None and turn != previous and t % preset.horizon == 0:
                score.new_person()
            previous = turn
            now = {"object": td[keys.OBJECT][b].long(), "rack": td[keys.RACK][b].long(),
                   "remaining": td[keys.REMAINING][b].long()}
            correction = int(td["next", keys.CORRECTION][b])
            wanted = theta[person][now["object"]]  # this turn's person (greedy, temperature 0) put it at a best spot
            assert wanted[correction] == wanted[now["rack"] == 0].max(), (b, episode)
            action = reference.decide(episode < protocol.warmup_episodes, now, correction, t % preset.horizon == 0)
            assert action == int(td[keys.ACTION][b]), (b, episode)
            hits[(b, episode)] = hits.get((b, episode), 0) + int(action == correction)
            score.decision(action, correction, last=t % preset.horizon == preset.horizon - 1)
            rolling[(b, episode)] = score.episode_accuracy()
            if t % preset.horizon == 0:
                first[(b, episode)] = float(action == correction)
    units = [(b, j) for b, block in enumerate(blocks) for j in range(1, len(block))]
    assert result.accuracy.shape == (len(units), protocol.total_episodes)
    for u, (b, j) in enumerate(units):
        played = [0] + [protocol.warmup_episodes + (j - 1) * protocol.switch_after + k for k in range(protocol.episodes)]
        expected = torch.tensor([hits[(b, e)] / preset.horizon for e in played], dtype=torch.float64)
        assert torch.allclose(result.accuracy[u], expected), u
        theirs = torch.tensor([rolling[(b, e)] for e in played], dtype=torch.float64)
        assert torch.allclose(result.accuracy_authors[u], theirs), u
        assert result.accuracy_first[u].tolist() == [first[(b, e)] for e in played], u
        assert int(result.partners[u]) == int(blocks[b][j])


class StationaryReference:
    """Their stationary loop (``eval_online``, issue 16 facts 3, 11 and 12) for one block of people, one decision
    at a time: in the block's warm-up episode the agent acts with psi's output of the decision and keeps each
    step's rank-one update aside; then psi is fine-tuned (plain SGD on a copy, the mean BC loss over the warm-up
    decisions, as ours is: fact 13 notes theirs sums it unmasked, with dropout on) and step i's theta_hat is the
    fine-tuned psi's output at the warm-up's decision of step i plus that step's updates; every later decision at
    step i acts with theta_hat_i and moves theta_hat_i alone, alpha times the rank-one update, through the
    block's second person with nothing reloaded."""

    def __init__(self, model, preset, alpha: float, steps: int, lr: float):
        self.model, self.alpha, self.steps, self.lr = model, alpha, steps, lr
        self.past, self.episode, self.warm, self.theta = [], [], [], None
        self.kept = torch.zeros(preset.num_locations, preset.num_objects, preset.num_locations)

    def update(self, theta: torch.Tensor, row: int, action: int, correction: int) -> None:
        if action != correction:
            theta[row, correction] += self.alpha
            theta[row, action] -= self.alpha

    def decide(self, warm_up: bool, now: dict, correction: int, step: int) -> int:
        vacant, row = now["rack"] == 0, int(now["object"])
        if step == 0:
            self.episode = []
        if warm_up:
            inputs = window(self.past, now, self.episode, correction, self.model.config.history_padding)
            with torch.no_grad():
                psi = self.model(inputs)[keys.THETA_HAT][0]
            action = unique_argmax(psi[row].masked_fill(~vacant, -torch.inf))
            self.warm.append((step, inputs, correction))
            self.update(self.kept[step], row, action, correction)
        else:
            if self.theta is None:
                self.theta = self.fine_tuned_theta()
            action = unique_argmax(self.theta[step][row].masked_fill(~vacant, -torch.inf))
            self.update(self.theta[step], row, action, correction)
        self.past.append({**now, "correction": torch.tensor(correction)})
        self.episode.append(self.past[-1])
        return action

    def fine_tuned_theta(self) -> torch.Tensor:
        tuned = copy.deepcopy(self.model).eval()
        weights = [p for p in tuned.parameters() if p.requires_grad]
        for _ in range(self.steps):
            loss = sum(-torch.log_softmax(tuned(x)[keys.LOGITS][0], -1)[c] for _, x, c in self.warm) / len(self.warm)
            grads = torch.autograd.grad(loss, weights)
            with torch.no_grad():
                for p, g in zip(weights, grads):
                    p -= self.lr * g
        theta = self.kept.clone()
        with torch.no_grad():
            for step, x, _ in self.warm:
                theta[step] += tuned(x)[keys.THETA_HAT][0]
        return theta


@pytest.mark.parametrize("padding", ["left_pad", "first_step"])
def test_reference_evaluator_of_the_authors_stationary_loop_equals_the_fast_protocol(padding):
    """Their stationary evaluator: blocks of 2 (reload_every), the fine-tuned warm start, a theta_hat per step."""
    preset = load_preset("small")
    torch.manual_seed(2)
    model = tiny_model(preset, padding)
    params = AUTHORS.params(AdaptParams(lr=10.0, ot_lr=0.1), "stationary")
    assert (params.warm_start_init, params.theta_index, params.stationary_schedule) == ("authors", "step", "pairs")
    protocol = params.protocol("stationary")
    assert protocol.block == 2
    protocol = dataclasses.replace(protocol, episodes=3, switch_after=1)
    population = make_population(preset, 2)
    blocks = person_blocks(PEOPLE, 2, derive_seed(5, "blocks"))
    agent = BLRHACAgent(model, len(blocks), update=params.update, lr=params.lr, init=params.warm_start_init, seed=3,
                        psi_lr=params.psi_lr, psi_steps=params.sgd_steps, theta_index=params.theta_index)
    recorded = []
    result = run_protocol(agent, population, "test", protocol, seed=5, num_people=PEOPLE,
                          on_step=lambda e, t, td: recorded.append((e, td.clone())))
    hits = {}
    for b, block in enumerate(blocks):
        reference = StationaryReference(model, preset, params.lr, params.sgd_steps, params.psi_lr)
        for t, (episode, td) in enumerate(recorded):
            now = {"object": td[keys.OBJECT][b].long(), "rack": td[keys.RACK][b].long(),
                   "remaining": td[keys.REMAINING][b].long()}
            correction = int(td["next", keys.CORRECTION][b])
            action = reference.decide(episode < protocol.warmup_episodes, now, correction, t % preset.horizon)
            assert action == int(td[keys.ACTION][b]), (b, episode, t % preset.horizon)
            hits[(b, episode)] = hits.get((b, episode), 0) + int(action == correction)
    assert result.accuracy.shape == (PEOPLE, protocol.total_episodes)
    for b, block in enumerate(blocks):
        for j, person in enumerate(block.tolist()):
            played = [0] + [protocol.warmup_episodes + j * protocol.episodes + k for k in range(protocol.episodes)]
            expected = torch.tensor([hits[(b, e)] / preset.horizon for e in played], dtype=torch.float64)
            assert torch.allclose(result.accuracy[person], expected), (b, person)
