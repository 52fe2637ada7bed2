"""A study file served whole: validated before any work, recorded with its digest, participants balanced over
conditions and orders, the consent -> instructions -> practice -> parts -> questionnaire -> code flow enforced,
the researcher's per-condition views, withdrawal, and the export's filters."""

import csv
import io
import json
import shutil
import sqlite3

import pytest
import yaml
from fastapi.testclient import TestClient

from blrhac_rl.assistant.app import make_app
from blrhac_rl.assistant.config import ExportConfig, ServeConfig
from blrhac_rl.assistant.export import export_sessions
from blrhac_rl.assistant.study import StudyError, load_study, williams
from blrhac_rl.errors import ConfigError
from fuzzing import random_json
from test_app import PASSWORD, basic, bearer

RACK = ["mug", "glass", "plate", "bowl", "pan", "pot", "ladle", "kettle"]


def study_file(tmp_path, checkpoint, **overrides):
    data = {
        "name": "pilot",
        "env": "kitchen",
        "conditions": [{"name": "blrhac", "method": "blrhac", "checkpoint": str(checkpoint)},
                       {"name": "linear", "method": "linear"}],
        "assignment": "between",
        "episodes": 2,
        "practice_episodes": 1,
        "racks": "drawn",
        "consent": "You agree to take part.",
        "instructions": "Put the objects away.",
        "questionnaire": [{"id": "helpful", "text": "The assistant was helpful.", "kind": "likert", "points": 5},
                          {"id": "comments", "text": "Anything else?", "kind": "text"}],
        "completion_code": "C0FFEE",
        **overrides,
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture()
def study_client(tmp_path, kitchen_checkpoint, monkeypatch):
    monkeypatch.setenv("BLRHAC_PASSWORD", PASSWORD)

    def make(db="s.sqlite", serve=None, **overrides):
        """A client of a server of the study file with ``overrides``; ``serve``: the server's own fields."""
        path = study_file(tmp_path, kitchen_checkpoint, **overrides)
        config = ServeConfig(study=str(path), db=str(tmp_path / db), **(serve or {}))
        return TestClient(make_app(config), base_url=f"http://{config.host}:{config.port}", raise_server_exceptions=False)

    return make


def join(client, label=None):
    r = client.post("/api/participants", json={} if label is None else {"participant": label})
    assert r.status_code == 201, r.text
    return r.json()["token"], r.json()["participant"]


def play(client, token, accept=True):
    view = client.post("/api/session/episodes", json={}, headers=bearer(token))
    assert view.status_code == 201, view.text
    for obj in view.json()["rack"]:
        p = client.post("/api/session/propose", json={"object": obj}, headers=bearer(token)).json()
        where = p["location"] if accept else [l for l in p["vacant"] if l != p["location"] or len(p["vacant"]) == 1][0]
        step = client.post("/api/session/correct", json={"location": where}, headers=bearer(token))
        assert step.status_code == 200, step.text
    return step.json()


def through(client, token, answers=None):
    """A participant's whole flow; returns their view at the end."""
    assert client.post("/api/participant/consent", json={"agree": True}, headers=bearer(token)).json()["stage"] == "instructions"
    assert client.post("/api/participant/instructions", json={}, headers=bearer(token)).json()["stage"] == "part"
    view = client.get("/api/participant", headers=bearer(token)).json()
    for _ in range(sum(p["episodes"] for p in view["parts"])):
        play(client, token)
    r = client.post("/api/participant/questionnaire", json={"answers": answers or {"helpful": 4, "comments": "fine"}},
                    headers=bearer(token))
    assert r.status_code == 200, r.text
    return r.json()


def test_the_example_study_file_loads(kitchen_checkpoint, tmp_path):
    """The shipped example names a checkpoint of its own folder's results: copied beside one, it validates whole."""
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "studies" / "kitchen-pilot.yaml"
    raw = yaml.safe_load(example.read_text())
    for c in raw["conditions"]:
        if "checkpoint" in c:
            c["checkpoint"] = str(kitchen_checkpoint)
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(raw))
    study = load_study(tmp_path / "s.yaml")
    assert [c.name for c in study.conditions] == [c["name"] for c in raw["conditions"]]
    assert study.questionnaire and study.completion_code and study.consent
    assert study.platform.id_parameter == "PROLIFIC_PID" and study.platform.parameters == ("STUDY_ID", "SESSION_ID")
    # issue 43: its asking condition never asked (calibrated on 20-episode sessions of best-first people); served
    # here, it is calibrated on the study's own sessions and people and expects to ask
    app = make_app(ServeConfig(study=str(tmp_path / "s.yaml"), db=str(tmp_path / "s.sqlite")))
    asking = app.state.recorder.assistants["bayes_asks"].asking
    assert asking.calibration.episodes == study.episodes and asking.calibration.person.pick == "uniform"
    assert asking.ask_rate > 0.05
    app.state.store.close()


