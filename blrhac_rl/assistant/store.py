"""The SQLite record of every session, episode and step (WAL journal), written before each answer is sent.

Tables: ``meta`` (the preset, and the method and checkpoint digest, or the study file's digest and each
condition's method and checkpoint digest, the database was made for: a server with another one is refused,
since a session replays its steps through its model),
``participants`` (a study's participants: public id, sha256 of the secret token, label (the id the platform
passed), condition order, stage of the flow, consent and completion times, questionnaire answers, the other
URL parameters stored with them, their completion code), ``participant_tokens`` (the tokens of a participant's
other browsers: one id is one participant in any number of browsers), ``researcher_devices`` (sha256 of the
browsers the researcher logged in from, :mod:`.login`),
``sessions`` (public id, sha256 of the secret token, seed, the session state at its last episode boundary,
the participant label, the condition, whether it is a practice, the participant it belongs to),
``episodes`` (rack, accuracy once finished) and ``steps`` (object, proposal, correction; the correction is NULL
while the proposal is pending). Every change is one transaction; a killed server loses nothing it answered.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from ..errors import ConfigError

SCHEMA_VERSION = 1
#: meta keys added after databases were first made (what each names): an older database takes them on first use
LATER_META = {"checkpoint_sha256": "checkpoint"}
SYNC_MODES = ("normal", "full")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY, token_sha256 TEXT NOT NULL, seed INTEGER NOT NULL, created REAL NOT NULL,
    state TEXT NOT NULL, state_episodes INTEGER NOT NULL, participant TEXT
);
CREATE TABLE IF NOT EXISTS participants (
    id TEXT PRIMARY KEY, token_sha256 TEXT NOT NULL, label TEXT, created REAL NOT NULL, conditions TEXT NOT NULL,
    stage TEXT NOT NULL, part INTEGER NOT NULL, consented REAL, answers TEXT, completed REAL
);
CREATE TABLE IF NOT EXISTS participant_tokens (
    token_sha256 TEXT PRIMARY KEY, participant TEXT NOT NULL, created REAL NOT NULL
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS researcher_devices (token_sha256 TEXT PRIMARY KEY, created REAL NOT NULL) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS episodes (
    session TEXT NOT NULL REFERENCES sessions(id), episode INTEGER NOT NULL, rack TEXT NOT NULL,
    started REAL NOT NULL, finished REAL, correct INTEGER, PRIMARY KEY (session, episode)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS steps (
    session TEXT NOT NULL, episode INTEGER NOT NULL, t INTEGER NOT NULL, object INTEGER NOT NULL,
    proposal INTEGER NOT NULL, correction INTEGER, proposed REAL NOT NULL, corrected REAL,
    PRIMARY KEY (session, episode, t)
) WITHOUT ROWID;
"""


#: the tables of a sessions database (``participants`` came later: an older database takes it on first use)
TABLES = ("meta", "sessions", "episodes", "steps")
#: columns added later, per table, with their SQL type: an older database takes them on first use
LATER_COLUMNS = {
    "sessions": {"participant": "TEXT", "condition": "TEXT", "practice": "INTEGER NOT NULL DEFAULT 0", "owner": "TEXT"},
    "steps": {"asked": "INTEGER NOT NULL DEFAULT 0"},  # 1: the agent asked where the object goes instead of suggesting
    "participants": {"parameters": "TEXT", "completion_code": "TEXT"},
}


class StoreError(ConfigError):
    """The database is not a sessions database, or was made for another preset or method."""


@dataclass(frozen=True)
class SessionRow:
    id: str
    token_sha256: str
    seed: int
    state: str  #: JSON of the session state at its last episode boundary
    state_episodes: int  #: finished episodes in that state
    condition: str | None = None  #: the study condition whose model the session runs (None: the first)
    owner: str | None = None  #: the participant it belongs to (None: a session of its own)


@dataclass
class ParticipantRow:
    id: str
    token_sha256: str
    label: str | None
    conditions: list[str]  #: the participant's condition order
    stage: str  #: consent, instructions, part, questionnaire, done or declined
    part: int  #: the part of the plan in progress (stage ``part``)
    parameters: dict[str, str] | None = None  #: the study's other URL parameters (a platform's STUDY_ID, SESSION_ID)
    completion_code: str | None = None  #: the code they were given when done


