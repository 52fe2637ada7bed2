"""The JSON API through FastAPI's TestClient: the person's loop, every bad request a 4xx naming the field with the
state unchanged, tokens reach their own session only, the researcher routes need the password."""

import base64
import csv
import io
import json
import random
import shutil
import sqlite3

import pytest
import torch
from fastapi.testclient import TestClient

from blrhac_rl.assistant.app import make_app
from blrhac_rl.assistant.config import PASSWORD_ENV, ServeConfig
from blrhac_rl.errors import ConfigError
from fuzzing import random_json

PASSWORD = "correct horse"
JSON = {"Content-Type": "application/json"}


@pytest.fixture()
def make_client(tmp_path, kitchen_checkpoint):
    def make(**overrides):
        fields = {"env": "kitchen", "checkpoint": str(kitchen_checkpoint), "db": str(tmp_path / "s.sqlite"), **overrides}
        config = ServeConfig(**fields)
        return TestClient(make_app(config), base_url=f"http://{config.host}:{config.port}", raise_server_exceptions=False)

    return make


def bearer(token):
    return {"Authorization": f"Bearer {token}"}


def basic(password):
    return {"Authorization": "Basic " + base64.b64encode(f"researcher:{password}".encode()).decode()}


def new_session(client, **body):
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()["token"]


def play_episode(client, token, accept_every=2):
    """One whole episode: pick objects in rack order, accept every other proposal, else the first other vacant spot."""
    view = client.post("/api/session/episodes", json={}, headers=bearer(token)).json()
    for t, obj in enumerate(view["rack"]):
        p = client.post("/api/session/propose", json={"object": obj}, headers=bearer(token)).json()
        others = [s["location"] for s in p["scores"] if s["location"] != p["location"]]
        where = p["location"] if t % accept_every == 0 or not others else others[0]
        step = client.post("/api/session/correct", json={"location": where}, headers=bearer(token)).json()
    return step


def test_a_person_plays_episodes(make_client):
    client = make_client()
    assert client.get("/").status_code == 200 and "Content-Security-Policy" in client.get("/").headers
    cfg = client.get("/api/config").json()
    assert cfg["objects"][:2] == ["plate", "bowl"] and cfg["locations"][-1] == "drawer" and cfg["num_instances"] == 8
    assert cfg["capacities"] == [1] * 8
    token = new_session(client)
    for episode in range(1, 3):
        step = play_episode(client, token)
        assert step["episode_done"] and step["episodes"] == episode and 0.5 <= step["accuracy"] <= 1
    view = client.get("/api/session", headers=bearer(token)).json()
    assert len(view["accuracy"]) == 2 and not view["in_episode"]
    db = sqlite3.connect(client.app.state.store.path)
    assert db.execute("SELECT COUNT(*) FROM steps WHERE correction IS NOT NULL").fetchone() == (16,)
    assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def error_of(response, status, field):
    assert response.status_code == status, response.text
    body = response.json()
    assert body["error"]["field"] == field, body
    return body["error"]["message"]


