"""OnlineTransformerAgent: acts with psi(history), fine-tunes one model per person between episodes."""

import copy
import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl import keys
from blrhac_rl.agents import OnlineTransformerAgent
from blrhac_rl.data.live import LiveHistory
from blrhac_rl.evaluation.compute import count_flops
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.objectives import BCLoss, bc_nll

B = 4


def leaves(params):
    """name -> tensor of every parameter in a (stacked) parameter TensorDict."""
    return dict(params.items(include_nested=True, leaves_only=True))


def same(a, b) -> bool:
    return bool((a == b).all())


def make_env(batch_size=B, seed=0):
    return blrhac_rl.make_env("small", batch_size=batch_size, seed=seed, split="test", persist_preference=True)


def play_episode(env, agent):
    """One episode; returns the stepped tensordicts and the episode's accuracy."""
    td, stepped, rewards = env.reset(), [], []
    for _ in range(env.preset.horizon):
        td = env.step(agent.act(td))
        agent.learn(td)
        stepped.append(td.clone())
        rewards.append(td["next", "reward"])
        td = step_mdp(td)
    return stepped, torch.cat(rewards, -1).mean().item()


def test_runs_end_to_end_and_fine_tunes_between_episodes(transformer):
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, lr=1e-2, sgd_steps=5)
    agent.begin()
    assert agent.params.batch_size == (B,)
    names = {tuple(name.split(".")) for name, _ in transformer.named_parameters()}
    assert set(leaves(agent.params)) == names == set(leaves(agent.pretrained))  # parameters only, model's names
    pretrained = agent.params.clone()
    for episode in range(2):
        frozen = agent.params.clone()
        _, accuracy = play_episode(env, agent)
        assert 0.0 <= accuracy <= 1.0
        assert same(agent.params, frozen)  # no learning during the episode
        agent.end_episode()
        assert agent.data.batch_size == (B, min((episode + 1) * env.preset.horizon, agent.context))
        assert agent.last_loss.shape == (B,) and bool(torch.isfinite(agent.last_loss).all())
    moved = [k for k, v in leaves(agent.params).items() if not torch.equal(v, pretrained.get(k))]
    assert len(moved) == len(names)  # SGD on ALL the model's parameters (every one gets a gradient here)
    for i in range(B):
        assert not same(agent.params[i], pretrained[i])


def test_acts_with_psi_on_the_history_before_fine_tuning(transformer):
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, sgd_steps=0)
    mirror = LiveHistory(B, transformer.config.history, 5, 5)
    agent.begin()
    for _ in range(2):
        td = env.reset()
        for _ in range(env.preset.horizon):
            expected = transformer(mirror.window(td))["theta_hat"]
            td = agent.act(td)
            torch.testing.assert_close(td["theta_hat"], expected, rtol=1e-5, atol=1e-5)
            td = env.step(td)
            agent.learn(td)
            mirror.record(td, td["next", "correction"])
            td = step_mdp(td)
        agent.end_episode()
        mirror.new_episode()


def first_windows(env, transformer):
    """The windows of a person's first episode (1..5 valid steps of K = 10), stored as the agent stores them."""
    agent = OnlineTransformerAgent(transformer, B, lr=0.0)
    agent.begin()
    play_episode(env, agent)
    agent.end_episode()
    return agent.data


def sgd_on_a_copy(transformer, state, person, lr, batches):
    """The oracle: torch.optim.SGD on a plain copy of the model loaded with ``state``, one step per batch of
    ``person``'s decisions (column indices)."""
    model = copy.deepcopy(transformer).eval()
    model.load_state_dict(state)
    model.requires_grad_(True)
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    for columns in batches:
        batch = person[columns]
        logits, _ = model.module(*(batch.get(k) for k in model.in_keys))
        loss = torch.nn.functional.cross_entropy(logits, batch.get(keys.CORRECTION))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.state_dict()


