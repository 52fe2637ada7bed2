"""A study that survives a crowd (issue 43), through FastAPI's TestClient: CSVs safe in a spreadsheet, one id one
participant in any number of browsers, a crowd platform's parameters, codes and redirect, abandoned places
freed, blinding beyond the screen, the researcher's login that no participant can reach or lock, asking that
asks, and an export drawn by participant."""

import csv
import io
import json
import sqlite3
import time

import pytest
from fastapi.testclient import TestClient

from blrhac_rl.assistant import app
from blrhac_rl.assistant.app import make_app
from blrhac_rl.assistant.config import ExportConfig, ServeConfig
from blrhac_rl.assistant.export import export_sessions
from blrhac_rl.assistant.study import StudyError, load_study
from test_app import PASSWORD, basic, bearer, error_of
from test_study import join, play, study_file, through

#: formula payloads a participant may type (OWASP's CSV injection examples, and the issue's)
PAYLOADS = ['=HYPERLINK("http://evil.example/?leak="&A2&B2,"Click here")', "+cmd|' /C calc'!A0", "@SUM(1+1)", "-1+1",
            "\tTAB", "\r=1+1", "  =1+1", "\uff1dSUM(1)"]
#: what a spreadsheet runs when a cell starts with it (OWASP), the test's own list
TRIGGERS = ("=", "+", "-", "@", "\t", "\r", "\uff1d", "\uff0b", "\uff0d", "\uff20")
PROLIFIC = {"id_parameter": "PROLIFIC_PID", "parameters": ["STUDY_ID", "SESSION_ID"],
            "completion_url": "https://app.prolific.com/submissions/complete?cc={code}"}


@pytest.fixture()
def crowd(tmp_path, kitchen_checkpoint, monkeypatch):
    monkeypatch.setenv("BLRHAC_PASSWORD", PASSWORD)

    def make(db="crowd.sqlite", serve=None, **overrides):
        fields = {"practice_episodes": 0, "episodes": 1, **overrides}
        path = study_file(tmp_path, kitchen_checkpoint, **fields)
        config = ServeConfig(study=str(path), db=str(tmp_path / db), **(serve or {}))
        return TestClient(make_app(config), base_url=f"http://{config.host}:{config.port}", raise_server_exceptions=False)

    return make


def cells(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text)))


def test_formula_payloads_come_out_inert_in_every_csv(crowd):
    """Hole 1: every text cell a spreadsheet would run (an answer, an id, a parameter) starts with ', in both CSVs;
    an id starting with '-' is refused, and one already in a database (an older server took it) is inert too."""
    client = crowd(questionnaire=[
        {"id": "helpful", "text": "Helpful?", "kind": "likert", "points": 5},
        *[{"id": f"t{k}", "text": "Anything else?", "kind": "text"} for k in range(len(PAYLOADS))]])
    token, view = join(client, "P-1")
    through(client, token, {"helpful": 3, **{f"t{k}": p for k, p in enumerate(PAYLOADS)}})
    db = sqlite3.connect(client.app.state.store.path)  # what a server before this check stored
    with db:
        db.execute("UPDATE participants SET label = '-1-1'")
        db.execute("UPDATE sessions SET participant = '-1-1'")
    for name in ("questionnaire.csv", "steps.csv"):
        text = client.get(f"/api/researcher/{name}", headers=basic(PASSWORD)).text
        rows = cells(text)
        assert len(rows) > 1
        live = [c for row in rows for c in row if c.lstrip(" ").startswith(TRIGGERS)]
        assert live == [], (name, live)  # nothing a spreadsheet reads as a formula
        assert "'-1-1" in [c for row in rows[1:] for c in row], name
    answers = dict(zip(*cells(client.get("/api/researcher/questionnaire.csv", headers=basic(PASSWORD)).text)))
    assert [answers[f"t{k}"] for k in range(len(PAYLOADS))] == ["'" + p for p in PAYLOADS]  # the text kept, inert
    steps = list(csv.DictReader(io.StringIO(client.get("/api/researcher/steps.csv", headers=basic(PASSWORD)).text)))
    assert all(float(r["response_s"]) >= 0 and float(r["proposed_at"]) > 1e9 for r in steps)  # numbers stay numbers
    error_of(client.post("/api/participants", json={"participant": "-1-1"}), 422, "participant")  # new ids: never


