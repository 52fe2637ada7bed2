"""The methods registry and make_agent: methods by name, checkpoint checks, learning settings, population init."""

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.agents import METHODS, AgentParams, BLRHACAgent, LinearAgent, OnlineTransformerAgent, make_agent, population_theta
from blrhac_rl.agents.base import Agent
from blrhac_rl.agents.methods import GROUPS, identity, method_spec
from blrhac_rl.modules.backbones import BACKBONES
from blrhac_rl.modules.heads import HEADS
from blrhac_rl.checkpoint import CheckpointError
from blrhac_rl.data.live import LiveHistory
from blrhac_rl.evaluation.adaptation import Protocol, run_protocol, run_protocols, shared_episodes
from blrhac_rl.population import make_population
from blrhac_rl.envs.runner import run_episode
from blrhac_rl.envs.torchrl_env import SurfaceRearrangementEnv
from blrhac_rl.presets import load_preset

B = 3
SMALL = load_preset("small")


def test_linear_from_scratch_needs_no_checkpoint():
    agent = make_agent("linear", SMALL, B, params=AgentParams(update="logistic", lr=5.0))
    assert isinstance(agent, LinearAgent) and agent.lr == 5.0 and agent.loss.__class__.__name__ == "LogisticLoss"
    assert agent.update_rule == "logistic" and torch.equal(agent.theta_hat, torch.zeros(B, 5, 5))
    assert make_agent("linear", SMALL, B).lr == AgentParams().lr


def test_blrhac_and_online_transformer_load_the_transformer(checkpoints, transformer):
    params = AgentParams(schedule="once", update="logistic", lr=2.0, sgd_steps=3, ot_lr=1e-3)
    agent = make_agent("blrhac", SMALL, B, params=params, checkpoints=checkpoints)
    assert isinstance(agent, BLRHACAgent) and agent.schedule == "once" and agent.lr == 2.0
    assert make_agent("blrhac", SMALL, B, checkpoints=checkpoints, params=AgentParams(ot_lr=1e-2)).schedule == "warm_start"
    assert make_agent("blrhac_once", SMALL, B, checkpoints=checkpoints).schedule == "once"
    assert make_agent("blrhac_every_step", SMALL, B, checkpoints=checkpoints).schedule == "every_step"
    authors = make_agent("blrhac", SMALL, B, checkpoints=checkpoints, params=AgentParams(warm_start_init="authors", ot_lr=1e-3))
    assert authors.init == "authors" and authors.psi_lr == 1e-3 and authors.psi_steps == 5
    with pytest.raises(ValueError, match="adapt.ot_lr"):
        make_agent("online_transformer", SMALL, B, checkpoints=checkpoints)  # the study chooses it first
    for k, v in transformer.state_dict().items():
        assert torch.equal(agent.psi.state_dict()[k], v), k
    ot = make_agent("online_transformer", SMALL, B, params=params, checkpoints=checkpoints, seed=1)
    assert isinstance(ot, OnlineTransformerAgent) and ot.sgd_steps == 3 and ot.lr == 1e-3 and ot.heavy_update
    for name, v in ot.pretrained.flatten_keys(".").items():
        assert torch.equal(v, transformer.state_dict()[name]), name
    # the method's own name is accepted as the key too
    by_name = make_agent("blrhac", SMALL, B, checkpoints={"blrhac": checkpoints["transformer-prior"]})
    assert isinstance(by_name, BLRHACAgent)


def test_population_init_is_the_shallow_models_empty_history_estimate(checkpoints, shallow):
    agent = make_agent("linear_population", SMALL, B, checkpoints=checkpoints)
    theta = population_theta(shallow)
    assert theta.shape == (5, 5) and theta.abs().sum() > 0
    assert torch.equal(agent.theta_hat, theta.expand(B, 5, 5))
    # row o: the model on the first decision of an episode (empty rack, no past step) with current object o
    for o in range(5):
        obs = TensorDict(
            {
                keys.OBJECT: torch.tensor([o]),
                keys.RACK: torch.zeros(1, 5, dtype=torch.long),
                keys.REMAINING: torch.ones(1, 5, dtype=torch.long),
                keys.STEP_INDEX: torch.zeros(1, dtype=torch.long),
            },
            batch_size=[1],
        )
        window = LiveHistory(1, shallow.config.history, 5, 5).window(obs)
        assert window[keys.HISTORY, keys.VALID].sum() == 1
        torch.testing.assert_close(theta[o], shallow(window)["theta_hat"][0, o])


def test_refuses_a_checkpoint_of_the_wrong_backbone(checkpoints):
    wrong = checkpoints["shallow_linear-prior"]
    with pytest.raises(CheckpointError) as err:
        make_agent("blrhac", SMALL, B, checkpoints={"transformer-prior": wrong})
    message = str(err.value)
    assert str(wrong) in message and "backbone is 'shallow_linear', expected 'transformer'" in message
    assert "blrhac" in message
    with pytest.raises(CheckpointError, match="backbone is 'transformer', expected 'shallow_linear'"):
        make_agent("linear_population", SMALL, B, checkpoints={"linear_population": checkpoints["transformer-prior"]})


