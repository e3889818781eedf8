"""The gateway's uvicorn protocol: a response's writes made in one loop step go out as one send."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from gateway.http import _CoalescingTransport

pytestmark = pytest.mark.unit


class _Recorder:
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.events: list[str] = []
        self.closing = False

    def write(self, data: bytes) -> None:
        self.sent.append(data)

    def is_closing(self) -> bool:
        return self.closing

    def close(self) -> None:
        self.events.append("close")
        self.closing = True

    def abort(self) -> None:
        self.events.append("abort")
        self.closing = True

    def get_write_buffer_size(self) -> int:
        return 0

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return {"peername": ("127.0.0.1", 5)}.get(name, default)


def test_writes_of_one_loop_step_are_one_send_and_later_ones_follow_in_order() -> None:
    async def go() -> None:
        raw = _Recorder()
        t = _CoalescingTransport(raw, asyncio.get_running_loop())  # type: ignore[arg-type]
        t.write(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n")
        t.write(b"")
        t.write(bytearray(b"ok"))
        assert raw.sent == [] and t.get_write_buffer_size() == 40
        await asyncio.sleep(0)
        assert raw.sent == [b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\nok"]
        # a streamed response: each step's chunk goes out when that step ends
        t.writelines([b"a", b"b"])
        await asyncio.sleep(0)
        t.write(b"c")
        await asyncio.sleep(0)
        assert raw.sent[1:] == [b"ab", b"c"]
        # a large body is not joined (copied): it goes out at once, after what was pending
        big = b"x" * (64 * 1024 + 1)
        t.write(b"head")
        t.write(big)
        assert raw.sent[3:] == [b"head", big] and t.get_write_buffer_size() == 0
        await asyncio.sleep(0)
        assert len(raw.sent) == 5
        # anything else is the transport's own
        assert t.get_extra_info("peername") == ("127.0.0.1", 5) and not t.is_closing()

    asyncio.run(go())


def test_close_sends_what_was_written_first_and_abort_drops_it() -> None:
    async def go() -> None:
        raw = _Recorder()
        t = _CoalescingTransport(raw, asyncio.get_running_loop())  # type: ignore[arg-type]
        t.write(b"last words")
        t.close()
        assert raw.sent == [b"last words"] and raw.events == ["close"]
        await asyncio.sleep(0)
        assert raw.sent == [b"last words"]  # the scheduled flush finds nothing left

        raw = _Recorder()
        t = _CoalescingTransport(raw, asyncio.get_running_loop())  # type: ignore[arg-type]
        t.write(b"never")
        t.abort()
        await asyncio.sleep(0)
        assert raw.sent == [] and raw.events == ["abort"]

    asyncio.run(go())
