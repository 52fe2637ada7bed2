"""Serving a study online (issue 43), against real ``serve.py`` processes (uvicorn on 127.0.0.1): limits no client
can dodge (parallel wrong passwords, forwarded headers), a trusted proxy's headers believed and only its, and
bodies or headers that never arrive timed out, a client that leaves mid-body logged in one line."""

import asyncio
import base64
import socket
import time

import httpx
import pytest
from server_process import Server
from test_study import study_file

PASSWORD = "correct horse"
LOGIN_RATE, SESSION_RATE = 5, 5


@pytest.fixture(scope="module")
def served(tmp_path_factory, kitchen_checkpoint):
    """One study server of no trusted proxy (a module's tests share it), and one behind a trusted proxy (127.0.0.1,
    the tests' own address) with short timeouts (on a loaded machine a burst of 100 clients may take seconds between
    opening a connection and sending on it: the bursts go to the other)."""
    root = tmp_path_factory.mktemp("online")
    path = study_file(root, kitchen_checkpoint, practice_episodes=0, episodes=1)
    common = (f"study={path}", f"login_rate={LOGIN_RATE}", f"session_rate={SESSION_RATE}")
    env = {"BLRHAC_PASSWORD": PASSWORD, "FORWARDED_ALLOW_IPS": "*"}  # uvicorn's own setting: serve.py overrides it
    plain = Server(*common, f"db={root / 'plain.sqlite'}", env=env)
    try:
        proxied = Server(*common, f"db={root / 'proxied.sqlite'}", "trusted_proxies=[127.0.0.1]",
                         "allowed_hosts=[study.example.org]", "body_timeout_s=1", "header_timeout_s=1", env=env)
    except BaseException:
        plain.kill()
        raise
    yield plain, proxied
    plain.kill()
    proxied.kill()


def basic(password):
    return {"Authorization": "Basic " + base64.b64encode(f"researcher:{password}".encode()).decode()}


async def burst(url: str, n: int, make) -> list[int]:
    """``n`` requests at once (``make(client, k)`` sends the k-th), each on a connection of its own."""
    async with httpx.AsyncClient(base_url=url, limits=httpx.Limits(max_connections=n), timeout=60) as client:
        return [r.status_code for r in await asyncio.gather(*(make(client, k) for k in range(n)))]


def test_no_client_dodges_the_password_or_participant_limits(served):
    """Hole 2: 100 wrong passwords at once, each with another X-Forwarded-For, get at most login_rate tries (401)
    and then 429, the right password too; 40 new participants with forged headers get at most session_rate."""
    plain, _ = served
    statuses = asyncio.run(burst(plain.url, 100, lambda c, k: c.get(
        "/api/researcher/participants", headers={**basic(f"guess number {k}"), "X-Forwarded-For": f"203.0.113.{k}"})))
    assert statuses.count(401) <= LOGIN_RATE and statuses.count(429) >= 100 - LOGIN_RATE, sorted(set(statuses))
    right = httpx.get(plain.url + "/api/researcher/participants", headers={**basic(PASSWORD), "X-Forwarded-For": "198.51.100.7"})
    assert right.status_code == 429  # the lockout holds whatever the header says
    statuses = asyncio.run(burst(plain.url, 40, lambda c, k: c.post(
        "/api/participants", json={"participant": f"forged{k}"}, headers={"X-Forwarded-For": f"203.0.113.{k}"})))
    assert statuses.count(201) <= SESSION_RATE and statuses.count(429) >= 40 - SESSION_RATE, sorted(set(statuses))
    assert "no trusted proxy: X-Forwarded-For and X-Forwarded-Proto are ignored" in plain.process.output()


def test_behind_a_trusted_proxy_its_headers_are_believed_and_cookies_are_secure(served):
    """Item 3: with trusted_proxies=[127.0.0.1], X-Forwarded-For names the client (each address its own limit),
    X-Forwarded-Proto https makes the researcher's cookies Secure, and the public host name is served."""
    _, proxied = served
    host = {"Host": "study.example.org", "X-Forwarded-Proto": "https"}
    for k in range(3):  # three clients, one wrong try each: none is limited by the others
        r = httpx.get(proxied.url + "/api/researcher/participants", headers={**basic("wrong"), **host, "X-Forwarded-For": f"203.0.113.{k}"})
        assert r.status_code == 401
    login = httpx.post(proxied.url + "/api/researcher/login", json={"password": PASSWORD},
                       headers={**host, "Origin": "https://study.example.org", "X-Forwarded-For": "203.0.113.9"})
    assert login.status_code == 204, login.text
    cookies = login.headers.get_list("set-cookie")
    assert len(cookies) == 2 and all("Secure" in c and "HttpOnly" in c and "SameSite=strict" in c for c in cookies), cookies
    statuses = [httpx.post(proxied.url + "/api/participants", json={}, headers={**host, "X-Forwarded-For": f"198.51.100.{k}"}).status_code
                for k in range(SESSION_RATE + 2)]
    assert statuses == [201] * (SESSION_RATE + 2)  # each a client of its own
    assert "behind the trusted proxies 127.0.0.1" in proxied.process.output()


def raw(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    return sock


def test_bodies_and_headers_that_never_arrive_are_timed_out_and_a_client_that_leaves_is_one_line(served):
    """Hole 10: a body that stops half way gets 408 after body_timeout_s and its connection closed; headers that
    never end, or a connection that sends nothing, are closed after header_timeout_s; a client that disconnects
    mid-body is one line of the log, never an internal error with a traceback."""
    _, plain = served  # the server of short timeouts
    head = (f"POST /api/participants HTTP/1.1\r\nHost: 127.0.0.1:{plain.port}\r\nContent-Type: application/json\r\n"
            "Content-Length: 100\r\n\r\n").encode()
    sock = raw(plain.port)
    sock.sendall(head + b'{"partic')
    began = time.monotonic()
    answer = b""
    while chunk := sock.recv(65536):
        answer += chunk
    assert answer.startswith(b"HTTP/1.1 408") and b'"field":"body"' in answer, answer[:300]
    assert time.monotonic() - began < 5  # and the server closed the connection (recv returned b"")
    sock.close()
    for sent in (b"", f"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1:{plain.port}\r\nX-Slow: ".encode()):
        sock = raw(plain.port)
        sock.sendall(sent)
        began = time.monotonic()
        assert sock.recv(65536) == b"" and time.monotonic() - began < 5  # closed, with nothing to say
        sock.close()
    before = plain.process.output()
    sock = raw(plain.port)
    sock.sendall(head + b'{"partic')
    time.sleep(0.2)
    sock.close()  # gone mid-body
    time.sleep(0.5)
    log = plain.process.output()[len(before):]
    assert "went away mid-body" in log and log.count("\n") == 1, log
    assert "Traceback" not in log and "internal error" not in log
    assert httpx.get(plain.url + "/api/config").status_code == 200