def test_one_id_is_one_participant_in_any_number_of_browsers(crowd):
    """Hole 5: the same id again (another browser) is the same participant, with its own token: one condition
    order, one flow, both tokens reach it; a withdrawn id starts afresh."""
    client = crowd(assignment="within", episodes=1)
    first, view = join(client, "P-1")
    second, again = join(client, "P-1")
    assert first != second and view["id"] == again["id"]
    people = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]
    assert len(people) == 1
    assert client.post("/api/participant/consent", json={"agree": True}, headers=bearer(first)).status_code == 200
    assert client.get("/api/participant", headers=bearer(second)).json()["stage"] == "instructions"
    client.post("/api/participant/instructions", json={}, headers=bearer(second))
    play(client, first)  # part 1 in the first browser, part 2 in the second
    play(client, second)
    assert client.get("/api/participant", headers=bearer(first)).json()["stage"] == "questionnaire"
    sessions = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()["sessions"]
    assert [s["participant"] for s in sessions] == ["P-1", "P-1"] and all(s["episodes"] == 1 for s in sessions)
    join(client, "P-2")  # the next id is balanced against P-1's order, which counted once
    orders = [p["conditions"] for p in client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]]
    assert orders[0] == list(reversed(orders[1]))
    client.delete(f"/api/researcher/participants/{view['id']}", headers=basic(PASSWORD))
    for token in (first, second):
        error_of(client.get("/api/participant", headers=bearer(token)), 401, "authorization")
    assert join(client, "P-1")[1]["id"] != view["id"]


def test_a_crowd_platform_passes_parameters_and_gets_its_participants_back_with_codes(crowd, tmp_path):
    """Item 2: Prolific's PROLIFIC_PID/STUDY_ID/SESSION_ID stored with the participant, the completion URL filled
    with the code; MTurk's workerId with a code per participant; every platform field validated naming the field."""
    client = crowd(platform=PROLIFIC, completion_code="C0FFEE")
    config = client.get("/api/config").json()["study"]
    assert config["id_parameter"] == "PROLIFIC_PID" and config["parameters"] == ["STUDY_ID", "SESSION_ID"]
    assert "completion_url" not in json.dumps(config)  # the page gets it filled in, at the end only
    r = client.post("/api/participants", json={"participant": "5f3e9a", "parameters": {"STUDY_ID": "st1", "SESSION_ID": "se1"}})
    token, view = r.json()["token"], r.json()["participant"]
    assert view["completion_url"] is None
    done = through(client, token)
    assert done["completion_code"] == "C0FFEE"
    assert done["completion_url"] == "https://app.prolific.com/submissions/complete?cc=C0FFEE"
    p = client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"][0]
    assert p["participant"] == "5f3e9a" and p["parameters"] == {"STUDY_ID": "st1", "SESSION_ID": "se1"}
    row = dict(zip(*cells(client.get("/api/researcher/questionnaire.csv", headers=basic(PASSWORD)).text)))
    assert (row["STUDY_ID"], row["SESSION_ID"], row["completion_code"]) == ("st1", "se1", "C0FFEE")
    error_of(client.post("/api/participants", json={"participant": "x", "parameters": {"OTHER": "1"}}), 422, "parameters.OTHER")
    error_of(client.post("/api/participants", json={"participant": "x", "parameters": {"STUDY_ID": "=1+1"}}), 422,
             "parameters.STUDY_ID")  # a parameter's value is checked as an id is: nothing a spreadsheet runs
    client.close()

    mturk = crowd(db="mturk.sqlite", platform={"id_parameter": "workerId", "parameters": ["assignmentId", "hitId"]},
                  completion_code="per_participant", questionnaire=[])
    codes = []
    for worker in ("A1B2C3", "D4E5F6"):
        token, _ = join(mturk, worker)
        mturk.post("/api/participant/consent", json={"agree": True}, headers=bearer(token))
        mturk.post("/api/participant/instructions", json={}, headers=bearer(token))
        play(mturk, token)  # no questionnaire: the last episode ends the study, with its code
        view = mturk.get("/api/participant", headers=bearer(token)).json()
        assert view["stage"] == "done" and view["completion_url"] is None
        codes.append(view["completion_code"])
    assert len(set(codes)) == 2 and all(len(c) == 10 for c in codes)
    stored = [p["completion_code"] for p in mturk.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]]
    assert stored == codes and all(p["completed"] for p in mturk.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"])
    for platform, message in [
        ({"id_parameter": "a b"}, r"platform: id_parameter: expected a URL parameter's name"),
        ({"parameters": ["STUDY_ID", "STUDY_ID"]}, "platform: parameters: expected distinct names"),
        ({"completion_url": "ftp://x/{code}"}, "platform: completion_url: expected an http"),
        ({"completion_url": "https://x/?cc={code}&s={SURVEY}"}, r"unknown placeholder\(s\) \['SURVEY'\]"),
        ({"colour": 1}, r"platform: unknown field\(s\) \['colour'\]"),
    ]:
        with pytest.raises(StudyError, match=message):
            load_study(study_file(tmp_path, tmp_path / "none.pt", conditions=[{"name": "l", "method": "linear"}], platform=platform))
    for field, value, message in [("abandoned_after_minutes", 0, "abandoned_after_minutes: expected a number of minutes > 0"),
                                  ("show_accuracy", "no", "show_accuracy: expected true or false"),
                                  ("calibration", {"person": {"pick": "random"}}, "calibration: person.pick: expected one of")]:
        with pytest.raises(StudyError, match=message):
            load_study(study_file(tmp_path, tmp_path / "none.pt", conditions=[{"name": "l", "method": "linear"}], **{field: value}))


def test_abandoned_participants_free_their_place_in_the_balancing(crowd):
    """Hole 9: a participant with no recorded action for abandoned_after_minutes no longer holds their condition;
    back, they carry on where they were (their order kept); the finished are never abandoned."""
    client = crowd(abandoned_after_minutes=0.02)  # 1.2 s
    token, _ = join(client, "left")
    client.post("/api/participant/consent", json={"agree": True}, headers=bearer(token))
    done, _ = join(client, "done")
    through(client, done)
    time.sleep(1.5)
    join(client, "next")
    people = {p["participant"]: p for p in client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]}
    assert people["left"]["abandoned"] and not people["done"]["abandoned"] and not people["next"]["abandoned"]
    assert people["next"]["conditions"] == people["left"]["conditions"]  # the abandoned place, given again
    assert client.get("/api/participant", headers=bearer(token)).json()["stage"] == "instructions"  # back: carries on
    people = {p["participant"]: p for p in client.get("/api/researcher/participants", headers=basic(PASSWORD)).json()["participants"]}
    assert not people["left"]["abandoned"]


