"""The web app: a JSON API over the :class:`~.recorder.Recorder` and one page of plain HTML/CSS/JS (no build
step, no CDN, works offline).

Routes (a person's routes take ``Authorization: Bearer <token>``; the researcher's the session cookie of
``/api/researcher/login`` or, from a script, HTTP Basic with the server's password (:mod:`.login`), and do not
exist when the server has none):

=========================================  =====================================================================
``GET /``                                   the person's page
``GET /api/config``                         preset names, slot positions and capacities, episode length, method, the study's texts
``POST /api/sessions``                      a new session: ``{"seed"?, "participant"?}`` -> ``{"token", "session"}`` (201);
                                            a server of a study file refuses it (409): its people are participants
``POST /api/participants``                  a study's participant: ``{"participant"?, "parameters"?}`` -> ``{"token", "participant"}``;
                                            an id that joined before is that participant again (this browser's token)
``GET /api/participant``                    their stage, parts and (at the end) the completion code
``POST /api/participant/consent``           ``{"agree"}``: true goes on, false ends the study for them
``POST /api/participant/instructions``      ``{}``: read; the first part begins
``POST /api/participant/questionnaire``     ``{"answers": {item id: answer}}`` after the last part
``GET /api/session``                        the session: rack, surface, pending proposal, accuracy per episode
``POST /api/session/episodes``              the next episode: ``{"rack"?: [object types]}`` (201)
``POST /api/session/propose``               ``{"object"}`` -> ``{"location", "vacant", "ask"}`` (and the ``scores`` over vacant
                                            locations, except to a study's participant: they tell the method)
``POST /api/session/correct``               ``{"location"}`` (the proposal to accept it) -> the step, and the
                                            episode's accuracy when it placed the last object
``POST /api/session/step``                  ``{"location"?, "object"?}``: correct the pending proposal and propose
                                            the next object in one request (what a robot loop sends when the
                                            person picks the next object) -> ``{"step", "proposal"}``, each null
                                            when its half was not asked for; both halves are checked first
``GET /researcher``                         sessions with their accuracy curves (the password form first)
``POST /api/researcher/login``              ``{"password"}`` -> 204 and the session cookie; ``/logout`` ends it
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
(or nested deeper than ``max_json_depth``, checked before parsing; or the client went away mid-body: logged in
one line) or a Host header the server does not serve (DNS rebinding), 401 unknown token or password, 403 an
Origin of another site, 404 unknown route, 408 a body that did not arrive within ``body_timeout_s``, 409 valid
but not now (no pending proposal, an episode in progress), 413 body too large, 415 a body that is not
``application/json`` (a page of another site cannot send one without a CORS preflight, which is never granted),
422 a value the session refuses (object not on the rack, occupied location), 429 too many new sessions from one
address or in all, or too many wrong researcher passwords (with ``Retry-After``). Nothing a client sends is
unpickled or loaded as a model.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import contextlib
import dataclasses
import json
import logging
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect

from ..agents.methods import METHODS
from ..data.dataset import file_sha256
from ..jsonio import finite
from ..report.figures import participants_figure
from .config import ServeConfig
from .errors import ApiError, error_response
from .limits import RateLimit, client_address
from .login import ResearcherLogin
from .recorder import Live, Recorder, UnknownSession
from .safe_csv import csv_text
from .session import Assistant, SessionError, surface
from .store import ParticipantRow, Store
from .study import PARAMETER_VALUE, PARTICIPANT_ID, Study, StudyError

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


async def read_json(request: Request, limit: int, fields: dict[str, bool], depth: int = 8,
                    timeout_s: float | None = None) -> dict[str, Any]:
    """The request body as a JSON object of the known ``fields`` (name -> required), at most ``limit`` bytes,
    sent as ``application/json`` (so that no page of another site can post it without a CORS preflight),
    nested at most ``depth`` deep and arrived whole within ``timeout_s`` (408 and the connection closed after;
    a client that went away mid-body is a 400 nobody reads and one line in the log, never an internal error)."""
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "application/json":
        raise ApiError(415, "content-type", f"expected application/json, got {kind or 'none'!r}")
    length = request.headers.get("content-length")
    if length is not None and (not length.isdigit() or int(length) > limit):
        raise ApiError(413, "body", f"expected at most {limit} bytes")
    body = bytearray()
    try:
        await asyncio.wait_for(_read_body(request, limit, body), timeout_s)
    except asyncio.TimeoutError:
        raise ApiError(408, "body", f"the body did not arrive within {timeout_s:g} s ({len(body)} of {length or '?'} bytes)",
                       {"Connection": "close"}) from None
    except ClientDisconnect:
        log.warning("%s %s from %s: the client went away mid-body (%d of %s bytes); nothing changed", request.method,
                    request.url.path, client_address(request), len(body), length or "?")
        raise ApiError(400, "body", "the client went away before sending the whole body") from None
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


async def _read_body(request: Request, limit: int, body: bytearray) -> None:
    """The request's body into ``body`` (what has arrived is there when it times out); 413 past ``limit``."""
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise ApiError(413, "body", f"expected at most {limit} bytes")