def test_bad_requests_are_4xx_naming_the_field_and_change_nothing(make_client):
    client = make_client()
    token = new_session(client)
    h = bearer(token)
    view = client.post("/api/session/episodes", json={"rack": [0, 0, 1, 2, 3, 4, 5, 6]}, headers=h).json()
    before = client.get("/api/session", headers=h).json()
    p = client.post("/api/session/propose", json={"object": 0}, headers=h).json()
    client.post("/api/session/correct", json={"location": p["location"]}, headers=h)
    before = client.get("/api/session", headers=h).json()
    occupied = p["location"]
    cases = [
        (client.post("/api/session/correct", json={"location": 1}, headers=h), 409, "location"),  # nothing pending
        (client.post("/api/session/propose", json={"object": 7}, headers=h), 422, "object"),  # not on the rack
        (client.post("/api/session/propose", json={"object": 12}, headers=h), 422, "object"),  # unknown object
        (client.post("/api/session/propose", json={"object": "mug"}, headers=h), 422, "object"),
        (client.post("/api/session/propose", json={}, headers=h), 400, "object"),
        (client.post("/api/session/propose", json={"object": 0, "x": 1}, headers=h), 400, "x"),
        (client.post("/api/session/propose", content=b"{not json", headers={**h, **JSON}), 400, "body"),
        (client.post("/api/session/propose", content=b"[1, 2]", headers={**h, **JSON}), 400, "body"),
        (client.post("/api/session/propose", content=b"\xff\xfe", headers={**h, **JSON}), 400, "body"),
        (client.post("/api/session/propose", content=b" " * 20000, headers={**h, **JSON}), 413, "body"),
        (client.post("/api/session/episodes", json={}, headers=h), 409, "episode"),  # one in progress
        (client.post("/api/session/propose", json={"object": 0}), 401, "authorization"),
        (client.post("/api/session/propose", json={"object": 0}, headers=bearer("nope")), 401, "authorization"),
        (client.post("/api/session/propose", json={"object": 0}, headers=bearer(token[:-1] + "x")), 401, "authorization"),
        (client.get("/api/nothing"), 404, "path"),
        (client.put("/api/session/propose", json={"object": 0}, headers=h), 405, "path"),
        (client.post("/api/sessions", json={"seed": -1}), 422, "seed"),
    ]
    for response, status, field in cases:
        error_of(response, status, field)
    assert client.get("/api/session", headers=h).json() == before
    p = client.post("/api/session/propose", json={"object": 1}, headers=h).json()
    before = client.get("/api/session", headers=h).json()
    for response, status, field in [
        (client.post("/api/session/correct", json={"location": occupied}, headers=h), 422, "location"),
        (client.post("/api/session/correct", json={"location": 8}, headers=h), 422, "location"),
        (client.post("/api/session/correct", json={"location": None}, headers=h), 422, "location"),
        (client.post("/api/session/propose", json={"object": 2}, headers=h), 409, "object"),  # another is pending
    ]:
        error_of(response, status, field)
    assert client.get("/api/session", headers=h).json() == before
    assert client.post("/api/session/propose", json={"object": 1}, headers=h).json() == p  # the same, not a new one
    rows = sqlite3.connect(client.app.state.store.path).execute("SELECT COUNT(*) FROM steps").fetchone()
    assert rows == (2,)


def test_a_token_reaches_its_own_session_only(make_client):
    client = make_client()
    alice, bob = new_session(client), new_session(client)
    assert alice.split(".")[0] != bob.split(".")[0] and len(alice.split(".")[1]) >= 40
    client.post("/api/session/episodes", json={}, headers=bearer(alice))
    assert client.get("/api/session", headers=bearer(bob)).json()["in_episode"] is False
    forged = alice.split(".")[0] + "." + bob.split(".")[1]  # Alice's id with Bob's secret
    error_of(client.get("/api/session", headers=bearer(forged)), 401, "authorization")
    stored = sqlite3.connect(client.app.state.store.path).execute("SELECT token_sha256 FROM sessions").fetchall()
    assert all(alice.split(".")[1] not in row[0] for row in stored)  # only digests are stored


