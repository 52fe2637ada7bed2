"""Per-client limits: the key is the address the connection came from, which uvicorn replaces by the
``X-Forwarded-For`` client only when the connection comes from one of ``serve.py``'s ``trusted_proxies`` (none
by default: a client cannot pick its own address with a header)."""

from __future__ import annotations

import math
import time
from collections import deque

from fastapi import Request


def client_address(request: Request) -> str:
    """The client's address, the key of the rate limits."""
    return request.client.host if request.client else "unknown"


class RateLimit:
    """At most ``per_minute`` events per key in any 60 s; memory bounded by the keys seen in the last minute.

    An event is counted when it is *taken*, before the work it guards (a slow password hash), so requests in
    flight at once cannot all pass a check made before any of them was counted; :meth:`refund` gives back one
    that turned out not to count (a right password)."""

    def __init__(self, per_minute: int, clock=time.monotonic):
        self.per_minute, self.clock = per_minute, clock
        self.events: dict[str, deque] = {}

    def full(self, key: str) -> bool:
        """Whether ``key`` has used its minute (expired events forgotten first)."""
        now = self.clock()
        for name in list(self.events):
            times = self.events[name]
            while times and now - times[0] >= 60:
                times.popleft()
            if not times:
                del self.events[name]
        return len(self.events.get(key, ())) >= self.per_minute

    def add(self, key: str) -> None:
        self.events.setdefault(key, deque()).append(self.clock())

    def take(self, key: str) -> bool:
        """Count one event of ``key`` unless its minute is used; whether it was counted."""
        if self.full(key):
            return False
        self.add(key)
        return True

    def refund(self, key: str) -> None:
        """Forget ``key``'s latest event."""
        times = self.events.get(key)
        if times:
            times.pop()

    def retry_after(self, key: str) -> str:
        times = self.events.get(key)
        return str(max(1, math.ceil(60 - (self.clock() - times[0])))) if times else "1"
