"""The agent interface the test-time adaptation protocol drives.

One agent serves B people in lock-step, one per batch element of the batched env:

    td = env.reset()
    for t in range(steps):
        td = agent.act(td)        # writes theta_hat, logits, action
        td = env.step(td)         # adds ("next", "correction"), ...
        agent.learn(td)           # online update from the correction
        td = step_mdp(td)
    agent.end_episode()           # once per finished episode, before the next env.reset()

Every agent acts greedily with the bilinear theta-policy on *some* estimate theta_hat (B, O, L); agents differ
in how they form that estimate (:meth:`Agent.estimate`) and in how they learn from corrections
(:meth:`Agent.learn`). Online-rule agents (:class:`OnlineAgent`) keep a per-batch-element tensor they move by
SGD on an :mod:`~blrhac_rl.objectives.online` rule: theta_hat itself for a linear learner, Delta for BLR-HAC
(theta_hat = psi(history) + Delta gives Delta the same gradient as theta_hat).
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from .. import checks, keys
from ..data.live import LiveHistory
from ..modules.bilinear import BilinearPolicy
from ..objectives.online import OnlineLoss, make_online_loss
from ..seeding import derive_seed

#: which estimate a decision acts with and learns into: the person's one (ours), or the one of its step index in
#: the episode (the authors' stationary evaluator, issue 16 fact 12)
THETA_INDICES = ("person", "step")


class Agent:
    """Base agent: greedy bilinear policy on :meth:`estimate`, ties broken by the agent's own generator.

    ``authors_rolling_window``: the authors score this method's nonstationary run as ``eval_online_switching``
    does, BLR-HAC's and Linear's, over a rolling window of decisions (``evaluation.adaptation``, issue 16 fact 5);
    False for the Online Transformer, whose ``eval_switching_sgd`` keeps every decision.

    Args:
        num_objects: O.
        num_locations: L.
        batch_size: B, the number of people served in parallel (the env's batch size).
        seed: seeds the tie-breaking stream (same seed, same ties).
        device: where the agent's state lives.
    """

    authors_rolling_window = True

    def __init__(
        self, num_objects: int, num_locations: int, batch_size: int, seed: int = 0, device: str | torch.device = "cpu"
    ):
        self.num_objects = checks.positive_int(num_objects, "num_objects")
        self.num_locations = checks.positive_int(num_locations, "num_locations")
        self.batch_size = checks.positive_int(batch_size, "batch_size")
        self.device = torch.device(device)
        self._tie_seed = derive_seed(int(seed), "agent", "ties")
        self.generator = torch.Generator(device=self.device).manual_seed(self._tie_seed)
        self.policy = BilinearPolicy(generator=self.generator)
        #: the masks of psi's dropout where an agent fine-tunes psi with the authors' loss (issue 16, fact 13): a
        #: stream of its own, so the tie stream stays where it was
        self.dropout_generator = torch.Generator(device=self.device).manual_seed(derive_seed(int(seed), "agent", "dropout"))
        self.decisions = 0  #: act calls so far (each serves all B people)
        self.psi_calls = 0  #: act calls that ran a network (psi or the agent's own model); compute accounting reads it
        self.record_confidence = False  #: act also writes ``confidence`` (what asking reads; the protocol sets it)

    @property
    def needs_label(self) -> bool:
        """Whether :meth:`act` reads the observation's ``leaked_label``: a psi trained with the authors' first-step
        padding (issue 16, fact 1), whose window of an episode's first decision holds that decision's correction.
        The adaptation protocol then hands it the simulated person's, drawn before the agent acts."""
        history = getattr(self, "history", None)
        return history is not None and history.needs_label

    # ------------------------------------------------------------------ people
    def begin(self) -> None:
        """Start fresh people in every batch element (forget everything learned)."""
        self.new_person(None)

    def new_person(self, mask: torch.Tensor | None = None) -> None:
        """Forget what was learned about the batch elements where ``mask`` (B,) is True (all when None)."""
        raise NotImplementedError

    def next_person(self) -> None:
        """Every batch element now serves the next person of its block (the authors' blocks protocol,
        :func:`~blrhac_rl.evaluation.adaptation.run_protocols`), with nothing reset. Only an agent whose
        authors' evaluator acted on the change listens (their Online Transformer's per-person buffers); the
        others learn of a new person only from the corrections, as in every switch."""

    def _rows(self, mask: torch.Tensor | None) -> torch.Tensor:
        """``mask`` (B,) bool as row indices; None means every row."""
        if mask is None:
            return torch.arange(self.batch_size, device=self.device)
        mask = torch.as_tensor(mask, device=self.device)
        if mask.shape != (self.batch_size,) or mask.dtype != torch.bool:
            raise ValueError(f"mask: expected a bool tensor of shape ({self.batch_size},), got {tuple(mask.shape)}")
        return mask.nonzero().squeeze(1)

    # ------------------------------------------------------------------ acting
    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The estimate theta_hat (B, O, L) to act with on this step's observation."""
        raise NotImplementedError

    def act(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Read ``object``, ``action_mask`` (+ whatever :meth:`estimate` needs); write ``theta_hat``, ``logits``
        and the greedy ``action`` (B,) into ``tensordict`` and return it."""
        if tensordict.batch_size != (self.batch_size,):
            raise ValueError(
                f"tensordict: expected batch size ({self.batch_size},), got {tuple(tensordict.batch_size)}"
            )
        with torch.no_grad():
            theta = self.estimate(tensordict)
        self.decisions += 1
        shape = (self.batch_size, self.num_objects, self.num_locations)
        if theta.shape != shape:
            raise RuntimeError(f"{type(self).__name__}.estimate: expected shape {shape}, got {tuple(theta.shape)}")
        tensordict.set(keys.THETA_HAT, theta)
        tensordict = self.policy(tensordict)
        if self.record_confidence:
            with torch.no_grad():
                tensordict.set(keys.CONFIDENCE, self.confidence(tensordict))
        return tensordict

    def confidence(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The probability (B,) that the action just chosen is where the person wants the object. Without a
        posterior: the softmax of theta_hat's row over the vacant locations (``logits``), a heuristic; agents
        with one override it with their predictive probability."""
        probs = tensordict.get(keys.LOGITS).softmax(-1)
        return probs.gather(-1, tensordict.get(keys.ACTION).unsqueeze(-1)).squeeze(-1)

    # ------------------------------------------------------------------ learning
    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """Learn from the step just taken (``tensordict`` after ``env.step``); returns scalar metrics.

        The base agent does not learn.
        """
        return TensorDict({}, batch_size=[])

    def end_episode(self) -> None:
        """Hook called once every batch element has finished its episode (learners between episodes)."""

    def flush(self) -> None:
        """Do now any work the agent defers until its result is needed (the Online Transformer's SGD steps);
        a protocol forked in two calls it first, so that both branches share that work."""

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, object]:
        """What the agent has learned about its B people, as tensors and integers (never the model weights), so
        that :meth:`load_state_dict` on an agent built the same way continues exactly: same estimates, same ties.
        The base part is the decision count, which fixes the tie-breaking stream's position."""
        return {"decisions": self.decisions}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict`'s output; the tie stream is re-seeded and advanced past the decisions made
        (each decision draws B x L uniforms), so a restored agent breaks ties as the uninterrupted one would."""
        decisions = checks.integer(state["decisions"], "decisions", low=0)
        self.generator.manual_seed(self._tie_seed)
        if decisions:
            torch.rand(decisions * self.batch_size * self.num_locations, generator=self.generator, device=self.device)
        self.decisions = decisions

    # ------------------------------------------------------------------ cost
    #: the online rule the agent applies per correction (its name in UPDATE_RULES), or None
    update_rule: str | None = None
    #: True when one update is expensive (compute accounting then times fewer repeats of it)
    heavy_update: bool = False

    def psi_call(self, observation: TensorDictBase) -> Callable[[], object] | None:
        """One forward of the network the agent runs in some decisions, on ``observation``; None without one."""
        return None

    def cost_calls(self, observation: TensorDictBase, stepped: TensorDictBase) -> dict[str, Callable[[], object]]:
        """What compute accounting times: ``policy`` (the bilinear policy on the agent's current estimate, what
        every decision costs), ``psi`` (one network forward, what the decisions that run one add; absent without
        one) and ``update`` (what this agent does to adapt, here :meth:`learn` on ``stepped``). Agents whose
        adaptation happens elsewhere override ``update``."""
        with torch.no_grad():
            acted = self.policy(observation.clone().set(keys.THETA_HAT, self.estimate(observation.clone())))
        calls = {"policy": lambda: self.policy(acted.clone()), "update": lambda: self.learn(stepped)}
        psi = self.psi_call(observation)
        if psi is not None:
            calls["psi"] = psi
        return calls


class OnlineAgent(Agent):
    """An agent that learns after every correction by one SGD step of an online rule on a stored tensor.

    ``learn`` takes the gradient of the rule at the ``theta_hat`` the agent acted with (read from the tensordict
    :meth:`act` wrote into) and hands ``lr * grad`` to :meth:`apply_step`, which subtracts it from whatever
    per-batch-element tensor the subclass keeps.

    With ``theta_index="step"`` the state holds one estimate per step index of the episode (B, S, O, L; an
    episode has at most S decisions, the preset's places: L with capacity 1), as the authors' stationary
    evaluator ``eval_online`` keeps its ``pref_recon[i]`` (issue 16, fact 12): the decision at step i acts with
    estimate i and its correction moves estimate i alone. :meth:`slot` says which estimate a decision uses.

    Args:
        update: the online rule's name, one of :data:`~blrhac_rl.objectives.online.UPDATE_RULES`.
        lr: alpha, the SGD learning rate, >= 0 (0 freezes the agent).
        theta_index: ``"person"`` (one estimate per person, the paper's) or ``"step"`` (one per step index).
        num_places: S, the most decisions an episode has (the preset's places); None: L (capacity 1).
        Other arguments as :class:`Agent`.
    """

    def __init__(
        self,
        num_objects: int,
        num_locations: int,
        batch_size: int,
        update: str = "perceptron",
        lr: float = 1.0,
        seed: int = 0,
        device: str | torch.device = "cpu",
        theta_index: str = "person",
        num_places: int | None = None,
    ):
        super().__init__(num_objects, num_locations, batch_size, seed=seed, device=device)
        self.num_places = num_locations if num_places is None else checks.positive_int(num_places, "num_places")
        self.loss: OnlineLoss = make_online_loss(update)
        self.update_rule = update
        self.lr = checks.learning_rate(lr)
        self.theta_index = checks.choice(theta_index, "theta_index", THETA_INDICES)
        self._learning: tuple[torch.Tensor, ...] | None = None  #: the slot of the decision being learned from

    def state_shape(self) -> tuple[int, ...]:
        """The shape of one learned estimate tensor: (B, O, L), or (B, S, O, L) with ``theta_index="step"``."""
        steps = (self.num_places,) if self.theta_index == "step" else ()
        return (self.batch_size, *steps, self.num_objects, self.num_locations)

    def slot(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """The index into a :meth:`state_shape` tensor of the estimate each row of ``tensordict``'s decision
        uses: its row, and with ``theta_index="step"`` its ``step_index`` too."""
        rows = torch.arange(self.batch_size, device=self.device)
        if self.theta_index == "person":
            return (rows,)
        step = tensordict.get(keys.STEP_INDEX, None)
        if step is None:
            raise KeyError(f"theta_index='step': the tensordict lacks {keys.STEP_INDEX!r}, the decision's step index")
        return rows, step.to(self.device).long().clamp(0, self.num_places - 1)

    def at(self, state: torch.Tensor, slot: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The (B, O, L) estimates of ``slot`` (:meth:`slot`) in a :meth:`state_shape` tensor."""
        return state[slot] if self.theta_index == "step" else state

    def minus_step(self, state: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """``state`` less ``step`` (B, O, L) at the slot being learned, as a new tensor (estimates already handed
        out stay as they were)."""
        if self.theta_index == "person":
            return state - step
        state = state.clone()
        state[self._learning] -= step
        return state

    def minus_row_step(self, state: torch.Tensor, obj: torch.Tensor, row_step: torch.Tensor) -> torch.Tensor:
        """``state`` less ``row_step`` (B, L) on row ``obj`` (B,) at the slot being learned, as a new tensor."""
        slot = self._learning if self.theta_index == "step" else (torch.arange(self.batch_size, device=row_step.device),)
        state = state.clone()
        state[(*slot, obj)] -= row_step
        return state

    def apply_step(self, step: torch.Tensor) -> None:
        """Subtract ``step`` = lr * grad (B, O, L) from the learned per-batch-element state."""
        raise NotImplementedError

    def apply_row_step(self, obj: torch.Tensor, row_step: torch.Tensor) -> None:
        """Subtract ``row_step`` (B, L) from row ``obj`` (B,) of the learned state (the rules' gradients live
        on that row only). Subclasses override it to touch L entries; this default goes through apply_step."""
        step = torch.zeros(self.batch_size, self.num_objects, self.num_locations, dtype=row_step.dtype, device=row_step.device)
        step[torch.arange(self.batch_size, device=step.device), obj] = row_step
        self.apply_step(step)

    def update(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The online rule alone: one SGD step on the closed-form gradient (``loss.row_gradient``, equal to
        autograd's); returns the row step taken (B, L). This is what compute accounting times as an update."""
        obj, row = self.loss.gradient(tensordict)
        step = self.lr * row
        self._learning = self.slot(tensordict)
        self.apply_row_step(obj, step)
        return step

    def cost_calls(self, observation: TensorDictBase, stepped: TensorDictBase) -> dict[str, Callable[[], object]]:
        """An update is the rule alone (:meth:`update`); ``learn``'s bookkeeping is not part of it."""
        return {**super().cost_calls(observation, stepped), "update": lambda: self.update(stepped)}

    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """Reads ``theta_hat``, ``object``, ``action_mask``, ``action`` and ``("next", "correction")`` (the
        rule's keys); applies :meth:`update`; returns ``accuracy`` and ``update_norm``."""
        step = self.update(tensordict)
        tk = self.loss.tensor_keys
        accuracy = (tensordict.get(tk.action) == tensordict.get(tk.correction)).float().mean()
        return TensorDict({"accuracy": accuracy, "update_norm": step.norm(dim=1).mean()}, batch_size=[])


def psi_history(model, batch_size: int, device, first_sequence=None) -> LiveHistory:
    """The :class:`~blrhac_rl.data.live.LiveHistory` psi's windows come from: shown the rack psi was trained on
    (``model.config.rack``), so a psi trained on the authors' rack needs the split's ``first_sequence`` and ours
    takes none; padded as psi's training windows were (``model.config.history_padding``)."""
    rack = model.config.rack
    if rack == "first_sequence" and first_sequence is None:
        raise ValueError("first_sequence: psi was trained on the authors' rack (model.rack=first_sequence); pass the "
                         "split's first sequence (its person 0, episode 0 corrections)")
    if rack != "first_sequence" and first_sequence is not None:
        raise ValueError(f"first_sequence: psi was trained on the true rack (model.rack={rack}); it takes no first sequence")
    return LiveHistory(batch_size, model.config.history, model.num_objects, model.num_locations, device=device,
                       first_sequence=first_sequence, padding=model.config.history_padding, places=model.places)
