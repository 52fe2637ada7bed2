"""uvicorn's h11 HTTP protocol, sending each response in one write.

uvicorn writes a response's status line and headers, then its body, each straight to the socket: two sends, and
on this kind of machine (a VM whose vCPUs wake each other) each send that wakes the waiting client costs about
as much as a served step's agent work. :class:`OneWriteH11Protocol` holds the writes of a response and sends
them together when the response completes (or at the event loop's next turn, whichever is first); the bytes
and their order are uvicorn's own.
"""

from __future__ import annotations

import asyncio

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
    """``uvicorn.run(app, http=OneWriteH11Protocol)``: see the module doc."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(_HeldWrites(transport, self.loop))

    def on_response_complete(self) -> None:
        self.transport.flush()
        super().on_response_complete()
