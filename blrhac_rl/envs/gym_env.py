"""The single-episode Gymnasium surface-rearrangement env: the readable reference for the batched TorchRL env.

It runs one episode at a time in numpy and asks :func:`~blrhac_rl.person.reference_choice` for the person's
(a_h, a_c) every step, so its behaviour can be read off the code; tests check the batched env gives the same
trajectories for the same theta, objects and actions.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from .. import keys
from ..person import reference_choice
from ..population import Population, make_population
from ..presets import SPLITS, Preset, PresetError, load_preset

ENV_ID = "blrhac_rl/SurfaceRearrangement-v0"
_RESET_OPTIONS = (keys.THETA, keys.OBJECTS, keys.PREFERENCE_ID)


class VacantDiscrete(spaces.Discrete):
    """Discrete(L) whose plain ``sample()`` draws a vacant location while the env has one.

    The env keeps :attr:`vacant` on its current action mask (as the batched env keeps its action spec's mask),
    so random agents and ``check_env`` only take legal actions, while an explicit illegal action still raises.
    """

    vacant: np.ndarray | None = None

    def sample(self, mask: np.ndarray | None = None, probability: np.ndarray | None = None) -> np.int64:
        if mask is None and probability is None and self.vacant is not None and self.vacant.any():
            mask = self.vacant.astype(np.int8)
        return super().sample(mask=mask, probability=probability)


class SurfaceRearrangementGymEnv(gym.Env):
    """One surface-rearrangement episode with one hidden preference theta (O, L).

    Each step the person has already picked the object a_h (``object``); the action places it at a location
    (a_r); the person then puts it where they want it, a_c (``info["correction"]``), which is where it ends in
    ``rack``. Reward is 1.0 when a_r == a_c; the episode terminates after N = ``preset.horizon`` placements.

    Location l holds ``preset.capacities[l]`` objects: the rack has one cell per place, location l's cells
    following those of locations 0..l-1, each location's filled in the order its objects arrive; ``free[l]``
    counts its free places and ``action_mask[l]`` says it has one.

    Args:
        preset: a preset name, YAML path or :class:`~blrhac_rl.presets.Preset`.
        split: the population split a reset draws people from when it names none.
        seed: seeds ``np_random`` (objects, preferences drawn, the person's ties and samples) until a reset
            passes its own seed, and, unless ``population`` is given, the population (0 when None), so
            ``preference_id`` means the same person as in ``make_env(preset, seed=seed)``.
        population: an explicit :class:`~blrhac_rl.population.Population`.

    ``reset(options=...)`` accepts ``theta`` (O, L), else ``preference_id`` (an index into ``split``), and
    ``objects`` (N,) to fix the instances. theta stays hidden: it is never in the observation.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        preset: str | Preset = "small",
        split: str = "train",
        seed: int | None = None,
        population: Population | None = None,
    ):
        self.preset = load_preset(preset)
        if split not in SPLITS:
            raise PresetError(f"split: expected one of {list(SPLITS)}, got {split!r}")
        if population is not None and population.preset != self.preset:
            raise PresetError(
                f"population: drawn for preset {population.preset.name!r}, not for {self.preset.name!r}"
            )
        self.split = split
        self.population = population if population is not None else make_population(self.preset, seed or 0)
        self._split_theta = self.population[split].theta.numpy().astype(np.float32)
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)

        o, l, n = self.preset.num_objects, self.preset.num_locations, self.preset.horizon
        self._capacity = np.array(self.preset.capacities, dtype=np.int64)
        self._first_cell = np.cumsum(self._capacity) - self._capacity  # location l's cells start here
        self.observation_space = spaces.Dict(
            {
                keys.OBJECT: spaces.Discrete(o),
                keys.ACTION_MASK: spaces.MultiBinary(l),
                keys.FREE: spaces.MultiDiscrete(self._capacity + 1),
                keys.RACK: spaces.MultiDiscrete([o + 1] * int(self._capacity.sum())),
                keys.REMAINING: spaces.Box(0, n, (o,), np.int64),
                keys.STEP_INDEX: spaces.Discrete(n + 1),
            }
        )
        self.action_space = VacantDiscrete(l)
        self._theta: np.ndarray | None = None

    # ------------------------------------------------------------------ state accessors
    @property
    def theta(self) -> np.ndarray:
        """The current hidden preference (O, L), float32 like the batched env's, so both rank pairs alike."""
        self._require_reset()
        return self._theta.copy()

    @property
    def preference_id(self) -> int:
        """Index in ``split`` of the current person, -1 when theta was given explicitly."""
        self._require_reset()
        return self._preference_id

    @property
    def pending_correction(self) -> int:
        """Where the person wants the current object: what an expert agent would do."""
        self._require_reset()
        return self._pending[1]

    def _require_reset(self) -> None:
        if self._theta is None:
            raise ValueError("reset() must be called before stepping or reading the state")

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(_RESET_OPTIONS)
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)}; expected some of {list(_RESET_OPTIONS)}")
        theta, pref = self._reset_theta(options)
        objects = self._reset_objects(options.get(keys.OBJECTS))

        self._theta, self._preference_id = theta, pref
        self._remaining = np.bincount(objects, minlength=self.preset.num_objects).astype(np.int64)
        self._free = self._capacity.copy()
        self._rack = np.zeros(int(self._capacity.sum()), dtype=np.int64)
        self._step_index = 0
        self._pending = self._choose()
        return self._observation(), {keys.PREFERENCE_ID: self._preference_id}

    def _reset_theta(self, options: dict[str, Any]) -> tuple[np.ndarray, int]:
        o, l = self.preset.num_objects, self.preset.num_locations
        theta = options.get(keys.THETA)
        pref = options.get(keys.PREFERENCE_ID)
        if theta is not None and pref is not None:
            raise ValueError("options: give theta or preference_id, not both")
        if theta is not None:
            theta = np.asarray(theta)
            if theta.shape != (o, l):
                raise ValueError(
                    f"theta: expected shape ({o}, {l}) for preset {self.preset.name!r}, got {theta.shape}"
                )
            if theta.dtype == bool or not np.issubdtype(theta.dtype, np.number) or np.iscomplexobj(theta):
                raise ValueError(f"theta: expected real numbers, got dtype {theta.dtype}")
            with np.errstate(over="ignore"):
                theta = theta.astype(np.float32)
            if not np.isfinite(theta).all():
                raise ValueError("theta: expected finite values (float32)")
            return theta, -1
        size = len(self._split_theta)
        if pref is None:
            pref = int(self.np_random.integers(size))
        elif isinstance(pref, (bool, np.bool_)) or not isinstance(pref, (int, np.integer)):
            raise ValueError(f"preference_id: expected an integer, got {pref!r}")
        if not 0 <= pref < size:
            raise ValueError(f"preference_id: expected an id in [0, {size}) of split {self.split!r}, got {pref}")
        return self._split_theta[pref].copy(), int(pref)

    def _reset_objects(self, objects: Any) -> np.ndarray:
        o, n = self.preset.num_objects, self.preset.horizon
        if objects is None:
            if self.preset.replacement:
                return self.np_random.integers(o, size=n)
            return self.np_random.permutation(o)[:n]
        objects = np.asarray(objects)
        if objects.shape != (n,) or not np.issubdtype(objects.dtype, np.integer):
            raise ValueError(
                f"objects: expected {n} integer object types of shape ({n},), got {objects.dtype} {objects.shape}"
            )
        if ((objects < 0) | (objects >= o)).any():
            raise ValueError(f"objects: expected object types in [0, {o}), got {objects.tolist()}")
        if not self.preset.replacement and len(set(objects.tolist())) < n:
            raise ValueError(f"objects: preset draws without replacement, but {objects.tolist()} repeats a type")
        return objects.astype(np.int64)

    # ------------------------------------------------------------------ step
    def step(self, action: Any):
        self._require_reset()
        l, n = self.preset.num_locations, self.preset.horizon
        if self._step_index >= n:
            raise ValueError(f"step: the episode is over after {n} placements; call reset()")
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise ValueError(f"action: expected an integer location, got {action!r}")
        action = int(action)
        if not 0 <= action < l:
            raise ValueError(f"action: location out of range [0, {l}), got {action}")
        if self._free[action] == 0:
            raise ValueError(
                f"action: location {action} is occupied (no free place); only locations with action_mask=1 are allowed"
            )

        obj, corr = self._pending
        reward = 1.0 if action == corr else 0.0
        regret = float(self._theta[obj, corr] - self._theta[obj, action])
        used = self._capacity[corr] - self._free[corr]  # places of corr already taken: the next one is this
        self._rack[self._first_cell[corr] + used] = obj + 1
        self._free[corr] -= 1
        self._remaining[obj] -= 1
        self._step_index += 1
        terminated = self._step_index >= n
        # A finished episode shows object 0, as the batched env does, so the observation stays in its space.
        self._pending = (0, 0) if terminated else self._choose()
        info = {keys.CORRECTION: corr, keys.REGRET: regret, keys.OBJECT: obj}
        return self._observation(), reward, terminated, False, info

    def _choose(self) -> tuple[int, int]:
        obj, loc = reference_choice(self.preset.person, self._theta, self._remaining, self._free > 0, self.np_random)
        return int(obj), int(loc)

    def _observation(self) -> dict[str, Any]:
        self.action_space.vacant = self._free > 0
        return {
            keys.OBJECT: np.int64(self._pending[0]),
            keys.ACTION_MASK: (self._free > 0).astype(np.int8),
            keys.FREE: self._free.copy(),
            keys.RACK: self._rack.copy(),
            keys.REMAINING: self._remaining.copy(),
            keys.STEP_INDEX: np.int64(self._step_index),
        }


def register_envs() -> None:
    """Register ``blrhac_rl/SurfaceRearrangement-v0`` with Gymnasium (idempotent; runs on ``import blrhac_rl``;
    without that import, ``gymnasium.make("blrhac_rl:blrhac_rl/SurfaceRearrangement-v0")`` imports it)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="blrhac_rl.envs.gym_env:SurfaceRearrangementGymEnv")
