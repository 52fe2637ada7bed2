"""The batched TorchRL surface-rearrangement environment.

B episodes run in lock-step, each with its own hidden preference theta. Every step the simulated person has
already picked the object a_h (observed as ``object``); the agent places it at ``action`` (a_r); the person
corrects the placement so the object always ends at a_c (``next/correction``). Reward is 1 when a_r == a_c.
All episodes last N = ``preset.horizon`` steps, so a batch finishes together and auto-resets together.

A location holds ``preset.capacity`` objects (1 in the paper's presets). The observation shows the rack one
cell per place (:class:`~blrhac_rl.presets.Places`: S cells, location-major; S = L with capacity 1), the
vacancy mask ``action_mask`` (L,) (True while a location has a free place) and ``free`` (L,), the free places
per location.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .. import keys
from ..person import BatchedPerson, draw_objects, rank_pairs
from ..population import Population, make_population
from ..presets import SPLITS, Preset, PresetError, load_preset
from ..seeding import derive_seed


#: Tensor dtypes an action (a location index) may have: integers, never bool (a mask) or floating point.
_INDEX_DTYPES = (torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64)


class SurfaceRearrangementEnv(EnvBase):
    """Batch-locked TorchRL env of B surface-rearrangement episodes.

    Args:
        preset: a preset name, YAML path or :class:`~blrhac_rl.presets.Preset`.
        batch_size: B, the number of episodes run in parallel.
        seed: seeds the env's random stream (objects drawn, preferences drawn, person's ties and samples) and,
            unless ``population`` is given, the population.
        split: the population split people are drawn from when a reset names none.
        population: an explicit :class:`~blrhac_rl.population.Population` (default: drawn from ``seed``).
        persist_preference: keep each batch element's person across resets (a person doing episode after
            episode) instead of drawing a new one at every reset.
        device: where the env's tensors live.

    Observations: ``object`` (B,), ``action_mask`` (B, L), ``free`` (B, L), ``rack`` (B, S), ``remaining``
    (B, O), ``step_index`` (B,) and ``correction`` (B,), the last step's a_c (-1 after a reset).

    A reset tensordict may carry ``theta`` (B, O, L), or ``preference_id`` (B,) indexing ``split``, and
    ``objects`` (B, N) to fix the instances of the new episodes. theta stays hidden: it is part of the state
    and never an observation. The current people are readable as :attr:`theta` and :attr:`preference_id`
    (-1 for a person given as an explicit theta). Regret, theta[a_h, a_c] - theta[a_h, a_r], is computed from
    theta, so it is not an observation either: like the Gymnasium env's ``info``, the last step's regret is
    :attr:`last_regret` (B,), for evaluators. TorchRL's ``reset`` returns the input tensordict with the
    observations written into it, so a ``theta`` passed in comes back out: drive agents with
    :func:`~blrhac_rl.envs.runner.run_episode`, which strips it.
    """

    batch_locked = True

    def __init__(
        self,
        preset: str | Preset,
        batch_size: int = 1,
        seed: int = 0,
        split: str = "train",
        population: Population | None = None,
        persist_preference: bool = False,
        device: str | torch.device = "cpu",
    ):
        preset = load_preset(preset)
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise PresetError(f"batch_size: expected a positive integer, got {batch_size!r}")
        if split not in SPLITS:
            raise PresetError(f"split: expected one of {list(SPLITS)}, got {split!r}")
        if population is not None and population.preset != preset:
            raise PresetError(
                f"population: drawn for preset {population.preset.name!r}, not for {preset.name!r}"
            )
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.preset = preset
        self.places = preset.places
        self.split = split
        self.persist_preference = persist_preference
        self.population = population if population is not None else make_population(preset, seed)
        self._split_theta = self.population[split].theta.to(self.device)
        self._make_specs()
        self._person: BatchedPerson | None = None
        self._pending: tuple[torch.Tensor, torch.Tensor] | None = None
        self._split_ranks: tuple[torch.Tensor, torch.Tensor] | None = None
        self._ranks_seed = derive_seed(seed, "split_ranks")
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b, o, l, n = self.batch_size[0], self.preset.num_objects, self.preset.num_locations, self.preset.horizon
        shape = self.batch_size
        capacity = self.places.capacity_tensor.to(self.device).expand(b, l).clone()
        self.observation_spec = Composite(
            {
                keys.OBJECT: Categorical(o, shape=shape, dtype=torch.int64),
                keys.ACTION_MASK: Categorical(2, shape=(b, l), dtype=torch.bool),
                keys.FREE: Bounded(torch.zeros_like(capacity), capacity, shape=(b, l), dtype=torch.int64),
                keys.RACK: Categorical(o + 1, shape=(b, self.places.size), dtype=torch.int64),
                keys.REMAINING: Bounded(0, n, shape=(b, o), dtype=torch.int64),
                keys.STEP_INDEX: Bounded(0, n, shape=shape, dtype=torch.int64),
                keys.CORRECTION: Bounded(-1, l - 1, shape=shape, dtype=torch.int64),
            },
            shape=shape,
        )
        self.action_spec = Categorical(l, shape=shape, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(b, 1), dtype=torch.float32)
        flag = Categorical(2, shape=(b, 1), dtype=torch.bool)
        self.done_spec = Composite(
            {keys.DONE: flag, keys.TERMINATED: flag.clone(), keys.TRUNCATED: flag.clone()}, shape=shape
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        seed = 0 if seed is None else int(seed)
        self._generator = torch.Generator(device=self.device).manual_seed(derive_seed(seed, "env"))

    # ------------------------------------------------------------------ state accessors
    @property
    def theta(self) -> torch.Tensor:
        """The current hidden preferences (B, O, L)."""
        self._require_reset()
        return self._person.theta

    @property
    def preference_id(self) -> torch.Tensor:
        """Index in ``split`` of each current person (B,), -1 where theta was given explicitly."""
        self._require_reset()
        return self._preference_id

    @property
    def pending_correction(self) -> torch.Tensor:
        """Where the person wants the current object (B,): what an expert agent would do."""
        self._require_reset()
        return self._pending[1]

    def split_ranks(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Pair ranks of every person of the split (:func:`~blrhac_rl.person.rank_pairs`).

        Drawn once per env from its construction seed: a person's tie order is fixed when first met.
        """
        if self._split_ranks is None:
            gen = torch.Generator(device=self.device).manual_seed(self._ranks_seed)
            self._split_ranks = rank_pairs(self._split_theta, gen)
        return self._split_ranks

    def _require_reset(self) -> None:
        if self._person is None:
            raise RuntimeError("SurfaceRearrangementEnv: call reset() before stepping or reading the state")

    # ------------------------------------------------------------------ reset
    def _reset_inputs(self, tensordict: TensorDictBase | None, rows: torch.Tensor):
        """theta (R, O, L), preference ids (R,), objects (R, N) and pair ranks for the reset rows."""
        b, o, l, n = self.batch_size[0], self.preset.num_objects, self.preset.num_locations, self.preset.horizon
        td = tensordict if tensordict is not None else TensorDict({}, batch_size=self.batch_size)
        theta = td.get(keys.THETA, None)
        pref = td.get(keys.PREFERENCE_ID, None)
        ranks = None
        if theta is not None:
            theta = torch.as_tensor(theta, device=self.device)
            if theta.shape != (b, o, l):
                raise PresetError(
                    f"theta: expected shape ({b}, {o}, {l}) for preset {self.preset.name!r}, got {tuple(theta.shape)}"
                )
            if not theta.is_floating_point():
                raise PresetError(f"theta: expected floating-point values, got dtype {theta.dtype}")
            theta = theta[rows].to(torch.float32)
            if not torch.isfinite(theta).all():
                raise PresetError("theta: expected finite values (in float32)")
            pref = torch.full((len(rows),), -1, dtype=torch.int64, device=self.device)
            ranks = rank_pairs(theta, self._generator)
        elif pref is not None:
            pref = torch.as_tensor(pref, device=self.device).reshape(-1)
            if pref.shape != (b,) or pref.is_floating_point():
                raise PresetError(f"preference_id: expected {b} integer ids, got shape {tuple(pref.shape)}")
            size = self._split_theta.shape[0]
            if ((pref < 0) | (pref >= size)).any():
                raise PresetError(f"preference_id: expected ids in [0, {size}) of split {self.split!r}")
            pref = pref[rows].long()
            theta = self._split_theta[pref]
        elif self.persist_preference and self._person is not None:
            pref = self._preference_id[rows].clone()
            theta = self._person.theta[rows].clone()
            ranks = (self._ranks[0][rows], self._ranks[1][rows])
        else:
            size = self._split_theta.shape[0]
            pref = torch.randint(size, (len(rows),), generator=self._generator, device=self.device)
            theta = self._split_theta[pref]
        if ranks is None:
            split_key, split_order = self.split_ranks()
            ranks = (split_key[pref], split_order[pref])

        objects = td.get(keys.OBJECTS, None)
        if objects is not None:
            objects = torch.as_tensor(objects, device=self.device)
            if objects.shape != (b, n) or objects.is_floating_point():
                raise PresetError(f"objects: expected integer object types of shape ({b}, {n}), got {tuple(objects.shape)}")
            if ((objects < 0) | (objects >= o)).any():
                raise PresetError(f"objects: expected object types in [0, {o})")
            objects = objects[rows].long()
            if not self.preset.replacement and (objects.sort(1).values.diff(dim=1) == 0).any():
                raise PresetError("objects: preset draws without replacement, but an episode repeats a type")
        else:
            objects = draw_objects(len(rows), o, n, self.preset.replacement, self._generator).to(self.device)
        return theta, pref, objects, ranks

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or self._person is None:
            rows = torch.arange(b, device=self.device)
        else:
            rows = mask.reshape(b).nonzero().squeeze(1)
        theta, pref, objects, ranks = self._reset_inputs(tensordict, rows)
        capacity = None if self.places.single else self.places.on(self.device)[0]
        fresh = BatchedPerson.start(self.preset.person, theta, objects, ranks, capacity)
        obj, corr = fresh.choose(self._generator)
        if self._person is None or len(rows) == b:
            self._person, self._pending, self._preference_id, self._ranks = fresh, (obj, corr), pref, ranks
            self._rack = torch.zeros((b, self.places.size), dtype=torch.int64, device=self.device)
            self._step_index = torch.zeros((b,), dtype=torch.int64, device=self.device)
        else:
            self._person.assign(rows, fresh)
            self._pending[0][rows], self._pending[1][rows] = obj, corr
            self._preference_id[rows] = pref
            self._ranks[0][rows], self._ranks[1][rows] = ranks
            self._rack[rows] = 0
            self._step_index[rows] = 0
        out = self._observation()
        out.set(keys.CORRECTION, torch.full((b,), -1, dtype=torch.int64, device=self.device))
        self.last_regret = torch.zeros((b,), dtype=torch.float32, device=self.device)
        done = torch.zeros((b, 1), dtype=torch.bool, device=self.device)
        out.set(keys.DONE, done)
        out.set(keys.TERMINATED, done.clone())
        out.set(keys.TRUNCATED, done.clone())
        return out

    def _observation(self) -> TensorDict:
        # Keep the action spec's mask on the vacant locations so random actions (rollouts without a policy,
        # check_env_specs) are legal; a finished episode keeps every location allowed so sampling never fails.
        vacant = self._person.vacant
        self.action_spec.update_mask(vacant | ~vacant.any(-1, keepdim=True))
        return TensorDict(
            {
                keys.OBJECT: self._pending[0].clone(),
                keys.ACTION_MASK: self._person.vacant.clone(),
                keys.FREE: self._person.free_places.clone(),
                keys.RACK: self._rack.clone(),
                keys.REMAINING: self._person.counts.clone(),
                keys.STEP_INDEX: self._step_index.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._require_reset()
        b, l, n = self.batch_size[0], self.preset.num_locations, self.preset.horizon
        action = tensordict.get(keys.ACTION, None)
        if not isinstance(action, torch.Tensor) or action.shape != (b,) or action.dtype not in _INDEX_DTYPES:
            got = f"{action.dtype} of shape {tuple(action.shape)}" if isinstance(action, torch.Tensor) else repr(action)
            raise PresetError(f"action: expected {b} integer locations, a tensor of shape ({b},), got {got}")
        action = action.to(device=self.device, dtype=torch.long)  # uint8 would index as a mask
        if bool((self._step_index >= n).any()):
            raise RuntimeError("SurfaceRearrangementEnv: an episode is finished; reset it before stepping")
        if bool(((action < 0) | (action >= l)).any()):
            bad = action[(action < 0) | (action >= l)]
            raise PresetError(f"action: location out of range [0, {l}): got {bad.tolist()[:5]}")
        rows = torch.arange(b, device=self.device)
        if not bool(self._person.vacant[rows, action].all()):
            bad = (~self._person.vacant[rows, action]).nonzero().squeeze(1)
            raise PresetError(
                f"action: location is occupied (no free place) in batch element(s) {bad.tolist()[:5]} "
                f"(locations {action[bad].tolist()[:5]}); only locations with action_mask=True are allowed"
            )
        obj, corr = self._pending
        theta = self._person.theta
        reward = (action == corr).to(torch.float32).unsqueeze(-1)
        self.last_regret = theta[rows, obj, corr] - theta[rows, obj, action]
        cell = self.places.cell(corr, None if self.places.single else self._person.free[rows, corr])
        self._rack[rows, cell] = obj + 1
        self._person.place(obj, corr)
        self._step_index += 1
        done = (self._step_index >= n).unsqueeze(-1)
        if not bool(done.any()):
            self._pending = self._person.choose(self._generator)
        else:
            # After a partial reset rows finish at different steps; a finished person has no pair left to
            # choose, so only the unfinished rows choose and the finished ones show object 0.
            self._pending = (torch.zeros_like(obj), torch.zeros_like(corr))
            active = (~done.squeeze(-1)).nonzero().squeeze(1)
            if len(active):
                sub = self._person.rows(active)
                self._pending[0][active], self._pending[1][active] = sub.choose(self._generator)
        out = self._observation()
        out.set(keys.CORRECTION, corr.clone())
        out.set(keys.REWARD, reward)
        out.set(keys.DONE, done)
        out.set(keys.TERMINATED, done.clone())
        out.set(keys.TRUNCATED, torch.zeros_like(done))
        return out


def make_env(
    preset: str | Preset,
    batch_size: int = 1,
    seed: int = 0,
    split: str = "train",
    **kwargs,
) -> SurfaceRearrangementEnv:
    """Build the batched TorchRL env (see :class:`SurfaceRearrangementEnv` for the arguments)."""
    return SurfaceRearrangementEnv(preset, batch_size=batch_size, seed=seed, split=split, **kwargs)


class ExpertPolicy(TensorDictModuleBase):
    """The simulated person acting as their own agent (paper Alg. 2, theta_hat = theta): a_r = a_c.

    It reads the person's intended placement from the env, so demonstrations are exact even for a
    Boltzmann-rational person or tied rewards, where an argmax over theta could disagree with the person.
    """

    def __init__(self, env: SurfaceRearrangementEnv):
        super().__init__()
        self.env = env
        self.in_keys = [keys.OBJECT]
        self.out_keys = [keys.ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(keys.ACTION, self.env.pending_correction.clone())
        return tensordict
