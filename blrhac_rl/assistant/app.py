"""The web app: a JSON API over the :class:`~.recorder.Recorder` and one page of plain HTML/CSS/JS (no build
step, no CDN, works offline).

Routes (a person's routes take ``Authorization: Bearer <token>``; the researcher's HTTP Basic auth with the
server's password, and do not exist when the server has none):

=========================================  =====================================================================
``GET /``                                   the person's page
``GET /api/config``                         preset names, slot positions and capacities, episode length, method, the study's texts
``POST /api/sessions``                      a new session: ``{"seed"?, "participant"?}`` -> ``{"token", "session"}`` (201);
                                            a server of a study file refuses it (409): its people are participants
``POST /api/participants``                  a study's new participant: ``{"participant"?}`` -> ``{"token", "participant"}``
``GET /api/participant``                    their stage, parts and (at the end) the completion code
``POST /api/participant/consent``           ``{"agree"}``: true goes on, false ends the study for them
``POST /api/participant/instructions``      ``{}``: read; the first part begins
``POST /api/participant/questionnaire``     ``{"answers": {item id: answer}}`` after the last part
``GET /api/session``                        the session: rack, surface, pending proposal, accuracy per episode
``POST /api/session/episodes``              the next episode: ``{"rack"?: [object types]}`` (201)
``POST /api/session/propose``               ``{"object"}`` -> ``{"location", "scores"}`` over vacant locations
``POST /api/session/correct``               ``{"location"}`` (the proposal to accept it) -> the step, and the
                                            episode's accuracy when it placed the last object
``POST /api/session/step``                  ``{"location"?, "object"?}``: correct the pending proposal and propose
                                            the next object in one request (what a robot loop sends when the
                                            person picks the next object) -> ``{"step", "proposal"}``, each null
                                            when its half was not asked for; both halves are checked first
``GET /researcher``                         sessions with their accuracy curves
``GET /api/researcher/sessions``            the same as JSON
``GET /api/researcher/participants``        a study's participants: condition order, stage, sessions, answers
``GET /api/researcher/steps.csv``           every recorded step as CSV (participant, condition, practice, times)
``GET /api/researcher/questionnaire.csv``   every participant's answers as CSV
``GET /api/researcher/accuracy.png``        accuracy per episode per condition (practice left out), mean and 95% CI
``DELETE /api/researcher/sessions/{id}``    withdrawal: the session and every step of it deleted (204)
``DELETE /api/researcher/participants/{id}`` withdrawal of a study's participant and all their sessions (204)
=========================================  =====================================================================

Every route and dependency that reads or writes the recorder or the database is ``async``: they all run on the
one event loop, one at a time between awaits, so no two of them use the database connection at once (a plain
``def`` would run in FastAPI's thread pool, beside the loop's transactions). A person's routes
(``/api/session...``) take a session's token, or a participant's, which reaches the session
of their part in progress. Every bad request gets a 4xx JSON ``{"error": {"field", "message"}}`` and changes
nothing: 400 malformed body
(or nested deeper than ``max_json_depth``, checked before parsing) or a Host header the server does not serve
(DNS rebinding), 401 unknown token or password, 403 an Origin of another site, 404 unknown route, 409 valid but
not now (no pending proposal, an episode in progress), 413 body too large, 415 a body that is not
``application/json`` (a page of another site cannot send one without a CORS preflight, which is never granted),
422 a value the session refuses (object not on the rack, occupied location), 429 too many new sessions from one
address or in all, or too many wrong researcher passwords (with ``Retry-After``). Nothing a client sends is
unpickled or loaded as a model.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import csv
import dataclasses
import io
import json
import logging
import math
import re
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from ..data.dataset import file_sha256
from ..report.figures import participants_figure
from .config import ServeConfig
from .recorder import Live, Recorder, UnknownSession
from .session import Assistant, SessionError, surface
from .store import ParticipantRow, Store
from .study import Study

log = logging.getLogger("blrhac_rl.assistant")

#: served with every page: nothing but this origin may provide scripts, styles or connections
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'",
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-cache",
    "Referrer-Policy": "no-referrer",
}
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/static/style.css": ("style.css", "text/css; charset=utf-8"),
    "/static/researcher.js": ("researcher.js", "text/javascript; charset=utf-8"),
}
MAX_SEED = 2**63 - 1


class ApiError(Exception):
    """A 4xx answer naming the field at fault."""

    def __init__(self, status: int, field: str, message: str, headers: dict[str, str] | None = None):
        super().__init__(f"{field}: {message}")
        self.status, self.field, self.message, self.headers = status, field, message, headers


def error_response(status: int, field: str, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": {"field": field, "message": message}}, status_code=status, headers=headers)


def _static(name: str) -> bytes:
    return (resources.files(__package__) / "static" / name).read_bytes()


def json_depth(body: bytes) -> int:
    """How deeply ``body``'s JSON arrays and objects nest, counted without parsing (brackets inside strings
    skipped), so that a body nested thousands deep is refused before the parser recurses into it."""
    depth = deepest = 0
    in_string = escaped = False
    for byte in body:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:  # backslash
                escaped = True
            elif byte == 0x22:  # quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):  # [ {
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return deepest


class RateLimit:
    """At most ``per_minute`` events per key (a client address) in any 60 s; memory bounded by the keys seen
    in the last minute."""

    def __init__(self, per_minute: int, clock=time.monotonic):
        self.per_minute, self.clock = per_minute, clock
        self.events: dict[str, deque] = {}

    def full(self, key: str) -> bool:
        """Whether ``key`` has used its minute (expired events forgotten first)."""
        now = self.clock()
        for name in list(self.events):
            times = self.events[name]
            while times and now - times[0] >= 60:
                times.popleft()
            if not times:
                del self.events[name]
        return len(self.events.get(key, ())) >= self.per_minute

    def add(self, key: str) -> None:
        self.events.setdefault(key, deque()).append(self.clock())

    def retry_after(self, key: str) -> str:
        times = self.events.get(key)
        return str(max(1, math.ceil(60 - (self.clock() - times[0])))) if times else "1"


async def read_json(request: Request, limit: int, fields: dict[str, bool], depth: int = 8) -> dict[str, Any]:
    """The request body as a JSON object of the known ``fields`` (name -> required), at most ``limit`` bytes,
    sent as ``application/json`` (so that no page of another site can post it without a CORS preflight) and
    nested at most ``depth`` deep."""
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "application/json":
        raise ApiError(415, "content-type", f"expected application/json, got {kind or 'none'!r}")
    length = request.headers.get("content-length")
    if length is not None and (not length.isdigit() or int(length) > limit):
        raise ApiError(413, "body", f"expected at most {limit} bytes")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise ApiError(413, "body", f"expected at most {limit} bytes")
    if not body.strip():
        data: Any = {}
    else:
        if json_depth(body) > depth:
            raise ApiError(400, "body", f"expected JSON nested at most {depth} deep")
        try:
            data = json.loads(body)
        except (UnicodeDecodeError, ValueError, RecursionError) as err:  # ValueError: an integer of > 4300 digits
            raise ApiError(400, "body", f"malformed JSON ({err})") from None
    if not isinstance(data, dict):
        raise ApiError(400, "body", f"expected a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ApiError(400, unknown[0], f"unknown field; expected some of {sorted(fields)}")
    for name, required in fields.items():
        if required and name not in data:
            raise ApiError(400, name, "missing")
    return data


def _integer(data: dict, name: str, low: int, high: int) -> int:
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value < high:
        raise ApiError(422, name, f"expected an integer in [{low}, {high}), got {value!r}")
    return value


#: what a participant label may be (what crowd platforms pass in a URL: letters, digits, ``_``, ``-``, ``.``)
PARTICIPANT = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def _participant(value: Any) -> str:
    if not isinstance(value, str) or not PARTICIPANT.fullmatch(value):
        raise ApiError(422, "participant", "expected 1 to 64 letters, digits, '_', '-' or '.'")
    return value


def _client(request: Request) -> str:
    """The client's address, the key of the rate limits."""
    return request.client.host if request.client else "unknown"