def test_researcher_routes_need_the_password(make_client, tmp_path, monkeypatch):
    closed = make_client()
    for path in ("/researcher", "/api/researcher/sessions", "/api/researcher/steps.csv"):
        error_of(closed.get(path, headers=basic(PASSWORD)), 404, "path")
    closed.app.state.store.close()
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    client = make_client()
    token = new_session(client)
    play_episode(client, token)
    for path in ("/api/researcher/sessions", "/api/researcher/steps.csv"):
        error_of(client.get(path), 401, "authorization")
        error_of(client.get(path, headers=basic("wrong password")), 401, "authorization")
        assert not client.get(path).headers["WWW-Authenticate"].startswith("Basic")  # no browser prompt, no cached login
        error_of(client.get(path, headers=bearer(token)), 401, "authorization")
    page = client.get("/researcher")  # the page itself holds no data: its password form, then the API
    assert page.status_code == 200 and 'id="login"' in page.text and token.split(".")[0] not in page.text
    listing = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()
    assert [s["id"] for s in listing["sessions"]] == [token.split(".")[0]]
    assert listing["sessions"][0]["episodes"] == 1 and len(listing["sessions"][0]["accuracy"]) == 1
    rows = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert len(rows) == 8 and rows[0]["object_name"] in client.get("/api/config").json()["objects"]
    assert sum(int(r["accepted"]) for r in rows) / 8 == listing["sessions"][0]["accuracy"][0]
    assert "researcher.js" in client.get("/researcher", headers=basic(PASSWORD)).text


def test_serve_config_refuses_what_would_go_wrong(tmp_path, kitchen_checkpoint):
    with pytest.raises(ConfigError, match="checkpoint: the blrhac method needs a transformer/prior checkpoint"):
        ServeConfig(env="kitchen", db=str(tmp_path / "a.sqlite"))
    with pytest.raises(ConfigError, match="password: not on the command line .* BLRHAC_PASSWORD or password_file"):
        ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), password="long enough secret")
    short = tmp_path / "short.txt"
    short.write_text("short\n")
    with pytest.raises(ConfigError, match="password_file .*: expected a password of at least 8"):
        ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), password_file=str(short))
    with pytest.raises(ConfigError, match="password_file: .* does not exist"):
        ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), password_file=str(tmp_path / "none"))
    good = tmp_path / "password.txt"
    good.write_text("p@ss:word with spaces\nignored\n")
    config = ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), password_file=str(good))
    assert config.researcher.matches("p@ss:word with spaces") and not config.researcher.matches("p@ss:word")
    assert "p@ss" not in repr(vars(config.researcher))  # a salted hash only
    assert config.host == "127.0.0.1" and "localhost:8000" in config.hosts and "evil.example" not in config.hosts


def test_a_database_of_another_preset_or_method_is_refused(make_client, tmp_path):
    make_client(method="linear").app.state.store.close()
    with pytest.raises(ConfigError, match="method: .* records sessions of"):
        make_client()


def test_a_database_served_with_another_checkpoint_is_refused(make_client, tmp_path, kitchen_checkpoint):
    """Its sessions replay their steps through the model: under other weights they would not (issue 18's 500s)."""
    client = make_client(db=str(tmp_path / "c.sqlite"))
    play_episode(client, new_session(client))
    client.app.state.store.close()
    other = torch.load(kitchen_checkpoint, weights_only=True)
    name = next(iter(other["model"]))
    other["model"][name] = other["model"][name] + 0.01
    torch.save(other, tmp_path / "other.pt")
    with pytest.raises(ConfigError, match="checkpoint_sha256: .* records sessions of .* under another checkpoint"):
        make_client(db=str(tmp_path / "c.sqlite"), checkpoint=str(tmp_path / "other.pt"))
    shutil.copy(kitchen_checkpoint, tmp_path / "same.pt")  # the same bytes elsewhere: the same model
    again = make_client(db=str(tmp_path / "c.sqlite"), checkpoint=str(tmp_path / "same.pt"))
    assert len(again.app.state.recorder) == 1