@pytest.mark.parametrize("bucket", [10, 1])
def test_fine_tuning_is_plain_sgd_on_a_per_person_copy(transformer, bucket):
    """The vectorised update equals torch.optim.SGD on a deep copy of the model, person by person, also when the
    windows run in groups of their valid lengths (bucket 1: one group per length, each on its short windows)."""
    env = make_env()
    lr, steps = 5e-2, 3
    agent = OnlineTransformerAgent(transformer, B, lr=lr, sgd_steps=steps)
    agent.models.window_bucket = bucket
    assert len(agent.models.column_groups(first_windows(env, transformer))) == (1 if bucket == 10 else 5)
    agent.begin()
    for _ in range(2):
        play_episode(env, agent)
        before = [agent.person_state(i) for i in range(B)]
        agent.end_episode()
    assert set(before[0]) == set(transformer.state_dict())  # a state dict of the wrapped model
    t = agent.data.shape[1]
    for i in range(B):
        expected = sgd_on_a_copy(transformer, before[i], agent.data[i], lr, [torch.arange(t)] * steps)
        after = agent.person_state(i)
        for k, v in expected.items():
            torch.testing.assert_close(after[k], v, rtol=1e-4, atol=1e-6, msg=f"person {i}, {k}")


def test_minibatch_option_is_sgd_on_the_drawn_columns_and_chunks_do_not_change_the_result(transformer):
    """batch_windows: each step uses the same random decision times (the agent's generator) for every person."""
    env = make_env()
    lr, steps, size = 5e-2, 3, 3
    kwargs = dict(lr=lr, sgd_steps=steps, batch_windows=size, seed=2)
    agent = OnlineTransformerAgent(transformer, B, **kwargs)
    chunked = OnlineTransformerAgent(transformer, B, chunk_windows=1, **kwargs)  # one person per vmap chunk
    agent.begin()
    chunked.begin()
    for _ in range(2):
        stepped, _ = play_episode(env, agent)
        for td in stepped:
            chunked.act(td.clone())
            chunked.learn(td)
        before = [agent.person_state(i) for i in range(B)]
        stream = torch.Generator(device=agent.device)
        stream.set_state(agent.generator.get_state())
        agent.end_episode()
        chunked.end_episode()
    t = agent.data.shape[1]
    assert size < t
    batches = [torch.randperm(t, generator=stream)[:size] for _ in range(steps)]
    for i in range(B):
        expected = sgd_on_a_copy(transformer, before[i], agent.data[i], lr, batches)
        after = agent.person_state(i)
        for k, v in expected.items():
            torch.testing.assert_close(after[k], v, rtol=1e-4, atol=1e-6, msg=f"person {i}, {k}")
    for k, v in leaves(agent.params).items():
        torch.testing.assert_close(chunked.params.get(k), v, rtol=1e-5, atol=1e-6, msg=str(k))


def test_the_fine_tuning_loss_is_the_bc_loss(transformer):
    """The agent's per-person loss and BCLoss share bc_nll: same numbers on the same model, logits and labels."""
    torch.manual_seed(0)
    logits = torch.randn(16, 5)
    mask = torch.rand(16, 5) < 0.6
    corr = torch.randint(5, (16,))
    mask[torch.arange(16), corr] = True
    logits = logits.masked_fill(~mask, -torch.inf)
    td = TensorDict({"logits": logits, "correction": corr, "action_mask": mask}, batch_size=[16])
    assert torch.equal(BCLoss(None)(td)["loss_bc"], bc_nll(logits, corr).mean())
    torch.testing.assert_close(bc_nll(logits, corr), torch.nn.functional.cross_entropy(logits, corr, reduction="none"))

    agent = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=1)
    agent.begin()
    play_episode(make_env(), agent)
    before = [agent.person_state(i) for i in range(B)]
    agent.end_episode()  # last_loss: each person's loss at their weights before the step
    for i in range(B):
        model = copy.deepcopy(transformer)
        model.load_state_dict(before[i])
        expected = BCLoss(model)(agent.data[i])["loss_bc"]
        torch.testing.assert_close(agent.last_loss[i], expected.detach(), rtol=1e-5, atol=1e-6)