@pytest.mark.parametrize("change, message", [
    ({"conditions": []}, "conditions: expected a list of at least one condition"),
    ({"conditions": [{"name": "a", "method": "blrhac"}]}, r"conditions\[0\]: checkpoint: the blrhac method needs"),
    ({"conditions": [{"name": "a", "method": "linear"}, {"name": "a", "method": "linear"}]}, "names must differ"),
    ({"conditions": [{"name": "a", "method": "ot"}]}, r"conditions\[0\]: method: expected one of"),
    ({"conditions": [{"name": "a", "method": "linear", "checkpoint": "nope.pt"}]}, r"checkpoint: .*nope.pt does not exist"),
    ({"assignment": "mixed"}, "assignment: expected one of"),
    ({"episodes": 0}, "episodes: expected an integer >= 1"),
    ({"racks": [["mug"]]}, r"racks\[0\]: expected 8 objects"),
    ({"racks": [["mug"] * 7 + ["teapot"]]}, r"racks\[0\]: 'teapot' is no object of 'kitchen'"),
    ({"questionnaire": [{"id": "q", "text": "?", "kind": "stars"}]}, r"questionnaire\[0\]: kind: expected one of"),
    ({"questionnaire": [{"id": "q", "text": "?"}, {"id": "q", "text": "!"}]}, "item ids must differ"),
    ({"colour": "red"}, r"unknown field\(s\) \['colour'\]"),
])
def test_a_bad_study_file_is_one_error_naming_the_field(tmp_path, kitchen_checkpoint, change, message):
    path = study_file(tmp_path, kitchen_checkpoint, **change)
    with pytest.raises(StudyError, match=message) as err:
        ServeConfig(study=str(path), db=str(tmp_path / "s.sqlite"))
    assert "study.yaml" in str(err.value)
    assert not (tmp_path / "s.sqlite").exists()


def test_a_study_names_the_env_and_models_itself(tmp_path, kitchen_checkpoint):
    path = study_file(tmp_path, kitchen_checkpoint)
    with pytest.raises(ConfigError, match="study: the study file names the env, the methods and the checkpoints"):
        ServeConfig(study=str(path), checkpoint=str(kitchen_checkpoint))


def test_williams_orders_balance_positions_and_successions():
    for n in (2, 3, 4, 5):
        rows = williams(n)
        assert len(rows) == (2 * n if n % 2 else n)
        for position in range(n):  # every condition equally often in every position
            counts = [sum(r[position] == c for r in rows) for c in range(n)]
            assert len(set(counts)) == 1
        pairs = [(r[i], r[i + 1]) for r in rows for i in range(n - 1)]  # every ordered pair equally often
        assert len({pairs.count((a, b)) for a in range(n) for b in range(n) if a != b}) == 1


def test_between_subjects_participants_are_balanced_and_blind(study_client):
    client = study_client()
    orders = [join(client, f"p{k}")[1] for k in range(4)]
    researcher = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]
    assert [p["conditions"] for p in researcher] == [["blrhac"], ["linear"], ["blrhac"], ["linear"]]
    assert all(p["stage"] == "consent" for p in orders)
    assert "blrhac" not in json.dumps(orders) and "linear" not in json.dumps(orders)  # blind to the condition
    assert client.get("/api/config").json()["method"] is None
    # a withdrawn participant's place is given to the next one
    client.delete(f"/api/researcher/participants/{researcher[0]['id']}", headers=basic(PASSWORD))
    join(client, "p4")
    researcher = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]
    assert sorted(p["conditions"][0] for p in researcher) == ["blrhac", "blrhac", "linear", "linear"]


def test_within_subjects_orders_are_counterbalanced(study_client):
    client = study_client(assignment="within")
    for k in range(4):
        join(client, f"p{k}")
    researcher = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]
    assert [p["conditions"] for p in researcher] == [["blrhac", "linear"], ["linear", "blrhac"]] * 2