def test_a_combined_step_is_a_correction_then_a_proposal(make_client):
    """The same person twice (same seed, same choices): propose/correct requests and combined steps give the same
    proposals, the same record, the same accuracy."""
    client = make_client()
    rack = [0, 0, 1, 2, 3, 4, 5, 6]
    apart, together = new_session(client, seed=3), new_session(client, seed=3)
    for token in (apart, together):
        client.post("/api/session/episodes", json={"rack": rack}, headers=bearer(token))
    choices, last = [], None
    for t, obj in enumerate(rack):
        p = client.post("/api/session/propose", json={"object": obj}, headers=bearer(apart)).json()
        others = [s["location"] for s in p["scores"] if s["location"] != p["location"]]
        choices.append(p["location"] if t % 2 == 0 or not others else others[0])
        last = client.post("/api/session/correct", json={"location": choices[-1]}, headers=bearer(apart)).json()
    h = bearer(together)
    r = client.post("/api/session/step", json={"object": rack[0]}, headers=h).json()
    assert r["step"] is None and r["proposal"]["object"] == rack[0]
    for t in range(1, len(rack)):
        r = client.post("/api/session/step", json={"location": choices[t - 1], "object": rack[t]}, headers=h).json()
        assert r["step"]["location"] == choices[t - 1] and r["step"]["step_index"] == t - 1
    r = client.post("/api/session/step", json={"location": choices[-1]}, headers=h).json()
    assert r["proposal"] is None and r["step"] == last and last["episode_done"]
    db = sqlite3.connect(client.app.state.store.path)
    rows = {
        token: db.execute("SELECT object, proposal, correction FROM steps WHERE session = ? ORDER BY t",
                          (token.split(".")[0],)).fetchall()
        for token in (apart, together)
    }
    assert rows[apart] == rows[together] and [row[2] for row in rows[apart]] == choices


def test_a_refused_combined_step_changes_nothing(make_client):
    client = make_client()
    token = new_session(client)
    h = bearer(token)
    client.post("/api/session/episodes", json={"rack": [0, 0, 1, 2, 3, 4, 5, 6]}, headers=h)
    error_of(client.post("/api/session/step", json={}, headers=h), 400, "body")
    error_of(client.post("/api/session/step", json={"location": 0, "object": 0}, headers=h), 409, "location")
    p = client.post("/api/session/step", json={"object": 1}, headers=h).json()["proposal"]  # the only 1
    before = client.get("/api/session", headers=h).json()
    for body, status, field in [
        ({"location": p["location"], "object": 1}, 422, "object"),  # none left once this one is placed
        ({"location": p["location"], "object": 7}, 422, "object"),
        ({"location": p["location"], "object": "mug"}, 422, "object"),
        ({"location": 8, "object": 0}, 422, "location"),
        ({"location": p["location"], "object": 0, "extra": 1}, 400, "extra"),
    ]:
        error_of(client.post("/api/session/step", json=body, headers=h), status, field)
    assert client.get("/api/session", headers=h).json() == before
    assert sqlite3.connect(client.app.state.store.path).execute("SELECT COUNT(*) FROM steps").fetchone() == (1,)
    rack = [0, 0, 2, 3, 4, 5, 6]
    for t, obj in enumerate(rack):
        where = client.get("/api/session", headers=h).json()["pending"]["location"]
        client.post("/api/session/step", json={"location": where, "object": obj}, headers=h)
    where = client.get("/api/session", headers=h).json()["pending"]["location"]
    before = client.get("/api/session", headers=h).json()
    error_of(client.post("/api/session/step", json={"location": where, "object": 0}, headers=h), 409, "object")
    assert client.get("/api/session", headers=h).json() == before
    assert client.post("/api/session/step", json={"location": where}, headers=h).json()["step"]["episode_done"]


def session_count(client) -> int:
    return sqlite3.connect(client.app.state.store.path).execute("SELECT COUNT(*) FROM sessions").fetchone()[0]