class Store:
    """One connection to the sessions database (the server's one thread uses it).

    Args:
        path: the database file (created with its tables when missing).
        meta: what the database is for (preset, method); an existing database must hold the same.
        sync: ``normal`` (WAL: a killed server loses nothing; a power cut may lose the last answers) or
            ``full`` (an fsync per step: nothing answered is lost even then).
    """

    def __init__(self, path: str | Path, meta: dict[str, Any] | None = None, sync: str = "normal"):
        if sync not in SYNC_MODES:
            raise StoreError(f"sync: expected one of {list(SYNC_MODES)}, got {sync!r}")
        self.path = Path(path)
        if self.path.exists() and not self.path.is_file():
            raise StoreError(f"db: {self.path} is not a file")
        if self.path.is_file():
            self._check_sessions_database(sqlite3.connect(f"{self.path.absolute().as_uri()}?mode=ro", uri=True), True)
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute(f"PRAGMA synchronous={sync.upper()}")
            self.db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as err:
            raise StoreError(f"db: {self.path} is not a sessions database ({err})") from None
        for table, later in LATER_COLUMNS.items():
            columns = {row[1] for row in self.db.execute(f"PRAGMA table_info({table})")}
            for name, kind in later.items():
                if name not in columns:  # a database from before this column
                    self.db.execute(f"ALTER TABLE {table} ADD COLUMN {name} {kind}")
        if meta is not None:
            self._check_meta(meta)

    @classmethod
    def read_only(cls, path: str | Path) -> "Store":
        """The database opened read-only (a ``mode=ro`` URI: nothing is created or changed, not even its tables);
        a file that is not a sessions database is refused."""
        self = cls.__new__(cls)
        self.path = Path(path)
        if not self.path.is_file():
            raise StoreError(f"db: {self.path} does not exist")
        self.db = self._check_sessions_database(
            sqlite3.connect(f"{self.path.absolute().as_uri()}?mode=ro", uri=True, check_same_thread=False), False
        )
        return self

    def _check_sessions_database(self, db: sqlite3.Connection, close: bool) -> sqlite3.Connection:
        """``db`` if it is empty or holds this schema's tables, else a :class:`StoreError` (``db`` closed)."""
        try:
            tables = {name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as err:
            db.close()
            raise StoreError(f"db: {self.path} is not a sessions database ({err})") from None
        missing = sorted(set(TABLES) - tables)
        if missing and (tables or not close):  # a new, empty file may become one; a read-only one must be one
            db.close()
            raise StoreError(f"db: {self.path} is not a sessions database (it has no {', '.join(missing)} table)")
        if close:
            db.close()
        return db

    def _check_meta(self, meta: dict[str, Any]) -> None:
        stored = dict(self.db.execute("SELECT key, value FROM meta"))
        want = {"schema": str(SCHEMA_VERSION), **{k: json.dumps(v, sort_keys=True) for k, v in meta.items()}}
        if not stored:
            with self.transaction():
                self.db.executemany("INSERT INTO meta VALUES (?, ?)", sorted(want.items()))
            return
        for key, value in want.items():
            if key in LATER_META and key not in stored:  # a database from before the key: it holds this one from now on
                with self.transaction():
                    self.db.execute("INSERT INTO meta VALUES (?, ?)", (key, value))
            elif key not in stored:
                made = f"study {json.loads(stored['study'])['name']!r}" if "study" in stored else "no study file"
                raise StoreError(
                    f"{key}: {self.path} records sessions served with {made}; serve it as it was made, or use another db"
                )
            elif stored.get(key) != value:
                raise StoreError(
                    f"{key}: {self.path} records sessions of {stored.get(key)}, not {value}; its sessions would not "
                    f"replay under another {LATER_META.get(key, key)}: serve the same one, or use another db"
                )

    def meta(self) -> dict[str, Any]:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    def transaction(self):
        """``with store.transaction():`` one atomic write (BEGIN IMMEDIATE ... COMMIT, ROLLBACK on error)."""
        return _Transaction(self.db)

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ writes (one transaction each)
    def create_session(
        self, sid: str, token_sha256: str, seed: int, state: str, participant: str | None = None,
        condition: str | None = None, practice: bool = False, owner: str | None = None,
    ) -> None:
        with self.transaction():
            self.db.execute(
                "INSERT INTO sessions (id, token_sha256, seed, created, state, state_episodes, participant, condition, "
                "practice, owner) VALUES (?, ?, ?, ?, ?, 0, ?, ?, ?, ?)",
                (sid, token_sha256, seed, time.time(), state, participant, condition, int(practice), owner),
            )

    def create_participant(self, row: ParticipantRow) -> None:
        with self.transaction():
            self.db.execute(
                "INSERT INTO participants (id, token_sha256, label, created, conditions, stage, part, parameters) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (row.id, row.token_sha256, row.label, time.time(), json.dumps(row.conditions), row.stage, row.part,
                 None if row.parameters is None else json.dumps(row.parameters, sort_keys=True)),
            )

    def add_participant_token(self, pid: str, token_sha256: str) -> None:
        """Another browser of participant ``pid`` (the same id again): a token of its own."""
        with self.transaction():
            self.db.execute("INSERT INTO participant_tokens VALUES (?, ?, ?)", (token_sha256, pid, time.time()))

    def set_stage(self, pid: str, stage: str, part: int, stamp: str | None = None, answers: dict | None = None,
                  code: str | None = None) -> None:
        """The participant's stage of the flow; ``stamp`` (consented or completed) gets the time now, ``answers``
        the questionnaire's and ``code`` their completion code, in the same transaction."""
        with self.transaction():
            self._set_stage(pid, stage, part, stamp, answers, code)

    def _set_stage(self, pid, stage, part, stamp=None, answers=None, code=None) -> None:
        self.db.execute("UPDATE participants SET stage = ?, part = ? WHERE id = ?", (stage, part, pid))
        if stamp in ("consented", "completed"):
            self.db.execute(f"UPDATE participants SET {stamp} = ? WHERE id = ?", (time.time(), pid))
        if answers is not None:
            self.db.execute("UPDATE participants SET answers = ? WHERE id = ?", (json.dumps(answers, sort_keys=True), pid))
        if code is not None:
            self.db.execute("UPDATE participants SET completion_code = ? WHERE id = ?", (code, pid))

    def delete_participant(self, pid: str) -> bool:
        """Withdrawal of a study's participant: them, their tokens, sessions, episodes and steps, in one
        transaction."""
        with self.transaction():
            owned = [sid for (sid,) in self.db.execute("SELECT id FROM sessions WHERE owner = ?", (pid,))]
            for sid in owned:
                self._delete_session(sid)
            self.db.execute("DELETE FROM participant_tokens WHERE participant = ?", (pid,))
            return self.db.execute("DELETE FROM participants WHERE id = ?", (pid,)).rowcount == 1

    def add_researcher_device(self, token_sha256: str) -> None:
        with self.transaction():
            self.db.execute("INSERT OR IGNORE INTO researcher_devices VALUES (?, ?)", (token_sha256, time.time()))

    def begin_episode(self, sid: str, episode: int, rack: list[int]) -> None:
        with self.transaction():
            self.db.execute("INSERT INTO episodes VALUES (?, ?, ?, ?, NULL, NULL)", (sid, episode, json.dumps(rack), time.time()))

    def propose(self, sid: str, episode: int, t: int, obj: int, proposal: int, asked: bool = False) -> None:
        with self.transaction():
            self._propose(sid, episode, t, obj, proposal, time.time(), asked)

    def correct(
        self, sid: str, episode: int, t: int, location: int, finished: tuple[int, str, int] | None,
        stage: tuple | None = None,
    ) -> None:
        """The correction of step t; ``finished`` = (correct placements, the session state, finished episodes)
        when it ended the episode, and ``stage`` = (participant, stage, part[, stamp, answers, code]) when that
        ended their part (:meth:`set_stage`'s arguments), stored in the same transaction."""
        with self.transaction():
            self._correct(sid, episode, t, location, finished, time.time())
            if stage is not None:
                self._set_stage(*stage)

    def step(self, sid: str, episode: int, t: int, location: int, obj: int, proposal: int, asked: bool = False) -> None:
        """The correction of step t and the proposal of step t + 1 of the same episode, in one transaction (one
        commit per combined request)."""
        now = time.time()
        with self.transaction():
            self._correct(sid, episode, t, location, None, now)
            self._propose(sid, episode, t + 1, obj, proposal, now, asked)

    def delete_session(self, sid: str) -> bool:
        """Withdrawal: the session, its episodes and steps, gone in one transaction; whether it existed."""
        with self.transaction():
            return self._delete_session(sid)

    def _delete_session(self, sid: str) -> bool:
        self.db.execute("DELETE FROM steps WHERE session = ?", (sid,))
        self.db.execute("DELETE FROM episodes WHERE session = ?", (sid,))
        return self.db.execute("DELETE FROM sessions WHERE id = ?", (sid,)).rowcount == 1

    def _propose(self, sid: str, episode: int, t: int, obj: int, proposal: int, now: float, asked: bool = False) -> None:
        self.db.execute("INSERT INTO steps (session, episode, t, object, proposal, correction, proposed, corrected, asked) "
                        "VALUES (?, ?, ?, ?, ?, NULL, ?, NULL, ?)", (sid, episode, t, obj, proposal, now, int(asked)))

    def _correct(self, sid, episode, t, location, finished, now: float) -> None:
        self.db.execute(
            "UPDATE steps SET correction = ?, corrected = ? WHERE session = ? AND episode = ? AND t = ?",
            (location, now, sid, episode, t),
        )
        if finished is not None:
            correct, state, episodes = finished
            self.db.execute(
                "UPDATE episodes SET finished = ?, correct = ? WHERE session = ? AND episode = ?",
                (now, correct, sid, episode),
            )
            self.db.execute("UPDATE sessions SET state = ?, state_episodes = ? WHERE id = ?", (state, episodes, sid))

    # ------------------------------------------------------------------ reads
    def sessions(self) -> list[SessionRow]:
        return [SessionRow(*row) for row in self.db.execute(
            "SELECT id, token_sha256, seed, state, state_episodes, condition, owner FROM sessions ORDER BY rowid")]

    def participants(self) -> list[ParticipantRow]:
        rows = self.db.execute("SELECT id, token_sha256, label, conditions, stage, part, parameters, completion_code "
                               "FROM participants ORDER BY created, id")
        return [ParticipantRow(pid, token, label, json.loads(order), stage, part, None if params is None else json.loads(params), code)
                for pid, token, label, order, stage, part, params, code in rows]

    def participant_tokens(self) -> dict[str, list[str]]:
        """Per participant, the sha256 of their other browsers' tokens."""
        out: dict[str, list[str]] = {}
        for token, pid in self.db.execute("SELECT token_sha256, participant FROM participant_tokens ORDER BY created"):
            out.setdefault(pid, []).append(token)
        return out

    def researcher_devices(self) -> set[str]:
        return {token for (token,) in self.db.execute("SELECT token_sha256 FROM researcher_devices")}

    def last_activity(self) -> dict[str, float]:
        """Per participant, when they last did anything recorded: joined, consented, began an episode, were
        proposed a placement or corrected one, answered (what tells an abandoned participant)."""
        out = {pid: max(t for t in times if t is not None) for pid, *times in self.db.execute(
            "SELECT id, created, consented, completed FROM participants")}
        for query in ("SELECT p.owner, MAX(e.started) FROM episodes e JOIN sessions p ON p.id = e.session "
                      "WHERE p.owner IS NOT NULL GROUP BY p.owner",
                      "SELECT p.owner, MAX(COALESCE(s.corrected, s.proposed)) FROM steps s JOIN sessions p "
                      "ON p.id = s.session WHERE p.owner IS NOT NULL GROUP BY p.owner"):
            for pid, latest in self.db.execute(query):
                if pid in out and latest is not None:
                    out[pid] = max(out[pid], latest)
        return out

    def participant_summaries(self) -> list[dict[str, Any]]:
        """Per participant: id, label, condition order, stage, part, consent and completion times, answers, and
        the finished episodes of each of their sessions (the researcher page)."""
        played: dict[str, list[dict[str, Any]]] = {}
        curves = self.accuracies()
        for sid, owner, condition, practice in self.db.execute(
            "SELECT id, owner, condition, practice FROM sessions WHERE owner IS NOT NULL ORDER BY created, id"
        ):
            played.setdefault(owner, []).append(
                {"session": sid, "condition": condition, "practice": bool(practice), "accuracy": curves.get(sid, [])})
        return [
            {"id": pid, "participant": label, "created": created, "conditions": json.loads(order), "stage": stage,
             "part": part, "consented": consented, "completed": completed,
             "answers": None if answers is None else json.loads(answers), "sessions": played.get(pid, []),
             "parameters": None if params is None else json.loads(params), "completion_code": code}
            for pid, label, created, order, stage, part, consented, answers, completed, params, code in self.db.execute(
                "SELECT id, label, created, conditions, stage, part, consented, answers, completed, parameters, "
                "completion_code FROM participants ORDER BY created, id")
        ]

    def condition_accuracies(self) -> dict[str, list[list[float]]]:
        """Accuracy per episode of every session that is not a practice, grouped by condition (None: sessions of
        a server without conditions)."""
        curves = self.accuracies()
        out: dict[str, list[list[float]]] = {}
        for sid, condition in self.db.execute("SELECT id, condition FROM sessions WHERE practice = 0 ORDER BY created, id"):
            if curves.get(sid):
                out.setdefault(condition, []).append(curves[sid])
        return out

    def open_episode(self, sid: str, episode: int) -> tuple[list[int], list[tuple[int, int, int | None]]] | None:
        """The rack and steps (object, proposal, correction or None) of episode ``episode`` if it was begun."""
        row = self.db.execute("SELECT rack FROM episodes WHERE session = ? AND episode = ?", (sid, episode)).fetchone()
        if row is None:
            return None
        steps = self.db.execute(
            "SELECT object, proposal, correction FROM steps WHERE session = ? AND episode = ? ORDER BY t", (sid, episode)
        ).fetchall()
        return json.loads(row[0]), steps

    def accuracies(self, sid: str | None = None) -> dict[str, list[float]]:
        """Accuracy of every finished episode, per session, in episode order."""
        query = "SELECT e.session, e.episode, e.correct, json_array_length(e.rack) FROM episodes e WHERE finished IS NOT NULL"
        args: tuple = ()
        if sid is not None:
            query += " AND e.session = ?"
            args = (sid,)
        out: dict[str, list[float]] = {}
        for session, _, correct, n in self.db.execute(query + " ORDER BY e.session, e.episode", args):
            out.setdefault(session, []).append(correct / n)
        return out

    def session_summaries(self) -> list[dict[str, Any]]:
        """Per session: id, participant, created, finished episodes, steps, accuracy per episode (the researcher
        page)."""
        curves = self.accuracies()
        steps = dict(self.db.execute("SELECT session, COUNT(*) FROM steps WHERE correction IS NOT NULL GROUP BY session"))
        questions = dict(self.db.execute("SELECT session, SUM(asked) FROM steps WHERE correction IS NOT NULL GROUP BY session"))
        return [
            {"id": sid, "participant": participant, "created": created, "condition": condition,
             "practice": bool(practice), "episodes": len(curves.get(sid, [])), "steps": steps.get(sid, 0),
             "questions": questions.get(sid, 0), "accuracy": curves.get(sid, [])}
            for sid, participant, created, condition, practice in self.db.execute(
                "SELECT id, participant, created, condition, practice FROM sessions ORDER BY created, id")
        ]

    def step_rows(self) -> Iterator[tuple]:
        """Every corrected step, sessions in the order they were made: session, participant, condition,
        practice, episode, t, object, proposal, correction, proposed, corrected, asked."""
        yield from self.db.execute(
            "SELECT s.session, p.participant, p.condition, p.practice, s.episode, s.t, s.object, s.proposal, "
            "s.correction, s.proposed, s.corrected, s.asked FROM steps s JOIN sessions p ON p.id = s.session "
            "WHERE s.correction IS NOT NULL ORDER BY p.rowid, s.episode, s.t"
        )

    def finished_episodes(self, condition: str | None = None) -> Iterator[tuple[str, str | None, int, str, list[tuple[int, int, int]]]]:
        """Every finished episode of the sessions that are not a practice (of ``condition`` alone when given), in
        (session, episode) order: session, the participant it belongs to (None: a session of its own), episode,
        rack JSON, and its steps as (object, proposal, correction) in step order (what an export reads)."""
        columns = {row[1] for row in self.db.execute("PRAGMA table_info(sessions)")}
        where, args = ("AND p.condition = ?", (condition,)) if condition is not None else ("", ())
        if "practice" in columns:  # (a database from before studies, read-only, has no practice sessions)
            where = "AND p.practice = 0 " + where
        elif condition is not None:
            raise StoreError(f"condition: {self.path} records no conditions (it is from before study files)")
        owner = "p.owner" if "owner" in columns else "NULL"
        episodes = self.db.execute(
            f"SELECT e.session, {owner}, e.episode, e.rack FROM episodes e JOIN sessions p ON p.id = e.session "
            f"WHERE e.finished IS NOT NULL {where} ORDER BY e.session, e.episode", args
        )
        steps = self.db.execute(
            "SELECT s.session, s.episode, s.object, s.proposal, s.correction FROM steps s JOIN episodes e "
            "ON e.session = s.session AND e.episode = s.episode JOIN sessions p ON p.id = s.session "
            f"WHERE e.finished IS NOT NULL {where} ORDER BY s.session, s.episode, s.t", args
        )
        pending = next(steps, None)
        for sid, participant, episode, rack in episodes:
            rows = []
            while pending is not None and pending[0] == sid and pending[1] == episode:
                rows.append(pending[2:])
                pending = next(steps, None)
            yield sid, participant, episode, rack, rows


class _Transaction:
    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, kind, value, tb):
        self.db.execute("COMMIT" if kind is None else "ROLLBACK")
        return False
