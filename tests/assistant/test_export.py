"""Recorded sessions are data: record through the API, export in generate.py's format, pretrain on it."""

import json
import sqlite3

import pytest
import torch
from fastapi.testclient import TestClient

from blrhac_rl import keys
from blrhac_rl.assistant.app import make_app
from blrhac_rl.assistant.config import ExportConfig, ServeConfig
from blrhac_rl.assistant.export import export_sessions
from blrhac_rl.data import generate_dataset, load_dataset
from blrhac_rl.data.dataset import DatasetError, file_sha256
from blrhac_rl.errors import ConfigError
from blrhac_rl.evaluation.zero_shot import zero_shot_scorer
from blrhac_rl.training import LoggerConfig, PretrainConfig, TrainConfig, pretrain

from conftest import TINY, TRANSFORMER


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, kitchen_checkpoint):
    """A database of 4 people x 3 episodes played through the API (each person corrects differently)."""
    db = tmp_path_factory.mktemp("recorded") / "sessions.sqlite"
    client = TestClient(make_app(ServeConfig(env="kitchen", checkpoint=str(kitchen_checkpoint), db=str(db))),
                        base_url="http://127.0.0.1:8000")
    played = []
    for person in range(4):
        h = {"Authorization": "Bearer " + client.post("/api/sessions", json={}).json()["token"]}
        for _ in range(3):
            rack = client.post("/api/session/episodes", json={}, headers=h).json()["rack"]
            for t, obj in enumerate(rack):
                p = client.post("/api/session/propose", json={"object": obj}, headers=h).json()
                vacant = sorted(s["location"] for s in p["scores"])
                where = vacant[person % len(vacant)] if (t + person) % 2 else p["location"]
                client.post("/api/session/correct", json={"location": where}, headers=h)
                played.append((obj, p["location"], where))
        client.post("/api/session/episodes", json={}, headers=h)  # an unfinished episode is not exported
        client.post("/api/session/propose", json={"object": client.get("/api/session", headers=h).json()["rack"][0]}, headers=h)
    client.app.state.store.close()
    return db, played


def test_export_writes_the_dataset_format_and_pretraining_reads_it(recorded, tmp_path):
    db, played = recorded
    out = tmp_path / "data"
    manifest = export_sessions(ExportConfig(db=str(db), out_dir=str(out), eval_share=0.25))
    assert manifest["source"]["kind"] == "sessions" and manifest["source"]["db"] == str(db.absolute())
    assert manifest["source"]["episodes"] == 12 and manifest["source"]["people"] == {"eval": 1, "train": 3}
    stored = json.loads((out / "manifest.json").read_text())
    assert stored["files"] and all(len(h) == 64 for h in stored["files"].values())
    dataset = load_dataset(out, preset="kitchen")  # every file checked against its sha256
    train, evaluation = dataset["train"], dataset["eval"]
    assert (train.num_preferences, train.num_episodes, train.horizon) == (9, 1, 8)
    assert evaluation.num_preferences == 3 and torch.isnan(train.theta).all()
    steps = torch.cat([dataset[s].flat.get(keys.OBJECT).long() for s in ("train", "eval")])
    rewards = torch.cat([dataset[s].flat.get(keys.REWARD).long() for s in ("train", "eval")])
    assert len(steps) == len(played) and sorted(steps.tolist()) == sorted(o for o, _, _ in played)
    assert rewards.sum() == sum(p == c for _, p, c in played)
    window = train.windows(torch.tensor([5]), 4)  # the rack the person saw before step 5 is rebuilt
    assert int((window.get(keys.RACK) > 0).sum()) == 5 and int(window.get(keys.REMAINING).sum()) == 3

    cfg = PretrainConfig(
        env="kitchen", model=TRANSFORMER, data_dir=str(out), out_dir=str(tmp_path / "model"), scale=TINY,
        device="cpu", train=TrainConfig(max_steps=6, eval_interval=3, eval_windows=16),
        logger=LoggerConfig(backends=["csv"]), progress=False,
    )
    result = pretrain(cfg, score=zero_shot_scorer("kitchen", TRANSFORMER, 0))
    assert result["steps"] == 6 and (tmp_path / "model" / "best.pt").is_file()
    assert 0 <= result["best_eval_accuracy"] <= 1

    def strict(constant):
        raise AssertionError(f"metrics.json holds {constant}, which is not JSON")

    text = (tmp_path / "model" / "metrics.json").read_text()
    json.loads(text, parse_constant=strict)
    assert '"regret": null' in text  # recorded people have no known theta: their regret is null, not NaN
    with pytest.raises(DatasetError, match="already holds"):
        export_sessions(ExportConfig(db=str(db), out_dir=str(out)))  # existing data are never replaced
    with pytest.raises(DatasetError, match="preset"):
        load_dataset(out, preset="small")


def test_export_mixes_simulated_data_by_weight(recorded, tmp_path):
    db, _ = recorded
    sim = generate_dataset("kitchen", TINY, 0, tmp_path / "sim", progress=False)
    out = tmp_path / "mixed"
    manifest = export_sessions(ExportConfig(db=str(db), out_dir=str(out), mix_dir=str(sim), mix_weight=0.75))
    mix = manifest["source"]["mix"]
    assert mix["weight"] == 0.75 and abs(mix["achieved_weight"] - 0.75) < 0.05
    train = load_dataset(out, preset="kitchen")["train"]
    recorded_blocks = manifest["source"]["people"]["train"] * 3
    assert train.num_preferences == recorded_blocks + round(3 * recorded_blocks)