def session_view(live: Live, assistant: Assistant) -> dict[str, Any]:
    """What the page draws: the rack still to place, the surface (between episodes: the last one's), the
    pending proposal, the accuracy curve."""
    session = live.session
    pending = session.pending
    placed = session.placed if session.in_episode else live.last_episode  # a finished episode stays in view
    occupancy, contents, free = surface(assistant.preset, placed)
    return {
        "id": live.id,
        "method": assistant.method if live.participant is None else None,  # a study's participant is blind to it
        "episodes": session.episodes,
        "in_episode": session.in_episode,
        "rack": session.rack,
        "remaining": session.remaining if session.in_episode else None,
        "placed": [{"object": s.object, "proposal": s.proposal, "location": s.location} for s in placed],
        "occupancy": occupancy,  # the env's rack: a cell per place
        "contents": contents,  # per location: the objects placed there, in order
        "free": free,  # per location: its free places
        "pending": None if pending is None else _proposal(pending),
        "accuracy": live.accuracy,
    }


def _proposal(proposal) -> dict[str, Any]:
    """The agent's proposal; with ``ask`` it asks where the object goes (``location`` is its guess, not shown)."""
    return {
        "object": proposal.object,
        "location": proposal.location,
        "scores": [{"location": l, "score": s} for l, s in proposal.scores.items()],
        "ask": proposal.ask,
    }