def test_the_whole_flow_in_order_and_nothing_out_of_it(study_client):
    client = study_client(assignment="within")
    token, view = join(client, "alice")
    h = bearer(token)
    assert view["stage"] == "consent" and [p["practice"] for p in view["parts"]] == [True, False, False]
    # out of order: each refused with 409 naming the stage, and nothing changes
    assert client.post("/api/session/episodes", json={}, headers=h).status_code == 409
    r = client.post("/api/participant/instructions", json={}, headers=h)
    assert r.status_code == 409 and r.json()["error"]["field"] == "stage"
    assert client.post("/api/participant/questionnaire", json={"answers": {"helpful": 3}}, headers=h).status_code == 409
    assert client.post("/api/participant/consent", json={"agree": "yes"}, headers=h).status_code == 422
    assert client.get("/api/participant", headers=h).json()["stage"] == "consent"
    assert client.post("/api/participant/consent", json={"agree": True}, headers=h).json()["stage"] == "instructions"
    assert client.post("/api/participant/consent", json={"agree": True}, headers=h).status_code == 409
    view = client.post("/api/participant/instructions", json={}, headers=h).json()
    assert view["stage"] == "part" and view["part"] == 0 and view["session"]["episodes"] == 0
    assert client.post("/api/session/episodes", json={"rack": [0] * 8}, headers=h).status_code == 400  # the study's racks
    play(client, token)  # the practice
    view = client.get("/api/participant", headers=h).json()
    assert view["part"] == 1 and view["parts"][0]["played"] == 1 and view["session"]["episodes"] == 0
    for _ in range(4):
        play(client, token, accept=False)
    view = client.get("/api/participant", headers=h).json()
    assert view["stage"] == "questionnaire" and view["completion_code"] is None
    assert client.post("/api/session/episodes", json={}, headers=h).status_code == 409
    for bad, field in [({"helpful": 6}, "answers.helpful"), ({}, "answers.helpful"), ({"helpful": 2, "mood": 1}, "answers.mood"),
                       ({"helpful": 2, "comments": "x" * 2001}, "answers.comments"), ({"helpful": True}, "answers.helpful")]:
        r = client.post("/api/participant/questionnaire", json={"answers": bad}, headers=h)
        assert r.status_code == 422 and r.json()["error"]["field"] == field, (bad, r.text)
    done = client.post("/api/participant/questionnaire", json={"answers": {"helpful": 5}}, headers=h).json()
    assert done["stage"] == "done" and done["completion_code"] == "C0FFEE"
    # what the researcher sees
    p = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"][0]
    assert p["answers"] == {"helpful": 5} and p["consented"] and p["completed"]
    assert [(s["condition"], s["practice"], len(s["accuracy"])) for s in p["sessions"]] == [
        ("blrhac", True, 1), ("blrhac", False, 2), ("linear", False, 2)]
    rows = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert len(rows) == 5 * 8 and {r["participant"] for r in rows} == {"alice"}
    assert [r["practice"] for r in rows[:9]] == ["1"] * 8 + ["0"]
    assert {r["condition"] for r in rows if r["practice"] == "0"} == {"blrhac", "linear"}
    answers = list(csv.DictReader(io.StringIO(client.get("/api/researcher/questionnaire.csv", headers=basic(PASSWORD)).text)))
    assert answers[0]["participant"] == "alice" and answers[0]["helpful"] == "5" and answers[0]["conditions"] == "blrhac linear"
    png = client.get("/api/researcher/accuracy.png", headers=basic(PASSWORD))
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_declining_ends_the_study_and_a_token_reaches_its_own_participant_only(study_client):
    client = study_client()
    alice, _ = join(client, "alice")
    bob, _ = join(client, "bob")
    assert client.post("/api/participant/consent", json={"agree": False}, headers=bearer(alice)).json()["stage"] == "declined"
    assert client.post("/api/participant/instructions", json={}, headers=bearer(alice)).status_code == 409
    assert client.get("/api/participant", headers=bearer(bob)).json()["stage"] == "consent"
    pid = client.get("/api/participant", headers=bearer(bob)).json()["id"]
    for forged in (pid, f"{pid}.wrong", alice.split(".")[0] + "." + bob.split(".")[1]):
        assert client.get("/api/participant", headers=bearer(forged)).status_code == 401
    assert client.post("/api/sessions", json={}).status_code == 409  # a study's people are participants