def test_export_config_refuses_bad_fields(recorded, tmp_path):
    db, _ = recorded
    with pytest.raises(ConfigError, match="db: .* does not exist"):
        ExportConfig(db=str(tmp_path / "none.sqlite"), out_dir=str(tmp_path / "x"))
    with pytest.raises(ConfigError, match="mix_weight"):
        ExportConfig(db=str(db), out_dir=str(tmp_path / "x"), mix_weight=0.5)
    with pytest.raises(ConfigError, match="eval_share"):
        ExportConfig(db=str(db), out_dir=str(tmp_path / "x"), eval_share=1.0)
    with pytest.raises(DatasetError, match="at least 2 people"):
        export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "x"), episodes_per_person=4))
    assert not (tmp_path / "x").exists()


def test_export_opens_the_database_read_only_and_refuses_another_file(recorded, tmp_path):
    db, _ = recorded
    before = file_sha256(db)
    export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "a")))
    assert file_sha256(db) == before  # read through a mode=ro connection: not a byte changed
    other = tmp_path / "notes.sqlite"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE notes (text TEXT)")
    conn.commit()
    conn.close()
    unchanged = file_sha256(other)
    for path in (other, tmp_path / "plain.txt"):
        if path.suffix == ".txt":
            path.write_text("not a database")
            unchanged_txt = file_sha256(path)
        with pytest.raises(ConfigError, match=f"db: {path} is not a sessions database"):
            export_sessions(ExportConfig(db=str(path), out_dir=str(tmp_path / "b")))
    assert file_sha256(other) == unchanged and file_sha256(tmp_path / "plain.txt") == unchanged_txt
    assert sqlite3.connect(other).execute("SELECT name FROM sqlite_master").fetchall() == [("notes",)]
    assert not (tmp_path / "b").exists()


def test_pretraining_on_recorded_people_prints_strict_json(recorded, tmp_path):
    """Issue 43: pretrain.py printed its result with NaN (recorded people's regret: theta unknown) to the terminal,
    which no JSON reader takes; it prints null, as metrics.json holds."""
    import os

    from recipe_process import run_recipe
    from server_process import ROOT

    db, _ = recorded
    data = tmp_path / "data"
    export_sessions(ExportConfig(db=str(db), out_dir=str(data), eval_share=0.25))
    proc = run_recipe("pretrain.py", "env=kitchen", f"data_dir={data}", f"out_dir={tmp_path / 'model'}", "model.d_model=16",
                      "model.history=8", "train.max_steps=4", "train.eval_interval=4", "train.eval_windows=16",
                      "logger.backends=[csv]", "progress=false", cwd=ROOT, env={**os.environ, "WANDB_MODE": "offline"})
    assert proc.returncode == 0, proc.stderr[-3000:]

    def strict(constant):
        raise AssertionError(f"pretrain.py printed {constant}, which is not JSON")

    printed = json.loads(proc.stdout[proc.stdout.index("{"):], parse_constant=strict)
    assert printed["steps"] == 4 and any(row["regret"] is None for row in printed["zero_shot"])


def test_exported_sessions_of_a_preset_with_capacities_rebuild_the_racks_people_saw(tmp_path, shelves_preset, shelves_checkpoint):
    """SHELVES: each exported step's rack (a cell per place) is the rack the session showed before it, the vacancy
    mask its locations with a free place."""
    db = tmp_path / "sessions.sqlite"
    client = TestClient(make_app(ServeConfig(env=str(shelves_preset), checkpoint=str(shelves_checkpoint), db=str(db))),
                        base_url="http://127.0.0.1:8000")
    seen = {}
    for person in range(3):
        h = {"Authorization": "Bearer " + client.post("/api/sessions", json={}).json()["token"]}
        for _ in range(2):
            rack = client.post("/api/session/episodes", json={}, headers=h).json()["rack"]
            racks, corrections = [], []
            for t, obj in enumerate(rack):
                racks.append(client.get("/api/session", headers=h).json()["occupancy"])
                p = client.post("/api/session/propose", json={"object": obj}, headers=h).json()
                vacant = sorted(s["location"] for s in p["scores"])
                where = vacant[(t + person) % len(vacant)]
                client.post("/api/session/correct", json={"location": where}, headers=h)
                corrections.append(where)
            seen[(tuple(rack), tuple(corrections))] = racks
    client.app.state.store.close()
    export_sessions(ExportConfig(db=str(db), out_dir=str(tmp_path / "data"), eval_share=0.34))
    dataset = load_dataset(tmp_path / "data")
    rows = 0
    for split in ("train", "eval"):
        t = dataset[split].transitions
        for p in range(t.batch_size[0]):
            episode = t[p, 0]
            key = (tuple(episode[keys.OBJECT].tolist()), tuple(episode[keys.CORRECTION].tolist()))
            assert episode[keys.RACK].tolist() == seen[key]
            rows += 1
        windows = dataset[split].windows(torch.arange(len(dataset[split])), 4)
        racks = dataset[split].flat[keys.RACK].long()
        free = torch.stack([(racks[:, 2 * l : 2 * l + 2] == 0).sum(-1) for l in range(3)], -1)
        assert torch.equal(windows[keys.ACTION_MASK], free > 0)
    assert rows == 6
