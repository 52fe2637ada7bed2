"""Live sessions with their durable record: every change is written to the :class:`~.store.Store` before the
caller (the web app) answers, and a restarted server restores any session on its first request.

A session is reached with its token ``<id>.<secret>``: the id is public (the researcher page lists it), the
secret comes from :mod:`secrets` and only its sha256 is stored; it is compared with :func:`hmac.compare_digest`.

Restore: the store keeps each session's :meth:`~.session.Session.state_dict` at its last episode boundary;
the steps of the episode in progress after it are replayed through the agent (deterministic: same code, same
seed), and every replayed proposal is checked against the recorded one.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
from dataclasses import dataclass, field

from ..person import draw_objects
from ..seeding import derive_seed, generator
from .session import Assistant, Proposal, Session, SessionError, Step
from .store import SessionRow, Store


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


class Recorder:
    """All sessions of one server: creation, lookup by token, and the recorded steps.

    Args:
        assistant: the loaded model and preset.
        store: the SQLite record.
        seed: sessions created without a seed get ``derive_seed(seed, "session", n)`` for the n-th session.
    """

    def __init__(self, assistant: Assistant, store: Store, seed: int = 0):
        self.assistant, self.store, self.seed = assistant, store, seed
        self.rows = {row.id: row for row in store.sessions()}
        self.live: dict[str, Live] = {}

    def __len__(self) -> int:
        return len(self.rows)

    # ------------------------------------------------------------------ sessions
    def create(self, seed: int | None = None, participant: str | None = None) -> tuple[str, Live]:
        """A new person (labelled ``participant`` when given): returns their token (shown once, never stored) and
        the live session."""
        seed = derive_seed(self.seed, "session", len(self.rows)) if seed is None else seed
        sid = secrets.token_hex(8)
        while sid in self.rows:
            sid = secrets.token_hex(8)
        secret = secrets.token_urlsafe(32)
        session = self.assistant.session(seed)
        state = json.dumps(session.state_dict())
        self.store.create_session(sid, _digest(secret), seed, state, participant)
        self.rows[sid] = SessionRow(sid, _digest(secret), seed, state, 0)
        live = self.live[sid] = Live(sid, session)
        return f"{sid}.{secret}", live

    def withdraw(self, sid: str) -> bool:
        """A participant withdraws: every record of session ``sid`` is deleted (its token stops working at once);
        whether there was one."""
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
        live = self.live.get(sid)
        if live is None:
            live = self.live[sid] = self._restore(row)
        return live

    def _restore(self, row) -> Live:
        session = self.assistant.restore(json.loads(row.state))
        live = Live(row.id, session, self.store.accuracies(row.id).get(row.id, []))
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
            self.store.propose(live.id, session.episodes, len(session.placed), proposal.object, proposal.location)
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
            self.store.correct(live.id, episode, step.step_index, step.location, finished)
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
        self.store.step(live.id, session.episodes, step.step_index, step.location, proposal.object, proposal.location)
        return step, None, proposal
