"""Live sessions with their durable record: every change is written to the :class:`~.store.Store` before the
caller (the web app) answers, and a restarted server restores any session on its first request.

A session is reached with its token ``<id>.<secret>``: the id is public (the researcher page lists it), the
secret comes from :mod:`secrets` and only its sha256 is stored; it is compared with :func:`hmac.compare_digest`.

A study's participant (:mod:`.study`) has a token of the same form and goes through the study's stages:
consent, instructions, the parts of their plan (a practice session, then one session per condition in their
order), the questionnaire, done. Their token reaches the session of the part in progress, made when the part
starts; the last episode of a part moves them on in the same transaction as its last step. One id (what a
crowd platform passes) is one participant: joining again with it, from another browser, gives that browser a
token of its own to the same participant (the id is then what identifies them, as the platform's link does).
Balancing counts every participant but the declined and the *abandoned* (no recorded action for the study's
``abandoned_after_minutes``): their place goes to the next to arrive; coming back, they carry on.

Restore: the store keeps each session's :meth:`~.session.Session.state_dict` at its last episode boundary;
the steps of the episode in progress after it are replayed through the agent (deterministic: same code, same
seed), and every replayed proposal is checked against the recorded one.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import time
from dataclasses import dataclass, field

from ..person import draw_objects
from ..seeding import derive_seed, generator
from .session import Assistant, Proposal, Session, SessionError, Step
from .store import ParticipantRow, SessionRow, Store
from .study import PER_PARTICIPANT, Part, Study

#: the stages of a study's participant, in order (``declined``: did not consent; nothing else is kept)
STAGES = ("consent", "instructions", "part", "questionnaire", "done", "declined")
#: the letters of a generated completion code (no 0/O, 1/I/L: read aloud or copied by hand without doubt)
CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 10


class UnknownSession(LookupError):
    """No session has this token (unknown id, wrong secret or malformed): one answer for all three."""


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


@dataclass
class Live:
    """A session in memory, with its public id and its accuracy per finished episode."""

    id: str
    session: Session
    accuracy: list[float] = field(default_factory=list)
    last_episode: list[Step] = field(default_factory=list)  #: the finished episode's placements (shown until the next)
    condition: str | None = None  #: the study condition it runs
    participant: "ParticipantRow | None" = None  #: the study participant it belongs to
    part: Part | None = None  #: that participant's part it plays
    show_accuracy: bool = True  #: the participant is shown its accuracy per episode (the study's show_accuracy)


class Stage(SessionError):
    """A participant's request that their stage does not allow now (HTTP 409)."""

    def __init__(self, stage: str, message: str):
        super().__init__("stage", f"{message} (this participant is at {stage})", conflict=True)