def test_a_participant_sees_neither_the_scores_nor_hidden_accuracy(crowd):
    """Hole 14: the proposal's scores tell the method (Linear's start at zeros): a study's participant gets the
    vacant spots without them; show_accuracy false keeps the accuracy off their page and out of their JSON."""
    client = crowd(conditions=[{"name": "linear", "method": "linear"}], consent="", instructions="",
                   show_accuracy=False, episodes=2)
    token, _ = join(client, "p")
    h = bearer(token)
    view = client.post("/api/session/episodes", json={}, headers=h).json()
    p = client.post("/api/session/propose", json={"object": view["rack"][0]}, headers=h).json()
    assert "scores" not in p and sorted(p["vacant"]) == list(range(8))
    assert "scores" not in client.get("/api/session", headers=h).json()["pending"]
    r = client.post("/api/session/step", json={"location": p["location"], "object": view["rack"][1]}, headers=h).json()
    assert "scores" not in r["proposal"]
    for obj in view["rack"][2:] + [None]:
        body = {"location": r["proposal"]["location"]} | ({"object": obj} if obj is not None else {})
        r = client.post("/api/session/step", json=body, headers=h).json()
    assert r["step"]["episode_done"] and r["step"]["accuracy"] is None
    assert client.get("/api/session", headers=h).json()["accuracy"] is None
    assert client.get("/api/config").json()["study"]["show_accuracy"] is False
    sessions = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()["sessions"]
    assert len(sessions[0]["accuracy"]) == 1  # the researcher sees it


def test_the_researchers_login_is_no_participants_and_no_one_on_the_address_locks_it(crowd):
    """Holes 3 and 4: the password once gives a session cookie (HttpOnly, SameSite=Strict) that logout ends; wrong
    passwords from the researcher's address lock that address's browsers, not the researcher's (a device cookie
    from a login here before), and each try is counted before the hash."""
    client = crowd(serve={"login_rate": 3})
    for _ in range(5):  # a script's right Basic passwords are not wrong tries
        assert client.get("/api/researcher/participants", headers=basic(PASSWORD)).status_code == 200
    researcher = TestClient(client.app, base_url=str(client.base_url))
    error_of(researcher.get("/api/researcher/participants"), 401, "authorization")
    r = researcher.post("/api/researcher/login", json={"password": PASSWORD})
    assert r.status_code == 204
    cookies = r.headers.get_list("set-cookie")
    assert any(c.startswith("blrhac_researcher=") and "HttpOnly" in c and "SameSite=strict" in c for c in cookies), cookies
    assert all("Secure" not in c for c in cookies)  # plain http: a Secure cookie would never come back
    assert researcher.get("/api/researcher/participants").status_code == 200
    assert researcher.post("/api/researcher/logout", json={}).status_code == 204
    error_of(researcher.get("/api/researcher/participants"), 401, "authorization")  # the next participant gets nothing
    error_of(researcher.delete("/api/researcher/participants/x"), 401, "authorization")
    for _ in range(3):  # a participant on the same address guesses
        error_of(client.post("/api/researcher/login", json={"password": "guess guess"}), 401, "password")
    locked = client.post("/api/researcher/login", json={"password": PASSWORD})
    error_of(locked, 429, "authorization")
    assert 1 <= int(locked.headers["Retry-After"]) <= 60
    error_of(client.get("/api/researcher/participants", headers=basic(PASSWORD)), 429, "authorization")
    assert researcher.post("/api/researcher/login", json={"password": PASSWORD}).status_code == 204  # the researcher's browser
    assert researcher.get("/api/researcher/participants").status_code == 200


