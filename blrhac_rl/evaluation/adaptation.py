"""Test-time adaptation protocol (paper Figs 3-4): warm-up, then 20 episodes with each test person, all people
in parallel.

*Warm-up*: the authors' evaluator plays ``num_eval + 1`` episodes per person and drops the first (BLR-HAC's warm
start) from the curves; :attr:`Protocol.warmup_episodes` (default 1) such episodes come first here too. Every
method acts and learns in them; they are kept in the result as episodes ``1 - warmup .. 0`` and left out of the
figures and claims, which use episodes ``1 .. episodes``.

*Stationary*: every person keeps their preference for all episodes. *Nonstationary*: after scored episode
``switch_after`` every person switches, without any signal, to the preference of another person of the same
split. ``switch="random"`` draws a uniform random derangement of the split (nobody "switches" to themselves;
whether the partner shares the person's mode is left to chance, as it is for a random other person);
``switch="cross_mode"`` gives every person a uniformly drawn person of *another* mode (independent draws, so a
preference may be taken by several people). :attr:`ProtocolResult.same_mode_share` reports how many partners
share the person's mode.

*Blocks* (``Protocol.block = G``, the authors' ``eval_online_switching`` with G = 4 and ``eval_switching_sgd``
with G = 2): the split's people, in a seeded random order, are cut into blocks of about G. One batch element
serves one block: it is reset and warmed up with the block's first person only, then meets the block's people
one after another, ``switch_after`` episodes each, never reset in between (and never told, except through
:meth:`~blrhac_rl.agents.base.Agent.next_person`, which only the authors' Online Transformer listens to). Every
change of person inside a block is one switch, and one unit of the result: its ``episodes = 2 x switch_after``
scored episodes are the outgoing person's last ``switch_after`` and the incoming person's first, its warm-up
episodes the block's. So a block of 4 gives three switches, and the later ones start from a theta_hat that has
already met two or three people. Stationary blocks are the authors' ``eval_online`` and ``eval_online_sgd``,
which reload the model and theta_hat only every ``reload_every`` = 2 people (issue 16, fact 11): the block's
first person is warmed up, the second continues from the state the first left, with no warm-up of its own, for
``episodes`` episodes. Every person is a unit: its warm-up episodes are the block's, its scored ones its own.

Each batch element of the batched TorchRL env is one person, with one agent state per element. Two accuracies
per person and episode: ``accuracy`` over every decision (the paper's online curves) and ``accuracy_choice``
over the decisions with at least two vacant locations (the paper's zero-shot metric: it skips the forced last
placement, where every agent is right).

A third, ``accuracy_authors``, is the episode's number as the authors' evaluators give it (issue 16, fact 5).
Their stationary evaluators (``eval_online``, ``eval_online_sgd``) and the Online Transformer's switching one
(``eval_switching_sgd``) keep every decision's hit: there it equals ``accuracy``. The switching evaluator of
BLR-HAC and Linear (``eval_online_switching``) scores each episode as ``sum(action_r[-L:] == action_c[-L:]) / L``
over rolling buffers of the decisions with a choice (each episode's last, forced one is skipped) that restart
with every person: their L is an episode's length (their episodes place one object per location), so here a
buffer of the last N decisions (N = the episode's length, = L in the paper's presets): the episode's counted
decisions right plus the last counted decision of the same person's episode before, over N. So a person's
first episode, after a switch included, counts at most (N - 1) / N. Agents say which evaluator scores them (:attr:`~blrhac_rl.agents.base.Agent.authors_rolling_window`).

``accuracy_first`` is the share of people whose episode's first decision was right. The authors' evaluators
build psi's window of an episode's first decision from that decision itself, its label included (fact 1). A
psi trained that way (``ModelConfig.history_padding = "first_step"``) is played so here: the simulated person
draws the object and the place they want it together, before the agent acts, and :meth:`_Run.act` hands that
correction (``leaked_label``) to the agent's psi window only (:attr:`~blrhac_rl.agents.base.Agent.needs_label`).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from tensordict import TensorDict

from .. import checks, keys
from ..agents.base import Agent
from ..envs.runner import run_episode
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..population import Population
from ..seeding import derive_seed, generator
from .stats import mean_ci

SETTINGS = ("stationary", "nonstationary")
SWITCHES = ("random", "cross_mode")
#: how the nonstationary setting meets people: ours (every person, then a partner) or the authors' (blocks)
SWITCH_SCHEDULES = ("partner", "blocks")
#: how the stationary setting meets people: ours (each from the start) or the authors' (pairs: their reload_every)
STATIONARY_SCHEDULES = ("person", "pairs")
#: the authors' reload_every (configs/sweep-train-dt-0.yaml): their stationary evaluators reload every 2 people
AUTHORS_RELOAD_EVERY = 2
METRICS = ("accuracy", "accuracy_choice", "accuracy_authors", "accuracy_first")
ADAPTATION_COLUMNS = (
    "protocol", "env", "split", "setting", "method", "episode", "accuracy", "ci_low", "ci_high", "accuracy_choice",
    "choice_ci_low", "choice_ci_high", "seed_ci_low", "seed_ci_high", "people", "seeds", "ask_epsilon", "questions",
    "interventions", "accuracy_authors", "accuracy_first",
)
SUMMARY_COLUMNS = (
    "protocol", "env", "split", "method", "before_switch", "after_switch", "drop", "final", "recovery", "switch",
    "same_mode_share", "drop_authors",
)


def check_protocol(setting: str, episodes: int, switch_after: int) -> None:
    checks.choice(setting, "setting", SETTINGS)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 2:
        raise ValueError(f"episodes: expected an integer >= 2, got {episodes!r}")
    if isinstance(switch_after, bool) or not isinstance(switch_after, int) or not 1 <= switch_after < episodes:
        raise ValueError(
            f"switch_episode: expected the last episode before the switch in 1..{episodes - 1}, got {switch_after!r}"
        )


@dataclass(frozen=True)
class Protocol:
    """One run of the adaptation protocol, validated on construction."""

    setting: str = "stationary"  #: stationary or nonstationary
    episodes: int = 20  #: scored episodes with each person (paper: 20)
    switch_after: int = 10  #: nonstationary: the last scored episode before the switch
    warmup_episodes: int = 1  #: unscored episodes first (the authors' warm start: 1; 0 allowed)
    switch: str = "random"  #: nonstationary partners: random (a derangement) or cross_mode
    block: int = 0  #: 0 = every person on their own (ours); G >= 2 = the authors' blocks of G people (module doc)

    def __post_init__(self):
        check_protocol(self.setting, self.episodes, self.switch_after)
        checks.integer(self.warmup_episodes, "adapt.warmup_episodes", low=0)
        checks.choice(self.switch, "adapt.switch", SWITCHES)
        checks.integer(self.block, "adapt.block", low=0)
        if self.block:
            if self.block < 2:
                raise ValueError(f"block: expected 0, or a block of >= 2 people, got {self.block} ({self.setting})")
            if self.setting == "nonstationary" and self.episodes != 2 * self.switch_after:
                raise ValueError(
                    f"adapt.episodes: the authors' blocks play switch_episode episodes with each person, so a switch "
                    f"spans episodes = 2 x switch_episode = {2 * self.switch_after}, got {self.episodes}"
                )

    @property
    def total_episodes(self) -> int:
        return self.warmup_episodes + self.episodes

    @property
    def turn(self) -> int:
        """Blocks: the episodes each person of a block plays (``switch_after`` nonstationary, ``episodes``
        stationary)."""
        return self.switch_after if self.setting == "nonstationary" else self.episodes

    @property
    def labels(self) -> list[int]:
        """The episode number of every played episode: warm-up ones are <= 0, scored ones 1..episodes."""
        return list(range(1 - self.warmup_episodes, self.episodes + 1))


@dataclass
class ProtocolResult:
    """Per person (per switch, for blocks) and played episode (P, warmup + episodes): the accuracies; the
    switch's partners."""

    accuracy: torch.Tensor
    accuracy_choice: torch.Tensor
    partners: torch.Tensor | None  #: nonstationary: whose preference each person (each switch, for blocks) takes after it
    same_mode_share: float  #: share of partners of the person's own mode (nan when stationary)
    confidence: torch.Tensor | None = None  #: with ``record``: each decision's confidence (P, warmup + episodes, N)
    correct: torch.Tensor | None = None  #: with ``record``: whether each decision's placement was right (P, E, N)
    accuracy_authors: torch.Tensor | None = None  #: the authors' evaluator's number (module doc); None: ``accuracy``
    accuracy_first: torch.Tensor | None = None  #: whether each episode's first decision was right (module doc)

    def __post_init__(self):
        if self.accuracy_authors is None:
            self.accuracy_authors = self.accuracy
        if self.accuracy_first is None:
            self.accuracy_first = torch.full_like(self.accuracy, float("nan"))