def _integer(data: dict, name: str, low: int, high: int) -> int:
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value < high:
        raise ApiError(422, name, f"expected an integer in [{low}, {high}), got {value!r}")
    return value


def _participant(value: Any) -> str:
    """A participant id (what crowd platforms pass in a URL); never one a spreadsheet reads as a formula."""
    if not isinstance(value, str) or not PARTICIPANT_ID.fullmatch(value):
        raise ApiError(422, "participant", "expected an id of 1 to 64 letters, digits, '_', '-' or '.', starting with "
                                           f"a letter, a digit or '_', got {value!r:.80}")
    return value


def _parameters(value: Any, study: Study) -> dict[str, str]:
    """The study's other URL parameters (a platform's STUDY_ID, SESSION_ID), each as checked as an id."""
    names = study.platform.parameters
    if not isinstance(value, dict):
        raise ApiError(422, "parameters", f"expected an object of {list(names)} -> value, got {type(value).__name__}")
    for name, given in value.items():
        if name not in names:
            raise ApiError(422, f"parameters.{name}", f"this study stores no such parameter; expected some of {list(names)}")
        if not isinstance(given, str) or not PARAMETER_VALUE.fullmatch(given):
            raise ApiError(422, f"parameters.{name}", "expected 1 to 128 letters, digits, '_', '-' or '.', starting with "
                                                      f"a letter, a digit or '_', got {given!r:.80}")
    return dict(value)


def session_view(live: Live, assistant: Assistant) -> dict[str, Any]:
    """What the page draws: the rack still to place, the surface (between episodes: the last one's), the
    pending proposal, the accuracy curve (None to a study's participant when the study hides it)."""
    session = live.session
    blind = live.participant is not None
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
        "pending": None if pending is None else _proposal(pending, blind),
        "accuracy": live.accuracy if _shows_accuracy(live) else None,
    }


def _shows_accuracy(live: Live) -> bool:
    return live.participant is None or live.show_accuracy


def _proposal(proposal, blind: bool = False) -> dict[str, Any]:
    """The agent's proposal; with ``ask`` it asks where the object goes (``location`` is its guess, not shown).
    ``blind`` (a study's participant): without the scores, whose values tell the method (Linear's start at 0)."""
    out = {"object": proposal.object, "location": proposal.location, "vacant": list(proposal.scores), "ask": proposal.ask}
    if not blind:
        out["scores"] = [{"location": l, "score": s} for l, s in proposal.scores.items()]
    return out