def test_people_are_independent(transformer):
    """Changing person j's data changes nobody else's fine-tuned weights."""
    j = 1
    env, other_env = make_env(seed=0), make_env(seed=7)
    a = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    driver = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    b = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    for agent in (a, driver, b):
        agent.begin()
    for _ in range(2):
        own, _ = play_episode(env, a)
        other, _ = play_episode(other_env, driver)
        for td, td_other in zip(own, other):
            mixed = td.clone()
            mixed[j] = td_other[j]
            b.act(mixed)
            b.learn(mixed)
        a.end_episode()
        driver.end_episode()
        b.end_episode()
    assert not torch.equal(a.data[j].get(keys.CORRECTION), b.data[j].get(keys.CORRECTION)) or not torch.equal(
        a.data[j].get(keys.OBJECT), b.data[j].get(keys.OBJECT)
    )
    for i in range(B):
        if i != j:
            assert same(a.params[i], b.params[i]), i
    assert not same(a.params[j], b.params[j])


def test_new_person_restores_the_pretrained_weights_of_the_masked_rows(transformer):
    agent = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=1)
    agent.begin()
    play_episode(make_env(), agent)
    agent.end_episode()
    tuned = agent.params.clone()
    mask = torch.tensor([True, False, True, False])
    assert not same(tuned[mask], agent.pretrained.expand(2))
    agent.new_person(mask)
    assert same(agent.params[mask], agent.pretrained.expand(2))
    assert same(agent.params[~mask], tuned[~mask])
    assert not agent.data.get("weight")[mask].any() and agent.data.get("weight")[~mask].all()
    assert not agent.history.steps[keys.VALID][mask].any()
    # a forgotten person has no data: the next update leaves them at the pretrained weights
    agent.end_episode()
    assert same(agent.params[mask], agent.pretrained.expand(2))
    agent.begin()
    assert agent.data is None
    assert same(agent.params, agent.pretrained.expand(B))
    copy_ = copy.deepcopy(transformer)
    copy_.load_state_dict(agent.person_state(0))  # strict: the keys of the wrapped model's state dict
    assert all(torch.equal(v, transformer.state_dict()[k]) for k, v in copy_.state_dict().items())


def test_zero_lr_or_steps_keep_the_weights_and_the_callers_model_is_untouched(transformer):
    original = {k: v.clone() for k, v in transformer.state_dict().items()}
    for kwargs in ({"lr": 0.0}, {"sgd_steps": 0}):
        agent = OnlineTransformerAgent(transformer, B, **kwargs)
        agent.begin()
        play_episode(make_env(), agent)
        agent.end_episode()
        assert same(agent.params, agent.pretrained.expand(B))
        assert same(agent.pretrained, TensorDict.from_module(transformer).select(*leaves(agent.pretrained)))
    for k, v in transformer.state_dict().items():
        assert torch.equal(v, original[k]), k
    assert not transformer.training


def test_first_episode_schedule_fine_tunes_once_per_person_on_that_persons_episode(transformer):
    """The authors' switching evaluator: fine-tune after each person's first episode only; next_person forgets
    the data and keeps the weights; every_episode on the same data and seeds takes the same first step."""
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, lr=1e-2, sgd_steps=2, finetune="first_episode")
    every = OnlineTransformerAgent(transformer, B, lr=1e-2, sgd_steps=2)
    agent.begin()
    every.begin()
    stepped, _ = play_episode(env, agent)
    for td in stepped:  # the same decisions and corrections for the every-episode agent
        every.act(td.clone())
        every.learn(td)
    agent.end_episode()
    every.end_episode()
    after_first = agent.params.clone()
    assert same(after_first, every.params) and not same(after_first, agent.pretrained.expand(B))
    play_episode(env, agent)
    agent.end_episode()
    assert same(agent.params, after_first)  # not again with the same person
    agent.next_person()
    assert agent.data is None and same(agent.params, after_first)  # their per-person buffers; weights kept
    play_episode(env, agent)
    agent.end_episode()
    assert agent.data.batch_size == (B, env.preset.horizon)  # the new person's first episode only
    assert not same(agent.params, after_first)
    with pytest.raises(ValueError, match="finetune"):
        OnlineTransformerAgent(transformer, B, finetune="sometimes")


