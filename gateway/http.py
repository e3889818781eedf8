"""uvicorn's httptools protocol with one send per response instead of two.

uvicorn writes a response's status line and headers when the app sends ``http.response.start``
and the body when it sends ``http.response.body``: two ``send`` calls on the socket, and on
loopback two wake-ups of a waiting client, for every response.  On the dev machine (two shared
vCPUs) a loopback send that wakes its reader costs tens of µs of CPU in the sender (the whole
receive path runs in its context), which makes the second send one of the larger costs of a
small response.  :class:`CoalescingHttpToolsProtocol` hands uvicorn a transport whose writes
made during one step of the event loop go out together, at the end of that step: a response
whose body follows its headers in the same step (every non-streaming one) is one send.  A
streamed response (SSE) still goes out chunk by chunk, each as soon as the step that wrote it
ends.
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

_JOIN_LIMIT = 64 * 1024
"""Writes larger than this are not joined (bytes)."""


class _CoalescingTransport:
    """A transport whose writes are joined until the event loop's current step ends."""

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop) -> None:
        self._transport = transport
        self._loop = loop
        self._pending: list[bytes] = []

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if not data:
            return
        if len(data) > _JOIN_LIMIT:
            # a large body goes out as it is, after what is pending: joining would copy it into a
            # fresh buffer (for a 0.8 MB motion ~2 ms more of gateway CPU per request, the new
            # pages faulted in), and one send more is nothing beside sending it
            self.flush()
            self._transport.write(data)
            return
        if not self._pending:
            self._loop.call_soon(self.flush)
        self._pending.append(bytes(data))

    def writelines(self, lines: Any) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        if not self._pending:
            return
        data = b"".join(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending = []
        if not self._transport.is_closing():
            self._transport.write(data)

    def get_write_buffer_size(self) -> int:
        return self._transport.get_write_buffer_size() + sum(map(len, self._pending))

    def write_eof(self) -> None:
        self.flush()
        self._transport.write_eof()

    def close(self) -> None:
        self.flush()  # what was written before close() is still sent, as by the plain transport
        self._transport.close()

    def abort(self) -> None:
        self._pending = []
        self._transport.abort()

    def __getattr__(self, name: str) -> Any:
        # everything else (is_closing, pause_reading, get_extra_info, ...) is the transport's own
        return getattr(self._transport, name)


class CoalescingHttpToolsProtocol(HttpToolsProtocol):
    """:class:`HttpToolsProtocol` over a :class:`_CoalescingTransport` (``uvicorn.run(http=...)``)."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(_CoalescingTransport(transport, self.loop))  # type: ignore[arg-type]
