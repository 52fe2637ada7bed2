"""A whole study's flow under load (``recipes/benchmark.py sections=[study]``): simulated participants against
one running study server, each going through every stage as a participant's page does, and the SQLite record
checked afterwards. Metric names carry the ``study/`` prefix; measured, never asserted by tests (the tests check
that a small run works and loses nothing).

A participant's flow (each request on their own keep-alive HTTP/1.1 connection, :class:`~.clients.Connection`):

    POST /api/participants {"participant": label}     -> their token (Authorization: Bearer ... from then on)
    POST /api/participant/consent {"agree": true}
    POST /api/participant/instructions {}
    per part of their plan:
        GET /api/participant                           -> the part in progress and its episodes
        per episode: POST /api/session/episodes {}      -> the rack the server chose
                     POST /api/session/step {"object": o}, then {"location": l, "object": next} ..., then {"location": l}
    POST /api/participant/questionnaire {"answers": {...}}   -> stage done, the completion code

Each placement accepts the proposal or, with probability ``override`` (seeded per participant), puts the object
at another vacant location (the proposal's ``vacant`` list). Before every request a participant
thinks for a seeded exponential time (``derive_seed(seed, "think", i)``), on a schedule: each request is due a
think time after the previous one was due and is sent then, or at once when the previous answer came later (a
late request, counted). The mean think time is ``participants / rate``, so all of them together offer ``rate``
requests/s while they are all in their flow (the last ones finish alone, so the whole run's average is lower).

Every request's round trip (ms) and status is recorded. A 5xx, a transport error (refused or dropped
connection, timeout) or any answer the flow does not expect (a 4xx) is counted and kept (request, body, answer),
never retried or hidden: that participant stops there.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sqlite3
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h11
import numpy as np
import yaml

from ..seeding import derive_seed
from ..timing import latency_summary
from .benchmark import _checkpoint, _cpu_s, _rss_mib, _start_server
from .clients import Connection, ServerError

#: the figures' targets (the issue's): round trip p99 over every request, every step durable, no 5xx
TARGET_P99_MS = 50.0
#: the request kinds a participant sends, in flow order
KINDS = ("config", "participants", "consent", "instructions", "participant", "episodes", "step", "questionnaire")
#: how many failed requests are kept whole in the result
KEPT_ERRORS = 20


class FlowConnection(Connection):
    """A :class:`~.clients.Connection` that hands back every answer's status (a 4xx/5xx is data here, not an
    exception) and drops the connection after a transport error or a timeout (its HTTP state is unknown)."""

    async def exchange(self, method: str, path: str, token: str | None = None, body=None) -> tuple[int, bytes]:
        try:
            return await asyncio.wait_for(self._exchange(method, path, token, body), self.timeout_s)
        except BaseException:
            self.close()
            raise


class Stop(Exception):
    """A participant's flow cannot go on (the failed request is in :attr:`FlowLoad.errors`)."""


@dataclass
class Participant:
    """What one simulated participant saw: their id, the corrections the server acknowledged (session, episode,
    step, location), the answers they sent, and whether they got the completion code."""

    index: int
    id: str | None = None
    acknowledged: list[tuple[str, int, int, int]] = field(default_factory=list)
    answers: dict[str, Any] | None = None
    completion_code: str | None = None
    finished_at: float | None = None