def random_derangement(num_people: int, seed: int) -> torch.Tensor:
    """A uniformly drawn permutation without fixed points (rejection sampling: ~e draws expected)."""
    if num_people < 2:
        raise ValueError("nonstationary: needs at least 2 people in the split to switch between")
    gen = generator(seed, "switch", "derangement")
    while True:
        perm = torch.randperm(num_people, generator=gen)
        if bool((perm != torch.arange(num_people)).all()):
            return perm


def switch_partners(mode_id: torch.Tensor, seed: int, switch: str = "random") -> torch.Tensor:
    """For every person (their modes ``mode_id`` (P,)), the index of the *other* person whose preference they take."""
    checks.choice(switch, "adapt.switch", SWITCHES)
    p = len(mode_id)
    if switch == "random":
        return random_derangement(p, seed)
    gen = generator(seed, "switch", "cross_mode")
    partners = torch.empty(p, dtype=torch.long)
    for i in range(p):
        others = (mode_id != mode_id[i]).nonzero().squeeze(1)
        if len(others) == 0:
            raise ValueError("adapt.switch: cross_mode needs people of at least 2 modes in the split")
        partners[i] = others[torch.randint(len(others), (1,), generator=gen)]
    return partners


def person_blocks(num_people: int, block: int, seed: int) -> list[torch.Tensor]:
    """The authors' blocks: the people 0..num_people-1 in a seeded random order, cut into P // block runs of
    consecutive people whose sizes differ by at most one (exactly ``block`` each when it divides P, else a few
    of ``block + 1``; one block of all when P < block)."""
    if num_people < 2:
        raise ValueError("nonstationary: needs at least 2 people in the split to switch between")
    order = torch.randperm(num_people, generator=generator(seed, "switch", "blocks"))
    return list(torch.tensor_split(order, block_batch(num_people, block)))