def _step(live: Live, step, accuracy: float | None) -> dict[str, Any]:
    return {
        "object": step.object, "proposal": step.proposal, "location": step.location, "accepted": step.accepted,
        "step_index": step.step_index, "episode_done": accuracy is not None,
        "accuracy": accuracy if _shows_accuracy(live) else None, "episodes": live.session.episodes,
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
    login: ResearcherLogin | None  #: None: the server has no researcher password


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
    done = row.stage == "done"
    code = (row.completion_code or srv.study.completion_code) if done else None
    return {
        "id": row.id, "participant": row.label, "stage": row.stage, "part": row.part,
        "parts": [{"practice": p.practice, "episodes": p.episodes, "played": played.get(k, {}).get("played", 0)}
                  for k, p in enumerate(parts)],
        "completion_code": code,
        "completion_url": srv.study.platform.completion(code, row.label or row.id, row.parameters) if done and code else None,
        "session": session_view(srv.recorder.current(row), srv.assistant) if row.stage == "part" else None,
    }


def _played(row: ParticipantRow, srv: Served) -> list[dict[str, Any]]:
    """Finished episodes of each of the participant's parts (their sessions' own rows only)."""
    return [{"part": k, "played": len(srv.store.accuracies(sid).get(sid, []))}
            for k, sid in enumerate(srv.recorder.owned.get(row.id, []))]


#: a 401 of the researcher's routes names the form, never ``Basic``: a browser would ask for Basic credentials
#: and then send them with every request until it quits (the lab's next participant got the researcher page)
RESEARCHER_CHALLENGE = {"WWW-Authenticate": 'Form realm="blrhac-rl researcher", action="/api/researcher/login"'}


async def researcher(request: Request, srv: Served = Depends(served)) -> Served:
    """The researcher: a session cookie of ``/api/researcher/login``, or (a script) HTTP Basic with the password
    (404 when the server has none; 429 after too many wrong ones, counted before the hash)."""
    login = srv.login
    if login is None:
        raise ApiError(404, "path", "Not Found")
    if login.logged_in(request):
        return srv
    scheme, _, encoded = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "basic":
        raise ApiError(401, "authorization", "log in at /researcher (or send the password with HTTP Basic)",
                       RESEARCHER_CHALLENGE)
    try:
        password = base64.b64decode(encoded, validate=True).decode().partition(":")[2]
    except (binascii.Error, UnicodeDecodeError):
        password = ""
    if not await login.check(request, password):
        raise ApiError(401, "authorization", "wrong researcher password", RESEARCHER_CHALLENGE)
    return srv


def _login(srv: Served) -> ResearcherLogin:
    if srv.login is None:
        raise ApiError(404, "path", "Not Found")
    return srv.login


async def body(request: Request, fields: dict[str, bool], srv: Served) -> dict[str, Any]:
    config = srv.config
    return await read_json(request, config.max_body_bytes, fields, config.max_json_depth, config.body_timeout_s)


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


@pages.get("/researcher")
async def researcher_page(srv: Served = Depends(served)):
    """The researcher's page: its password form, then (logged in) the participants; it holds no data itself."""
    _login(srv)
    return Response(_static("researcher.html"), media_type="text/html; charset=utf-8", headers=PAGE_HEADERS)


@pages.get("/static/researcher.js")
async def researcher_script(srv: Served = Depends(served)):
    _login(srv)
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


def _admit(request: Request, srv: Served, new: bool = True) -> None:
    """The limits on new sessions and participants (and tokens of another browser: ``new`` False): per client
    address and minute, and in all."""
    client, config = client_address(request), srv.config
    if srv.new_sessions.full(client):
        raise ApiError(429, "sessions", f"at most {config.session_rate} new sessions a minute from one address",
                       {"Retry-After": srv.new_sessions.retry_after(client)})
    if new and len(srv.recorder) >= config.max_sessions:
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
    """A study's participant: the one of this id when it joined before (a token for this browser), else a new one."""
    data = await body(request, {"participant": False, "parameters": False}, srv)
    label = _participant(data["participant"]) if "participant" in data else None
    parameters = _parameters(data["parameters"], srv.study) if "parameters" in data else None
    if not srv.study.flow:
        raise ApiError(409, "participants", "this server runs no study file (serve.py study=PATH); start a session "
                                            "with POST /api/sessions")
    _admit(request, srv, new=srv.recorder.known(label) is None)
    token, row = srv.recorder.create_participant(label, parameters)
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
    return JSONResponse(_proposal(srv.recorder.propose(live, data["object"]), live.participant is not None))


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
        "proposal": None if proposal is None else _proposal(proposal, live.participant is not None),
    })


# ---------------------------------------------------------------------- the researcher's API
researcher_api = APIRouter(prefix="/api/researcher")


@researcher_api.post("/login", status_code=204)
async def log_in(request: Request, srv: Served = Depends(served)):
    """The researcher's password once (the page's form): 204 and a session cookie; 401 wrong, 429 too many."""
    login = _login(srv)
    data = await body(request, {"password": True}, srv)
    if not isinstance(data["password"], str):
        raise ApiError(422, "password", "expected a text")
    if not await login.check(request, data["password"]):
        raise ApiError(401, "password", "wrong researcher password")
    response = Response(status_code=204, headers={"Cache-Control": "no-store"})
    login.open(request, response)
    return response


@researcher_api.post("/logout", status_code=204)
async def log_out(request: Request, srv: Served = Depends(served)):
    """This browser's researcher session ends (lab mode: before the next participant gets the computer)."""
    login = _login(srv)
    await body(request, {}, srv)
    response = Response(status_code=204, headers={"Cache-Control": "no-store"})
    login.close(request, response)
    return response


@researcher_api.get("/sessions")
async def researcher_sessions(srv: Served = Depends(researcher)):
    study = srv.study
    return {"preset": srv.assistant.preset.name, "method": srv.assistant.method, "study": study.name if study.flow else None,
            "conditions": [_condition_view(c, srv) for c in study.conditions],
            "sessions": srv.store.session_summaries()}


def _condition_view(condition, srv: Served) -> dict[str, Any]:
    asking = srv.recorder.assistants[condition.name].asking
    return {"name": condition.name, "method": condition.method, "label": condition_label(condition),
            "asking": None if asking is None else finite({  # tau inf (always asks) as null
                "ask_epsilon": asking.epsilon, "tau": asking.tau, "expected_ask_rate": asking.ask_rate,
                "expected_placed_error": asking.placed_error})}