def test_refuses_a_checkpoint_made_for_another_preset(medium_checkpoint):
    for name in ("blrhac", "online_transformer"):
        with pytest.raises(CheckpointError) as err:
            make_agent(name, SMALL, B, checkpoints={"transformer-prior": medium_checkpoint})
        message = str(err.value)
        assert str(medium_checkpoint) in message and "preset is 'medium', expected 'small'" in message


def test_missing_or_broken_checkpoints(checkpoints, tmp_path):
    with pytest.raises(ValueError, match="needs a transformer/prior checkpoint.*'transformer-prior'"):
        make_agent("online_transformer", SMALL, B)
    with pytest.raises(ValueError, match="shallow_linear/prior"):
        make_agent("linear_population", SMALL, B, checkpoints={"transformer-prior": "x"})
    with pytest.raises(CheckpointError, match="does not exist"):
        make_agent("blrhac", SMALL, B, checkpoints={"transformer-prior": tmp_path / "nope.pt"})


def test_a_model_config_must_match_the_whole_architecture(checkpoints):
    from blrhac_rl.modules.model import ModelConfig

    trained = ModelConfig(backbone="transformer", head="prior", history=10, d_model=32, num_layers=1, num_heads=2)
    make_agent("blrhac", SMALL, B, checkpoints=checkpoints, model_config=trained)
    with pytest.raises(CheckpointError, match="model is"):
        make_agent("blrhac", SMALL, B, checkpoints=checkpoints, model_config=ModelConfig(history=10, d_model=64))


@pytest.mark.parametrize("lr", [0, 0.0, -1.0, math.nan, math.inf, True, "1"])
@pytest.mark.parametrize("field", ["lr", "ot_lr"])
def test_user_facing_lr_must_be_positive(field, lr):
    with pytest.raises(ValueError, match=f"adapt.{field}"):
        AgentParams(**{field: lr})


def test_unknown_names_and_the_registry():
    assert METHODS.names()[:3] == ["linear", "blrhac", "online_transformer"]  # the paper's three, first
    assert {METHODS[m].group for m in METHODS.names()[:3]} == {"paper"}
    for name, entry in METHODS.items():  # every entry, whatever the registry holds
        assert entry.group in GROUPS and entry.label and issubclass(entry.agent, Agent), name
        assert entry.checkpoint is None or (entry.checkpoint[0] in BACKBONES and entry.checkpoint[1] in HEADS), name
        assert set(entry.reads) <= {f.name for f in dataclasses.fields(AgentParams)}, name
    assert METHODS["linear"].checkpoint is None and METHODS["blrhac"].checkpoint == ("transformer", "prior")
    with pytest.raises(ValueError, match=r"unknown method 'blr'.*\['linear', 'blrhac', 'online_transformer'"):
        make_agent("blr", SMALL, B)


@pytest.mark.parametrize("method", METHODS.names())
def test_every_registered_method_adapts_in_the_protocol(method, method_checkpoints):
    """Every method of the registry (read at collection: a new entry is tested with no list to update) builds
    from its checkpoint, plays the stationary protocol and keeps its accuracies in [0, 1]."""
    params = AgentParams(ot_lr=1e-2, sgd_steps=1, bayes_precision=1.0)
    agent = make_agent(method, SMALL, 4, params=params, checkpoints=method_checkpoints, seed=0)
    assert isinstance(agent, METHODS[method].agent)
    result = run_protocol(agent, make_population(SMALL, 0), "test", Protocol("stationary", 2, 1), seed=0, num_people=4)
    assert result.accuracy.shape == (4, 3) and bool(((result.accuracy >= 0) & (result.accuracy <= 1)).all())


def test_a_method_with_settings_of_its_own_is_a_method_of_its_own(checkpoints):
    """``{name: blrhac, update: normalised}`` (``blrhac@update=normalised``): the study's params, its own over them."""
    spec = method_spec({"name": "blrhac", "update": "normalised", "lr": 5})
    assert spec == "blrhac@update=normalised@lr=5.0" == method_spec(spec)
    agent = make_agent(spec, SMALL, B, checkpoints=checkpoints)
    assert isinstance(agent, BLRHACAgent) and agent.update_rule == "normalised" and agent.lr == 5.0
    assert identity(spec, AgentParams()) == {"loss": "bc", "update": "normalised"}
    assert identity("online_transformer", AgentParams()) == {"loss": "bc", "update": "-"}
    with pytest.raises(ValueError, match=r"^adapt.methods\[2\].update: the method 'online_transformer' does not read update"):
        method_spec("online_transformer@update=logistic", "adapt.methods[2]")
    with pytest.raises(ValueError, match=r"^m.update: unknown update rule 'hinge'"):
        method_spec({"name": "linear", "update": "hinge"}, "m")
    with pytest.raises(CheckpointError, match="loss is 'bc', expected 'bc_smooth@epsilon=0.1'"):
        make_agent("blrhac@psi_pretraining=bc_smooth", SMALL, B, checkpoints=checkpoints)  # its psi is another loss's


