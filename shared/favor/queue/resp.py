"""A lean RESP2 client for the queue's hot path: the per-job scripts and stream reads.

redis-py costs ~120 µs (sync) to ~200 µs (asyncio) of Python per command on the dev machine, several
times the command itself; a job makes ~15 of them.  These clients send a command packed by
hiredis, parse the reply with hiredis and do nothing else: ~35-40 µs.  They speak only what the hot
path needs (any command, scripts by SHA with a ``SCRIPT LOAD`` on ``NOSCRIPT``), and raise
redis-py's exceptions (``ConnectionError``, ``TimeoutError``, ``ResponseError``, ``NoScriptError``),
so callers handle outages exactly as they do with redis-py.  Everything else (groups, pending
lists, claims, metrics, health) stays on redis-py; both are built from the same redis-py client, so
they talk to the same server with the same credentials and timeouts.

- :class:`LeanConnection`: blocking, one socket, for one thread (a worker's loop).
- :class:`AsyncLeanConnection`: asyncio, one socket shared by concurrent requests (replies come
  back in order, so each command is a future in a FIFO); a command not answered within the timeout
  closes the connection and fails every command waiting on it.  A blocking command (``XREAD
  BLOCK``) would hold up the others: :class:`AsyncLeanPool` lends one connection per blocking call.
"""

from __future__ import annotations

import asyncio
import collections
import hashlib
import socket
from collections.abc import Callable
from typing import Any

import hiredis
import redis
import redis.asyncio
from redis.exceptions import ConnectionError, NoScriptError, ResponseError, TimeoutError

_READ = 65536
_SocketTimeout = socket.timeout  # the builtin TimeoutError (the name is redis-py's here)


