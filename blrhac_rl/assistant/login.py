"""The researcher's login: a password form that gives the browser a session cookie, and a logout.

Why not HTTP Basic alone: a browser keeps Basic credentials until it quits and sends them with every request,
so in lab mode the next participant at the researcher's computer got the researcher page with no prompt. The
page's form sends the password once (``POST /api/researcher/login``) and gets a session cookie (HttpOnly,
SameSite=Strict, Secure when the request came over HTTPS, directly or through a trusted proxy); "Log out" and
"Next participant on this computer" end it on the server. Scripts may still send ``Authorization: Basic``
with each request (curl ``-u``); a 401 never challenges with ``Basic``, so no browser asks for it and caches it.

Wrong passwords: at most ``login_rate`` tries a minute per *bucket*, each try counted before the slow hash (so
requests in flight together cannot all pass) and refunded when the password was right (scripts are not
limited). The bucket is the client's address, except for a browser holding a *device cookie*: one that logged
in here before (OWASP's device cookies). It has a bucket of its own, so a participant or anyone else on the
researcher's address who guesses passwords locks out that address's untrusted browsers, never the
researcher's. Device cookies are kept (their sha256) in the database, so they outlive a restart; sessions are
kept in memory (a restarted server asks for the password again).
"""

from __future__ import annotations

import hashlib
import secrets
import time

from fastapi import Request, Response
from starlette.concurrency import run_in_threadpool

from .errors import ApiError
from .limits import RateLimit, client_address

SESSION_COOKIE = "blrhac_researcher"
DEVICE_COOKIE = "blrhac_device"
#: a researcher session ends this long after it began (the browser's cookie ends when it quits)
SESSION_S = 12 * 3600
#: a device cookie's life
DEVICE_S = 180 * 86400


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class ResearcherLogin:
    """The researcher's password (a salted hash, :class:`~.config.ResearcherPassword`), the limit on wrong
    tries, the live sessions and the known devices (``store``'s ``researcher_devices``)."""

    def __init__(self, password, per_minute: int, store, clock=time.monotonic):
        self.password, self.store, self.clock = password, store, clock
        self.per_minute = per_minute
        self.tries = RateLimit(per_minute, clock)
        self.sessions: dict[str, float] = {}  #: sha256 of a session token -> when it ends (clock)
        self.devices: set[str] = store.researcher_devices()  #: sha256 of the device tokens

    def device(self, request: Request) -> str | None:
        """The sha256 of the request's device cookie when it is one of ours."""
        token = request.cookies.get(DEVICE_COOKIE)
        digest = _digest(token) if token else None
        return digest if digest in self.devices else None

    def bucket(self, request: Request) -> str:
        device = self.device(request)
        return f"device {device}" if device else f"address {client_address(request)}"

    async def check(self, request: Request, password: str) -> bool:
        """Whether ``password`` is the researcher's: a try of the request's bucket, counted before the hash
        (429 once the bucket's minute is used) and refunded when right."""
        key = self.bucket(request)
        if not self.tries.take(key):
            raise ApiError(429, "authorization", f"too many wrong passwords; at most {self.per_minute} a minute",
                           {"Retry-After": self.tries.retry_after(key)})
        # scrypt takes tens of ms: off the event loop, which serves every participant
        right = await run_in_threadpool(self.password.matches, password)
        if right:
            self.tries.refund(key)
        return right

    def logged_in(self, request: Request) -> bool:
        token = request.cookies.get(SESSION_COOKIE)
        if not token:
            return False
        now = self.clock()
        for digest in [d for d, end in self.sessions.items() if end <= now]:
            del self.sessions[digest]
        return _digest(token) in self.sessions

    def open(self, request: Request, response: Response) -> None:
        """A new session for this browser (and a device cookie when it has none of ours)."""
        secure = request.url.scheme == "https"
        token = secrets.token_urlsafe(32)
        self.sessions[_digest(token)] = self.clock() + SESSION_S
        response.set_cookie(SESSION_COOKIE, token, path="/", httponly=True, samesite="strict", secure=secure)
        if self.device(request) is None:
            device = secrets.token_urlsafe(32)
            self.store.add_researcher_device(_digest(device))
            self.devices.add(_digest(device))
            response.set_cookie(DEVICE_COOKIE, device, max_age=DEVICE_S, path="/api/researcher", httponly=True,
                                samesite="strict", secure=secure)

    def close(self, request: Request, response: Response) -> None:
        """This browser's session ends (its device cookie stays: it only buys a bucket of its own)."""
        token = request.cookies.get(SESSION_COOKIE)
        if token:
            self.sessions.pop(_digest(token), None)
        response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict",
                               secure=request.url.scheme == "https")