def test_hostile_bodies_are_4xx_before_parsing_and_change_nothing(make_client):
    """The holes of issue 18: a 5000-digit seed, JSON nested 3000 deep, bodies that are not application/json (a
    no-cors fetch from any page sends text/plain)."""
    client = make_client()
    token = new_session(client)
    h = bearer(token)
    client.post("/api/session/episodes", json={}, headers=h)
    before, sessions = client.get("/api/session", headers=h).json(), session_count(client)
    deep = b"[" * 3000 + b"]" * 3000
    cases = [
        (client.post("/api/sessions", content=b'{"seed": ' + b"9" * 5000 + b"}", headers=JSON), 400, "body"),
        *[(client.post(path, content=deep, headers={**h, **JSON}), 400, "body")
          for path in ("/api/sessions", "/api/session/propose", "/api/session/episodes", "/api/session/step")],
        (client.post("/api/session/propose", content=b'{"object": [[[[[[[[[0]]]]]]]]]}', headers={**h, **JSON}), 400, "body"),
        (client.post("/api/sessions", content=b"{}", headers={"Content-Type": "text/plain"}), 415, "content-type"),
        (client.post("/api/sessions", content=b""), 415, "content-type"),
        (client.post("/api/session/propose", content=b'{"object": 0}', headers={**h, "Content-Type": "application/x-www-form-urlencoded"}), 415, "content-type"),
    ]
    for response, status, field in cases:
        error_of(response, status, field)
    assert client.get("/api/session", headers=h).json() == before and session_count(client) == sessions
    # a string holding brackets is no nesting
    assert client.post("/api/session/propose", json={"object": "[[[[[[[[[[[[["}, headers=h).status_code == 422


def test_only_the_served_host_and_its_pages_reach_the_api(make_client):
    client = make_client()
    sessions = session_count(client)
    error_of(client.post("/api/sessions", json={}, headers={"Host": "evil.example"}), 400, "host")
    error_of(client.get("/", headers={"Host": "evil.example:8000"}), 400, "host")
    error_of(client.post("/api/sessions", json={}, headers={"Origin": "http://evil.example"}), 403, "origin")
    assert session_count(client) == sessions
    for origin in ("http://127.0.0.1:8000", "http://localhost:8000"):
        assert client.post("/api/sessions", json={}, headers={"Origin": origin}).status_code == 201
    other = make_client(allowed_hosts=["lab.example:8000"], db=str(client.app.state.store.path) + "-2")
    assert other.get("/api/config", headers={"Host": "lab.example:8000", "Origin": "http://lab.example:8000"}).status_code == 200


def test_session_creation_is_capped_and_rate_limited(make_client, tmp_path):
    client = make_client(session_rate=3)
    for _ in range(3):
        new_session(client)
    response = client.post("/api/sessions", json={})
    error_of(response, 429, "sessions")
    assert 1 <= int(response.headers["Retry-After"]) <= 60 and session_count(client) == 3
    capped = make_client(max_sessions=2, db=str(tmp_path / "capped.sqlite"))
    new_session(capped), new_session(capped)
    error_of(capped.post("/api/sessions", json={}), 429, "sessions")
    assert session_count(capped) == 2


def test_wrong_passwords_are_rate_limited(make_client, monkeypatch):
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    client = make_client(login_rate=3)
    assert client.get("/api/researcher/sessions", headers=basic(PASSWORD)).status_code == 200
    for _ in range(3):
        error_of(client.get("/api/researcher/sessions", headers=basic("guess " * 3)), 401, "authorization")
    response = client.get("/api/researcher/sessions", headers=basic(PASSWORD))  # even the right one, for a minute
    error_of(response, 429, "authorization")
    assert int(response.headers["Retry-After"]) >= 1


def table_counts(client) -> tuple:
    db = sqlite3.connect(client.app.state.store.path)
    return tuple(db.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0] for t in ("sessions", "episodes", "steps"))


