"""The batched TorchRL env: specs, auto-reset, the person's rule on a given theta, resets and input checks."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ActionMask, TransformedEnv
from torchrl.envs.utils import check_env_specs

from blrhac_rl import keys, make_env, make_population
from blrhac_rl.person import draw_objects
from blrhac_rl.presets import PresetError, available_presets, load_preset
from capacity_presets import CAPACITY_IDS, CAPACITY_PRESETS, MIXED, SHELVES, cells

SHIPPED = available_presets()
#: N < L and no replacement: episodes end with locations still free.
SHORT = load_preset("small").replace(name="small_short", num_instances=3, replacement=False)
PRESETS = [*SHIPPED, SHORT, *CAPACITY_PRESETS]
PRESET_IDS = [*SHIPPED, "small_short", *CAPACITY_IDS]


def _preset(p):
    return load_preset(p)


def _random_theta(b, preset, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand((b, preset.num_objects, preset.num_locations), generator=gen) * 2 - 1


def _legal_actions(mask, gen):
    """One uniformly random vacant location per row."""
    return torch.multinomial(mask.float(), 1, generator=gen).squeeze(1)


def _run(env, td, steps, gen):
    """Step with random legal actions, auto-resetting; returns the stacked transitions (B, T)."""
    out = []
    for _ in range(steps):
        td.set(keys.ACTION, _legal_actions(td[keys.ACTION_MASK], gen))
        transition, td = env.step_and_maybe_reset(td)
        out.append(transition.clone())
    return torch.stack(out, dim=1)


def _assert_greedy(theta, traj):
    """Every (object, correction) of ``traj`` is the best (remaining type, vacant location) pair of theta."""
    b, t = traj.shape
    for i in range(b):
        for s in range(t):
            step = traj[i, s]
            allowed = (step[keys.REMAINING] > 0).unsqueeze(1) & step[keys.ACTION_MASK].unsqueeze(0)
            best = theta[i].masked_fill(~allowed, -torch.inf).flatten().argmax()
            l = theta.shape[2]
            pair = (int(step[keys.OBJECT]), int(step["next", keys.CORRECTION]))
            assert pair == (int(best) // l, int(best) % l)


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_check_env_specs(preset):
    check_env_specs(make_env(preset, batch_size=3, seed=0))
    check_env_specs(TransformedEnv(make_env(preset, batch_size=3, seed=0), ActionMask()))


@pytest.mark.parametrize("base", ["small", SHELVES], ids=["small", "shelves"])
@pytest.mark.parametrize("person", [{"pick": "uniform"}, {"temperature": 0.3}, {"pick": "uniform", "temperature": 0.3}])
def test_check_env_specs_stochastic_people(person, base):
    env = make_env(load_preset(base).replace(person=person), batch_size=3, seed=0)
    check_env_specs(env)
    rollout = env.rollout(12, break_when_any_done=False)
    assert rollout.shape == (3, 12)
    spec = env.full_observation_spec
    assert all(spec.is_in(rollout[:, t]["next"].select(*spec.keys())) for t in range(12))


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_rollout_past_horizon_auto_resets_every_n_steps(preset):
    preset = _preset(preset)
    n, b, o, l = preset.horizon, 4, preset.num_objects, preset.num_locations
    env = TransformedEnv(make_env(preset, batch_size=b, seed=1), ActionMask())
    rollout = env.rollout(3 * n + 2, break_when_any_done=False)
    assert rollout.shape == (b, 3 * n + 2)
    t = torch.arange(3 * n + 2)
    expected_done = ((t + 1) % n == 0).expand(b, -1)
    assert torch.equal(rollout["next", keys.DONE].squeeze(-1), expected_done)
    assert torch.equal(rollout["next", keys.TERMINATED].squeeze(-1), expected_done)
    assert not rollout["next", keys.TRUNCATED].any()
    assert torch.equal(rollout[keys.STEP_INDEX], (t % n).expand(b, -1))
    assert torch.equal(rollout["next", keys.STEP_INDEX], (t % n + 1).expand(b, -1))
    first = rollout[:, t % n == 0]
    assert first[keys.ACTION_MASK].all() and (first[keys.RACK] == 0).all()
    capacity = torch.tensor(preset.capacities)
    assert (first[keys.FREE] == capacity).all()
    assert (rollout["next", keys.FREE].sum(-1) == capacity.sum() - 1 - t % n).all()
    assert torch.equal(rollout[keys.ACTION_MASK], rollout[keys.FREE] > 0)
    assert (first[keys.REMAINING].sum(-1) == n).all()
    assert (rollout["next", keys.REMAINING].sum(-1) == n - 1 - t % n).all()
    assert ((rollout[keys.CORRECTION] == -1) == (t % n == 0)).all()
    assert ((rollout["next", keys.RACK] > 0).sum(-1) == t % n + 1).all()
    assert (rollout["next", keys.RACK] <= o).all()
    assert rollout[keys.ACTION_MASK].gather(-1, rollout[keys.ACTION].unsqueeze(-1)).all()
    assert rollout["next", keys.CORRECTION].max() < l and rollout["next", keys.CORRECTION].min() >= 0


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_theta_is_never_observed(preset):
    env = make_env(preset, batch_size=2, seed=0)
    rollout = env.rollout(2 * _preset(preset).horizon, break_when_any_done=False)
    names = {k if isinstance(k, str) else k[-1] for k in rollout.keys(True, True)}
    assert keys.THETA not in names and keys.THETA_HAT not in names
    assert keys.THETA not in {k if isinstance(k, str) else k[-1] for k in env.full_observation_spec.keys(True, True)}


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_reward_correction_regret_and_rack(preset):
    preset = _preset(preset)
    env = make_env(preset, batch_size=8, seed=2)
    traj = _run(env, env.reset(), 2 * preset.horizon, torch.Generator().manual_seed(0))
    nxt = traj["next"]
    action, corr = traj[keys.ACTION], nxt[keys.CORRECTION]
    assert torch.equal(nxt[keys.REWARD].squeeze(-1), (action == corr).float())
    # The object always ends where the person wants it, whatever the agent did: in the first free place of a_c.
    capacity = torch.tensor(preset.capacities)
    first_cell = capacity.cumsum(0) - capacity
    free_before = traj[keys.FREE].gather(-1, corr.unsqueeze(-1)).squeeze(-1)
    cell = first_cell[corr] + capacity[corr] - free_before
    placed = nxt[keys.RACK].gather(-1, cell.unsqueeze(-1)).squeeze(-1)
    assert torch.equal(placed, traj[keys.OBJECT] + 1)
    assert torch.equal(nxt[keys.FREE].gather(-1, corr.unsqueeze(-1)).squeeze(-1), free_before - 1)
    assert torch.equal(nxt[keys.ACTION_MASK], nxt[keys.FREE] > 0)
    assert (nxt[keys.RACK] != traj[keys.RACK]).sum(-1).eq(1).all()  # one cell changes per step


@pytest.mark.parametrize("preset", ["small", "large"])
def test_regret_is_hidden_state_read_as_last_regret(preset):
    """Regret is computed from theta, so it is no observation: not in the specs, not in the step output."""
    env = make_env(preset, batch_size=8, seed=2)
    assert keys.REGRET not in env.full_observation_spec.keys(True, True)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(env.preset.horizon):
        mask = td[keys.ACTION_MASK]
        action = torch.multinomial(mask.float(), 1, generator=gen).squeeze(1)
        obj, corr = td[keys.OBJECT], env.pending_correction.clone()
        theta = env.theta
        td = env.step(td.set(keys.ACTION, action))
        assert keys.REGRET not in td.keys(True, True) and ("next", keys.REGRET) not in td.keys(True, True)
        rows = torch.arange(8)
        assert torch.equal(env.last_regret, theta[rows, obj, corr] - theta[rows, obj, action])
        assert (env.last_regret[action == corr] == 0).all() and (env.last_regret[action != corr] > 0).all()
        td = env.step_mdp(td)


def test_expert_actions_earn_full_reward():
    env = make_env("medium", batch_size=5, seed=0)
    td = env.reset()
    for _ in range(10):
        td.set(keys.ACTION, env.pending_correction.clone())
        td = env.step(td)
        assert (td["next", keys.REWARD] == 1).all() and (env.last_regret == 0).all()
        td = env.step_mdp(td)


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_explicit_theta_and_objects_are_used(preset):
    preset = _preset(preset)
    b = 4
    theta = _random_theta(b, preset, seed=3)
    objects = draw_objects(b, preset.num_objects, preset.horizon, preset.replacement, torch.Generator().manual_seed(3))
    env = make_env(preset, batch_size=b, seed=0)
    td = env.reset(TensorDict({keys.THETA: theta, keys.OBJECTS: objects}, batch_size=[b]))
    assert torch.equal(env.theta, theta) and (env.preference_id == -1).all()
    assert torch.equal(td[keys.REMAINING], torch.nn.functional.one_hot(objects, preset.num_objects).sum(1))
    traj = _run(env, td, preset.horizon, torch.Generator().manual_seed(1))
    _assert_greedy(theta, traj)
    placed = torch.sort(traj[keys.OBJECT], dim=1).values
    assert torch.equal(placed, torch.sort(objects, dim=1).values)


def test_preference_id_reset():
    preset = load_preset("small")
    pop = make_population(preset, 7)
    env = make_env(preset, batch_size=3, seed=7, split="test_far")
    ids = torch.tensor([0, 42, 99])
    td = env.reset(TensorDict({keys.PREFERENCE_ID: ids}, batch_size=[3]))
    assert torch.equal(env.preference_id, ids)
    assert torch.equal(env.theta, pop["test_far"].theta[ids])
    _assert_greedy(env.theta, _run(env, td, 5, torch.Generator().manual_seed(0)))


def test_random_people_come_from_the_split():
    env = make_env("small", batch_size=64, seed=0, split="eval")
    env.reset()
    ids = env.preference_id
    assert ids.min() >= 0 and ids.max() < 100 and len(ids.unique()) > 30
    assert torch.equal(env.theta, env.population["eval"].theta[ids])


@pytest.mark.parametrize("explicit", [False, True])
def test_persist_preference_keeps_theta_across_auto_resets(explicit):
    preset = load_preset("small")
    b, n = 4, preset.horizon
    env = make_env(preset, batch_size=b, seed=5, persist_preference=True)
    theta = _random_theta(b, preset, seed=5)
    td = env.reset(TensorDict({keys.THETA: theta}, batch_size=[b]) if explicit else None)
    theta, pref = env.theta.clone(), env.preference_id.clone()
    traj = _run(env, td, 3 * n, torch.Generator().manual_seed(0))
    assert torch.equal(env.theta, theta) and torch.equal(env.preference_id, pref)
    _assert_greedy(theta, traj)
    assert not torch.equal(traj[:, 0][keys.OBJECT], traj[:, n][keys.OBJECT]) or not torch.equal(
        traj[:, n][keys.OBJECT], traj[:, 2 * n][keys.OBJECT]
    )


def test_without_persistence_auto_reset_draws_new_people():
    env = make_env("small", batch_size=8, seed=5)
    td = env.reset()
    first = env.preference_id.clone()
    _run(env, td, 5, torch.Generator().manual_seed(0))
    assert not torch.equal(env.preference_id, first)


def test_partial_reset_only_resets_masked_rows():
    preset = load_preset("medium")
    b = 4
    env = make_env(preset, batch_size=b, seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        td.set(keys.ACTION, _legal_actions(td[keys.ACTION_MASK], gen))
        td = env.step_mdp(env.step(td))
    before = td.clone()
    theta_before, pref_before = env.theta.clone(), env.preference_id.clone()
    mask = torch.tensor([True, False, True, False])
    # TorchRL's contract: a partial reset takes the current tensordict plus ``_reset``; unmasked rows keep it.
    td = env.reset(td.clone().set("_reset", mask.unsqueeze(-1)))
    assert torch.equal(td[keys.STEP_INDEX], torch.tensor([0, 3, 0, 3]))
    assert td[keys.ACTION_MASK][mask].all() and (td[keys.RACK][mask] == 0).all()
    assert (td[keys.REMAINING][mask].sum(-1) == 10).all()
    assert torch.equal(env.theta[~mask], theta_before[~mask])
    assert torch.equal(env.preference_id[~mask], pref_before[~mask])
    assert not torch.equal(env.theta[mask], theta_before[mask])
    # The env's own state agrees: the unmasked rows carry on from step 3 with their rack.
    td.set(keys.ACTION, _legal_actions(td[keys.ACTION_MASK], gen))
    td = env.step(td)
    nxt = td["next"]
    assert torch.equal(nxt[keys.STEP_INDEX], torch.tensor([1, 4, 1, 4]))
    assert ((nxt[keys.RACK] > 0).sum(-1) == torch.tensor([1, 4, 1, 4])).all()
    kept = before[keys.RACK][~mask]
    assert torch.equal(nxt[keys.RACK][~mask][kept > 0], kept[kept > 0])
    traj = _run(env, env.step_mdp(td), 6, gen)
    assert torch.equal(traj["next", keys.DONE].squeeze(-1)[:, -1], ~mask)


@pytest.mark.parametrize("base", ["small", SHELVES], ids=["small", "shelves"])
@pytest.mark.parametrize("person", [{}, {"pick": "uniform"}, {"temperature": 0.3}])
def test_rows_out_of_step_after_a_partial_reset(person, base):
    """Rows reset at different times finish at different steps; auto-reset must carry each one on (and, with
    capacities, each row's free places are its own)."""
    preset = load_preset(base).replace(person=person)
    b, n = 3, preset.horizon
    env = make_env(preset, batch_size=b, seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        td.set(keys.ACTION, _legal_actions(td[keys.ACTION_MASK], gen))
        td = env.step_mdp(env.step(td))
    td = env.reset(td.clone().set("_reset", torch.tensor([[True], [False], [False]])))
    traj = _run(env, td, 3 * n, gen)
    t = torch.arange(3 * n)
    done = traj["next", keys.DONE].squeeze(-1)
    assert torch.equal(done[0], (t + 1) % n == 0)
    assert torch.equal(done[1], (t + 3) % n == 0) and torch.equal(done[2], done[1])
    assert (traj["next", keys.REWARD].squeeze(-1) == (traj[keys.ACTION] == traj["next", keys.CORRECTION])).all()
    placed = (traj[keys.RACK] > 0).sum(-1)
    assert torch.equal(placed, traj[keys.STEP_INDEX]) and torch.equal(traj[keys.ACTION_MASK], traj[keys.FREE] > 0)
    assert torch.equal(traj[keys.FREE].sum(-1), preset.num_places - traj[keys.STEP_INDEX])


def test_partial_reset_with_explicit_theta():
    preset = load_preset("small")
    b = 3
    env = make_env(preset, batch_size=b, seed=0)
    env.reset()
    old = env.theta.clone()
    theta = _random_theta(b, preset, seed=9)
    mask = torch.tensor([False, True, False])
    env.reset(TensorDict({"_reset": mask.unsqueeze(-1), keys.THETA: theta}, batch_size=[b]))
    assert torch.equal(env.theta[1], theta[1])
    assert torch.equal(env.theta[~mask], old[~mask])
    assert env.preference_id[1] == -1 and (env.preference_id[~mask] >= 0).all()


def _policyless_rollout(seed, steps=12):
    # Random actions of a policy-less rollout come from torch's global RNG, so fix it: what is under test is
    # the env's own randomness (people, objects, ties), which must follow the env seed alone.
    torch.manual_seed(0)
    return make_env("small", batch_size=4, seed=seed).rollout(steps, break_when_any_done=False)


def test_same_seed_same_rollout_different_seed_different():
    a, b, c = _policyless_rollout(3), _policyless_rollout(3), _policyless_rollout(4)
    assert (a == b).all()
    assert not torch.equal(a["next", keys.RACK], c["next", keys.RACK])


def test_set_seed_restarts_the_stream():
    env = make_env("small", batch_size=4, seed=3)
    first = env.reset()
    theta = env.theta.clone()
    env.set_seed(3)
    again = env.reset()
    assert (first == again).all() and torch.equal(env.theta, theta)


def _stepped(preset="small", b=2):
    env = make_env(preset, batch_size=b, seed=0)
    return env, env.reset()


def test_action_out_of_range():
    env, td = _stepped()
    for bad in (5, -1):
        td.set(keys.ACTION, torch.tensor([0, bad]))
        with pytest.raises(ValueError, match=r"action: location out of range \[0, 5\)"):
            env.step(td)


def test_action_on_occupied_location():
    env, td = _stepped()
    td.set(keys.ACTION, env.pending_correction.clone())
    occupied = env.pending_correction.clone()
    td = env.step_mdp(env.step(td))
    td.set(keys.ACTION, occupied)
    with pytest.raises(ValueError, match="action: location is occupied"):
        env.step(td)


def test_step_after_episode_end():
    env = make_env("small", batch_size=2, seed=0)
    td = env.reset()
    for _ in range(5):
        td.set(keys.ACTION, env.pending_correction.clone())
        td = env.step_mdp(env.step(td))
    td.set(keys.ACTION, torch.tensor([0, 0]))
    with pytest.raises(RuntimeError, match="finished"):
        env.step(td)


def test_step_before_reset():
    env = make_env("small", batch_size=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(TensorDict({keys.ACTION: torch.tensor([0, 0])}, batch_size=[2]))


@pytest.mark.parametrize(
    "entries, field",
    [
        ({keys.THETA: torch.zeros(2, 6, 5)}, "theta"),
        ({keys.THETA: torch.zeros(2, 5)}, "theta"),
        ({keys.THETA: torch.full((2, 5, 5), float("nan"))}, "theta"),
        ({keys.THETA: torch.zeros(2, 5, 5, dtype=torch.int64)}, "theta"),
        ({keys.PREFERENCE_ID: torch.tensor([0, 1000])}, "preference_id"),
        ({keys.PREFERENCE_ID: torch.tensor([-1, 0])}, "preference_id"),
        ({keys.OBJECTS: torch.zeros(2, 4, dtype=torch.int64)}, "objects"),
        ({keys.OBJECTS: torch.full((2, 5), 5)}, "objects"),
        ({keys.OBJECTS: torch.zeros(2, 5)}, "objects"),
    ],
)
def test_bad_reset_inputs(entries, field):
    env = make_env("small", batch_size=2, seed=0)
    with pytest.raises(ValueError, match=field):
        env.reset(TensorDict(entries, batch_size=[2]))


def test_repeated_objects_without_replacement():
    env = make_env(SHORT, batch_size=2, seed=0)
    with pytest.raises(ValueError, match="objects: .*without replacement"):
        env.reset(TensorDict({keys.OBJECTS: torch.tensor([[0, 1, 2], [3, 3, 4]])}, batch_size=[2]))


def test_bad_constructor_arguments():
    with pytest.raises(PresetError, match="batch_size"):
        make_env("small", batch_size=0)
    with pytest.raises(PresetError, match="split"):
        make_env("small", split="validation")
    with pytest.raises(PresetError, match="population"):
        make_env("small", population=make_population("medium", 0))


def test_o_not_equal_l_kitchen():
    preset = load_preset("kitchen")
    env = make_env(preset, batch_size=16, seed=0)
    td = env.reset()
    assert td[keys.REMAINING].shape == (16, 12) and td[keys.ACTION_MASK].shape == (16, 8)
    theta = env.theta.clone()
    traj = _run(env, td, 8, torch.Generator().manual_seed(0))
    assert (traj["next", keys.RACK][:, -1] > 0).all()
    assert (traj["next", keys.REMAINING][:, -1] == 0).all()
    _assert_greedy(theta, traj)


def test_more_objects_than_locations():
    """SHELVES: 3 locations of 2 places, 5 objects: several objects share a location, one place stays free,
    and the person only ever chooses a location with a free place."""
    env = make_env(SHELVES, batch_size=64, seed=0)
    td = env.reset()
    assert td[keys.RACK].shape == (64, 6) and td[keys.FREE].shape == (64, 3) and (td[keys.FREE] == 2).all()
    theta = env.theta.clone()
    traj = _run(env, td, 5, torch.Generator().manual_seed(0))
    _assert_greedy(theta, traj)
    last = traj["next"][:, -1]
    assert last[keys.DONE].all() and (last[keys.FREE].sum(-1) == 1).all()
    assert ((last[keys.RACK] > 0).sum(-1) == 5).all() and (last[keys.ACTION_MASK].sum(-1) == 1).all()
    per_location = torch.stack([(last[keys.RACK][:, cells(SHELVES, l)] > 0).sum(-1) for l in range(3)], -1)
    assert torch.equal(per_location, 2 - last[keys.FREE])
    # a location holding 2 objects is refused to the agent
    env.reset()
    theta = torch.tensor([[3.0, 2.0, 1.0]]).expand(64, 4, 3)
    td = env.reset(TensorDict({keys.THETA: theta}, batch_size=[64]))
    for _ in range(2):
        td = env.step_mdp(env.step(td.set(keys.ACTION, torch.zeros(64, dtype=torch.long))))
    assert not td[keys.ACTION_MASK][:, 0].any() and (td[keys.FREE][:, 0] == 0).all()
    with pytest.raises(ValueError, match="action: location is occupied"):
        env.step(td.set(keys.ACTION, torch.zeros(64, dtype=torch.long)))


def test_fewer_instances_than_locations_without_replacement():
    env = make_env(SHORT, batch_size=32, seed=0)
    td = env.reset()
    assert (td[keys.REMAINING] <= 1).all() and (td[keys.REMAINING].sum(-1) == 3).all()
    traj = _run(env, td, 3, torch.Generator().manual_seed(0))
    last = traj["next"][:, -1]
    assert last[keys.DONE].all()
    assert (last[keys.ACTION_MASK].sum(-1) == 2).all() and ((last[keys.RACK] > 0).sum(-1) == 3).all()
    assert (traj[keys.OBJECT].sort(1).values.diff(dim=1) > 0).all()
