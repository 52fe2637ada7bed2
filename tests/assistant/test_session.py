"""The session object is the study's agent: side by side on one simulated person, identical proposals."""

import json

import pytest
import torch
from tensordict import TensorDict

from blrhac_rl import keys
from blrhac_rl.agents.methods import AgentParams, make_agent
from blrhac_rl.assistant import Assistant, SessionError
from blrhac_rl.envs.runner import run_episode
from blrhac_rl.envs.torchrl_env import SurfaceRearrangementEnv
from blrhac_rl.population import make_population
from blrhac_rl.presets import load_preset


#: the params a method needs beyond the defaults (the posterior's prior precision)
PARAMS = {"blrhac_bayes": AgentParams(bayes_precision=0.3)}


def rack_of(td) -> list[int]:
    """The episode's objects (types) from the first observation's ``remaining`` counts."""
    counts = td.get(keys.REMAINING)[0].tolist()
    return [o for o, c in enumerate(counts) for _ in range(c)]


def side_by_side(method, checkpoint, episodes=4, seed=3, person=2):
    """Drive the study's agent (via make_agent) through the env and a session with the same person's choices;
    returns both proposal sequences and the session."""
    preset = load_preset("kitchen")
    population = make_population(preset, 0)
    env = SurfaceRearrangementEnv(preset, batch_size=1, seed=11, split="test", population=population)
    agent = make_agent(method, preset, 1, checkpoints={"transformer-prior": checkpoint}, seed=seed, params=PARAMS.get(method))
    session = Assistant(preset, method=method, checkpoint=checkpoint, params=PARAMS.get(method)).session(seed=seed)
    theta = population["test"].theta[person : person + 1]
    study, served = [], []

    def on_step(t, td):
        if t == 0:
            session.begin_episode(rack_of(td))
        proposal = session.propose(int(td.get(keys.OBJECT)[0]))
        logits = td.get(keys.LOGITS)[0]
        assert proposal.scores == {l: float(logits[l]) for l in range(preset.num_locations) if td.get(keys.ACTION_MASK)[0, l]}
        study.append(int(td.get(keys.ACTION)[0]))
        served.append(proposal.location)
        session.correct(int(td.get(("next", keys.CORRECTION))[0]))

    agent.begin()
    for _ in range(episodes):
        run_episode(env, agent.act, TensorDict({keys.THETA: theta}, [1]), learn=agent.learn, on_step=on_step)
        agent.end_episode()
        session.end_episode()
    return study, served, session, agent


@pytest.mark.parametrize("method", ["blrhac", "linear", "blrhac_bayes"])
def test_session_proposes_what_the_study_agent_proposes(method, kitchen_checkpoint):
    study, served, session, agent = side_by_side(method, kitchen_checkpoint)
    assert served == study
    assert len(served) == 4 * 8 and session.episodes == 4
    assert json.loads(json.dumps(session.state_dict()))  # JSON all the way down
    if method == "blrhac":
        assert session.agent.psi_calls == 8  # psi ran during the warm-up episode only (the paper's schedule)
        assert torch.equal(session.agent.delta, agent.delta)
        assert session.agent.psi is session.assistant.model  # one read-only psi shared by all sessions


@pytest.mark.parametrize("method", ["blrhac", "linear", "blrhac_bayes"])
def test_state_dict_round_trip_continues_exactly(method, kitchen_checkpoint):
    """Save mid-episode (during BLR-HAC's warm-up too), restore into a fresh session: the same proposals follow."""
    preset = load_preset("kitchen")
    assistant = Assistant(preset, method=method, checkpoint=kitchen_checkpoint, params=PARAMS.get(method))
    gen = torch.Generator().manual_seed(0)
    plays = [(torch.randint(12, (8,), generator=gen).tolist(), torch.randperm(8, generator=gen).tolist()) for _ in range(3)]

    def play(session, start=0, stop=None, cut=None):
        out = []
        for e, (rack, where) in enumerate(plays[start:stop], start):
            if not session.in_episode:
                session.begin_episode(rack)
            for t in range(len(session.placed), 8):
                if (e, t) == cut:
                    return out
                out.append(session.propose(rack[t]).location)
                session.correct(where[t])
            session.end_episode()
        return out

    whole = play(assistant.session(seed=5))
    for cut in [(0, 3), (1, 0), (2, 5)]:
        first = assistant.session(seed=5)
        before = play(first, cut=cut)
        state = json.loads(json.dumps(first.state_dict()))
        assert len(json.dumps(state)) < 64_000  # kilobytes, no model weights
        restored = assistant.restore(state)
        assert before + play(restored, start=cut[0]) == whole, cut