def test_a_fuzz_of_every_routes_body_gets_only_4xx_and_refused_requests_change_nothing(make_client):
    """Seeded random bodies (JSON values of every type and depth, raw bytes, wrong content types) on every POST
    route: never a 5xx, and the database is unchanged by every request answered with a 4xx."""
    rng = random.Random(0)
    client = make_client(session_rate=10_000)
    token = new_session(client)
    h = bearer(token)

    def value():
        return random_json(rng, ["seed", "rack", "object", "location", "x"])

    routes = ["/api/sessions", "/api/session/episodes", "/api/session/propose", "/api/session/correct", "/api/session/step"]
    statuses = []
    for i in range(400):
        route = rng.choice(routes)
        form = rng.random()
        if form < 0.5:
            content, kind = json.dumps(value()).encode(), "application/json"
        elif form < 0.65:
            content, kind = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40))), "application/json"
        elif form < 0.8:  # deep nesting and huge integers: the parser's own limits (RecursionError, ValueError)
            n = rng.randint(5, 3000)
            field = rng.choice(["seed", "rack", "object", "location"])
            content = rng.choice([b"[" * n + b"]" * n, b'{"' + field.encode() + b'": ' + b"9" * (n + 4300) + b"}",
                                  b'{"' + field.encode() + b'": ' + b"[" * n + b"]" * n + b"}"])
            kind = "application/json"
        else:
            content, kind = json.dumps(value()).encode(), rng.choice(["text/plain", "", "application/json5"])
        headers = {**h, "Content-Type": kind} if kind else dict(h)
        before = table_counts(client)
        response = client.post(route, content=content, headers=headers)
        statuses.append(response.status_code)
        assert response.status_code < 500, (route, content[:200], response.text)
        if response.status_code >= 400:
            assert table_counts(client) == before, (route, content[:200], response.status_code)
            assert set(response.json()["error"]) == {"field", "message"}
    assert sum(s >= 400 for s in statuses) > 300  # mostly refused, as random bodies should be


def test_a_session_carries_its_participant_label_into_the_researchers_csv(make_client, monkeypatch):
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    client = make_client()
    token = new_session(client, participant="P-017.a")
    play_episode(client, token)
    new_session(client)  # unlabelled
    for bad in ("", "x" * 65, "a b", "<script>", 17, None):
        error_of(client.post("/api/sessions", json={"participant": bad}), 422, "participant")
    sessions = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()["sessions"]
    assert sorted(s["participant"] or "" for s in sessions) == ["", "P-017.a"]
    rows = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert len(rows) == 8 and {r["participant"] for r in rows} == {"P-017.a"}
    assert all(float(r["response_s"]) >= 0 for r in rows)


def test_a_database_from_before_participant_labels_is_served_and_labels_new_sessions(make_client, tmp_path):
    db = tmp_path / "old.sqlite"
    client = make_client(db=str(db))
    token = new_session(client)
    client.app.state.store.close()
    conn = sqlite3.connect(db)  # the sessions table as it was: no participant column
    conn.executescript(
        "CREATE TABLE s2 AS SELECT id, token_sha256, seed, created, state, state_episodes FROM sessions;"
        "DROP TABLE sessions; ALTER TABLE s2 RENAME TO sessions;"
    )
    conn.close()
    again = make_client(db=str(db))
    assert again.get("/api/session", headers=bearer(token)).status_code == 200  # the old session goes on
    new_session(again, participant="P2")
    labels = sqlite3.connect(db).execute("SELECT participant FROM sessions ORDER BY created").fetchall()
    assert labels == [(None,), ("P2",)]


def test_a_withdrawn_participant_leaves_no_record(make_client, monkeypatch):
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    client = make_client()
    alice, bob = new_session(client, participant="alice"), new_session(client, participant="bob")
    play_episode(client, alice)
    play_episode(client, bob)
    sid = alice.split(".")[0]
    error_of(client.delete(f"/api/researcher/sessions/{sid}"), 401, "authorization")  # the researcher's only
    error_of(client.delete(f"/api/researcher/sessions/{sid}", headers=bearer(alice)), 401, "authorization")
    assert table_counts(client) == (2, 2, 16)
    assert client.delete(f"/api/researcher/sessions/{sid}", headers=basic(PASSWORD)).status_code == 204
    assert table_counts(client) == (1, 1, 8)
    db = sqlite3.connect(client.app.state.store.path)
    assert db.execute("SELECT COUNT(*) FROM steps WHERE session = ?", (sid,)).fetchone() == (0,)
    error_of(client.get("/api/session", headers=bearer(alice)), 401, "authorization")  # the token is dead at once
    assert client.get("/api/session", headers=bearer(bob)).status_code == 200
    error_of(client.delete(f"/api/researcher/sessions/{sid}", headers=basic(PASSWORD)), 404, "session")
    rows = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert {r["participant"] for r in rows} == {"bob"}