def test_the_racks_of_the_study_file_are_played_in_order(study_client):
    client = study_client(racks=[RACK, list(reversed(RACK))], practice_episodes=0, consent="", instructions="")
    token, view = join(client)
    assert view["stage"] == "part"
    names = client.get("/api/config").json()["objects"]
    first = client.post("/api/session/episodes", json={}, headers=bearer(token)).json()["rack"]
    assert sorted(names[o] for o in first) == sorted(RACK)


def test_a_restarted_server_carries_on_and_another_study_or_checkpoint_is_refused(study_client, tmp_path, kitchen_checkpoint):
    client = study_client()
    token, _ = join(client, "alice")
    client.post("/api/participant/consent", json={"agree": True}, headers=bearer(token))
    client.post("/api/participant/instructions", json={}, headers=bearer(token))
    play(client, token)
    client.close()
    again = study_client()  # the same file: everything is there
    view = again.get("/api/participant", headers=bearer(token)).json()
    assert view["part"] == 1 and view["parts"][0]["played"] == 1
    again.close()
    with pytest.raises(ConfigError, match=r"^study: .* records sessions of .*, not .*") as err:
        study_client(episodes=3)
    assert "\n" not in str(err.value)
    other = tmp_path / "other.pt"
    shutil.copy(kitchen_checkpoint, other)
    with open(other, "ab") as f:
        f.write(b"\0")
    path = study_file(tmp_path, other)
    with pytest.raises(ConfigError, match="study"):  # the file's digest differs first
        make_app(ServeConfig(study=str(path), db=str(tmp_path / "s.sqlite")))
    with pytest.raises(ConfigError, match="method: .* records sessions served with study 'pilot'"):
        make_app(ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), db=str(tmp_path / "s.sqlite")))


def test_a_checkpoint_changed_under_the_same_study_file_is_refused(tmp_path, kitchen_checkpoint, monkeypatch):
    model = tmp_path / "model.pt"
    shutil.copy(kitchen_checkpoint, model)
    path = study_file(tmp_path, model)
    make_app(ServeConfig(study=str(path), db=str(tmp_path / "s.sqlite"))).state.store.close()
    shutil.copy(kitchen_checkpoint, model)
    with open(model, "ab") as f:
        f.write(b"\0")
    before = sqlite3.connect(tmp_path / "s.sqlite").execute("SELECT * FROM meta ORDER BY key").fetchall()
    with pytest.raises(ConfigError, match="condition blrhac: .* records sessions of .*checkpoint_sha256"):
        make_app(ServeConfig(study=str(path), db=str(tmp_path / "s.sqlite")))
    assert sqlite3.connect(tmp_path / "s.sqlite").execute("SELECT * FROM meta ORDER BY key").fetchall() == before


def test_withdrawal_and_the_export_leave_out_practice_and_filter_by_condition(study_client, tmp_path):
    client = study_client(assignment="within")
    tokens = [join(client, f"p{k}")[0] for k in range(3)]
    for token in tokens:
        through(client, token)
    researcher = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]
    r = client.delete(f"/api/researcher/participants/{researcher[2]['id']}", headers=basic(PASSWORD))
    assert r.status_code == 204
    assert client.get("/api/participant", headers=bearer(tokens[2])).status_code == 401
    assert client.delete(f"/api/researcher/participants/{researcher[2]['id']}", headers=basic(PASSWORD)).status_code == 404
    db = tmp_path / "s.sqlite"
    assert sqlite3.connect(db).execute("SELECT COUNT(*) FROM sessions WHERE owner = ?", (researcher[2]["id"],)).fetchone() == (0,)
    client.close()
    every = export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "all"), eval_share=0.5))
    linear = export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "linear"), condition="linear", eval_share=0.5))
    # 2 participants x 2 episodes per condition, no practice
    assert every["source"]["episodes"] == 2 * 2 * 2 and linear["source"]["episodes"] == 2 * 2
    assert linear["source"]["condition"] == "linear" and every["source"]["condition"] is None
    with pytest.raises(ConfigError, match=r"condition: .* has no condition 'ot'; expected one of \['blrhac', 'linear'\]"):
        export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "ot"), condition="ot"))
    assert not (tmp_path / "ot").exists()


def database(client) -> tuple:
    db = sqlite3.connect(client.app.state.store.path)
    return tuple(tuple(db.execute(f"SELECT * FROM {t} ORDER BY 1, 2").fetchall())
                 for t in ("participants", "sessions", "episodes", "steps"))