def _step(live: Live, step, accuracy: float | None) -> dict[str, Any]:
    return {
        "object": step.object, "proposal": step.proposal, "location": step.location, "accepted": step.accepted,
        "step_index": step.step_index, "episode_done": accuracy is not None, "accuracy": accuracy,
        "episodes": live.session.episodes,
    }


@dataclass
class Served:
    """What every route reads: the config, the study, the first condition's assistant, the database and the
    limits (``app.state.served``)."""

    config: ServeConfig
    study: Study
    assistant: Assistant
    store: Store
    recorder: Recorder
    names: dict[str, list[str]]
    new_sessions: RateLimit
    wrong_passwords: RateLimit


async def served(request: Request) -> Served:
    return request.app.state.served


def _token(request: Request) -> str:
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise ApiError(401, "authorization", "expected 'Bearer <session token>'", {"WWW-Authenticate": "Bearer"})
    return token.strip()


async def person(request: Request, srv: Served = Depends(served)) -> Live:
    """The session of the request's bearer token: a session's own, or a participant's part in progress (401
    without a token that matches; 409 when the participant is at another stage)."""
    token = _token(request)
    row = srv.recorder.participant(token)
    return srv.recorder.get(token) if row is None else srv.recorder.current(row)


async def participant(request: Request, srv: Served = Depends(served)) -> ParticipantRow:
    """The study participant of the request's bearer token (401 without one that matches)."""
    row = srv.recorder.participant(_token(request))
    if row is None:
        raise UnknownSession("unknown participant token")
    return row


def participant_view(row: ParticipantRow, srv: Served) -> dict[str, Any]:
    """What the participant's page draws between episodes: the stage, the parts (no condition names), and the
    completion code once done."""
    parts = srv.recorder.plan(row)
    played = {p["part"]: p for p in _played(row, srv)}
    return {
        "id": row.id, "participant": row.label, "stage": row.stage, "part": row.part,
        "parts": [{"practice": p.practice, "episodes": p.episodes, "played": played.get(k, {}).get("played", 0)}
                  for k, p in enumerate(parts)],
        "completion_code": srv.study.completion_code if row.stage == "done" else None,
        "session": session_view(srv.recorder.current(row), srv.assistant) if row.stage == "part" else None,
    }


def _played(row: ParticipantRow, srv: Served) -> list[dict[str, Any]]:
    """Finished episodes of each of the participant's parts (their sessions' own rows only)."""
    return [{"part": k, "played": len(srv.store.accuracies(sid).get(sid, []))}
            for k, sid in enumerate(srv.recorder.owned.get(row.id, []))]