@dataclass
class FlowLoad:
    """Every request of a run: (kind, status, round trip ms, time it ended); status 0 = transport error."""

    requests: list[tuple[str, int, float, float]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    late_ms: list[float] = field(default_factory=list)
    participants: list[Participant] = field(default_factory=list)
    started: float = 0.0
    wall_s: float = 0.0
    config: dict[str, Any] = field(default_factory=dict)

    def failed(self, kind: str, method: str, path: str, body, status: int, answer: str) -> None:
        self.errors.append({"kind": kind, "request": f"{method} {path}", "body": body, "status": status,
                            "answer": answer[:2000]})


def _answers(questionnaire: list[dict[str, Any]], rng: np.random.Generator) -> dict[str, Any]:
    """One answer per item: a seeded point of a likert item's scale, a short text."""
    return {q["id"]: int(rng.integers(1, q.get("points", 7) + 1)) if q["kind"] == "likert" else "fine, thanks"
            for q in questionnaire}


async def run_flows(url: str, participants: int, rate: float = 300.0, seed: int = 0, override: float = 0.3,
                    timeout_s: float = 30.0, label: str = "load") -> FlowLoad:
    """``participants`` simulated participants through a running study server's whole flow at once, offering
    ``rate`` requests/s in all (module docstring); every request timed, every failure kept."""
    if participants < 1 or not rate > 0 or not 0 <= override <= 1:
        raise ValueError(f"expected participants >= 1, rate > 0, 0 <= override <= 1; got {participants}, {rate}, {override}")
    load = FlowLoad()
    gap = participants / rate  # each participant's mean think time (s)

    first = FlowConnection(url, timeout_s)
    try:
        status, data = await first.exchange("GET", "/api/config")
    finally:
        first.close()
    if status != 200:
        raise ServerError(f"GET /api/config: {status} {data.decode(errors='replace')}")
    config = json.loads(data)
    if not config["study"]["flow"]:
        raise ServerError(f"{url} serves no study file (serve.py study=PATH)")
    load.config = config
    questionnaire = config["study"]["questionnaire"]

    async def participant(i: int) -> None:
        me = Participant(i)
        load.participants.append(me)
        think = np.random.default_rng(derive_seed(seed, "think", i))
        choose = np.random.default_rng(derive_seed(seed, "choice", i))
        conn = FlowConnection(url, timeout_s)
        due = load.started
        token = None

        async def call(kind: str, method: str, path: str, body=None, expect: int = 200) -> dict[str, Any]:
            nonlocal due
            due += think.exponential(gap)
            wait = due - time.perf_counter()
            if wait > 0:
                await asyncio.sleep(wait)
            else:
                load.late_ms.append(-1000 * wait)
            began = time.perf_counter()
            try:
                status, data = await conn.exchange(method, path, token, body)
            except (OSError, asyncio.TimeoutError, ServerError, h11.ProtocolError) as err:
                ended = time.perf_counter()
                load.requests.append((kind, 0, 1000 * (ended - began), ended))
                load.failed(kind, method, path, body, 0, f"transport error: {type(err).__name__}: {err}")
                raise Stop from None
            ended = time.perf_counter()
            load.requests.append((kind, status, 1000 * (ended - began), ended))
            if status != expect:
                load.failed(kind, method, path, body, status, data.decode(errors="replace"))
                raise Stop
            return json.loads(data)

        def unexpected(kind: str, what: str, answer: Any) -> Stop:
            load.failed(kind, "-", "-", None, -1, f"unexpected answer: {what}: {json.dumps(answer)[:1500]}")
            return Stop()

        try:
            created = await call("participants", "POST", "/api/participants", {"participant": f"{label}-{i:04d}"}, 201)
            token, view = created["token"], created["participant"]
            me.id = view["id"]
            if view["stage"] == "consent":
                view = await call("consent", "POST", "/api/participant/consent", {"agree": True})
            if view["stage"] == "instructions":
                view = await call("instructions", "POST", "/api/participant/instructions", {})
            for _ in range(len(view["parts"]) + 1):
                view = await call("participant", "GET", "/api/participant")
                if view["stage"] != "part":
                    break
                part = view["parts"][view["part"]]
                if part["episodes"] <= part["played"]:
                    raise unexpected("participant", f"part {view['part']} is played but still in progress", view)
                for _ in range(part["episodes"] - part["played"]):
                    await episode(call, choose, me, override, unexpected)
            if view["stage"] != "questionnaire":
                raise unexpected("participant", "expected the questionnaire after the last part", view)
            me.answers = _answers(questionnaire, choose)
            view = await call("questionnaire", "POST", "/api/participant/questionnaire", {"answers": me.answers})
            if view["stage"] != "done" or not view["completion_code"]:
                raise unexpected("questionnaire", "expected stage done with the completion code", view)
            me.completion_code = view["completion_code"]
        except Stop:
            pass
        finally:
            me.finished_at = time.perf_counter()
            conn.close()

    load.started = time.perf_counter()
    await asyncio.gather(*(participant(i) for i in range(participants)))
    load.wall_s = time.perf_counter() - load.started
    load.participants.sort(key=lambda p: p.index)
    return load


async def episode(call, choose: np.random.Generator, me: Participant, override: float, unexpected) -> None:
    """One episode: the server's rack, the objects picked in a seeded order, each placed where proposed or (with
    probability ``override``) at another vacant location; every acknowledged correction noted."""
    view = await call("episodes", "POST", "/api/session/episodes", {}, 201)
    sid, index, rack = view["id"], view["episodes"], list(view["rack"])
    order = [int(o) for o in choose.permutation(rack)]
    proposal = None
    for t in range(len(order) + 1):
        body: dict[str, int] = {}
        if t:
            vacant = proposal["vacant"]
            others = [l for l in vacant if l != proposal["location"]]
            where = proposal["location"]
            if others and choose.random() < override:
                where = int(others[choose.integers(len(others))])
            body["location"] = where
        if t < len(order):
            body["object"] = order[t]
        answer = await call("step", "POST", "/api/session/step", body)
        if t:
            step = answer["step"]
            if step is None or step["location"] != body["location"]:
                raise unexpected("step", f"expected the correction to {body['location']} acknowledged", answer)
            me.acknowledged.append((sid, index, step["step_index"], step["location"]))
            if (t == len(order)) != step["episode_done"]:
                raise unexpected("step", f"episode_done after {t} of {len(order)} objects", answer)
        if t < len(order):
            proposal = answer["proposal"]
            if proposal is None or proposal["object"] != order[t]:
                raise unexpected("step", f"expected a proposal for object {order[t]}", answer)


def durability(db: Path, load: FlowLoad) -> dict[str, int]:
    """What the SQLite file holds of what the server acknowledged: acknowledged corrections that are a row of
    ``steps`` with that correction, and participants who got the completion code that are ``done`` with the
    answers they sent."""
    conn = sqlite3.connect(db)
    try:
        steps = {(s, e, t): c for s, e, t, c in conn.execute(
            "SELECT session, episode, t, correction FROM steps WHERE correction IS NOT NULL")}
        rows = {pid: (stage, answers) for pid, stage, answers in conn.execute("SELECT id, stage, answers FROM participants")}
    finally:
        conn.close()
    acknowledged = [a for p in load.participants for a in p.acknowledged]
    durable = sum(steps.get(a[:3]) == a[3] for a in acknowledged)
    done = [p for p in load.participants if p.completion_code]
    done_durable = sum(p.id in rows and rows[p.id][0] == "done" and rows[p.id][1] is not None
                       and json.loads(rows[p.id][1]) == p.answers for p in done)
    return {"acknowledged_corrections": len(acknowledged), "durable_steps": durable, "db_corrections": len(steps),
            "participants_done": len(done), "participants_done_durable": done_durable}


def server_errors(log: str) -> list[dict[str, Any]]:
    """The server's logged internal errors (``internal error on METHOD PATH`` and its traceback): per error the
    request, the frames in this package (``file:line function: code``) and the exception's last line."""
    out = []
    for block in log.split("internal error on ")[1:]:
        lines = block.splitlines()
        frames = []
        for k, line in enumerate(lines):
            stripped = line.strip()
            if stripped.startswith("File ") and "/blrhac_rl/" in stripped:
                where = stripped.split("/blrhac_rl/", 1)[1].replace('", line ', ":").replace(", in ", " ")
                code = lines[k + 1].strip() if k + 1 < len(lines) else ""
                frames.append(f"{where}: {code}")
        last = next((l.strip() for l in reversed(lines) if l.strip() and not set(l.strip()) <= set("^~ ")), "")
        out.append({"request": lines[0].strip() if lines else "", "frames": frames, "exception": last})
    return out


def summary(load: FlowLoad) -> dict[str, Any]:
    """The run's figures (``study/`` names): counts, rates, round trips over all and over the step requests."""
    statuses = [s for _, s, _, _ in load.requests]
    times = [ms for _, s, ms, _ in load.requests if s]
    steps = [ms for k, s, ms, _ in load.requests if k == "step" and s]
    ends = [p.finished_at for p in load.participants if p.finished_at is not None]
    first_done = min(ends, default=load.started)
    span = first_done - load.started
    out = {
        "study/requests": len(load.requests),
        "study/step_requests": sum(k == "step" for k, *_ in load.requests),
        "study/achieved_requests_per_s": sum(end <= first_done for *_, end in load.requests) / span if span > 0 else float("nan"),
        "study/overall_requests_per_s": len(load.requests) / load.wall_s if load.wall_s else float("nan"),
        "study/5xx": sum(s >= 500 for s in statuses),
        "study/4xx": sum(400 <= s < 500 for s in statuses),
        "study/transport_errors": sum(s == 0 for s in statuses),
        "study/unexpected_answers": sum(e["status"] == -1 for e in load.errors),
        "study/late_requests": len(load.late_ms),
        "study/late_ms_p99": latency_summary(load.late_ms)["p99"] if load.late_ms else 0.0,
        "study/wall_s": load.wall_s,
        "study/errors": load.errors[:KEPT_ERRORS],
    }
    for name, values in (("round_trip", times), ("step_round_trip", steps)):
        figures = latency_summary(values) if values else {"median": float("nan"), "p99": float("nan")}
        out[f"study/{name}_ms_p50"], out[f"study/{name}_ms_p99"] = figures["median"], figures["p99"]
    out["study/round_trip_ms_by_kind"] = {
        kind: {"requests": len(v), **{"p50": (f := latency_summary(v))["median"], "p99": f["p99"], "max": max(v)}}
        for kind in KINDS if (v := [ms for k, s, ms, _ in load.requests if k == kind and s])
    }
    return out


STUDY = {
    "name": "load-benchmark",
    "env": "kitchen",
    "assignment": "within",
    "episodes": 2,
    "practice_episodes": 1,
    "racks": "drawn",
    "consent": "A load benchmark of the study flow: simulated participants only. Do you agree to take part?",
    "instructions": "Click an object, then accept the suggestion or click the free spot you want. The first round is practice.",
    "questionnaire": [{"id": "helpful", "text": "The assistant was helpful.", "kind": "likert", "points": 7},
                      {"id": "comments", "text": "Anything else you would like to tell us?", "kind": "text"}],
    "completion_code": "LOAD-BENCH-0001",
}


def write_study(root: Path, checkpoint: Path) -> Path:
    """The benchmark's study file: kitchen, BLR-HAC (``checkpoint``) and Linear within subjects, 1 practice + 2
    episodes per condition, a 2-item questionnaire."""
    path = root / "study.yaml"
    conditions = [{"name": "blrhac", "method": "blrhac", "checkpoint": str(checkpoint)}, {"name": "linear", "method": "linear"}]
    path.write_text(yaml.safe_dump({**STUDY, "conditions": conditions}, sort_keys=False))
    return path


def study_benchmark(participants: int = 1000, rate: float = 300.0, seed: int = 0, override: float = 0.3,
                    sync: str = "normal", timeout_s: float = 30.0) -> dict[str, Any]:
    """``participants`` simulated participants through a whole study (:data:`STUDY`, a tiny kitchen checkpoint
    pretrained here for BLR-HAC) against one ``recipes/serve.py study=... db=...`` process, ``rate`` requests/s
    offered; then the server's RSS, a SIGKILL, and what its SQLite file holds of what it acknowledged."""
    out: dict[str, Any] = {"study/participants": participants, "study/offered_requests_per_s": rate,
                           "study/override_share": override, "study/sync": sync, "study/target_round_trip_ms_p99": TARGET_P99_MS,
                           "study/cpus": os.cpu_count(), "study/load_1min_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        study = write_study(root, _checkpoint("kitchen", root))
        db = root / "study.sqlite"
        log_path = root / "server.log"
        with open(log_path, "w") as log:
            # one address stands for all participants: the per-address limit on new participants lifted
            process, url = _start_server(log, f"study={study}", f"db={db}", f"sync={sync}", "session_rate=100000",
                                         f"max_sessions={max(10_000, 5 * participants)}")
            try:
                cpu = _cpu_s(process.pid)
                load = asyncio.run(run_flows(url, participants, rate, seed, override, timeout_s))
                out["study/load_1min_after"] = os.getloadavg()[0]  # the machine's load, the benchmark's own included
                out["study/server_cpu_ms_per_request"] = 1000 * (_cpu_s(process.pid) - cpu) / max(1, len(load.requests))
                # one process on one core: the most it could serve, whatever the offered rate
                out["study/server_capacity_requests_per_s"] = 1000 / max(out["study/server_cpu_ms_per_request"], 1e-9)
                out["study/server_rss_mib"] = _rss_mib(process.pid)
            finally:
                # killed, not stopped: the file must hold every acknowledged step without a clean shutdown
                if process.poll() is None:
                    process.send_signal(signal.SIGKILL)
                process.wait()
        out.update(summary(load))
        out.update({f"study/{k}": v for k, v in durability(db, load).items()})
        out["study/every_step_durable"] = out["study/durable_steps"] == out["study/acknowledged_corrections"]
        out["study/server_errors"] = server_errors(log_path.read_text())[:KEPT_ERRORS]
    out["study/met"] = {
        "round_trip_p99": out["study/round_trip_ms_p99"] <= TARGET_P99_MS,
        "every_step_durable": out["study/every_step_durable"]
        and out["study/participants_done_durable"] == out["study/participants_done"],
        "no_5xx": out["study/5xx"] == 0,
    }
    return out