def test_the_figure_names_every_condition_alike(tmp_path, kitchen_checkpoint):
    """Hole 14: the legend renamed the conditions named after a method (blrhac -> BLR-HAC) and no other."""
    study = load_study(study_file(tmp_path, kitchen_checkpoint, conditions=[{"name": "blrhac", "method": "blrhac", "checkpoint": str(kitchen_checkpoint)},
                                              {"name": "linear", "method": "linear"}, {"name": "plain", "method": "linear"}]))
    curves = app.figure_curves(study, {"blrhac": [[0.5]], "linear": [[0.25]], None: [[1.0]]})
    assert list(curves) == ["blrhac (BLR-HAC)", "linear (Linear (from zeros))", "plain (Linear (from zeros))"]
    assert curves["blrhac (BLR-HAC)"] == [[0.5], [1.0]] and curves["plain (Linear (from zeros))"] == []


def test_a_condition_that_asks_is_calibrated_on_the_study_it_serves_or_refused(crowd, kitchen_checkpoint):
    """Hole 7: the threshold is calibrated on the study's own sessions (its episodes per condition, each from a
    fresh agent, the study's person model), the expected asking rate is reported, and a condition expected never
    to ask is refused in one line unless the study file allows it."""
    asks = {"name": "asks", "method": "blrhac_bayes", "checkpoint": str(kitchen_checkpoint), "bayes_precision": 0.3}
    client = crowd(conditions=[{**asks, "ask_epsilon": 0.3}], episodes=2)
    asking = client.app.state.recorder.assistants["asks"].asking
    assert (asking.calibration.episodes, asking.calibration.warmup_episodes, asking.calibration.person) == (2, 0, None)
    assert asking.decisions == 25 * 2 * 8  # 25 people, the study's 2 episodes, 8 decisions each
    client.close()
    client = crowd(db="uniform.sqlite", conditions=[{**asks, "ask_epsilon": 0.3}], episodes=2,
                   calibration={"person": {"pick": "uniform"}, "people": 8})
    asking = client.app.state.recorder.assistants["asks"].asking
    assert asking.calibration.person.pick == "uniform" and asking.decisions == 8 * 2 * 8
    assert 0 < asking.ask_rate < 1 and "expects to ask at" in asking.describe(client.app.state.assistant.preset)
    conditions = client.get("/api/researcher/sessions", headers=basic(PASSWORD)).json()["conditions"]
    assert conditions[0]["asking"]["expected_ask_rate"] == asking.ask_rate
    client.close()
    never = {**asks, "ask_epsilon": 0.99}  # every placement meets it: it would never ask
    with pytest.raises(StudyError, match=r"conditions\[0\] \(asks\): would never ask: .* expects to ask at 0\.0%") as err:
        crowd(db="never.sqlite", conditions=[never], episodes=2)
    assert "\n" not in str(err.value) and "allow_never_asking" in str(err.value)
    allowed = crowd(db="allowed.sqlite", conditions=[{**never, "allow_never_asking": True}], episodes=2)
    assert allowed.app.state.recorder.assistants["asks"].asking.ask_rate == 0


def test_the_export_draws_its_splits_by_participant(crowd, tmp_path):
    """Hole 8: within subjects a participant has a session per condition; all of them are one person of the
    export, in one split, and the manifest counts participants (and their sessions)."""
    client = crowd(assignment="within", episodes=2)
    tokens = [join(client, f"p{k}")[0] for k in range(4)]
    for token in tokens:
        through(client, token)
    db = client.app.state.store.path
    owners = dict(sqlite3.connect(db).execute("SELECT id, owner FROM sessions"))
    client.close()
    manifest = export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "data"), eval_share=0.25))
    assert manifest["source"]["people"] == {"eval": 1, "train": 3}
    assert manifest["source"]["sessions"] == {"eval": 2, "train": 6}
    assert manifest["counts"]["train"]["preferences"] == 3 * 2 * 2 and manifest["counts"]["eval"]["preferences"] == 2 * 2
    by_condition = export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "linear"), condition="linear", eval_share=0.25))
    assert by_condition["source"]["people"] == {"eval": 1, "train": 3} and len(set(owners.values())) == 4