async def researcher(request: Request, srv: Served = Depends(served)) -> Served:
    """The researcher's HTTP Basic password (404 when the server has none; 429 after too many wrong ones)."""
    config = srv.config
    if config.researcher is None:
        raise ApiError(404, "path", "Not Found")
    client = _client(request)
    if srv.wrong_passwords.full(client):
        raise ApiError(429, "authorization", f"too many wrong passwords; at most {config.login_rate} a minute",
                       {"Retry-After": srv.wrong_passwords.retry_after(client)})
    challenge = {"WWW-Authenticate": 'Basic realm="blrhac-rl researcher", charset="UTF-8"'}
    scheme, _, encoded = request.headers.get("authorization", "").partition(" ")
    try:
        password = base64.b64decode(encoded, validate=True).decode().partition(":")[2]
    except (binascii.Error, UnicodeDecodeError):
        password = ""
    # scrypt takes tens of ms: off the event loop, which serves every participant
    if scheme.lower() != "basic" or not await run_in_threadpool(config.researcher.matches, password):
        if scheme:  # a browser's first request, before it asks for the password, is no wrong guess
            srv.wrong_passwords.add(client)
        raise ApiError(401, "authorization", "expected the researcher password (HTTP Basic)", challenge)
    return srv


async def body(request: Request, fields: dict[str, bool], srv: Served) -> dict[str, Any]:
    return await read_json(request, srv.config.max_body_bytes, fields, srv.config.max_json_depth)


def page(name: str) -> Response:
    kind = dict(STATIC.values())[name]
    return Response(_static(name), media_type=kind, headers=PAGE_HEADERS)


# ---------------------------------------------------------------------- pages
pages = APIRouter(include_in_schema=False)


@pages.get("/")
def person_page():
    return page("index.html")


@pages.get("/static/app.js")
def person_script():
    return page("app.js")


@pages.get("/static/style.css")
def stylesheet():
    return page("style.css")


@pages.get("/researcher", dependencies=[Depends(researcher)])
def researcher_page():
    return Response(_static("researcher.html"), media_type="text/html; charset=utf-8", headers=PAGE_HEADERS)


@pages.get("/static/researcher.js", dependencies=[Depends(researcher)])
def researcher_script():
    return page("researcher.js")


# ---------------------------------------------------------------------- the person's API
person_api = APIRouter(prefix="/api")


@person_api.get("/config")
async def get_config(srv: Served = Depends(served)):
    preset = srv.assistant.preset
    return {
        "preset": preset.name, **srv.names, "num_instances": preset.horizon,
        "method": None if srv.study.flow else srv.assistant.method,
        "positions": None if preset.location_positions is None else [list(p) for p in preset.location_positions],
        "capacities": list(preset.capacities),
        "researcher": srv.config.researcher is not None, "study": srv.study.public(),
    }


def _admit(request: Request, srv: Served) -> None:
    """The limits on new sessions and participants: per client address and minute, and in all."""
    client, config = _client(request), srv.config
    if srv.new_sessions.full(client):
        raise ApiError(429, "sessions", f"at most {config.session_rate} new sessions a minute from one address",
                       {"Retry-After": srv.new_sessions.retry_after(client)})
    if len(srv.recorder) >= config.max_sessions:
        raise ApiError(429, "sessions", f"this server holds its maximum of {config.max_sessions} sessions")
    srv.new_sessions.add(client)


@person_api.post("/sessions", status_code=201)
async def create_session(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"seed": False, "participant": False}, srv)
    seed = _integer(data, "seed", 0, MAX_SEED) if "seed" in data else None
    label = _participant(data["participant"]) if "participant" in data else None
    if srv.study.flow:
        raise ApiError(409, "sessions", f"this server runs the study {srv.study.name!r}: its people start as "
                                        "participants (POST /api/participants)")
    _admit(request, srv)
    token, live = srv.recorder.create(seed, label)
    return JSONResponse({"token": token, "session": session_view(live, srv.assistant)}, status_code=201)


@person_api.post("/participants", status_code=201)
async def create_participant(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"participant": False}, srv)
    label = _participant(data["participant"]) if "participant" in data else None
    if not srv.study.flow:
        raise ApiError(409, "participants", "this server runs no study file (serve.py study=PATH); start a session "
                                            "with POST /api/sessions")
    _admit(request, srv)
    token, row = srv.recorder.create_participant(label)
    return JSONResponse({"token": token, "participant": participant_view(row, srv)}, status_code=201)