def test_bad_arguments(transformer):
    cfg = ModelConfig(backbone="transformer", head="no_prior", history=4, d_model=8, num_layers=1)
    model = make_model("small", cfg)
    with pytest.raises(ValueError, match="head='prior'"):
        OnlineTransformerAgent(model, B)
    with pytest.raises(ValueError, match="sgd_steps"):
        OnlineTransformerAgent(transformer, B, sgd_steps=-1)
    with pytest.raises(ValueError, match="lr"):
        OnlineTransformerAgent(transformer, B, lr=float("nan"))
    agent = OnlineTransformerAgent(transformer, B)
    td = make_env().reset()
    td["action"] = torch.zeros(B, dtype=torch.long)
    with pytest.raises(KeyError, match="correction"):
        agent.learn(td)


def test_flop_counter_sees_the_decision_and_the_update(transformer):
    """The compute accounting counts FLOPs of act and end_episode under FlopCounterMode (batch 1)."""
    env = make_env(batch_size=1)
    agent = OnlineTransformerAgent(transformer, 1, lr=1e-2, sgd_steps=2)
    agent.begin()
    play_episode(env, agent)
    agent.end_episode()
    agent.flush()  # else the next act takes the deferred SGD steps, and its count would include them
    obs = env.reset()
    decision = count_flops(lambda: agent.act(obs.clone()))
    update = count_flops(lambda: (agent.end_episode(), agent.flush()))  # the SGD steps run when first needed
    assert count_flops(agent.end_episode) == 0 and agent._pending  # end_episode alone defers them
    assert decision > 0 and update > decision


def test_fine_tunes_on_the_last_k_decisions(transformer):
    """The authors' protocol: the SGD steps see the person's last K decisions (K = the model's window)."""
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, lr=1e-2, sgd_steps=1)
    assert agent.context == transformer.config.history == 10
    corrections = []
    agent.begin()
    for _ in range(4):
        td = env.reset()
        for _ in range(env.preset.horizon):
            td = env.step(agent.act(td))
            agent.learn(td)
            corrections.append(td["next", "correction"].clone())
            td = step_mdp(td)
        agent.end_episode()
    assert agent.data.shape == (B, 10)
    assert torch.equal(agent.data.get(keys.CORRECTION), torch.stack(corrections[-10:], 1))


HISTORY_KEYS = [(keys.HISTORY, name) for name in (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.VALID)]


def played(model, episodes, lr=0.0):
    agent = OnlineTransformerAgent(model, B, lr=lr, sgd_steps=1)
    agent.begin()
    env = make_env()
    for _ in range(episodes):
        play_episode(env, agent)
        agent.end_episode()
    return agent, env


@pytest.mark.parametrize("model_name", ["transformer", "shallow"])
def test_the_windows_fine_tuned_on_are_one_sequence_of_steps_and_give_the_same_numbers(model_name, request):
    """shared_steps: every window position of the stored data is a row of the person's step sequence, and the
    model on the sequence (phi and the step projection once per step) gives the windows' numbers bit for bit."""
    model = request.getfixturevalue(model_name)
    agent, _ = played(model, 3)  # 15 decisions, the last K = 10 kept, windows reaching back into episode 1
    data, k = agent.data, model.config.history
    steps, index = agent.models.shared_steps(data)
    t = data.shape[1]
    assert index.shape == (t, k) and steps.shape == (B, (t + k - 1) + t)
    for i, key in enumerate(HISTORY_KEYS):
        assert torch.equal(steps.get(str(i))[:, index], data.get(key)), key
    net = agent.models.model.module
    current = [key for key in agent.models.in_keys if not isinstance(key, tuple)]
    for person in range(B):
        row = data[person]
        expected = net(*(row.get(key) for key in agent.models.in_keys))
        got = net.forward_shared(*(steps[person].get(str(i)) for i in range(5)), index, *(row.get(key) for key in current))
        for a, b in zip(expected, got):
            assert torch.equal(a, b)
        if model_name == "transformer":  # it reads short windows: a group's last 3 steps of every window
            short = index[:, -3:]
            got = net.forward_shared(*(steps[person].get(str(i)) for i in range(5)), short, *(row.get(key) for key in current))
            windows = [row.get(key)[:, -3:] if isinstance(key, tuple) else row.get(key) for key in agent.models.in_keys]
            assert torch.equal(net(*windows)[0], got[0])