def test_bad_schedule_and_update():
    with pytest.raises(ValueError, match="adapt.schedule"):
        AgentParams(schedule="never")
    with pytest.raises(ValueError, match="adapt.update.*'hebbian'"):
        AgentParams(update="hebbian")


@pytest.mark.parametrize("method", METHODS.names())
def test_both_settings_in_one_forked_run_equal_two_fresh_runs(method, checkpoints, request):
    """run_protocols plays the episodes before the switch once and forks: each setting's result is exactly what a
    fresh agent playing that setting alone gets, for every registered method (the Online Transformer's deferred
    SGD steps, Thompson sampling's draws included)."""
    preset, population = load_preset("small"), make_population("small", 0)
    params = AgentParams(ot_lr=1e-2, sgd_steps=2, bayes_precision=3.0)
    if METHODS[method].checkpoint == ("transformer", "prior_bayes"):
        checkpoints = {**checkpoints, "transformer-prior_bayes": request.getfixturevalue("bayes_checkpoint")}

    def fresh():
        return make_agent(method, preset, 12, params=params, checkpoints=checkpoints, seed=4)

    protocols = [Protocol("stationary", 5, 2), Protocol("nonstationary", 5, 2)]
    alone = [run_protocol(fresh(), population, "test", p, seed=3, num_people=12) for p in protocols]
    forked = run_protocols(fresh(), population, "test", protocols, seed=3, num_people=12)
    assert shared_episodes(protocols) == 3  # the warm-up and the two scored episodes before the switch
    for one, both in zip(alone, forked):
        assert torch.equal(one.accuracy, both.accuracy) and torch.equal(one.accuracy_choice, both.accuracy_choice)
    assert torch.equal(alone[1].partners, forked[1].partners) and forked[0].partners is None
    assert not torch.equal(forked[0].accuracy, forked[1].accuracy)  # the switch did happen in one branch only


@pytest.mark.parametrize("method", ["blrhac_every_step", "online_transformer"])
def test_a_psi_trained_on_the_authors_rack_is_shown_it_and_masks_by_the_true_one(rack_checkpoint, checkpoints, method):
    """Issue 16, fact 8 live: at every decision psi's window holds the object placed at each earlier step s of the
    episode in the cell the first sequence filled at s, its history the same, and vacancy is the true rack's."""
    first = torch.tensor([3, 0, 4, 1, 2])
    params = AgentParams(psi_rack="first_sequence", ot_lr=1e-3, sgd_steps=1)
    agent = make_agent(method, SMALL, B, params=params, checkpoints={"transformer-prior": rack_checkpoint}, first_sequence=first)
    population = make_population(SMALL, 0)
    env = SurfaceRearrangementEnv(SMALL, batch_size=B, seed=0, split="test", population=population)
    theta = TensorDict({keys.THETA: population["test"].theta[:B]}, batch_size=[B])
    placed, seen, shown = [], [], []

    def act(obs):
        window = agent.history.window(obs)
        t = int(obs[keys.STEP_INDEX][0])
        theirs = torch.zeros(B, 5, dtype=torch.long)
        for s, objects in enumerate(placed[:t]):
            theirs[:, first[s]] = objects + 1
        assert torch.equal(window[keys.RACK], theirs) and torch.equal(window[keys.HISTORY][keys.RACK][:, -1], theirs)
        if shown:  # the step before, this episode's or the last one's, as it was shown then
            assert torch.equal(window[keys.HISTORY][keys.RACK][:, -2], shown[-1])
        assert torch.equal(window[keys.ACTION_MASK], obs[keys.RACK] == 0)
        seen.append(not torch.equal(theirs, obs[keys.RACK]))
        placed.append(obs[keys.OBJECT].clone())
        shown.append(theirs)
        return agent.act(obs)

    for episode in range(2):
        placed.clear()
        run_episode(env, act, theta, learn=agent.learn)
        agent.end_episode()
    assert any(seen), "the authors' rack never differed from the true one"
    with pytest.raises(ValueError, match="first_sequence: psi was trained on the authors' rack"):
        make_agent(method, SMALL, B, params=params, checkpoints={"transformer-prior": rack_checkpoint})
    with pytest.raises(ValueError, match="adapt.psi_rack: .* trained on rack='episode'"):
        make_agent(method, SMALL, B, params=params, checkpoints=checkpoints, first_sequence=first)
    with pytest.raises(ValueError, match="first_sequence: only a psi under adapt.psi_rack=first_sequence"):
        make_agent("linear", SMALL, B, params=params, first_sequence=first)
