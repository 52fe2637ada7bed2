"""A real server process (recipes/serve.py under uvicorn on 127.0.0.1): write, kill it, start it again, read on."""

import os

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
    finally:
        server.kill()
