"""The Gymnasium reference env: Gymnasium's API, its own checks, and step-for-step agreement with the TorchRL env."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict

from blrhac_rl import keys, make_env, make_population
from blrhac_rl.envs import SurfaceRearrangementGymEnv, register_envs
from blrhac_rl.envs.gym_env import ENV_ID
from blrhac_rl.person import draw_objects
from blrhac_rl.presets import PresetError, available_presets, load_preset
from capacity_presets import CAPACITY_IDS, CAPACITY_PRESETS, MIXED, SHELVES, cells

SHIPPED = available_presets()
SHORT = load_preset("small").replace(name="small_short", num_instances=3, replacement=False)
PRESETS = [*SHIPPED, SHORT, *CAPACITY_PRESETS]
PRESET_IDS = [*SHIPPED, "small_short", *CAPACITY_IDS]
OBS_KEYS = {keys.OBJECT, keys.ACTION_MASK, keys.FREE, keys.RACK, keys.REMAINING, keys.STEP_INDEX}


@pytest.mark.parametrize("name", SHIPPED)
def test_env_checker(name):
    check_env(gymnasium.make(ENV_ID, preset=name).unwrapped)
    for seed in range(3):
        check_env(SurfaceRearrangementGymEnv(name, seed=seed), skip_render_check=True)


@pytest.mark.parametrize("preset", [SHORT, *CAPACITY_PRESETS], ids=["small_short", *CAPACITY_IDS])
def test_env_checker_short_episodes_and_capacities(preset):
    check_env(SurfaceRearrangementGymEnv(preset, seed=0), skip_render_check=True)


def test_make_after_import():
    env = gymnasium.make(ENV_ID, preset="medium", split="test_far", seed=1)
    obs, info = env.reset(seed=0)
    assert isinstance(env.unwrapped, SurfaceRearrangementGymEnv)
    assert env.unwrapped.split == "test_far"
    assert obs[keys.RACK].shape == (10,)
    register_envs()
    assert gymnasium.make(ENV_ID).unwrapped.preset.name == "small"


def _fresh_python(code):
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_make_without_importing_the_package_first():
    """Gymnasium >= 1.0 no longer loads ``gymnasium.envs`` plugins, so the module-prefixed id is the route."""
    out = _fresh_python(
        "import sys, gymnasium\n"
        "assert 'blrhac_rl' not in sys.modules\n"
        f"env = gymnasium.make('blrhac_rl:{ENV_ID}', preset='kitchen')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, obs['remaining'].shape[0])\n"
    )
    assert out.split() == ["SurfaceRearrangementGymEnv", "12"]


def test_spaces():
    env = SurfaceRearrangementGymEnv("kitchen")
    space = env.observation_space
    assert set(space.spaces) == OBS_KEYS
    assert space[keys.OBJECT].n == 12 and space[keys.STEP_INDEX].n == 9
    assert space[keys.ACTION_MASK].n == 8 and space[keys.ACTION_MASK].dtype == np.int8
    assert list(space[keys.RACK].nvec) == [13] * 8 and list(space[keys.FREE].nvec) == [2] * 8
    assert space[keys.REMAINING].shape == (12,) and space[keys.REMAINING].dtype == np.int64
    assert space[keys.REMAINING].high.max() == 8 and space[keys.REMAINING].low.min() == 0
    assert env.action_space.n == 8
    mixed = SurfaceRearrangementGymEnv(MIXED).observation_space
    assert list(mixed[keys.RACK].nvec) == [6] * 9 and list(mixed[keys.FREE].nvec) == [3, 2, 4, 2, 3]
    assert mixed[keys.STEP_INDEX].n == 10 and mixed[keys.ACTION_MASK].n == 5


@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_episode_semantics(preset):
    """Reward is 1 iff a_r == a_c; the object always ends at a_c; N placements terminate the episode."""
    env = SurfaceRearrangementGymEnv(preset, seed=0)
    n, o, l = env.preset.horizon, env.preset.num_objects, env.preset.num_locations
    capacity = np.array(env.preset.capacities)
    rng = np.random.default_rng(0)
    rewards = []
    for _ in range(3):
        obs, info = env.reset()
        assert set(obs) == OBS_KEYS and keys.THETA not in info
        assert obs[keys.ACTION_MASK].all() and not obs[keys.RACK].any() and obs[keys.REMAINING].sum() == n
        np.testing.assert_array_equal(obs[keys.FREE], capacity)
        for t in range(n):
            expert = rng.random() < 0.5
            action = env.pending_correction if expert else int(rng.choice(np.flatnonzero(obs[keys.ACTION_MASK])))
            before = obs
            obs, reward, terminated, truncated, info = env.step(action)
            assert obs in env.observation_space
            assert set(info) == {keys.CORRECTION, keys.REGRET, keys.OBJECT}
            corr = info[keys.CORRECTION]
            assert info[keys.OBJECT] == before[keys.OBJECT]
            assert reward == float(action == corr)
            assert info[keys.REGRET] >= 0 and (info[keys.REGRET] == 0) == (action == corr)
            assert before[keys.ACTION_MASK][corr] == 1 and obs[keys.FREE][corr] == before[keys.FREE][corr] - 1
            assert obs[keys.ACTION_MASK][corr] == (obs[keys.FREE][corr] > 0)
            # the object takes the first free place of a_c; every other cell stays as it was
            taken = capacity[corr] - before[keys.FREE][corr]
            placed = obs[keys.RACK][cells(env.preset, corr)]
            assert placed[taken] == before[keys.OBJECT] + 1 and (placed[taken + 1 :] == 0).all()
            changed = np.flatnonzero(obs[keys.RACK] != before[keys.RACK])
            assert changed.tolist() == [cells(env.preset, corr).start + taken]
            assert obs[keys.REMAINING][before[keys.OBJECT]] == before[keys.REMAINING][before[keys.OBJECT]] - 1
            assert obs[keys.STEP_INDEX] == t + 1
            assert terminated == (t == n - 1) and truncated is False
            rewards.append(reward)
        assert (obs[keys.RACK] > 0).sum() == n and obs[keys.REMAINING].sum() == 0
        assert obs[keys.FREE].sum() == capacity.sum() - n and obs[keys.RACK].max() <= o
        np.testing.assert_array_equal(obs[keys.ACTION_MASK], obs[keys.FREE] > 0)
        full = [loc for loc in range(l) if (obs[keys.RACK][cells(env.preset, loc)] > 0).all()]
        assert full == np.flatnonzero(obs[keys.FREE] == 0).tolist()
    assert 0 < np.mean(rewards) < 1


def test_sampled_actions_are_always_legal():
    env = SurfaceRearrangementGymEnv("medium", seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        env.reset()
        terminated = False
        while not terminated:
            _, _, terminated, _, _ = env.step(env.action_space.sample())
    assert env.action_space.sample(mask=np.eye(10, dtype=np.int8)[3]) == 3


def test_theta_never_in_observation_or_info():
    env = SurfaceRearrangementGymEnv("small", seed=0)
    theta = np.arange(25, dtype=np.float32).reshape(5, 5)
    obs, info = env.reset(options={keys.THETA: theta})
    assert keys.THETA not in obs and keys.THETA not in info
    assert not any(np.shares_memory(v, theta) for v in obs.values() if isinstance(v, np.ndarray))
    np.testing.assert_array_equal(env.theta, theta)


def test_seeding():
    def episode(env, **reset):
        obs, _ = env.reset(**reset)
        out = [obs[keys.OBJECT], env.preference_id]
        for _ in range(5):
            obs, *_ = env.step(env.pending_correction)
            out.append(obs[keys.OBJECT])
        return out, obs[keys.RACK].tolist()

    assert episode(SurfaceRearrangementGymEnv(seed=4)) == episode(SurfaceRearrangementGymEnv(seed=4))
    assert episode(SurfaceRearrangementGymEnv(seed=4)) != episode(SurfaceRearrangementGymEnv(seed=5))
    env = SurfaceRearrangementGymEnv()
    assert episode(env, seed=9) == episode(env, seed=9) != episode(env, seed=10)


def test_random_people_come_from_the_split():
    env = SurfaceRearrangementGymEnv("small", split="test", seed=0)
    ids = set()
    for _ in range(30):
        _, info = env.reset()
        ids.add(info[keys.PREFERENCE_ID])
        np.testing.assert_array_equal(env.theta, env.population["test"].theta[env.preference_id].numpy())
    assert len(ids) > 15 and max(ids) < 100


def test_preference_id_matches_the_torchrl_env():
    """Same seed, same population: a preference id means the same person in both envs."""
    gym_env = SurfaceRearrangementGymEnv("medium", split="eval", seed=3)
    torch_env = make_env("medium", batch_size=2, seed=3, split="eval")
    torch_env.reset(TensorDict({keys.PREFERENCE_ID: torch.tensor([7, 61])}, batch_size=[2]))
    for row, pref in enumerate((7, 61)):
        _, info = gym_env.reset(options={keys.PREFERENCE_ID: pref})
        assert info[keys.PREFERENCE_ID] == pref == gym_env.preference_id
        np.testing.assert_array_equal(gym_env.theta, torch_env.theta[row].numpy())


def test_explicit_population():
    pop = make_population("small", 11)
    env = SurfaceRearrangementGymEnv("small", population=pop, seed=0)
    env.reset(options={keys.PREFERENCE_ID: 5})
    np.testing.assert_array_equal(env.theta, pop["train"].theta[5].numpy())


def test_objects_option_and_no_replacement_draws():
    env = SurfaceRearrangementGymEnv("small", seed=0)
    obs, _ = env.reset(options={keys.OBJECTS: [4, 4, 4, 0, 1]})
    np.testing.assert_array_equal(obs[keys.REMAINING], [1, 1, 0, 0, 3])
    short = SurfaceRearrangementGymEnv(SHORT, seed=0)
    for _ in range(20):
        obs, _ = short.reset()
        assert obs[keys.REMAINING].max() == 1 and obs[keys.REMAINING].sum() == 3


# ---------------------------------------------------------------------------------------------- errors
def _started(preset="small"):
    env = SurfaceRearrangementGymEnv(preset, seed=0)
    env.reset()
    return env


@pytest.mark.parametrize(
    "action, match", [(5, "out of range"), (-1, "out of range"), (1.0, "integer"), ("2", "integer")]
)
def test_bad_action(action, match):
    with pytest.raises(ValueError, match=f"action: .*{match}"):
        _started().step(action)


def test_numpy_actions_are_accepted():
    env = _started()
    env.step(np.int64(env.pending_correction))
    env.step(np.array(env.pending_correction))


def test_occupied_location():
    env = _started()
    taken = env.pending_correction
    env.step(taken)
    with pytest.raises(ValueError, match=f"action: location {taken} is occupied"):
        env.step(taken)


def test_a_location_takes_objects_until_its_capacity():
    """theta makes every object want location 0 (capacity 2): two go there, then it is full and they go to 1."""
    env = SurfaceRearrangementGymEnv(SHELVES, seed=0)
    theta = np.tile(np.array([3.0, 2.0, 1.0], dtype=np.float32), (4, 1))
    obs, _ = env.reset(options={keys.THETA: theta, keys.OBJECTS: [0, 1, 2, 3, 0]})
    wanted = []
    for _ in range(5):
        wanted.append(env.pending_correction)
        obs, *_ = env.step(env.pending_correction)
    assert wanted == [0, 0, 1, 1, 2]
    np.testing.assert_array_equal(obs[keys.FREE], [0, 0, 1])
    np.testing.assert_array_equal(obs[keys.ACTION_MASK], [0, 0, 1])
    assert (obs[keys.RACK] > 0).tolist() == [True, True, True, True, True, False]
    env.reset(options={keys.THETA: theta})
    env.step(0)
    env.step(0)  # location 0 has two places: a second object fits
    with pytest.raises(ValueError, match="action: location 0 is occupied"):
        env.step(0)


def test_step_after_termination_and_before_reset():
    env = _started()
    for _ in range(5):
        env.step(env.pending_correction)
    with pytest.raises(ValueError, match="step: the episode is over"):
        env.step(0)
    with pytest.raises(ValueError, match=r"reset\(\) must be called"):
        SurfaceRearrangementGymEnv().step(0)


@pytest.mark.parametrize(
    "options, match",
    [
        ({keys.THETA: np.zeros((5, 4))}, r"theta: expected shape \(5, 5\)"),
        ({keys.THETA: np.zeros(25)}, "theta: expected shape"),
        ({keys.THETA: np.full((5, 5), np.nan)}, "theta: expected finite"),
        ({keys.THETA: np.full((5, 5), np.inf)}, "theta: expected finite"),
        ({keys.THETA: np.full((5, 5), 1e300)}, "theta: expected finite"),
        ({keys.THETA: np.full((5, 5), "a")}, "theta: expected real numbers"),
        ({keys.THETA: np.ones((5, 5), dtype=bool)}, "theta: expected real numbers"),
        ({keys.OBJECTS: [0, 1, 2]}, r"objects: expected 5 integer"),
        ({keys.OBJECTS: [0.0, 1.0, 2.0, 3.0, 4.0]}, "objects: expected 5 integer"),
        ({keys.OBJECTS: [0, 1, 2, 3, 5]}, r"objects: expected object types in \[0, 5\)"),
        ({keys.OBJECTS: [0, 1, 2, 3, -1]}, "objects: expected object types"),
        ({keys.PREFERENCE_ID: 1000}, r"preference_id: expected an id in \[0, 1000\)"),
        ({keys.PREFERENCE_ID: -1}, "preference_id: expected an id"),
        ({keys.PREFERENCE_ID: 1.5}, "preference_id: expected an integer"),
        ({keys.THETA: np.zeros((5, 5)), keys.PREFERENCE_ID: 0}, "options: give theta or preference_id"),
        ({"mode_id": 0}, "options: unknown key"),
    ],
)
def test_bad_reset_options(options, match):
    env = _started()
    before = env.theta
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    np.testing.assert_array_equal(env.theta, before)


def test_repeated_objects_without_replacement():
    env = SurfaceRearrangementGymEnv(SHORT, seed=0)
    with pytest.raises(ValueError, match="objects: preset draws without replacement"):
        env.reset(options={keys.OBJECTS: [1, 1, 2]})


def test_bad_constructor_arguments():
    with pytest.raises(PresetError, match="split"):
        SurfaceRearrangementGymEnv(split="validation")
    with pytest.raises(PresetError, match="population"):
        SurfaceRearrangementGymEnv("small", population=make_population("medium", 0))
    with pytest.raises(PresetError, match="unknown preset"):
        SurfaceRearrangementGymEnv("tiny")


# ------------------------------------------------------------------------------------------ equivalence
@pytest.mark.parametrize("preset", PRESETS, ids=PRESET_IDS)
def test_same_trajectories_as_the_torchrl_env(preset):
    """Same theta, objects and agent actions: the batched env and the reference env agree step for step."""
    preset = load_preset(preset)
    b, n = 4, preset.horizon
    gen = torch.Generator().manual_seed(21)
    theta = torch.rand((b, preset.num_objects, preset.num_locations), generator=gen) * 2 - 1
    objects = draw_objects(b, preset.num_objects, n, preset.replacement, gen)
    torch_env = make_env(preset, batch_size=b, seed=0)
    td = torch_env.reset(TensorDict({keys.THETA: theta, keys.OBJECTS: objects}, batch_size=[b]))

    # The agent: expert half the time, else a pseudo-random legal location.
    rng = np.random.default_rng(0)
    steps, regrets = [], []
    for _ in range(n):
        mask = td[keys.ACTION_MASK].numpy()
        random_legal = [int(rng.choice(np.flatnonzero(mask[i]))) for i in range(b)]
        expert = rng.random(b) < 0.5
        action = np.where(expert, torch_env.pending_correction.numpy(), random_legal)
        td.set(keys.ACTION, torch.as_tensor(action))
        td = torch_env.step(td)
        steps.append(td.clone())
        regrets.append(torch_env.last_regret.clone())
        td = torch_env.step_mdp(td)
    traj = torch.stack(steps, dim=1)
    regret = torch.stack(regrets, dim=1)
    assert traj["next", keys.DONE][:, -1].all()

    gym_env = SurfaceRearrangementGymEnv(preset, seed=123)
    for i in range(b):
        obs, _ = gym_env.reset(options={keys.THETA: theta[i].numpy(), keys.OBJECTS: objects[i].numpy()})
        for t in range(n):
            step = traj[i, t]
            _assert_same_obs(obs, step)
            obs, reward, terminated, truncated, info = gym_env.step(int(step[keys.ACTION]))
            nxt = step["next"]
            _assert_same_obs(obs, nxt)
            assert reward == float(nxt[keys.REWARD])
            assert info[keys.CORRECTION] == int(nxt[keys.CORRECTION])
            assert info[keys.OBJECT] == int(step[keys.OBJECT])
            assert info[keys.REGRET] == float(regret[i, t])
            assert terminated == bool(nxt[keys.DONE]) and not truncated
    rewards = traj["next", keys.REWARD]
    assert 0 < rewards.mean() < 1


def _assert_same_obs(obs, td):
    assert obs[keys.OBJECT] == int(td[keys.OBJECT])
    assert obs[keys.STEP_INDEX] == int(td[keys.STEP_INDEX])
    np.testing.assert_array_equal(obs[keys.ACTION_MASK], td[keys.ACTION_MASK].numpy().astype(np.int8))
    np.testing.assert_array_equal(obs[keys.RACK], td[keys.RACK].numpy())
    np.testing.assert_array_equal(obs[keys.FREE], td[keys.FREE].numpy())
    np.testing.assert_array_equal(obs[keys.REMAINING], td[keys.REMAINING].numpy())