def test_bad_calls_name_the_field_and_change_nothing(kitchen_checkpoint):
    session = Assistant("kitchen", checkpoint=kitchen_checkpoint).session()
    with pytest.raises(SessionError, match="object: no episode"):
        session.propose(0)
    with pytest.raises(SessionError, match="rack: expected 8 objects"):
        session.begin_episode([0, 1])
    with pytest.raises(SessionError, match=r"rack: expected a list of object types"):
        session.begin_episode([0, 1, 2, 3, 4, 5, 6, 99])
    session.begin_episode([0, 0, 1, 2, 3, 4, 5, 6])
    state = json.dumps(session.state_dict())
    with pytest.raises(SessionError, match="location: no pending proposal"):
        session.correct(0)
    with pytest.raises(SessionError, match="object 7 is not on the rack"):
        session.propose(7)
    with pytest.raises(SessionError, match="object: expected an object type"):
        session.propose(True)
    assert json.dumps(session.state_dict()) == state
    proposal = session.propose(0)
    assert session.propose(0) == proposal  # asking again returns the pending proposal
    with pytest.raises(SessionError, match="a proposal for object 0 is pending"):
        session.propose(1)
    session.correct(proposal.location)
    session.propose(0)
    with pytest.raises(SessionError, match=f"location {proposal.location} is occupied"):
        session.correct(proposal.location)
    with pytest.raises(SessionError, match="location: expected a location"):
        session.correct(8)
    with pytest.raises(SessionError, match="still on the rack"):
        session.end_episode()


def test_assistant_refuses_a_missing_or_foreign_checkpoint(kitchen_checkpoint):
    from blrhac_rl.errors import ConfigError

    with pytest.raises(ConfigError, match="checkpoint: the blrhac method needs"):
        Assistant("kitchen")
    with pytest.raises(ConfigError, match="preset"):
        Assistant("small", checkpoint=kitchen_checkpoint)
    with pytest.raises(ConfigError, match="method: expected one of"):
        Assistant("kitchen", method="online_transformer", checkpoint=kitchen_checkpoint)


@pytest.mark.parametrize("field, value, match", [
    ("history_padding", "first_step", "first-step padding"), ("rack", "first_sequence", "authors' rack"),
])
def test_assistant_refuses_a_psi_trained_with_an_option_a_person_cannot_serve(kitchen_checkpoint, tmp_path, field, value, match):
    """Issue 16: the authors' padding puts the person's correction in psi's window before the agent acts; their
    rack needs a split's first sequence. A checkpoint trained either way is refused before any session."""
    from blrhac_rl.checkpoint import save_checkpoint
    from blrhac_rl.errors import ConfigError

    payload = torch.load(kitchen_checkpoint, weights_only=True)
    payload["signature"]["model"][field] = value
    theirs = save_checkpoint(tmp_path / "best.pt", {k: v for k, v in payload.items() if k != "format_version"})
    with pytest.raises(ConfigError, match=match):
        Assistant("kitchen", checkpoint=theirs)


def test_a_session_of_a_preset_with_capacities_is_the_study_agent_on_the_envs_observations(shelves_preset, shelves_checkpoint):
    """SHELVES (3 locations of 2 places, 5 objects): the session's observation is the env's (rack of 6 cells,
    free places, vacancy), its proposals the study agent's, and a full location is refused by name."""
    preset = load_preset(shelves_preset)
    population = make_population(preset, 0)
    env = SurfaceRearrangementEnv(preset, batch_size=1, seed=11, split="test", population=population)
    agent = make_agent("blrhac", preset, 1, checkpoints={"transformer-prior": shelves_checkpoint}, seed=3)
    session = Assistant(preset, method="blrhac", checkpoint=shelves_checkpoint).session(seed=3)
    study, served = [], []

    def on_step(t, td):
        if t == 0:
            session.begin_episode(rack_of(td))
        obj = int(td.get(keys.OBJECT)[0])
        seen = session.observation(obj)
        for key in (keys.ACTION_MASK, keys.FREE, keys.RACK, keys.REMAINING, keys.STEP_INDEX):
            assert torch.equal(seen[key], td.get(key)), key
        study.append(int(td.get(keys.ACTION)[0]))
        served.append(session.propose(obj).location)
        session.correct(int(td.get(("next", keys.CORRECTION))[0]))

    agent.begin()
    for person in range(3):
        theta = population["test"].theta[person : person + 1]
        run_episode(env, agent.act, TensorDict({keys.THETA: theta}, [1]), learn=agent.learn, on_step=on_step)
        agent.end_episode()
        session.end_episode()
    assert served == study and len(served) == 15
    session.begin_episode([0, 1, 2, 3, 0])
    for obj in (0, 1):
        session.propose(obj)
        session.correct(2)
    assert session.free == [2, 2, 0] and session.occupancy == [0, 0, 0, 0, 1, 2]
    session.propose(2)
    assert 2 not in session.pending.scores  # a full location is no option
    with pytest.raises(SessionError, match="location: location 2 is full"):
        session.correct(2)
    session.correct(0)  # the session is unchanged by the refusal: the pending object still goes elsewhere
    state = json.loads(json.dumps(session.state_dict()))
    assert session.assistant.restore(state).free == session.free == [1, 2, 0]