def test_a_fuzz_of_the_study_routes_gets_only_4xx_and_refused_requests_change_nothing(study_client):
    """Seeded random bodies on every route of a study's participant, at every stage they pass through: never a
    5xx, and every refused request leaves the database exactly as it was."""
    import random

    rng = random.Random(1)
    client = study_client(serve={"session_rate": 10_000})
    token, _ = join(client, "fuzz")
    h = bearer(token)

    def value():
        return random_json(rng, ["participant", "agree", "answers", "helpful", "comments", "object", "location", "rack", "x"], max_depth=3)

    routes = ["/api/participants", "/api/participant/consent", "/api/participant/instructions",
              "/api/participant/questionnaire", "/api/session/episodes", "/api/session/propose", "/api/session/correct",
              "/api/session/step", "/api/sessions"]
    statuses = []
    for i in range(300):
        if i in (100, 200):  # move the participant on, so that every stage meets the fuzz
            stage = client.get("/api/participant", headers=h).json()["stage"]
            if stage == "consent":
                client.post("/api/participant/consent", json={"agree": True}, headers=h)
            if client.get("/api/participant", headers=h).json()["stage"] == "instructions":
                client.post("/api/participant/instructions", json={}, headers=h)
        route = rng.choice(routes)
        if rng.random() < 0.8:
            content, kind = json.dumps(value()).encode(), "application/json"
        else:
            content, kind = rng.choice([b"[" * 3000 + b"]" * 3000, b'{"answers": ' + b"9" * 5000 + b"}", b"\xff\xfe"]), "application/json"
        before = database(client)
        response = client.post(route, content=content, headers={**h, "Content-Type": kind})
        statuses.append(response.status_code)
        assert response.status_code < 500, (route, content[:200], response.text)
        if response.status_code >= 400:
            assert database(client) == before, (route, content[:200], response.status_code)
            assert set(response.json()["error"]) == {"field", "message"}
    assert sum(s >= 400 for s in statuses) > 200


def test_a_condition_that_asks_shows_a_question_records_it_and_learns_as_from_a_correction(study_client, kitchen_checkpoint):
    """ask_epsilon so small that no threshold meets it: the agent asks at every decision; the answer teaches it
    what a correction would have (the same proposals as a session of the same seed that never asks)."""
    from blrhac_rl.agents.methods import AgentParams
    from blrhac_rl.assistant.session import Assistant

    conditions = [{"name": "asks", "method": "blrhac_bayes", "checkpoint": str(kitchen_checkpoint), "ask_epsilon": 1e-6,
                   "bayes_precision": 0.3}]
    client = study_client(conditions=conditions, practice_episodes=0, consent="", instructions="", episodes=2)
    token, _ = join(client, "q")
    view = client.post("/api/session/episodes", json={}, headers=bearer(token)).json()
    proposals = []
    for obj in view["rack"]:
        p = client.post("/api/session/propose", json={"object": obj}, headers=bearer(token)).json()
        assert p["ask"] is True
        proposals.append(p["location"])
        client.post("/api/session/correct", json={"location": p["location"]}, headers=bearer(token))
    rows = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert [r["asked"] for r in rows] == ["1"] * 8 and [r["accepted"] for r in rows] == ["0"] * 8
    sessions = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()["sessions"]
    assert sessions[0]["questions"] == 8
    silent = Assistant("kitchen", method="blrhac_bayes", checkpoint=kitchen_checkpoint, params=AgentParams(bayes_precision=0.3))
    seed = client.app.state.recorder.rows[sessions[0]["id"]].seed
    session = silent.session(seed)
    session.begin_episode(view["rack"])
    replayed = []
    for obj in view["rack"]:
        proposal = session.propose(obj)
        assert proposal.ask is False and proposal.confidence is None
        replayed.append(proposal.location)
        session.correct(proposal.location)
    assert replayed == proposals
    never = Assistant("kitchen", method="blrhac_bayes", checkpoint=kitchen_checkpoint, params=AgentParams(bayes_precision=0.3),
                      ask_epsilon=0.999)
    assert never.ask_tau < 0.5
    with pytest.raises(ConfigError, match="adapt.bayes_precision: the blrhac_bayes method needs its prior precision"):
        Assistant("kitchen", method="blrhac_bayes", checkpoint=kitchen_checkpoint)
    with pytest.raises(StudyError, match=r"conditions\[0\]: ask_epsilon: expected a number in \(0, 1\)"):
        study_client(conditions=[{**conditions[0], "ask_epsilon": 1.5}], db="other.sqlite")