@researcher_api.get("/participants")
async def researcher_participants(srv: Served = Depends(researcher)):
    recorder = srv.recorder
    people = srv.store.participant_summaries()
    for p in people:
        p["active"] = recorder.active.get(p["id"])
        row = recorder.participants.get(p["id"])
        p["abandoned"] = row is not None and recorder.abandoned(row)
    return {"study": srv.study.name if srv.study.flow else None, "participants": people}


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
    extra = list(srv.study.platform.parameters)
    rows = [["participant_id", "participant", *extra, "conditions", "stage", "consented", "completed",
             "completion_code", *items]]
    for p in srv.store.participant_summaries():
        answers, parameters = p["answers"] or {}, p["parameters"] or {}
        rows.append([p["id"], p["participant"] or "", *[parameters.get(name, "") for name in extra],
                     " ".join(p["conditions"]), p["stage"], _stamp(p["consented"]), _stamp(p["completed"]),
                     p["completion_code"] or "", *[answers.get(i, "") for i in items]])
    return _csv(rows, "questionnaire.csv")


def _stamp(value: float | None) -> float | str:
    return "" if value is None else round(value, 6)


def _csv(rows: list[list[Any]], name: str) -> Response:
    """A CSV download, every cell safe to open in a spreadsheet (:mod:`.safe_csv`)."""
    headers = {"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"}
    return Response(csv_text(rows), media_type="text/csv; charset=utf-8", headers=headers)


@researcher_api.delete("/sessions/{sid}", status_code=204)
async def withdraw(sid: str, srv: Served = Depends(researcher)):
    """A participant withdraws: their session, episodes and steps are deleted."""
    return _withdrawn(srv.recorder.withdraw(sid), "session", sid)


@researcher_api.get("/accuracy.png")
async def researcher_figure(srv: Served = Depends(researcher)):
    """Accuracy per episode per condition, mean and 95% CI (the report's figure code): the curves read on the
    event loop, the drawing in a worker thread."""
    return Response(await run_in_threadpool(_draw, figure_curves(srv.study, srv.store.condition_accuracies())),
                    media_type="image/png", headers={"Cache-Control": "no-store"})


def condition_label(condition) -> str:
    """A condition as the researcher's figure names it: its name and its method's label, alike for every one."""
    method = METHODS[condition.method].label if condition.method in METHODS else condition.method
    return f"{condition.name} ({method})"


def figure_curves(study: Study, by_condition: dict[str | None, list[list[float]]]) -> dict[str, list[list[float]]]:
    """The figure's lines: per condition (its :func:`condition_label`), each participant's accuracies (sessions
    of a server from before conditions go to the first)."""
    return {condition_label(c): by_condition.get(c.name, []) + (by_condition.get(None, []) if k == 0 else [])
            for k, c in enumerate(study.conditions)}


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
                     round(proposed, 6), round(corrected, 6), round(corrected - proposed, 3)])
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


def check_asks(study: Study, k: int, assistant: Assistant, allowed: bool) -> None:
    """A condition that should ask (``ask_epsilon``) but whose calibration expects it never to, on the people
    it was calibrated on, is refused (one line) unless the study file allows it (``allow_never_asking``)."""
    asking = assistant.asking
    if asking is None or asking.ask_rate > 0 or allowed:
        return
    condition = study.conditions[k]
    where = f"{study.source}: conditions[{k}] ({condition.name})" if study.flow else "ask_epsilon"
    override = "allow_never_asking: true in the condition" if study.flow else "allow_never_asking=true"
    raise StudyError(
        f"{where}: would never ask: {asking.describe(study.preset)}; ask for fewer wrong placements (a smaller "
        f"ask_epsilon), calibrate on people more like the participants (the study's calibration: person), or set "
        f"{override} to serve it anyway")


def make_app(config: ServeConfig, assistant: Assistant | None = None) -> FastAPI:
    """The app of ``config``: loads each condition's model (``assistant``, when given, serves a study of one
    condition), opens the database, and serves the routers above."""
    study = config.served_study
    assistants = {c.name: assistant or Assistant(
        study.preset, method=c.method, checkpoint=c.checkpoint, device=config.device, ask_epsilon=c.ask_epsilon,
        seed=config.seed, calibration=study.condition_calibration(), params=dataclasses.replace(
            config.adapt, bayes_precision=c.bayes_precision if c.bayes_precision is not None else config.adapt.bayes_precision),
    ) for c in study.conditions}
    for k, c in enumerate(study.conditions):
        check_asks(study, k, assistants[c.name], c.allow_never_asking or config.allow_never_asking)
    assistant = next(iter(assistants.values()))
    store = Store(config.db, meta=study_meta(study), sync=config.sync)
    preset = assistant.preset
    names = {
        "objects": list(preset.object_names or [str(o) for o in range(preset.num_objects)]),
        "locations": list(preset.location_names or [str(l) for l in range(preset.num_locations)]),
    }
    login = None if config.researcher is None else ResearcherLogin(config.researcher, config.login_rate, store)
    srv = Served(config, study, assistant, store, Recorder(assistants, store, seed=config.seed, study=study), names,
                 RateLimit(config.session_rate), login)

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