@person_api.get("/participant")
async def get_participant(row: ParticipantRow = Depends(participant), srv: Served = Depends(served)):
    return participant_view(row, srv)


@person_api.post("/participant/consent")
async def give_consent(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"agree": True}, srv)
    if not isinstance(data["agree"], bool):
        raise ApiError(422, "agree", f"expected true or false, got {data['agree']!r}")
    row = await participant(request, srv)
    srv.recorder.consent(row, data["agree"])
    return participant_view(row, srv)


@person_api.post("/participant/instructions")
async def instructions_read(request: Request, srv: Served = Depends(served)):
    await body(request, {}, srv)
    row = await participant(request, srv)
    srv.recorder.read_instructions(row)
    return participant_view(row, srv)


@person_api.post("/participant/questionnaire")
async def questionnaire(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"answers": True}, srv)
    answers = data["answers"]
    if not isinstance(answers, dict):
        raise ApiError(422, "answers", f"expected an object of item id -> answer, got {type(answers).__name__}")
    items = {q.id: q for q in srv.study.questionnaire}
    unknown = sorted(set(answers) - set(items))
    if unknown:
        raise ApiError(422, f"answers.{unknown[0]}", f"no such item; expected some of {sorted(items)}")
    kept = {}
    for qid, question in items.items():
        if qid not in answers:
            if question.kind == "likert":
                raise ApiError(422, f"answers.{qid}", "missing")
            continue
        try:
            kept[qid] = question.check(answers[qid])
        except ValueError as err:
            raise ApiError(422, f"answers.{qid}", str(err)) from None
    row = await participant(request, srv)
    srv.recorder.answer(row, kept)
    return participant_view(row, srv)


@person_api.get("/session")
async def get_session(live: Live = Depends(person), srv: Served = Depends(served)):
    return session_view(live, srv.assistant)


@person_api.post("/session/episodes", status_code=201)
async def begin_episode(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"rack": False}, srv)
    live = await person(request, srv)
    if "rack" in data and srv.study.flow:
        raise ApiError(400, "rack", f"the study {srv.study.name!r} sets the racks (its study file's racks)")
    srv.recorder.begin_episode(live, data.get("rack"))
    return JSONResponse(session_view(live, srv.assistant), status_code=201)


@person_api.post("/session/propose")
async def propose(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"object": True}, srv)
    live = await person(request, srv)
    return JSONResponse(_proposal(srv.recorder.propose(live, data["object"])))


@person_api.post("/session/correct")
async def correct(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"location": True}, srv)
    live = await person(request, srv)
    step, accuracy = srv.recorder.correct(live, data["location"])
    return JSONResponse(_step(live, step, accuracy))


@person_api.post("/session/step")
async def step(request: Request, srv: Served = Depends(served)):
    data = await body(request, {"location": False, "object": False}, srv)
    if not data:
        raise ApiError(400, "body", "expected location (the correction), object (the next proposal) or both")
    live = await person(request, srv)
    done, accuracy, proposal = srv.recorder.step(live, data.get("location"), data.get("object"))
    return JSONResponse({
        "step": None if done is None else _step(live, done, accuracy),
        "proposal": None if proposal is None else _proposal(proposal),
    })


# ---------------------------------------------------------------------- the researcher's API
researcher_api = APIRouter(prefix="/api/researcher")


@researcher_api.get("/sessions")
async def researcher_sessions(srv: Served = Depends(researcher)):
    study = srv.study
    return {"preset": srv.assistant.preset.name, "method": srv.assistant.method, "study": study.name if study.flow else None,
            "conditions": [{"name": c.name, "method": c.method} for c in study.conditions],
            "sessions": srv.store.session_summaries()}


@researcher_api.get("/participants")
async def researcher_participants(srv: Served = Depends(researcher)):
    return {"study": srv.study.name if srv.study.flow else None, "participants": srv.store.participant_summaries()}