class Script:
    """A Lua script called by SHA1 (loaded on the first ``NOSCRIPT``)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.sha = hashlib.sha1(source.encode()).hexdigest()

    def command(self, keys: list[Any], args: list[Any]) -> tuple[Any, ...]:
        return ("EVALSHA", self.sha, len(keys), *keys, *args)


def pack(command: tuple[Any, ...]) -> bytes:
    """``command`` as sent on the wire (RESP), for :meth:`LeanConnection.pipeline`."""
    packed: bytes = hiredis.pack_command(command)
    return packed


def _endpoint(client: redis.Redis | Any) -> dict[str, Any]:
    """Where and how a redis-py client connects (host/port or unix path, db, credentials, timeout).

    Raises:
        ValueError: the client speaks TLS (a ``rediss://`` URL): these connections are plain TCP.
    """
    pool = client.connection_pool
    connection_class = getattr(pool, "connection_class", None)
    tls = (redis.SSLConnection, redis.asyncio.SSLConnection)
    if isinstance(connection_class, type) and issubclass(connection_class, tls):
        raise ValueError("the queue's lean connections speak plain TCP or a unix socket, not TLS (rediss://)")
    kw = pool.connection_kwargs
    return {
        "host": kw.get("host", "127.0.0.1"),
        "port": int(kw.get("port", 6379)),
        "path": kw.get("path"),
        "db": int(kw.get("db", 0) or 0),
        "username": kw.get("username"),
        "password": kw.get("password"),
        "timeout": kw.get("socket_timeout") or 5.0,
    }


def _setup_commands(ep: dict[str, Any]) -> list[tuple[Any, ...]]:
    cmds: list[tuple[Any, ...]] = []
    if ep["password"] is not None:
        cmds.append(("AUTH", ep["username"], ep["password"]) if ep["username"] else ("AUTH", ep["password"]))
    if ep["db"]:
        cmds.append(("SELECT", ep["db"]))
    return cmds


def _reader() -> Any:
    return hiredis.Reader(replyError=ResponseError)


def _as_error(reply: ResponseError) -> ResponseError:
    return NoScriptError(str(reply)) if str(reply).startswith("NOSCRIPT") else reply


def _raise_error(reply: ResponseError) -> None:
    raise _as_error(reply)


class LeanConnection:
    """One blocking connection; reconnects on the next call after a failure.  Not thread-safe.
    ``timeout`` (default: the redis-py client's socket timeout) bounds connecting and each reply;
    it must outlast the longest blocking command sent."""

    def __init__(self, client: redis.Redis | Any, timeout: float | None = None) -> None:
        self._ep = _endpoint(client)
        if timeout is not None:
            self._ep["timeout"] = timeout
        self._sock: socket.socket | None = None
        self._reader = _reader()
        self.outstanding = 0
        """Replies of commands sent by ``pipeline(..., leave=n)`` not read yet (:meth:`finish`)."""

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._reader = _reader()
        self.outstanding = 0

    def _connect(self) -> socket.socket:
        ep = self._ep
        try:
            if ep["path"]:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                sock.settimeout(ep["timeout"])
                sock.connect(ep["path"])
            else:
                sock = socket.create_connection((ep["host"], ep["port"]), timeout=ep["timeout"])
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        except OSError as e:
            raise ConnectionError(f"cannot connect to Redis: {e}") from e
        self._sock = sock
        for cmd in _setup_commands(ep):
            self.call(*cmd)
        return sock

    def call(self, *args: Any) -> Any:
        """Send one command and return its reply (bytes, int, list or None)."""
        reply = self.pipeline(args)[0]
        if isinstance(reply, ResponseError):
            raise reply
        return reply

    def script(self, script: Script, keys: list[Any], args: list[Any]) -> Any:
        try:
            return self.call(*script.command(keys, args))
        except NoScriptError:
            self.call("SCRIPT", "LOAD", script.source)
            return self.call(*script.command(keys, args))

    def pipeline(self, *commands: tuple[Any, ...] | bytes, leave: int = 0) -> list[Any]:
        """Send ``commands`` at once and read every reply, in order.  An error reply comes back as
        its exception object (``ResponseError``, ``NoScriptError``) in its place; a lost
        connection or a timeout raises.  Commands queued behind a blocking one run on the server
        as soon as it returns, without another round trip.  A command given as ``bytes`` is one
        packed already (:func:`pack`: a command sent again and again is packed once).

        ``leave``: the replies of the last ``leave`` commands are not read here but by
        :meth:`finish` (a blocking read sent ahead, behind a command whose reply is wanted now);
        until then the connection takes no other command."""
        if self.outstanding:
            raise RuntimeError(f"{self.outstanding} replies of commands sent ahead are unread: finish() first")
        sock = self._sock or self._connect()
        try:
            sock.sendall(b"".join(cmd if isinstance(cmd, bytes) else hiredis.pack_command(cmd) for cmd in commands))
        except OSError as e:
            self.close()
            raise ConnectionError(f"Redis connection lost: {e}") from e
        replies = self._read(sock, len(commands) - leave)
        self.outstanding = leave
        return replies

    def finish(self) -> list[Any]:
        """The replies that ``pipeline(..., leave=n)`` left unread, in order (waiting for them)."""
        n = self.outstanding
        if not n or self._sock is None:
            return []
        self.outstanding = 0
        return self._read(self._sock, n)

    def _read(self, sock: socket.socket, n: int) -> list[Any]:
        replies: list[Any] = []
        try:
            while len(replies) < n:
                reply = self._reader.gets()
                while reply is False:
                    data = sock.recv(_READ)
                    if not data:
                        raise ConnectionError("Redis closed the connection")
                    self._reader.feed(data)
                    reply = self._reader.gets()
                replies.append(reply)
        except _SocketTimeout as e:
            self.close()
            raise TimeoutError(f"no reply from Redis within {self._ep['timeout']} s") from e
        except OSError as e:
            self.close()
            raise ConnectionError(f"Redis connection lost: {e}") from e
        except ConnectionError:
            self.close()
            raise
        return [_as_error(r) if isinstance(r, ResponseError) else r for r in replies]


class _Protocol(asyncio.Protocol):
    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.transport: asyncio.Transport | None = None
        self.reader = _reader()
        self.waiting: collections.deque[tuple[asyncio.Future[Any], asyncio.TimerHandle]] = collections.deque()
        self.lost: Exception | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def data_received(self, data: bytes) -> None:
        self.reader.feed(data)
        while self.waiting:
            reply = self.reader.gets()
            if reply is False:
                return
            fut, timer = self.waiting.popleft()
            timer.cancel()
            if not fut.done():
                fut.set_result(reply)

    def connection_lost(self, exc: Exception | None) -> None:
        self.fail(ConnectionError(f"Redis connection lost{f': {exc}' if exc else ''}"))

    def fail(self, err: Exception) -> None:
        self.lost = self.lost or err
        while self.waiting:
            fut, timer = self.waiting.popleft()
            timer.cancel()
            if not fut.done():
                fut.set_exception(err)
        if self.transport is not None:
            self.transport.close()

    def send(self, args: tuple[Any, ...], timeout: float) -> asyncio.Future[Any]:
        return self.send_all((args,), timeout)[0]

    def send_all(self, commands: tuple[tuple[Any, ...], ...], timeout: float) -> list[asyncio.Future[Any]]:
        """One future per command; the commands go out in one write (one send, one wake-up of
        Redis, however many they are)."""
        loop = asyncio.get_running_loop()
        futures = []
        for _ in commands:
            fut = loop.create_future()
            self.waiting.append((fut, loop.call_later(timeout, self._timed_out, timeout)))
            futures.append(fut)
        if self.transport is None or self.lost is not None:
            self.fail(self.lost or ConnectionError("Redis connection not open"))
        elif len(commands) == 1:
            self.transport.write(hiredis.pack_command(commands[0]))
        else:
            self.transport.write(b"".join(hiredis.pack_command(cmd) for cmd in commands))
        return futures

    def _timed_out(self, timeout: float) -> None:
        # a late reply would be taken for the next command's: the connection is dropped
        self.fail(TimeoutError(f"no reply from Redis within {timeout:g} s"))


class AsyncLeanConnection:
    """One asyncio connection, shared by concurrent callers; reconnects on the next call after a
    failure.  ``timeout`` (default: the redis-py client's socket timeout) bounds each reply."""

    def __init__(self, client: redis.Redis | Any, timeout: float | None = None) -> None:
        self._ep = _endpoint(client)
        self._timeout = timeout or self._ep["timeout"]
        self._proto: _Protocol | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._connecting: asyncio.Future[_Protocol] | None = None

    async def _connection(self) -> _Protocol:
        proto = self._proto
        if proto is not None and proto.lost is None and self._loop is asyncio.get_running_loop():
            return proto
        if self._connecting is not None:
            return await asyncio.shield(self._connecting)
        loop = asyncio.get_running_loop()
        self._connecting = loop.create_future()
        try:
            proto = await self._open()
        except BaseException as e:
            self._connecting.set_exception(e if isinstance(e, Exception) else ConnectionError(str(e)))
            self._connecting.exception()  # retrieved: no "never retrieved" warning when nobody waits
            raise
        else:
            self._connecting.set_result(proto)
        finally:
            self._connecting = None
        self._proto, self._loop = proto, loop
        return proto

    async def _open(self) -> _Protocol:
        ep, loop = self._ep, asyncio.get_running_loop()
        try:
            if ep["path"]:
                conn = loop.create_unix_connection(lambda: _Protocol(self._timeout), ep["path"])
            else:
                conn = loop.create_connection(lambda: _Protocol(self._timeout), ep["host"], ep["port"])
            transport, proto = await asyncio.wait_for(conn, self._timeout)
        except OSError as e:  # asyncio's TimeoutError is the builtin one, an OSError
            raise ConnectionError(f"cannot connect to Redis: {e or 'timed out'}") from e
        sock = transport.get_extra_info("socket")
        if sock is not None and sock.family != socket.AF_UNIX:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        for cmd in _setup_commands(ep):
            reply = await proto.send(cmd, self._timeout)
            if isinstance(reply, ResponseError):
                transport.close()
                _raise_error(reply)
        return proto

    async def call(self, *args: Any, timeout: float | None = None) -> Any:
        """Send one command and await its reply; ``timeout`` for a command that blocks longer."""
        proto = await self._connection()
        reply = await proto.send(args, timeout or self._timeout)
        if isinstance(reply, ResponseError):
            _raise_error(reply)
        return reply

    async def script(self, script: Script, keys: list[Any], args: list[Any]) -> Any:
        try:
            return await self.call(*script.command(keys, args))
        except NoScriptError:
            await self.call("SCRIPT", "LOAD", script.source)
            return await self.call(*script.command(keys, args))

    async def pipeline(
        self, *commands: tuple[Any, ...], timeout: float | None = None, enough: Callable[[Any], bool] | None = None
    ) -> list[Any]:
        """Send ``commands`` at once and await every reply, in order.  An error reply comes back
        as its exception object (``ResponseError``, ``NoScriptError``) in its place, for the caller
        to judge; a lost connection or a timeout raises.  Commands queued behind a blocking one run
        as soon as it returns, on the server, without another round trip.

        ``enough`` is shown the first reply as soon as it comes: when it returns true the other
        replies are not awaited (their places hold ``None``) and the connection is closed, which
        also ends a blocking command queued behind the first (a first command that says the wait
        behind it is pointless costs no wait)."""
        proto = await self._connection()
        futures = proto.send_all(commands, timeout or self._timeout)
        if enough is not None and len(futures) > 1:
            try:
                head = await futures[0]
            except BaseException:
                self._drop(futures[1:])
                raise
            if enough(_as_error(head) if isinstance(head, ResponseError) else head):
                self._drop(futures[1:])
                return [_as_error(head) if isinstance(head, ResponseError) else head] + [None] * (len(futures) - 1)
        replies = await asyncio.gather(*futures, return_exceptions=True)
        for reply in replies:
            if isinstance(reply, BaseException) and not isinstance(reply, ResponseError):
                raise reply
        return [_as_error(r) if isinstance(r, ResponseError) else r for r in replies]

    def _drop(self, futures: list[asyncio.Future[Any]]) -> None:
        """Give up on ``futures`` (their replies would be taken for later commands'): the
        connection is closed; the next call opens a new one."""
        for fut in futures:
            if not fut.done():
                fut.cancel()
            elif not fut.cancelled():
                fut.exception()  # retrieved: no "never retrieved" warning
        self.close()

    @property
    def closed(self) -> bool:
        return self._proto is None or self._proto.lost is not None

    def close(self) -> None:
        if self._proto is not None and self._proto.transport is not None:
            self._proto.transport.close()
        self._proto = None


class AsyncLeanPool:
    """Connections lent one per blocking call (``XREAD BLOCK``), kept for reuse (at most ``keep``)."""

    def __init__(self, client: redis.Redis | Any, keep: int = 64) -> None:
        self._client = client
        self._idle: list[AsyncLeanConnection] = []
        self._keep = keep

    async def call(self, *args: Any, timeout: float) -> Any:
        return await self._lend(args, timeout=timeout)

    async def pipeline(
        self, *commands: tuple[Any, ...], timeout: float, enough: Callable[[Any], bool] | None = None
    ) -> list[Any]:
        """:meth:`AsyncLeanConnection.pipeline` on a lent connection."""
        replies: list[Any] = await self._lend(*commands, timeout=timeout, many=True, enough=enough)
        return replies

    async def _lend(
        self,
        *commands: tuple[Any, ...],
        timeout: float,
        many: bool = False,
        enough: Callable[[Any], bool] | None = None,
    ) -> Any:
        conn = self._idle.pop() if self._idle else AsyncLeanConnection(self._client)
        try:
            if many:
                reply = await conn.pipeline(*commands, timeout=timeout, enough=enough)
            else:
                reply = await conn.call(*commands[0], timeout=timeout)
        except BaseException:
            conn.close()  # cancelled or failed mid-command: its reply could still come
            raise
        if len(self._idle) < self._keep and not conn.closed:
            self._idle.append(conn)
        else:
            conn.close()
        return reply

    def close(self) -> None:
        for conn in self._idle:
            conn.close()
        self._idle.clear()


def stream_entries(reply: Any) -> list[tuple[bytes, dict[bytes, bytes]]]:
    """The entries of an ``XREAD``/``XREADGROUP`` reply over one stream, as (id, fields); a
    deleted entry (``XREADGROUP 0`` on a trimmed one) has empty fields."""
    if not reply:
        return []
    out = []
    for entry_id, flat in reply[0][1]:
        fields = dict(zip(flat[::2], flat[1::2], strict=True)) if flat else {}
        out.append((entry_id, fields))
    return out