class Recorder:
    """All sessions of one server: creation, lookup by token, and the recorded steps.

    Args:
        assistants: the loaded model of each condition (a mapping name -> :class:`Assistant`; an Assistant alone
            is one condition named after its method).
        store: the SQLite record.
        seed: sessions created without a seed get ``derive_seed(seed, "session", n)`` for the n-th session.
        study: the study participants go through (default: one open-ended condition).
    """

    def __init__(self, assistants: dict[str, Assistant] | Assistant, store: Store, seed: int = 0, study: Study | None = None,
                 clock=time.time):
        if isinstance(assistants, Assistant):
            assistants = {assistants.method: assistants}
        self.assistants = dict(assistants)
        self.assistant = next(iter(self.assistants.values()))  #: the first condition's (sessions of their own)
        self.store, self.seed = store, seed
        self.study = study or Study.single(self.assistant.preset, self.assistant.method, None)
        self.rows = {row.id: row for row in store.sessions()}
        self.participants = {row.id: row for row in store.participants()}
        self.by_label: dict[str, str] = {}  #: a participant id (label) -> the participant (the first made with it)
        for row in self.participants.values():
            if row.label is not None:
                self.by_label.setdefault(row.label, row.id)
        self.tokens = store.participant_tokens()  #: a participant's other browsers' token digests
        self.clock = clock
        self.active = store.last_activity()  #: a participant -> their last recorded action (clock)
        self.owned: dict[str, list[str]] = {}  #: a participant's sessions, one per part in the plan's order
        for row in self.rows.values():  # the store lists sessions in the order they were made
            if row.owner is not None:
                self.owned.setdefault(row.owner, []).append(row.id)
        self.live: dict[str, Live] = {}

    def __len__(self) -> int:
        return len(self.rows) + len(self.participants)

    # ------------------------------------------------------------------ sessions
    def _new_id(self) -> str:
        sid = secrets.token_hex(8)
        while sid in self.rows or sid in self.participants:
            sid = secrets.token_hex(8)
        return sid

    def create(self, seed: int | None = None, participant: str | None = None) -> tuple[str, Live]:
        """A new person (labelled ``participant`` when given) in a session of their own, with the first
        condition: returns their token (shown once, never stored) and the live session."""
        secret = secrets.token_urlsafe(32)
        live = self._new_session(self._new_id(), _digest(secret), seed, participant, next(iter(self.assistants)))
        return f"{live.id}.{secret}", live

    def _new_session(self, sid, token_sha256, seed, label, condition, owner: ParticipantRow | None = None, part=None) -> Live:
        seed = derive_seed(self.seed, "session", len(self.rows)) if seed is None else seed
        session = self.assistants[condition].session(seed)
        state = json.dumps(session.state_dict())
        practice = part is not None and part.practice
        self.store.create_session(sid, token_sha256, seed, state, label, condition, practice, owner and owner.id)
        self.rows[sid] = SessionRow(sid, token_sha256, seed, state, 0, condition, owner and owner.id)
        if owner is not None:
            self.owned.setdefault(owner.id, []).append(sid)
        live = self.live[sid] = Live(sid, session, condition=condition, participant=owner, part=part,
                                     show_accuracy=self.study.show_accuracy)
        return live

    # ------------------------------------------------------------------ a study's participants
    def known(self, label: str | None) -> ParticipantRow | None:
        """The participant of id ``label``, if one joined with it."""
        pid = None if label is None else self.by_label.get(label)
        return None if pid is None else self.participants.get(pid)

    def create_participant(self, label: str | None = None, parameters: dict[str, str] | None = None) -> tuple[str, ParticipantRow]:
        """The participant of id ``label``: the one who joined with it before, with a token for this browser,
        or a new participant given the condition order used least so far (ties: the study's order), so
        conditions (between) or orders (within) stay balanced as participants come, withdraw and abandon."""
        secret = secrets.token_urlsafe(32)
        row = self.known(label)
        if row is not None:
            self.store.add_participant_token(row.id, _digest(secret))
            self.tokens.setdefault(row.id, []).append(_digest(secret))
            self.touch(row)
            return f"{row.id}.{secret}", row
        orders = self.study.orders()
        used = {order: 0 for order in orders}
        for other in self.participants.values():
            if other.stage != "declined" and not self.abandoned(other) and tuple(other.conditions) in used:
                used[tuple(other.conditions)] += 1
        order = min(orders, key=lambda o: used[o])
        row = ParticipantRow(self._new_id(), _digest(secret), label, list(order), "", 0, parameters or None)
        row.stage = self._first_stage()
        self.store.create_participant(row)
        self.participants[row.id] = row
        if label is not None:
            self.by_label[label] = row.id
        self.touch(row)
        return f"{row.id}.{secret}", row

    def touch(self, row: ParticipantRow) -> None:
        """The participant did something now (what keeps them from counting as abandoned)."""
        self.active[row.id] = self.clock()

    def abandoned(self, row: ParticipantRow) -> bool:
        """Whether the participant left mid-study: not done, and no recorded action for the study's
        ``abandoned_after_minutes``."""
        limit = self.study.abandoned_after_s
        if limit is None or row.stage in ("done", "declined"):
            return False
        return self.clock() - self.active.get(row.id, 0.0) > limit

    def completion_code(self) -> str:
        """The code a participant gets when done: the study's, or one of their own."""
        if self.study.completion_code != PER_PARTICIPANT:
            return self.study.completion_code
        return "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))

    def _first_stage(self) -> str:
        return "consent" if self.study.consent else "instructions" if self.study.instructions else "part"

    def plan(self, row: ParticipantRow) -> list[Part]:
        return self.study.plan(row.conditions)

    def participant(self, token: str) -> ParticipantRow | None:
        """The participant of ``token`` (any of their browsers'), or None when it is no participant's (it may be
        a session's)."""
        pid, _, secret = token.partition(".") if isinstance(token, str) else ("", "", "")
        row = self.participants.get(pid)
        if row is None or not secret:
            return None
        given = _digest(secret)
        if not any(hmac.compare_digest(known, given) for known in (row.token_sha256, *self.tokens.get(pid, ()))):
            return None
        self.touch(row)
        return row

    def consent(self, row: ParticipantRow, agree: bool) -> None:
        if row.stage != "consent":
            raise Stage(row.stage, "consent is asked once, first")
        stage = ("instructions" if self.study.instructions else "part") if agree else "declined"
        self.store.set_stage(row.id, stage, 0, "consented" if agree else None)
        row.stage = stage

    def read_instructions(self, row: ParticipantRow) -> None:
        if row.stage != "instructions":
            raise Stage(row.stage, "the instructions come after consent and before the first episode")
        self.store.set_stage(row.id, "part", 0)
        row.stage = "part"

    def answer(self, row: ParticipantRow, answers: dict) -> None:
        if row.stage != "questionnaire":
            raise Stage(row.stage, "the questionnaire comes after the last episode")
        code = self.completion_code()
        self.store.set_stage(row.id, "done", row.part, "completed", answers, code)
        row.stage, row.completion_code = "done", code

    def current(self, row: ParticipantRow) -> Live:
        """The session of the participant's part in progress (made when the part starts)."""
        if row.stage != "part":
            raise Stage(row.stage, "no episodes now")
        part = self.plan(row)[row.part]
        owned = self.owned.get(row.id, [])
        if row.part < len(owned):
            sid = owned[row.part]
            return self.live.get(sid) or self._restored(self.rows[sid])
        unusable = _digest(secrets.token_urlsafe(32))  # reached through the participant's token only
        return self._new_session(self._new_id(), unusable, None, row.label, part.condition, row, part)

    def _part_of(self, row: ParticipantRow, sid: str) -> int:
        """A participant's sessions are made one per part, in the plan's order."""
        return self.owned[row.id].index(sid)

    def _after_episode(self, live: Live) -> tuple | None:
        """The participant's next stage when this episode ended their part (participant, stage, part, and when
        that ends the study: the "completed" stamp, no answers, their completion code), else None."""
        row, part = live.participant, live.part
        if row is None or part is None or not part.episodes or live.session.episodes < part.episodes:
            return None
        if row.part + 1 < len(self.plan(row)):
            return row.id, "part", row.part + 1
        if self.study.questionnaire:
            return row.id, "questionnaire", row.part
        return row.id, "done", row.part, "completed", None, self.completion_code()

    def withdraw_participant(self, pid: str) -> bool:
        """A participant withdraws: them and every session of theirs deleted (their token stops working)."""
        existed = self.store.delete_participant(pid)
        for sid in self.owned.pop(pid, []):
            self.rows.pop(sid, None)
            self.live.pop(sid, None)
        row = self.participants.pop(pid, None)
        if row is not None and self.by_label.get(row.label) == pid:
            del self.by_label[row.label]
        self.tokens.pop(pid, None)
        self.active.pop(pid, None)
        return existed

    def withdraw(self, sid: str) -> bool:
        """A participant withdraws: every record of session ``sid`` is deleted (its token stops working at once);
        whether there was one. A study participant's session goes with them (:meth:`withdraw_participant`)."""
        row = self.rows.get(sid)
        if row is not None and row.owner is not None:
            return self.withdraw_participant(row.owner)
        existed = self.store.delete_session(sid)
        self.rows.pop(sid, None)
        self.live.pop(sid, None)
        return existed

    def get(self, token: str) -> Live:
        """The session of ``token``; :class:`UnknownSession` for any token that is not exactly one of ours."""
        sid, _, secret = token.partition(".") if isinstance(token, str) else ("", "", "")
        row = self.rows.get(sid)
        given = _digest(secret)
        if row is None or not secret or not hmac.compare_digest(row.token_sha256, given):
            raise UnknownSession("unknown session token")
        if row.owner is not None:
            raise UnknownSession("unknown session token")  # a participant's session is reached with their token
        return self.live.get(sid) or self._restored(row)

    def _restored(self, row: SessionRow) -> Live:
        live = self.live[row.id] = self._restore(row)
        return live

    def _restore(self, row) -> Live:
        condition = row.condition or next(iter(self.assistants))
        session = self.assistants[condition].restore(json.loads(row.state))
        live = Live(row.id, session, self.store.accuracies(row.id).get(row.id, []), condition=condition,
                    show_accuracy=self.study.show_accuracy)
        if row.owner is not None:
            live.participant = self.participants[row.owner]
            live.part = self.plan(live.participant)[self._part_of(live.participant, row.id)]
        previous = self.store.open_episode(row.id, session.episodes - 1) if session.episodes else None
        if previous is not None:
            live.last_episode = [Step(o, p, c, t) for t, (o, p, c) in enumerate(previous[1])]
        opened = self.store.open_episode(row.id, session.episodes)
        if opened is not None:
            rack, steps = opened
            session.begin_episode(rack)
            for t, (obj, proposal, correction) in enumerate(steps):
                replayed = session.propose(obj).location
                if replayed != proposal:
                    raise RuntimeError(
                        f"session {row.id}: replaying episode {session.episodes} step {t} proposed {replayed}, the "
                        f"record says {proposal} (the model or the code changed since it was recorded)"
                    )
                if correction is not None:
                    session.correct(correction)
        return live

    # ------------------------------------------------------------------ the person's steps, recorded
    def begin_episode(self, live: Live, rack: list[int] | None = None) -> list[int]:
        """Start the next episode with ``rack`` (or one drawn from the session's seed); returns the rack."""
        session = live.session
        if session.in_episode:
            raise SessionError("episode", "an episode is in progress; place every object first", conflict=True)
        if live.part is not None and live.part.episodes and session.episodes >= live.part.episodes:
            raise SessionError("episode", f"this part's {live.part.episodes} episodes are played", conflict=True)
        if rack is None and self.study.flow:
            rack = self.study.rack(session.episodes)
        if rack is None:
            preset = self.assistant.preset
            gen = generator(session.seed, "rack", session.episodes)
            rack = draw_objects(1, preset.num_objects, preset.horizon, preset.replacement, gen)[0].tolist()
        session.begin_episode(rack)
        self.store.begin_episode(live.id, session.episodes, session.rack)
        return session.rack

    def propose(self, live: Live, obj: int) -> Proposal:
        session = live.session
        again = session.pending is not None
        proposal = session.propose(obj)
        if not again:
            self.store.propose(live.id, session.episodes, len(session.placed), proposal.object, proposal.location,
                               proposal.ask)
        return proposal

    def correct(self, live: Live, location: int) -> tuple[Step, float | None]:
        """Record the correction; when it placed the last object the episode ends (its accuracy is returned) and
        the session's state at this boundary is stored in the same transaction."""
        session = live.session
        step = session.correct(location)
        finished = None
        accuracy = None
        if session.done:
            correct = sum(s.accepted for s in session.placed)
            episode = session.episodes
            live.last_episode = list(session.placed)
            accuracy = session.end_episode()
            live.accuracy.append(accuracy)
            finished = (correct, json.dumps(session.state_dict()), session.episodes)
            stage = self._after_episode(live)
            self.store.correct(live.id, episode, step.step_index, step.location, finished, stage)
            if stage is not None:
                live.participant.stage, live.participant.part = stage[1], stage[2]
                if len(stage) > 5:
                    live.participant.completion_code = stage[5]
        else:
            self.store.correct(live.id, session.episodes, step.step_index, step.location, None)
        return step, accuracy

    def step(self, live: Live, location: int | None, obj: int | None) -> tuple[Step | None, float | None, Proposal | None]:
        """Correct the pending proposal with ``location`` and propose ``obj`` next, either one alone or both (what
        a robot loop sends when the person picks the next object). Both halves are checked before either is
        applied, so a refused step changes nothing; both are written in one transaction."""
        session = live.session
        if location is None:
            return None, None, self.propose(live, obj)
        if obj is None:
            return (*self.correct(live, location), None)
        session.check_correction(location)
        session.check_next(obj)
        step = session.correct(location)
        proposal = session.propose(obj)
        self.store.step(live.id, session.episodes, step.step_index, step.location, proposal.object, proposal.location,
                        proposal.ask)
        return step, None, proposal