def test_windows_that_are_not_one_sequence_are_used_as_they_are(transformer):
    """A person forgotten in the middle of the data breaks the sequence: shared_steps says so (None), and the
    fine-tuning, on the windows themselves, is still plain SGD on each person's copy."""
    agent, env = played(transformer, 1, lr=5e-2)
    agent.new_person(torch.tensor([True, False, False, False]))
    play_episode(env, agent)
    before = [agent.person_state(i) for i in range(B)]
    agent.end_episode()
    assert agent.models.shared_steps(agent.data) is None
    t = agent.data.shape[1]
    kept = agent.data.get("weight")
    for i in range(1, B):
        assert bool(kept[i].all())
        expected = sgd_on_a_copy(transformer, before[i], agent.data[i], 5e-2, [torch.arange(t)])
        for name, value in expected.items():
            torch.testing.assert_close(agent.person_state(i)[name], value, rtol=1e-4, atol=1e-6, msg=name)
    agent2, _ = played(transformer, 3)
    broken = agent2.data.clone()  # the oldest step of the last window: a correction its own decision's label contradicts
    broken.get(HISTORY_KEYS[1])[:, -1, 0] = (broken.get(HISTORY_KEYS[1])[:, -1, 0] + 1) % 5
    assert agent2.models.shared_steps(agent2.data) is not None and agent2.models.shared_steps(broken) is None


def test_the_shared_steps_fine_tuning_equals_the_windows_fine_tuning(transformer):
    """The same SGD steps through forward_shared and through forward: the same weights up to float rounding
    (only the sums of the step table's gradients are taken in another order)."""
    agent, _ = played(transformer, 3)
    assert_shared_steps_fine_tune_alike(agent.models, agent.data, 3)


def assert_shared_steps_fine_tune_alike(fast, data, steps: int):
    """``steps`` SGD steps of ``fast`` (through the shared steps) and of a copy made to take the windows themselves
    end at the same weights up to float rounding."""
    slow = copy.copy(fast)
    slow.params = fast.params.clone()
    slow.shared_steps = lambda data: None
    fast.fine_tune(data, steps, 5e-2)
    slow.fine_tune(data, steps, 5e-2)
    for name, value in leaves(slow.params).items():
        torch.testing.assert_close(fast.params.get(name), value, rtol=1e-5, atol=1e-7, msg=str(name))


def test_one_person_fine_tunes_by_plain_autograd_and_it_is_still_sgd_on_their_copy(transformer):
    """A batch of one (the live assistant, compute.csv) skips vmap; the update is still torch.optim.SGD on a copy."""
    env = make_env(batch_size=1)
    agent = OnlineTransformerAgent(transformer, 1, lr=5e-2, sgd_steps=3)
    agent.begin()
    for _ in range(3):
        play_episode(env, agent)
        before = agent.person_state(0)
        agent.end_episode()
    assert agent.models.shared_steps(agent.data) is not None
    expected = sgd_on_a_copy(transformer, before, agent.data[0], 5e-2, [torch.arange(agent.data.shape[1])] * 3)
    after = agent.person_state(0)
    for name, value in expected.items():
        torch.testing.assert_close(after[name], value, rtol=1e-4, atol=1e-6, msg=name)
    assert agent.last_loss.shape == (1,)