@researcher_api.delete("/participants/{pid}", status_code=204)
async def withdraw_participant(pid: str, srv: Served = Depends(researcher)):
    """A study's participant withdraws: they and all their sessions, episodes and steps are deleted."""
    return _withdrawn(srv.recorder.withdraw_participant(pid), "participant", pid)


def _withdrawn(existed: bool, field: str, name: str) -> Response:
    if not existed:
        raise ApiError(404, field, f"no {field} {name!r}")
    return Response(status_code=204)


@researcher_api.get("/questionnaire.csv")
async def researcher_answers(srv: Served = Depends(researcher)):
    items = [q.id for q in srv.study.questionnaire]
    rows = [["participant_id", "participant", "conditions", "stage", "consented", "completed", *items]]
    for p in srv.store.participant_summaries():
        answers = p["answers"] or {}
        rows.append([p["id"], p["participant"] or "", " ".join(p["conditions"]), p["stage"],
                     "" if p["consented"] is None else f"{p['consented']:.6f}",
                     "" if p["completed"] is None else f"{p['completed']:.6f}", *[answers.get(i, "") for i in items]])
    return _csv(rows, "questionnaire.csv")


def _csv(rows: list[list[Any]], name: str) -> Response:
    out = io.StringIO()
    csv.writer(out).writerows(rows)
    headers = {"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"}
    return Response(out.getvalue(), media_type="text/csv; charset=utf-8", headers=headers)


@researcher_api.delete("/sessions/{sid}", status_code=204)
async def withdraw(sid: str, srv: Served = Depends(researcher)):
    """A participant withdraws: their session, episodes and steps are deleted."""
    return _withdrawn(srv.recorder.withdraw(sid), "session", sid)


@researcher_api.get("/accuracy.png")
async def researcher_figure(srv: Served = Depends(researcher)):
    """Accuracy per episode per condition, mean and 95% CI (the report's figure code): the curves read on the
    event loop, the drawing in a worker thread."""
    by_condition = srv.store.condition_accuracies()
    curves = {c.name: by_condition.get(c.name, []) + (by_condition.get(None, []) if k == 0 else [])
              for k, c in enumerate(srv.study.conditions)}
    return Response(await run_in_threadpool(_draw, curves), media_type="image/png", headers={"Cache-Control": "no-store"})


def _draw(curves: dict[str, list[list[float]]]) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        return participants_figure(curves, Path(tmp) / "accuracy.png").read_bytes()


@researcher_api.get("/steps.csv")
async def researcher_csv(srv: Served = Depends(researcher)):
    rows = [["session", "participant", "condition", "practice", "episode", "step", "object", "object_name", "proposal",
             "proposal_name", "location", "location_name", "accepted", "asked", "proposed_at", "corrected_at", "response_s"]]
    obj_names, loc_names = srv.names["objects"], srv.names["locations"]
    first = srv.study.conditions[0].name
    for sid, label, condition, practice, episode, t, obj, proposal, location, proposed, corrected, asked in srv.store.step_rows():
        rows.append([sid, label or "", condition or first, int(practice), episode + 1, t, obj, obj_names[obj], proposal,
                     loc_names[proposal], location, loc_names[location], int(proposal == location and not asked), asked,
                     f"{proposed:.6f}", f"{corrected:.6f}", f"{corrected - proposed:.3f}"])
    return _csv(rows, "steps.csv")


# ---------------------------------------------------------------------- errors: always JSON, never 500 for input
async def _api_error(request, err: ApiError):
    return error_response(err.status, err.field, err.message, err.headers)


async def _session_error(request, err: SessionError):
    return error_response(409 if err.conflict else 422, err.field, err.message)


async def _unknown(request, err):
    return error_response(401, "authorization", "unknown session token", {"WWW-Authenticate": "Bearer"})


async def _validation(request, err: RequestValidationError):
    first = (err.errors() or [{}])[0]
    field = ".".join(str(p) for p in first.get("loc", ["request"]))
    return error_response(422, field, str(first.get("msg", "invalid request")))


