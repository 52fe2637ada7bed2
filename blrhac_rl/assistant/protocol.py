"""uvicorn's h11 HTTP protocol, sending each response in one write, and closing connections whose request
headers do not arrive in time.

uvicorn writes a response's status line and headers, then its body, each straight to the socket: two sends, and
on this kind of machine (a VM whose vCPUs wake each other) each send that wakes the waiting client costs about
as much as a served step's agent work. :class:`OneWriteH11Protocol` holds the writes of a response and sends
them together when the response completes (or at the event loop's next turn, whichever is first); the bytes
and their order are uvicorn's own.

uvicorn times out a keep-alive connection between requests (``timeout_keep_alive``) but not one that was opened
and sends nothing, or sends its headers a byte at a time: each such connection would be held open for good.
:func:`h11_protocol` gives the protocol a header timeout: a request's line and headers must all arrive within
``header_timeout_s`` of the connection opening, or of their first byte on a kept-alive one. (A body that does
not arrive is the app's to time out: :func:`~.app.read_json`.)
"""

from __future__ import annotations

import asyncio

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol


class _HeldWrites:
    """A transport whose writes are joined until :meth:`flush`; everything else is the real transport's."""

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop):
        self._transport, self._loop = transport, loop
        self._held: list[bytes] = []

    def write(self, data: bytes) -> None:
        if not data:
            return
        if not self._held:
            self._loop.call_soon(self.flush)
        self._held.append(bytes(data))

    def flush(self) -> None:
        if self._held:
            data = b"".join(self._held)
            self._held.clear()
            if not self._transport.is_closing():
                self._transport.write(data)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    def __getattr__(self, name):
        return getattr(self._transport, name)


class OneWriteH11Protocol(H11Protocol):
    """``uvicorn.run(app, http=h11_protocol(...))``: see the module doc."""

    header_timeout_s: float | None = None  #: set by :func:`h11_protocol`

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(_HeldWrites(transport, self.loop))
        self._header_timer: asyncio.TimerHandle | None = None
        self._arm_header_timer()

    def data_received(self, data: bytes) -> None:
        if self._header_timer is None and self.conn.their_state is h11.IDLE:
            self._arm_header_timer()  # the first byte of the next request on a kept-alive connection
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:  # its headers are all in: the app has the request
            self._cancel_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def on_response_complete(self) -> None:
        self.transport.flush()
        super().on_response_complete()

    def _arm_header_timer(self) -> None:
        if self.header_timeout_s is not None:
            self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_timeout)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_timeout(self) -> None:
        self._header_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self.logger.info("closing a connection from %s: no whole request within %g s", self.client, self.header_timeout_s)
            self.transport.close()


def h11_protocol(header_timeout_s: float | None) -> type[OneWriteH11Protocol]:
    """:class:`OneWriteH11Protocol` with a header timeout (None: none)."""
    return type("OneWriteH11Protocol", (OneWriteH11Protocol,), {"header_timeout_s": header_timeout_s})