def test_the_authors_padding_acts_and_fine_tunes_on_windows_holding_each_episodes_first_label(transformer):
    """A psi trained with the authors' padding (issue 16, fact 1): the windows it acts on and stores stay in the
    episode, and at an episode's first decision every earlier position is that decision with its correction, the
    label the protocol hands over (``leaked_label``). Fine-tuning on them through the shared steps (when it takes
    them) equals fine-tuning on the windows themselves."""
    model = make_model(blrhac_rl.load_preset("small"), dataclasses.replace(transformer.config, history_padding="first_step"))
    model.load_state_dict(transformer.state_dict())
    agent = OnlineTransformerAgent(model.eval(), B, lr=0.0, sgd_steps=1)
    assert agent.needs_label and not OnlineTransformerAgent(transformer, B).needs_label
    env = make_env()
    agent.begin()
    for _ in range(2):
        td = env.reset()
        with pytest.raises(ValueError, match=keys.LEAKED_LABEL):
            agent.act(td.clone())
        for _ in range(env.preset.horizon):
            td.set(keys.LEAKED_LABEL, env.pending_correction.clone())
            td = env.step(agent.act(td))
            agent.learn(td)
            td = step_mdp(td)
        agent.end_episode()
    data, n, k = agent.data, env.preset.horizon, model.config.history
    assert data.shape == (B, 2 * n)
    history = data.get(keys.HISTORY)
    for first in (0, n):  # each episode's first decision: its label K - 1 times, then the step with it hidden
        label = data.get(keys.CORRECTION)[:, first]
        assert torch.equal(history.get(keys.CORRECTION)[:, first, :-1], label.unsqueeze(1).expand(B, k - 1))
        assert torch.equal(history.get(keys.OBJECT)[:, first], data.get(keys.OBJECT)[:, first].unsqueeze(1).expand(B, k))
        assert (history.get(keys.CORRECTION)[:, first, -1] == -1).all() and bool(history.get(keys.VALID).all())
    # the second episode's windows never reach into the first: their oldest position is the episode's first step
    assert torch.equal(history.get(keys.OBJECT)[:, n + 1, 0], data.get(keys.OBJECT)[:, n])
    steps, index = agent.models.shared_steps(data)  # the same steps, each window clamped at its episode's start
    for i, key in enumerate(HISTORY_KEYS):
        assert torch.equal(steps.get(str(i))[:, index], data.get(key)), key
    assert agent.models.shared_steps(data.exclude(keys.STEP_INDEX)) is None  # not a sliding window: not assumed
    assert_shared_steps_fine_tune_alike(agent.models, data, 2)


def test_the_authors_step_table_acts_with_psi_in_the_first_episode_then_with_the_fine_tuned_means_per_step(transformer):
    """Their evaluators' acting (issue 16, fact 10): in the first episode after a reset, psi at every decision (the
    same decisions as ours); after each fine-tuning, for each step index the mean of the person's fine-tuned
    model's theta_hat over their kept decisions at that step index (written out here on a plain copy of each
    person's model); between fine-tunings psi runs at no decision, and a new person of a block (next_person) meets
    the last person's table."""
    theirs = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=1, acting="step_table")
    ours = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=1)
    first = {}
    for name, agent in (("theirs", theirs), ("ours", ours)):
        agent.begin()
        first[name], _ = play_episode(make_env(), agent)
        agent.end_episode()
    for a, b in zip(first["theirs"], first["ours"]):
        assert torch.equal(a[keys.ACTION], b[keys.ACTION]) and torch.equal(a[keys.THETA_HAT], b[keys.THETA_HAT])
    theirs.flush()
    calls = theirs.psi_calls
    n = make_env().preset.horizon
    for person in range(B):
        model = copy.deepcopy(transformer).eval()
        model.load_state_dict(theirs.person_state(person))
        row = theirs.data[person]
        with torch.no_grad():
            theta = model(row.select(*model.in_keys))[keys.THETA_HAT]  # (T, O, L)
        for step in range(n):
            expected = theta[row.get(keys.STEP_INDEX) == step].mean(0)
            torch.testing.assert_close(theirs.table[person, step], expected, rtol=1e-5, atol=1e-6)
    env = make_env()
    env.reset()
    stepped, _ = play_episode(env, theirs)
    assert theirs.psi_calls == calls  # no psi at the decisions between fine-tunings
    rows = torch.arange(B)
    for td in stepped:
        assert torch.equal(td[keys.THETA_HAT], theirs.table[rows, td[keys.STEP_INDEX]])
    table = theirs.table.clone()
    theirs.end_episode()
    theirs.flush()
    assert not torch.equal(theirs.table, table)  # every_episode: remade after the second episode's fine-tuning
    theirs.next_person()  # a block's next person: acts with the last person's table, no psi, until it fine-tunes
    stepped, _ = play_episode(make_env(seed=1), theirs)
    assert theirs.psi_calls == calls and torch.equal(stepped[0][keys.THETA_HAT], theirs.table[rows, 0])
    theirs.new_person()  # a reset: psi at the decisions of the first episode again
    play_episode(make_env(), theirs)
    assert theirs.psi_calls == calls + n
    with pytest.raises(ValueError, match="acting"):
        OnlineTransformerAgent(transformer, B, acting="table")