async def _http(request, err: HTTPException):
    return error_response(err.status_code, "path", str(err.detail), getattr(err, "headers", None))


async def _bug(request, err: Exception):
    log.exception("internal error on %s %s", request.method, request.url.path)
    return error_response(500, "server", f"internal error ({type(err).__name__}); see the server log")


class SameSite:
    """Only the served host (a DNS-rebinding page names another) and pages of its own origins (another site's
    page) get through; a plain ASGI wrapper, so the check costs two set lookups per request."""

    def __init__(self, app, hosts: set[str], origins: set[str]):
        self.app, self.hosts, self.origins = app, hosts, origins

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            headers = {k: v.decode("latin-1") for k, v in scope["headers"] if k in (b"host", b"origin")}
            host, origin = headers.get(b"host", "").lower(), headers.get(b"origin")
            refusal = None
            if host not in self.hosts:
                refusal = error_response(400, "host", f"this server answers {sorted(self.hosts)}, not {host!r} "
                                                      "(the server's allowed_hosts adds names)")
            elif origin is not None and origin not in self.origins:
                refusal = error_response(403, "origin", f"requests from pages of {origin!r} are not allowed")
            if refusal is not None:
                return await refusal(scope, receive, send)
        await self.app(scope, receive, send)


ERROR_HANDLERS = {ApiError: _api_error, SessionError: _session_error, UnknownSession: _unknown,
                  RequestValidationError: _validation, HTTPException: _http, Exception: _bug}


def study_meta(study: Study) -> dict[str, Any]:
    """What the database records of what it serves: a session replays through its condition's model, so a
    server of another study file, method or checkpoint is refused, naming what differs."""
    digests = {c.name: file_sha256(Path(c.checkpoint)) if c.checkpoint else None for c in study.conditions}
    if not study.flow:
        (condition,) = study.conditions
        return {"preset": study.preset.to_dict(), "method": condition.method, "checkpoint_sha256": digests[condition.name]}
    return {
        "preset": study.preset.to_dict(), "study": {"name": study.name, "sha256": study.digest},
        "conditions": [c.name for c in study.conditions],
        **{f"condition {c.name}": {"method": c.method, "checkpoint_sha256": digests[c.name]} for c in study.conditions},
        # asking changes what the page shows, never what a session proposes or learns: not part of the record's key
    }


def make_app(config: ServeConfig, assistant: Assistant | None = None) -> FastAPI:
    """The app of ``config``: loads each condition's model (``assistant``, when given, serves a study of one
    condition), opens the database, and serves the routers above."""
    study = config.served_study
    assistants = {c.name: assistant or Assistant(
        study.preset, method=c.method, checkpoint=c.checkpoint, device=config.device, ask_epsilon=c.ask_epsilon,
        seed=config.seed, params=dataclasses.replace(
            config.adapt, bayes_precision=c.bayes_precision if c.bayes_precision is not None else config.adapt.bayes_precision),
    ) for c in study.conditions}
    assistant = next(iter(assistants.values()))
    store = Store(config.db, meta=study_meta(study), sync=config.sync)
    preset = assistant.preset
    names = {
        "objects": list(preset.object_names or [str(o) for o in range(preset.num_objects)]),
        "locations": list(preset.location_names or [str(l) for l in range(preset.num_locations)]),
    }
    srv = Served(config, study, assistant, store, Recorder(assistants, store, seed=config.seed, study=study), names,
                 RateLimit(config.session_rate), RateLimit(config.login_rate))

    @contextlib.asynccontextmanager
    async def lifespan(app):
        yield
        store.close()  # the last connection: SQLite folds the WAL back into the database and removes it

    app = FastAPI(title="blrhac-rl assistant", docs_url=None, redoc_url=None, openapi_url=None, lifespan=lifespan)
    app.state.served = srv
    app.state.recorder, app.state.store, app.state.assistant = srv.recorder, store, assistant
    for router in (pages, person_api, researcher_api):
        app.include_router(router)
    for kind, handler in ERROR_HANDLERS.items():
        app.add_exception_handler(kind, handler)
    app.add_middleware(SameSite, hosts=config.hosts, origins=config.origins)
    return app