def block_batch(num_people: int, block: int) -> int:
    """How many people a protocol serves at once: the blocks of :func:`person_blocks` (``block`` >= 2), or
    every person (``block`` = 0)."""
    return max(1, num_people // block) if block else num_people


def run_protocol(
    agent: Agent,
    population: Population,
    split: str,
    protocol: Protocol = Protocol(),
    seed: int = 0,
    device: str | torch.device = "cpu",
    num_people: int | None = None,
    on_step: Callable | None = None,
    record: bool = False,
) -> ProtocolResult:
    """Both accuracies (P, warmup + episodes) of ``agent`` with every person of ``split``, episode by episode;
    ``on_step(episode, t, td)`` sees every stepped tensordict (the decisions, for an oracle to replay);
    ``record`` keeps every decision's confidence and correctness (what asking is calibrated and scored on)."""
    return run_protocols(agent, population, split, [protocol], seed, device, num_people, on_step, record)[0]


def shared_episodes(protocols: Sequence[Protocol]) -> int:
    """How many first episodes every protocol plays alike, with the people's own preferences: those before the
    first switch when the protocols differ only in the setting (all of them when none switches), else none."""
    first = protocols[0]
    if any(dataclasses.replace(p, setting=first.setting) != first for p in protocols):
        return 0
    switches = any(p.setting == "nonstationary" for p in protocols)
    return first.warmup_episodes + first.switch_after if switches else first.total_episodes


@dataclass
class _Run:
    """One protocol in progress: the agent, the env and the counts so far (forked by deep copy)."""

    agent: Agent
    env: SurfaceRearrangementEnv
    accuracy: torch.Tensor
    choice: torch.Tensor
    choices: torch.Tensor
    rolling: torch.Tensor  #: (P, episodes): the authors' rolling-window accuracy at each episode's end
    first: torch.Tensor  #: (P, episodes): whether each episode's first decision was right
    confidence: torch.Tensor | None = None  #: (P, episodes, N) when recording (the agent writes ``confidence``)
    correct: torch.Tensor | None = None
    window: torch.Tensor | None = None  #: (P, N): the hits of the current person's last N counted decisions (N = the episode's length)

    def play(self, episode: int, theta: torch.Tensor, on_step: Callable | None = None, new_person: bool = False) -> None:
        """Play one episode with the preferences ``theta``; ``new_person``: it starts with another person (the
        authors' rolling window restarts)."""
        n = self.env.preset.horizon  # their buffers hold the last "L" decisions, an episode's length (N = L there)
        if self.window is None or new_person:
            self.window = torch.zeros((len(self.accuracy), n), dtype=torch.float64)

        def count_choices(t, td):
            real = td.get(keys.ACTION_MASK).sum(-1).cpu() >= 2  # the decision had at least two vacant locations
            right = td.get(("next", keys.REWARD)).squeeze(-1).cpu().double()
            self.choices[:, episode] += real.double()
            self.choice[:, episode] += right * real
            if t == 0:
                self.first[:, episode] = right
            shifted = torch.cat([self.window[:, 1:], right.unsqueeze(1)], dim=1)
            self.window = torch.where(real.unsqueeze(1), shifted, self.window)
            if self.confidence is not None:
                self.confidence[:, episode, t] = td.get(keys.CONFIDENCE).cpu().double()
                self.correct[:, episode, t] = right > 0
            if on_step is not None:
                on_step(episode, t, td)

        reset = TensorDict({keys.THETA: theta}, batch_size=self.env.batch_size)
        self.accuracy[:, episode] = run_episode(self.env, self.act, reset, learn=self.agent.learn, on_step=count_choices)
        self.rolling[:, episode] = self.window.sum(1) / n
        self.agent.end_episode()

    def act(self, td):
        """The agent's decision; a psi trained with the authors' padding is handed the correction the simulated
        person has drawn already, as their replayed windows hold it (fact 1)."""
        if self.agent.needs_label:
            td.set(keys.LEAKED_LABEL, self.env.pending_correction.clone())
        return self.agent.act(td)

    def fork(self) -> "_Run":
        """An independent copy that continues exactly as this run would (the agent's deferred work done first,
        so that the two copies share it)."""
        self.agent.flush()
        return copy.deepcopy(self)


def run_protocols(
    agent: Agent,
    population: Population,
    split: str,
    protocols: Sequence[Protocol],
    seed: int = 0,
    device: str | torch.device = "cpu",
    num_people: int | None = None,
    on_step: Callable | None = None,
    record: bool = False,
) -> list[ProtocolResult]:
    """:func:`run_protocol` of each of ``protocols`` (one result each, in order), as if each had its own fresh
    ``agent`` (``agent`` plays the last one): the episodes they play alike (:func:`shared_episodes`: the
    stationary and nonstationary settings before the switch) are played once, then the run is forked, so both
    settings cost about 1.5 runs instead of 2. A protocol of blocks runs alone (its batch is its blocks)."""
    people = population[split]
    p = len(people) if num_people is None else min(num_people, len(people))
    blocked = [protocol for protocol in protocols if protocol.block]
    if blocked and len(protocols) > 1:
        raise ValueError("protocols: a protocol of the authors' blocks runs alone (its batch is its blocks, not its people)")
    batch = block_batch(p, blocked[0].block) if blocked else p
    if agent.batch_size != batch:
        what = f"{batch} blocks of its {p} people" if blocked else f"{p} people"
        raise ValueError(f"agent: built for batch_size {agent.batch_size}, the protocol runs {what}")
    env = SurfaceRearrangementEnv(
        population.preset, batch_size=batch, seed=derive_seed(seed, "adapt", split),
        split=split, population=population, device=device,
    )
    theta = people.theta[:p].to(env.device)
    if blocked:
        if record:
            raise ValueError("record: asking is scored under our protocol, not the authors' blocks")
        return [_run_blocks(agent, env, theta, people.mode_id[:p], blocked[0], seed, on_step)]
    partners = {}
    for protocol in protocols:
        if protocol.setting == "nonstationary" and protocol.switch not in partners:
            partners[protocol.switch] = switch_partners(people.mode_id[:p], derive_seed(seed, split), protocol.switch)
    total = max(protocol.total_episodes for protocol in protocols)
    counts = [torch.zeros((p, total), dtype=torch.float64) for _ in range(5)]
    agent.begin()
    agent.record_confidence = record
    run = _Run(agent, env, *counts)
    if record:
        run.confidence = torch.zeros((p, total, env.preset.horizon), dtype=torch.float64)
        run.correct = torch.zeros((p, total, env.preset.horizon), dtype=torch.bool)
    shared = shared_episodes(protocols)
    for episode in range(shared):
        run.play(episode, theta, on_step)
    results = []
    for i, protocol in enumerate(protocols):
        branch = run if i == len(protocols) - 1 else run.fork()
        after, share = theta, float("nan")
        if protocol.setting == "nonstationary":
            modes, partner = people.mode_id[:p], partners[protocol.switch]
            share = float((modes[partner] == modes).double().mean())
            after = theta[partner.to(env.device)]
        switch = protocol.warmup_episodes + protocol.switch_after
        for episode in range(shared, protocol.total_episodes):
            changed = protocol.setting == "nonstationary" and episode == switch
            branch.play(episode, theta if episode < switch else after, on_step, new_person=changed)
        played = slice(0, protocol.total_episodes)
        accuracy = branch.accuracy[:, played] / env.preset.horizon
        choice = branch.choice[:, played] / branch.choices[:, played].clamp_min(1)
        authors = branch.rolling[:, played] if protocol.setting == "nonstationary" and agent.authors_rolling_window else None
        results.append(ProtocolResult(
            accuracy, choice, partners.get(protocol.switch) if protocol.setting == "nonstationary" else None, share,
            *(None if x is None else x[:, played] for x in (branch.confidence, branch.correct)), authors,
            branch.first[:, played],
        ))
    return results


def _run_blocks(agent, env, theta, mode_id, protocol: Protocol, seed: int, on_step) -> ProtocolResult:
    """The authors' blocks (see the module doc): one batch element per block, its people in turn, then every
    change of person cut out as one switch (units in block order, then by position in the block); stationary,
    every person is a unit: the block's warm-up, then their own ``episodes`` (in the order of ``theta``)."""
    blocks = person_blocks(len(theta), protocol.block, derive_seed(seed, "blocks"))
    longest = max(len(b) for b in blocks)
    # a shorter block's element meets its last person again in the longest block's extra turn, which no unit reads
    turns = torch.stack([torch.cat([b, b[-1:].expand(longest - len(b))]) for b in blocks])  # (blocks, longest)
    warmup, each = protocol.warmup_episodes, protocol.turn
    total = warmup + longest * each
    run = _Run(agent, env, *[torch.zeros((len(blocks), total), dtype=torch.float64) for _ in range(5)])
    agent.begin()
    for episode in range(total):
        turn = max(0, episode - warmup) // each
        changed = episode > warmup and (episode - warmup) % each == 0
        if changed:
            agent.next_person()
        run.play(episode, theta[turns[:, turn].to(theta.device)], on_step, new_person=changed)
    accuracy = run.accuracy / env.preset.horizon
    choice = run.choice / run.choices.clamp_min(1)
    if protocol.setting == "stationary":
        return _person_units(run, blocks, warmup, each, accuracy, choice)
    authors = run.rolling if agent.authors_rolling_window else None
    units = [(b, j) for b, block in enumerate(blocks) for j in range(1, len(block))]
    rows, before = torch.tensor([b for b, _ in units]), torch.tensor([j - 1 for _, j in units])

    def cut(values: torch.Tensor) -> torch.Tensor:
        scored = torch.stack([values[b, warmup + (j - 1) * each: warmup + (j + 1) * each] for b, j in units])
        return torch.cat([values[rows, :warmup], scored], dim=1)

    outgoing, incoming = turns[rows, before], turns[rows, before + 1]
    share = float((mode_id[incoming] == mode_id[outgoing]).double().mean())
    return ProtocolResult(cut(accuracy), cut(choice), incoming, share, accuracy_authors=None if authors is None else cut(authors),
                          accuracy_first=cut(run.first))


def _person_units(run, blocks, warmup: int, each: int, accuracy, choice) -> ProtocolResult:
    """Stationary blocks: person ``blocks[b][j]``'s row is the block's warm-up and their own ``each`` episodes."""
    where = {int(person): (b, j) for b, block in enumerate(blocks) for j, person in enumerate(block)}
    order = [where[person] for person in sorted(where)]
    rows = torch.tensor([b for b, _ in order])

    def cut(values: torch.Tensor) -> torch.Tensor:
        own = torch.stack([values[b, warmup + j * each: warmup + (j + 1) * each] for b, j in order])
        return torch.cat([values[rows, :warmup], own], dim=1)

    return ProtocolResult(cut(accuracy), cut(choice), None, float("nan"), accuracy_first=cut(run.first))


def adaptation_rows(
    env: str, split: str, setting: str, method: str, results: Sequence[ProtocolResult], labels: Sequence[int],
    protocol: str = "ours", *, decisions: int,
) -> list[dict]:
    """``adaptation.csv`` rows from one :class:`ProtocolResult` per protocol seed (the same people each time).

    The people are the independent units: each person's accuracy is averaged over the seeds first, and the 95%
    CI is over people (pooling seeds x people would count every person S times and narrow the interval by up to
    sqrt(S)). ``seed_ci_*`` is the spread over the seeds' means, when there are at least 2 seeds. These rows are
    the agent's own, without asking (``ask_epsilon`` empty): no questions, and every wrong placement of the
    ``decisions`` per episode is one correction, so the interventions per person are ``decisions * (1 - accuracy)``.
    """
    by_metric = {m: torch.stack([getattr(r, m) for r in results]) for m in METRICS}  # (S, P, E)
    s, p, e = by_metric["accuracy"].shape
    if len(labels) != e:
        raise ValueError(f"labels: expected {e} episode numbers, got {len(labels)}")
    rows = []
    for index, label in enumerate(labels):
        acc = by_metric["accuracy"][:, :, index]
        mean, low, high = mean_ci(acc.mean(0))
        choice_mean, choice_low, choice_high = mean_ci(by_metric["accuracy_choice"][:, :, index].mean(0))
        seed_low = seed_high = float("nan")
        if s >= 2:
            _, seed_low, seed_high = mean_ci(acc.mean(1))
        rows.append({
            "protocol": protocol, "env": env, "split": split, "setting": setting, "method": method, "episode": int(label),
            "accuracy": mean, "ci_low": low, "ci_high": high, "accuracy_choice": choice_mean,
            "choice_ci_low": choice_low, "choice_ci_high": choice_high, "seed_ci_low": seed_low,
            "seed_ci_high": seed_high, "people": p, "seeds": s, "ask_epsilon": "", "questions": 0.0,
            "interventions": decisions * (1.0 - mean),
            "accuracy_authors": float(by_metric["accuracy_authors"][:, :, index].mean(0).mean()),
            "accuracy_first": float(by_metric["accuracy_first"][:, :, index].mean(0).mean()),
        })
    return rows


def switch_summary(rows: Sequence[dict], switch_after: int, switches: dict | None = None) -> list[dict]:
    """Per (protocol, env, split, method) of the nonstationary rows: accuracy before/after the switch, drop,
    recovery (rows without a ``protocol`` are ours), and the drop in ``accuracy_authors`` (``drop_authors``: the
    authors' evaluator's number; rows without the column count as ``accuracy``).

    ``switches`` maps (protocol, env, split, method) to (how people switch, same-mode share) for the columns
    that describe the switch.
    """
    groups: dict[tuple, dict[int, tuple[float, float]]] = {}  # episode -> (accuracy, accuracy_authors)
    for r in rows:
        if r["setting"] == "nonstationary" and int(r["episode"]) >= 1:
            key = (r.get("protocol") or "ours", r["env"], r["split"], r["method"])
            groups.setdefault(key, {})[int(r["episode"])] = (float(r["accuracy"]), float(r.get("accuracy_authors", r["accuracy"])))
    out = []
    for key, by_episode in groups.items():
        protocol, env, split, method = key
        (before, theirs_before), (after, theirs_after) = by_episode[switch_after], by_episode[switch_after + 1]
        final = by_episode[max(by_episode)][0]
        switch, share = (switches or {}).get(key, ("", float("nan")))
        out.append({
            "protocol": protocol, "env": env, "split": split, "method": method, "before_switch": before, "after_switch": after,
            "drop": before - after, "final": final, "recovery": final - after, "switch": switch,
            "same_mode_share": share, "drop_authors": theirs_before - theirs_after,
        })
    return out
