"""The agent as a library object: one :class:`Assistant` (a checkpoint + a preset), one :class:`Session` per person.

A robotics engineer's loop, or the web app, drives a session with the person's own choices::

    assistant = Assistant.load("kitchen", checkpoint="best.pt")        # method "blrhac" (or "linear")
    session = assistant.session(seed=0)
    session.begin_episode([0, 3, 3, 7, ...])                             # the objects to put away (types)
    proposal = session.propose(3)                                        # the person picked a mug
    step = session.correct(proposal.location or where_it_really_goes)    # the online rule learns from it
    ...
    session.end_episode()                                                # after the rack is empty

A session wraps the very agent the adaptation study runs (the :data:`~blrhac_rl.agents.methods.METHODS`
builder, batch size 1): it only turns the person's clicks into the observation tensordict the agent reads, and
the correction into the stepped tensordict its ``learn`` reads. All sessions share one read-only copy of psi.
:meth:`Session.state_dict` is JSON: the agent's estimate, Delta, history window and decision count, and the
episode's progress; a few kilobytes, never model weights.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict import TensorDict

from .. import keys
from ..agents.base import Agent
from ..agents.methods import METHODS, AgentParams, load_method_model
from ..errors import ConfigError
from ..evaluation.adaptation import Protocol, run_protocol
from ..evaluation.asking import calibrate
from ..modules.model import ModelConfig, frozen_copy
from ..population import make_population
from ..presets import PersonConfig, Preset, load_preset

#: the methods a session can run: the paper's BLR-HAC (its warm_start schedule), the linear learner, and BLR-HAC
#: with a posterior (its prior precision from ``adapt.bayes_precision``)
SESSION_METHODS = ("blrhac", "linear", "blrhac_bayes")
#: eval-split people, and scored episodes each, that calibrate a session's asking threshold at start
CALIBRATION_PEOPLE, CALIBRATION_EPISODES = 25, 20


@dataclass(frozen=True)
class Calibration:
    """Who an asking session's threshold is calibrated on at start: ``people`` simulated people of the preset's
    eval split, each playing ``episodes`` episodes with a fresh agent (the first ``warmup_episodes`` left out),
    with the person model ``person`` (None: the preset's). An open-ended session uses the adaptation study's
    protocol (20 episodes after a warm-up); a study's condition uses its own sessions (:meth:`.study.Study.condition_calibration`)."""

    episodes: int = CALIBRATION_EPISODES
    warmup_episodes: int = 1
    people: int = CALIBRATION_PEOPLE
    person: PersonConfig | None = None

    def describe(self, preset: Preset) -> str:
        person = self.person or preset.person
        return (f"{self.people} simulated people of {preset.name}'s eval split (person pick={person.pick}, "
                f"temperature={person.temperature:g}), {self.episodes} episode(s) each"
                + (f" after {self.warmup_episodes} left out" if self.warmup_episodes else ""))


@dataclass(frozen=True)
class Asking:
    """What an asking session's calibration found: the threshold, and on the calibration's people the share
    of decisions it asks at and the error rate of the placements it makes."""

    epsilon: float
    tau: float
    ask_rate: float
    placed_error: float
    error_without_asking: float
    decisions: int
    calibration: Calibration

    def describe(self, preset: Preset) -> str:
        return (f"tau {self.tau:.3f} for ask_epsilon {self.epsilon:g}, calibrated on {self.calibration.describe(preset)}: "
                f"expects to ask at {self.ask_rate:.1%} of {self.decisions} decisions, {self.placed_error:.1%} of its "
                f"placements wrong ({self.error_without_asking:.1%} without asking)")


def check_checkpoint(method: str, checkpoint) -> None:
    """A method with a pretrained model (its :data:`~blrhac_rl.agents.methods.METHODS` entry) needs its
    checkpoint: one error naming the field, before anything loads."""
    needed = METHODS[method].checkpoint
    if needed is not None and not checkpoint:
        raise ConfigError(f"checkpoint: the {method} method needs a {needed[0]}/{needed[1]} checkpoint (checkpoint=PATH to its best.pt)")


def check_servable(model: ModelConfig, checkpoint) -> None:
    """A psi trained with one of the authors' options that a real person cannot give it is refused (issue 16):
    their padding's window of an episode's first decision holds the person's correction, not known before the
    agent acts; their rack is a split's first sequence, which a session does not have."""
    if model.history_padding != "left_pad":
        raise ConfigError(
            f"checkpoint: {checkpoint} was trained with the authors' first-step padding (model.history_padding="
            f"{model.history_padding}), whose window of an episode's first decision holds the person's correction, "
            "not known before the agent acts; serve a model trained with history_padding=left_pad"
        )
    if model.rack != "episode":
        raise ConfigError(
            f"checkpoint: {checkpoint} was trained on the authors' rack (model.rack={model.rack}), read from a "
            "split's first sequence that a session does not have; serve a model trained with rack=episode"
        )


STATE_FORMAT = 1


class SessionError(ValueError):
    """A request the session's state does not allow (unknown object, occupied location, no pending proposal...);
    ``field`` names the input at fault. The session is unchanged when it is raised."""

    def __init__(self, field: str, message: str, conflict: bool = False):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message
        self.conflict = conflict  #: True: the request is valid but not now (HTTP 409), else the input is (422)


@dataclass(frozen=True)
class Proposal:
    """Where the agent would place ``object``, and its score theta_hat[object, l] of every vacant location;
    ``ask``: the agent is unsure (its confidence below the session's threshold) and asks where it goes instead
    of suggesting ``location`` (its best guess, from which it still learns)."""

    object: int
    location: int
    scores: dict[int, float]
    ask: bool = False
    confidence: float | None = None


@dataclass(frozen=True)
class Step:
    """One finished placement: what the agent proposed, where the person put the object."""

    object: int
    proposal: int
    location: int
    step_index: int  #: t, 0-based within the episode

    @property
    def accepted(self) -> bool:
        return self.proposal == self.location


class Assistant:
    """A pretrained model (weights only) and a preset, from which per-person :class:`Session` objects are made.

    Args:
        preset: the env preset (name, YAML path or :class:`~blrhac_rl.presets.Preset`).
        method: ``"blrhac"`` (needs ``checkpoint``, a transformer/prior ``best.pt``) or ``"linear"``.
        checkpoint: the pretrained model, loaded with ``weights_only=True`` and checked against the preset.
        params: the online rule and its learning rate (:class:`~blrhac_rl.agents.methods.AgentParams`); BLR-HAC
            runs the paper's ``warm_start`` schedule with ``warm_start_init="last"``.
        device: where psi and the sessions' tensors live.
        ask_epsilon: the session asks where an object goes when unsure, at a threshold calibrated at start on
            simulated people of the preset's eval split for this error rate of the placements it makes
            (:mod:`~blrhac_rl.evaluation.asking`); None: it never asks.
        seed: seeds the calibration's people.
        calibration: who the threshold is calibrated on (default :class:`Calibration`'s: open-ended sessions).
    """

    def __init__(
        self,
        preset: str | Path | Preset,
        method: str = "blrhac",
        checkpoint: str | Path | None = None,
        params: AgentParams | None = None,
        device: str | torch.device = "cpu",
        ask_epsilon: float | None = None,
        seed: int = 0,
        calibration: Calibration | None = None,
    ):
        if method not in SESSION_METHODS:
            raise ConfigError(f"method: expected one of {list(SESSION_METHODS)}, got {method!r}")
        self.preset = load_preset(preset)
        self.method = method
        self.params = params if params is not None else AgentParams()
        if self.params.warm_start_init != "last":
            raise ConfigError("adapt.warm_start_init: a session keeps kilobytes of state; expected last")
        self.device = torch.device(device)
        self.entry = METHODS[method]
        check_checkpoint(method, checkpoint)
        loaded = load_method_model(method, self.preset, {method: checkpoint} if checkpoint else None, device=self.device)
        if loaded is not None:
            check_servable(loaded.config, checkpoint)
        # one read-only psi, shared by every session's agent
        self.model = None if loaded is None else frozen_copy(loaded, self.device)
        if "bayes_precision" in self.entry.reads and self.params.bayes_precision is None:
            raise ConfigError(f"adapt.bayes_precision: the {method} method needs its prior precision (e.g. the value "
                              "an adaptation study chose on the eval split, precision_sweep.csv)")
        self.ask_epsilon = ask_epsilon
        #: the calibration's findings (None: it never asks)
        self.asking = None if ask_epsilon is None else self.calibrate(ask_epsilon, seed, calibration or Calibration())
        self.ask_tau = None if self.asking is None else self.asking.tau  #: confidence below it: ask

    def calibrate(self, epsilon: float, seed: int = 0, how: Calibration = Calibration()) -> Asking:
        """The asking threshold for ``epsilon``: this method's agent plays simulated eval-split people as ``how``
        says (stationary), and the threshold is the conformal one of their decisions after the warm-up."""
        preset = self.preset if how.person is None else dataclasses.replace(self.preset, person=how.person)
        population = make_population(preset, seed)
        people = min(how.people, len(population["eval"]))
        agent = self.entry.build(preset, people, self.model, self.params, seed, self.device, **self.entry.options)
        played = max(2, how.episodes)  # a protocol has at least 2 episodes; a 1-episode study reads the first
        protocol = Protocol("stationary", played, 1, how.warmup_episodes)
        result = run_protocol(agent, population, "eval", protocol, seed=seed, device=self.device, num_people=people, record=True)
        span = slice(how.warmup_episodes, how.warmup_episodes + how.episodes)
        confidence, correct = result.confidence[:, span], result.correct[:, span]
        tau = calibrate(confidence, correct, epsilon)
        asked = confidence < tau
        placed = ~asked
        wrong = placed & ~correct.bool()
        return Asking(epsilon, tau, float(asked.double().mean()),
                      float(wrong.sum()) / max(1, int(placed.sum())), 1 - float(correct.double().mean()),
                      confidence.numel(), how)

    @classmethod
    def load(cls, preset, checkpoint=None, method: str = "blrhac", **kwargs) -> "Assistant":
        return cls(preset, method=method, checkpoint=checkpoint, **kwargs)

    def agent(self, seed: int) -> Agent:
        """The study's agent of this method for one person (batch size 1), built by the methods registry."""
        agent = self.entry.build(self.preset, 1, self.model, self.params, seed, self.device, **self.entry.options)
        agent.record_confidence = self.ask_tau is not None
        return agent

    def session(self, seed: int = 0) -> "Session":
        """A new person; ``seed`` seeds the agent's tie-breaking stream, as the study's agent seed does."""
        return Session(self, seed)

    def restore(self, state: dict[str, Any]) -> "Session":
        """A session from :meth:`Session.state_dict`'s output."""
        seed = state.get("seed") if isinstance(state, dict) else None
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SessionError("state.seed", f"expected an integer >= 0, got {seed!r}")
        session = Session(self, seed)
        session.load_state_dict(state)
        return session


class Session:
    """One person working with the agent, episode after episode (see the module doc)."""

    def __init__(self, assistant: Assistant, seed: int = 0):
        self.assistant = assistant
        self.preset = assistant.preset
        self.seed = seed
        self.agent = assistant.agent(seed)
        self.episodes = 0  #: finished episodes
        self.rack: list[int] | None = None  #: the current episode's objects (types), None between episodes
        self.placed: list[Step] = []  #: the current episode's placements so far
        self._pending: tuple[TensorDict, Proposal] | None = None

    # ------------------------------------------------------------------ what the person sees
    @property
    def in_episode(self) -> bool:
        return self.rack is not None

    @property
    def pending(self) -> Proposal | None:
        """The proposal waiting for the person's correction, if any."""
        return self._pending[1] if self._pending is not None else None

    @property
    def occupancy(self) -> list[int]:
        """The env's ``rack``: per place (S cells, location-major, :class:`~blrhac_rl.presets.Places`; one per
        location with capacity 1) 0 when free, else the placed object's type + 1."""
        return surface(self.preset, self.placed)[0]

    @property
    def free(self) -> list[int]:
        """Per location: its free places (capacity less the objects placed there)."""
        return surface(self.preset, self.placed)[2]

    @property
    def remaining(self) -> list[int]:
        """Per object type: instances of the rack still to place."""
        counts = [0] * self.preset.num_objects
        for obj in self.rack or ():
            counts[obj] += 1
        for step in self.placed:
            counts[step.object] -= 1
        return counts

    @property
    def done(self) -> bool:
        """Every object of the current episode is placed (:meth:`end_episode` is due)."""
        return self.rack is not None and len(self.placed) == len(self.rack)

    def accuracy(self) -> float:
        """Share of the current episode's placements the person accepted as proposed."""
        return sum(s.accepted for s in self.placed) / len(self.placed) if self.placed else math.nan

    # ------------------------------------------------------------------ the loop
    def begin_episode(self, rack: Sequence[int]) -> None:
        """Start an episode with the objects ``rack`` (N object types, repeats allowed when the preset draws with
        replacement); N is the preset's horizon, the episode length psi was trained on."""
        if self.rack is not None:
            raise SessionError("rack", "an episode is in progress; finish it (end_episode) first", conflict=True)
        self.rack = self._check_rack(rack)
        self.placed = []

    def _check_rack(self, rack) -> list[int]:
        o, n = self.preset.num_objects, self.preset.horizon
        if not isinstance(rack, (list, tuple)) or not all(_is_int(x) and 0 <= x < o for x in rack):
            raise SessionError("rack", f"expected a list of object types, integers in [0, {o}), got {rack!r}")
        if len(rack) != n:
            raise SessionError("rack", f"expected {n} objects (the preset's episode length), got {len(rack)}")
        if not self.preset.replacement and len(set(rack)) != len(rack):
            raise SessionError("rack", "the preset draws objects without replacement, but the rack repeats a type")
        return [int(x) for x in rack]

    def observation(self, obj: int) -> TensorDict:
        """The env observation of the decision for ``obj``, exactly as the TorchRL env would emit it (batch 1)."""
        device = self.agent.device
        rack, _, free = surface(self.preset, self.placed)
        free = torch.tensor([free], dtype=torch.long, device=device)
        return TensorDict(
            {
                keys.OBJECT: torch.tensor([obj], dtype=torch.long, device=device),
                keys.ACTION_MASK: free > 0,
                keys.FREE: free,
                keys.RACK: torch.tensor([rack], dtype=torch.long, device=device),
                keys.REMAINING: torch.tensor([self.remaining], dtype=torch.long, device=device),
                keys.STEP_INDEX: torch.tensor([len(self.placed)], dtype=torch.long, device=device),
            },
            batch_size=[1],
            device=self.agent.device,
        )

    def propose(self, obj: int) -> Proposal:
        """The agent's placement for ``obj`` (an object type still on the rack) and its scores over vacant
        locations. Asking again for the pending object returns the same proposal; another object is refused
        until the pending one is corrected."""
        if self.rack is None:
            raise SessionError("object", "no episode in progress; begin one first", conflict=True)
        if self._pending is not None:
            if _is_int(obj) and obj == self._pending[1].object:
                return self._pending[1]
            raise SessionError(
                "object", f"a proposal for object {self._pending[1].object} is pending; correct it first", conflict=True
            )
        self._check_object(obj, self.remaining)
        td = self.agent.act(self.observation(int(obj)))
        logits = td.get(keys.LOGITS)[0].tolist()  # one conversion, not one tensor index per location
        scores = {l: logits[l] for l, vacant in enumerate(td.get(keys.ACTION_MASK)[0].tolist()) if vacant}
        tau = self.assistant.ask_tau
        confidence = None if tau is None else float(td.get(keys.CONFIDENCE)[0])
        proposal = Proposal(int(obj), int(td.get(keys.ACTION)[0]), scores, tau is not None and confidence < tau, confidence)
        self._pending = (td, proposal)
        return proposal

    def correct(self, location: int) -> Step:
        """The person put the pending object at ``location`` (the proposal itself when they accepted it): the
        agent learns from it with its online rule, and the object lands there."""
        self.check_correction(location)
        td, proposal = self._pending
        td.set(("next", keys.CORRECTION), torch.tensor([int(location)], dtype=torch.long, device=self.agent.device))
        self.agent.learn(td)
        self._pending = None
        step = Step(proposal.object, proposal.location, int(location), len(self.placed))
        self.placed.append(step)
        return step

    def check_correction(self, location: int) -> None:
        """Raise the :class:`SessionError` :meth:`correct` would raise for ``location``; changes nothing."""
        if self._pending is None:
            raise SessionError("location", "no pending proposal to correct; propose an object first", conflict=True)
        l = self.preset.num_locations
        if not _is_int(location) or not 0 <= location < l:
            raise SessionError("location", f"expected a location, an integer in [0, {l}), got {location!r}")
        if self.free[location] == 0:
            full = "occupied" if self.preset.capacities[location] == 1 else "full (no free place)"
            raise SessionError("location", f"location {location} is {full}")

    def check_next(self, obj: int) -> None:
        """Raise the :class:`SessionError` :meth:`propose` would raise for ``obj`` once the pending proposal is
        corrected (a combined step checks both halves before doing either); changes nothing."""
        remaining = self.remaining
        if self._pending is not None:
            remaining[self._pending[1].object] -= 1
        if sum(remaining) == 0:
            raise SessionError("object", "this correction places the episode's last object; nothing is left to propose",
                               conflict=True)
        self._check_object(obj, remaining)

    def _check_object(self, obj, remaining: list[int]) -> None:
        if not _is_int(obj) or not 0 <= obj < self.preset.num_objects:
            raise SessionError("object", f"expected an object type, an integer in [0, {self.preset.num_objects}), got {obj!r}")
        if remaining[obj] <= 0:
            raise SessionError("object", f"object {obj} is not on the rack (none left to place)")

    def end_episode(self) -> float:
        """Close the finished episode (every object placed); returns its accuracy. The agent's between-episode
        hook runs (BLR-HAC: the warm-up ends after the first episode, psi stops running)."""
        if self.rack is None:
            raise SessionError("episode", "no episode in progress", conflict=True)
        if not self.done:
            raise SessionError(
                "episode", f"{len(self.rack) - len(self.placed)} object(s) are still on the rack", conflict=True
            )
        accuracy = self.accuracy()
        self.agent.end_episode()
        self.episodes += 1
        self.rack, self.placed = None, []
        return accuracy

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """The session as JSON-serialisable primitives: the agent's learned state (theta_hat or prior + Delta,
        the history window, the tie stream's position) and the episode's progress. Refused while a proposal
        is pending (its estimate belongs to a decision in flight)."""
        if self._pending is not None:
            raise SessionError("state", "a proposal is pending; correct it before saving the session", conflict=True)
        return {
            "format": STATE_FORMAT,
            "method": self.assistant.method,
            "preset": self.preset.name,
            "seed": self.seed,
            "episodes": self.episodes,
            "rack": self.rack,
            "placed": [[s.object, s.proposal, s.location] for s in self.placed],
            "agent": _to_json(self.agent.state_dict()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (of a session of the same method and preset)."""
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise SessionError("state.format", f"expected a session state of format {STATE_FORMAT}")
        for name, want in (("method", self.assistant.method), ("preset", self.preset.name), ("seed", self.seed)):
            if state.get(name) != want:
                raise SessionError(f"state.{name}", f"expected {want!r}, got {state.get(name)!r}")
        episodes = state.get("episodes")
        if not _is_int(episodes) or episodes < 0:
            raise SessionError("state.episodes", f"expected an integer >= 0, got {episodes!r}")
        rack = None if state.get("rack") is None else self._check_rack(state["rack"])
        placed = state.get("placed") or []
        steps = []
        for t, item in enumerate(placed):
            if not (isinstance(item, list) and len(item) == 3 and all(_is_int(x) for x in item)):
                raise SessionError("state.placed", f"expected [object, proposal, location] triples, got {item!r}")
            steps.append(Step(item[0], item[1], item[2], t))
        try:
            self.agent.load_state_dict(_from_json(state.get("agent")))
        except (KeyError, TypeError, ValueError) as err:
            raise SessionError("state.agent", f"not a {self.assistant.method} agent state ({err})") from None
        self.episodes, self.rack, self.placed, self._pending = episodes, rack, steps, None


def surface(preset: Preset, placed: Sequence[Step]) -> tuple[list[int], list[list[int]], list[int]]:
    """What the surface holds after the placements ``placed``: the env's rack (a cell per place, each location's
    filled in arrival order), each location's objects (types, in arrival order) and its free places."""
    capacity = preset.capacities
    first = preset.places.offset.tolist()
    rack = [0] * preset.num_places
    contents: list[list[int]] = [[] for _ in capacity]
    for step in placed:
        held = contents[step.location]
        if len(held) < capacity[step.location]:  # a valid session never exceeds it (check_correction)
            rack[first[step.location] + len(held)] = step.object + 1
        held.append(step.object)
    free = [max(0, c - len(held)) for c, held in zip(capacity, contents)]
    return rack, contents, free


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _to_json(value):
    """Tensors as ``{"dtype", "shape", "data"}``; float32 values pass through Python floats exactly."""
    if isinstance(value, torch.Tensor):
        return {"dtype": str(value.dtype).removeprefix("torch."), "shape": list(value.shape), "data": value.reshape(-1).tolist()}
    if isinstance(value, dict):
        return {str(k): _to_json(v) for k, v in value.items()}
    return value


_DTYPES = {"float32": torch.float32, "int64": torch.int64, "bool": torch.bool}


def _from_json(value):
    if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"}:
        dtype = _DTYPES.get(value["dtype"])
        shape = value["shape"]
        if dtype is None or not isinstance(shape, list) or not all(_is_int(s) and s >= 0 for s in shape):
            raise SessionError("state.agent", f"expected a tensor of dtype {sorted(_DTYPES)}, got {value['dtype']!r}")
        try:
            return torch.tensor(value["data"], dtype=dtype).reshape(shape)
        except (TypeError, RuntimeError, ValueError) as err:
            raise SessionError("state.agent", f"a tensor does not fit its shape {shape} ({err})") from None
    if isinstance(value, dict):
        return {k: _from_json(v) for k, v in value.items()}
    return value