def test_the_researchers_figure_is_a_png_of_the_participants(make_client, monkeypatch):
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    client = make_client()
    error_of(client.get("/api/researcher/accuracy.png"), 401, "authorization")
    empty = client.get("/api/researcher/accuracy.png", headers=basic(PASSWORD))
    assert empty.status_code == 200 and empty.headers["content-type"] == "image/png"
    for person in range(3):
        token = new_session(client, participant=f"p{person}")
        for _ in range(person + 1):
            play_episode(client, token)
    png = client.get("/api/researcher/accuracy.png", headers=basic(PASSWORD)).content
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000 and png != empty.content


def test_every_api_route_and_its_dependencies_run_on_the_event_loop(make_client):
    """One database connection serves every request: a route or dependency written as a plain ``def`` would run in
    FastAPI's thread pool, beside the loop's transactions (seen under load: "cannot start a transaction within a
    transaction", a 500). So every /api route and everything it depends on is a coroutine."""
    import inspect

    from fastapi.routing import APIRoute

    def calls(dependant):
        yield dependant.call
        for sub in dependant.dependencies:
            yield from calls(sub)

    def flat(routes):  # included routers appear as wrappers of their router
        for r in routes:
            yield from flat(r.original_router.routes) if hasattr(r, "original_router") else [r]

    routes = [r for r in flat(make_client().app.routes) if isinstance(r, APIRoute) and r.path.startswith("/api")]
    assert len(routes) > 15
    for route in routes:
        for call in calls(route.dependant):
            assert inspect.iscoroutinefunction(call), (route.path, call.__name__)


def test_a_preset_with_capacities_serves_its_places(tmp_path, shelves_preset, shelves_checkpoint):
    """The page's view of SHELVES: capacities in the config, each location's objects and free places in the
    session; a full location is refused (422) and changes nothing; the recorded steps are the episode's."""
    config = ServeConfig(env=str(shelves_preset), checkpoint=str(shelves_checkpoint), db=str(tmp_path / "s.sqlite"))
    client = TestClient(make_app(config), base_url=f"http://{config.host}:{config.port}", raise_server_exceptions=False)
    cfg = client.get("/api/config").json()
    assert cfg["capacities"] == [2, 2, 2] and cfg["num_instances"] == 5 and cfg["locations"] == ["top", "middle", "bottom"]
    token = new_session(client)
    view = client.post("/api/session/episodes", json={"rack": [0, 1, 2, 3, 0]}, headers=bearer(token)).json()
    assert view["contents"] == [[], [], []] and view["free"] == [2, 2, 2] and view["occupancy"] == [0] * 6
    for obj in (1, 3):
        client.post("/api/session/propose", json={"object": obj}, headers=bearer(token))
        assert client.post("/api/session/correct", json={"location": 1}, headers=bearer(token)).status_code == 200
    view = client.get("/api/session", headers=bearer(token)).json()
    assert view["contents"] == [[], [1, 3], []] and view["free"] == [2, 0, 2] and view["occupancy"] == [0, 0, 2, 4, 0, 0]
    proposal = client.post("/api/session/propose", json={"object": 0}, headers=bearer(token)).json()
    assert {s["location"] for s in proposal["scores"]} == {0, 2} and proposal["location"] != 1
    refused = client.post("/api/session/correct", json={"location": 1}, headers=bearer(token))
    assert refused.status_code == 422 and refused.json()["error"]["field"] == "location"
    assert "full" in refused.json()["error"]["message"]
    assert client.get("/api/session", headers=bearer(token)).json()["pending"]["object"] == 0
