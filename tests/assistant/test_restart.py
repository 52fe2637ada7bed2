"""A real server process (recipes/serve.py under uvicorn on 127.0.0.1): write, kill it, start it again, read on."""

import os
import sqlite3
from pathlib import Path

import httpx
import pytest
from server_process import ROOT, Server, free_port
from recipe_process import run_recipe


@pytest.fixture()
def serve_args(tmp_path, kitchen_checkpoint):
    return [f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}", "env=kitchen"]


def test_a_killed_server_restarts_with_every_session_and_step(serve_args):
    server = Server(*serve_args)
    try:
        client = httpx.Client(base_url=server.url)
        token = client.post("/api/sessions", json={}).json()["token"]
        h = {"Authorization": f"Bearer {token}"}
        view = client.post("/api/session/episodes", json={}, headers=h).json()
        rack = view["rack"]
        for obj in rack:  # one whole episode, then three steps and a pending proposal of the next
            p = client.post("/api/session/propose", json={"object": obj}, headers=h).json()
            client.post("/api/session/correct", json={"location": p["location"]}, headers=h)
        client.post("/api/session/episodes", json={}, headers=h)
        second = client.get("/api/session", headers=h).json()["rack"]
        for obj in second[:3]:
            p = client.post("/api/session/propose", json={"object": obj}, headers=h).json()
            client.post("/api/session/correct", json={"location": p["location"]}, headers=h)
        pending = client.post("/api/session/propose", json={"object": second[3]}, headers=h).json()
        before = client.get("/api/session", headers=h).json()
    finally:
        server.kill()
    assert before["pending"] == pending and len(before["placed"]) == 3 and before["accuracy"] == [1.0]

    server = Server(*serve_args)
    try:
        client = httpx.Client(base_url=server.url)
        after = client.get("/api/session", headers=h).json()
        assert after == before  # every session and step, the pending proposal too
        step = client.post("/api/session/correct", json={"location": pending["location"]}, headers=h).json()
        assert step["accepted"] and step["step_index"] == 3
        assert client.get("/api/session", headers={"Authorization": "Bearer x.y"}).status_code == 401
    finally:
        server.kill()


def test_a_second_server_on_the_same_database_is_refused(serve_args):
    server = Server(*serve_args)
    try:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        second = run_recipe("serve.py", f"port={free_port()}", *serve_args, cwd=ROOT, env=env, timeout=120)
        assert second.returncode == 2 and "error: db:" in second.stderr and str(server.process.pid) in second.stderr
        assert "choose another db" in second.stderr and "out_dir" not in second.stderr  # the field it was given
    finally:
        server.kill()


def test_sigterm_stops_cleanly_and_the_password_is_nowhere_but_in_memory(serve_args, tmp_path):
    """The password comes from BLRHAC_PASSWORD: not in the lock file, the command line or the database; SIGTERM
    leaves no lock and no WAL behind, with every answered step in the database; password= is refused."""
    secret = "s3cret:with@signs"
    server = Server(*serve_args, env={"BLRHAC_PASSWORD": secret})
    db = tmp_path / "sessions.sqlite"
    try:
        client = httpx.Client(base_url=server.url)
        token = client.post("/api/sessions", json={}).json()["token"]
        client.post("/api/session/episodes", json={}, headers={"Authorization": f"Bearer {token}"})
        assert client.get("/api/researcher/sessions", auth=("researcher", secret)).status_code == 200
        lock = tmp_path / ".sessions.sqlite.lock"
        on_disk = [lock.read_bytes(), Path(f"/proc/{server.process.pid}/cmdline").read_bytes(),
                   *(path.read_bytes() for path in tmp_path.glob("sessions.sqlite*"))]
        assert not any(secret.encode() in blob for blob in on_disk)
    finally:
        code, output = server.terminate()
    assert code == 0, output
    assert not lock.exists() and not Path(f"{db}-wal").exists(), sorted(p.name for p in tmp_path.iterdir())
    assert sqlite3.connect(db).execute("SELECT COUNT(*) FROM episodes").fetchone() == (1,)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    refused = run_recipe("serve.py", f"port={free_port()}", *serve_args, f"password={secret}", cwd=ROOT, env=env, timeout=120)
    assert refused.returncode == 2 and "error: password: not on the command line" in refused.stderr
