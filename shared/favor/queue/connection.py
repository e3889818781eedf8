"""How every service reaches Redis: redis-py clients from a URL plus TLS and ACL settings.

The queue speaks to Redis only through redis-py (with hiredis parsing replies), so whatever
redis-py supports reaches every service the same way: ``redis://`` and ``rediss://`` (TLS) URLs,
unix sockets, ACL users.  TLS material and credentials come from :class:`RedisSettings`
(``FAVOR_REDIS_*``), shared by the gateway and the workers, so a managed Redis that needs a CA
bundle, a client certificate or an ACL user is configured once.

:class:`Lua` runs the queue's scripts by SHA1 on any client or pipeline and loads them on
``NOSCRIPT`` (a restarted or flushed Redis); redis-py's own ``Script`` checks ``SCRIPT EXISTS``
before every pipeline, one round trip more per job step.

:func:`check` turns the failures an operator has to act on (an untrusted certificate, a refused
login, a plain client on a TLS port) into a :class:`~favor.errors.FavorError` that says what to
set; an outage (nothing listening yet) is left to the callers' reconnect loops.
"""

from __future__ import annotations

import hashlib
import ssl
from typing import Any

import redis
import redis.asyncio
from pydantic import Field, FilePath, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from redis.exceptions import NoPermissionError, NoScriptError

from favor.errors import FavorError


class RedisSettings(BaseSettings):
    """TLS and ACL settings of the Redis connection (env prefix ``FAVOR_REDIS_``); the URL itself
    is each service's ``redis_url`` (falling back to ``FAVOR_REDIS_URL``)."""

    # an empty variable is an unset one (compose passes ${FAVOR_REDIS_CA_FILE:-} through)
    model_config = SettingsConfigDict(env_prefix="FAVOR_REDIS_", extra="ignore", env_ignore_empty=True)

    ca_file: FilePath | None = Field(
        None,
        description="PEM bundle of the CA(s) that signed the server's certificate (rediss://); "
        "default: the system's store",
    )
    cert_file: FilePath | None = Field(None, description="client certificate (PEM) for mutual TLS; needs key_file")
    key_file: FilePath | None = Field(None, description="the client certificate's private key (PEM)")
    check_hostname: bool = Field(True, description="the server certificate must name the URL's host")
    username: str | None = Field(
        None, min_length=1, max_length=256, description="ACL user (overrides one in the URL); default: 'default'"
    )
    password: SecretStr | None = Field(None, description="the ACL user's password (overrides one in the URL)")

    @model_validator(mode="after")
    def _pairs(self) -> RedisSettings:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("FAVOR_REDIS_CERT_FILE and FAVOR_REDIS_KEY_FILE go together (a certificate and its key)")
        if self.username is not None and self.password is None:
            raise ValueError("FAVOR_REDIS_USERNAME needs FAVOR_REDIS_PASSWORD")
        return self

    @property
    def tls_files(self) -> bool:
        return any(p is not None for p in (self.ca_file, self.cert_file, self.key_file))


def client_options(url: str, conn: RedisSettings | None = None) -> dict[str, Any]:
    """Keyword arguments for redis-py's ``from_url`` that add ``conn``'s TLS and ACL settings.

    Raises:
        FavorError: ``invalid-redis-settings``: TLS files set for a URL that is not ``rediss://``
        (they would be silently unused: the connection would be plain text).
    """
    conn = conn or RedisSettings()
    scheme = url.split("://", 1)[0].lower()
    if scheme not in ("redis", "rediss", "unix"):
        raise FavorError(
            "invalid-redis-settings", f"the Redis URL must be redis://, rediss:// or unix://, not {scheme}://", 500
        )
    kw: dict[str, Any] = {}
    if scheme == "rediss":
        kw["ssl_cert_reqs"] = "required"
        kw["ssl_check_hostname"] = conn.check_hostname
        if conn.ca_file is not None:
            kw["ssl_ca_certs"] = str(conn.ca_file)
        if conn.cert_file is not None and conn.key_file is not None:
            kw["ssl_certfile"], kw["ssl_keyfile"] = str(conn.cert_file), str(conn.key_file)
    elif conn.tls_files:
        raise FavorError(
            "invalid-redis-settings",
            f"FAVOR_REDIS_CA_FILE/CERT_FILE/KEY_FILE are set but the Redis URL is {scheme}://, "
            "which is not encrypted: use a rediss:// URL",
            500,
        )
    if conn.password is not None:
        kw["password"] = conn.password.get_secret_value()
        if conn.username is not None:
            kw["username"] = conn.username
    return kw


def sync_client(url: str, conn: RedisSettings | None = None, **kw: Any) -> redis.Redis:
    """A redis-py client for ``url`` with ``conn``'s TLS and ACL settings (``kw``: timeouts ...)."""
    return redis.Redis.from_url(url, **client_options(url, conn), **kw)


def async_client(url: str, conn: RedisSettings | None = None, **kw: Any) -> redis.asyncio.Redis:
    """:func:`sync_client` for asyncio."""
    return redis.asyncio.Redis.from_url(url, **client_options(url, conn), **kw)


def explain(e: BaseException) -> FavorError | None:
    """A clear problem for a connection failure that a setting must fix; ``None`` for the rest
    (Redis down or restarting: worth retrying)."""
    text = str(e)
    cause = e.__cause__ or e.__context__
    if isinstance(cause, ssl.SSLCertVerificationError) or "CERTIFICATE_VERIFY_FAILED" in text:
        return FavorError(
            "redis-tls-untrusted",
            "the Redis server's TLS certificate is not trusted by this service "
            f"({text}); set FAVOR_REDIS_CA_FILE to the CA bundle that signed it "
            "(or FAVOR_REDIS_CHECK_HOSTNAME=false when the certificate names another host)",
            503,
        )
    if isinstance(e, redis.AuthenticationError) or "WRONGPASS" in text or "NOAUTH" in text:
        return FavorError(
            "redis-auth-failed",
            f"Redis refused this service's credentials ({text}); check FAVOR_REDIS_USERNAME / "
            "FAVOR_REDIS_PASSWORD (or the user and password in the URL)",
            503,
        )
    denied = "NOPERM" in text or "can't run this command" in text
    if isinstance(e, NoPermissionError) or (isinstance(e, redis.ResponseError) and denied):
        return FavorError(
            "redis-permission-denied",
            f"the Redis ACL user may not run a command the queue needs ({text}); it needs the key "
            "pattern of the queue prefix (~<prefix>:*), the read, write, stream, scripting and connection "
            "command categories and TIME (see docs/services.md)",
            503,
        )
    if isinstance(cause, ssl.SSLError) or "SSL" in text or "WRONG_VERSION_NUMBER" in text:
        return FavorError("redis-tls-failed", f"the TLS handshake with Redis failed ({text})", 503)
    return None


def check(client: redis.Redis) -> None:
    """PING ``client``; a failure a setting must fix raises its :func:`explain` problem, any
    other Redis error is raised as it is.

    Raises:
        FavorError: redis-tls-untrusted, redis-tls-failed, redis-auth-failed.
        redis.RedisError: Redis unreachable (not a settings problem).
    """
    try:
        client.ping()
    except redis.RedisError as e:
        problem = explain(e)
        if problem is not None:
            raise problem from e
        raise


class Lua:
    """A Lua script called by SHA1 (``EVALSHA``) and loaded on ``NOSCRIPT``."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.sha = hashlib.sha1(source.encode()).hexdigest()

    def __call__(self, client: redis.Redis | Any, keys: list[Any], args: list[Any]) -> Any:
        """Run on a synchronous client."""
        try:
            return client.evalsha(self.sha, len(keys), *keys, *args)
        except NoScriptError:
            client.script_load(self.source)
            return client.evalsha(self.sha, len(keys), *keys, *args)

    async def run_async(self, client: redis.asyncio.Redis | Any, keys: list[Any], args: list[Any]) -> Any:
        """Run on an asyncio client."""
        try:
            return await client.evalsha(self.sha, len(keys), *keys, *args)
        except NoScriptError:
            await client.script_load(self.source)
            return await client.evalsha(self.sha, len(keys), *keys, *args)

    def queue(self, pipe: Any, keys: list[Any], args: list[Any]) -> None:
        """Queue on a pipeline (``transaction=False``); a ``NoScriptError`` in the pipeline's
        replies (``execute(raise_on_error=False)``) is the caller's to handle with :meth:`load`."""
        pipe.evalsha(self.sha, len(keys), *keys, *args)

    def load(self, client: redis.Redis | Any) -> Any:
        return client.script_load(self.source)


def stream_entries(reply: Any) -> list[tuple[bytes, dict[bytes, bytes]]]:
    """The entries of redis-py's ``XREAD``/``XREADGROUP`` reply over one stream, as (id, fields);
    a deleted entry (``XREADGROUP 0`` on a trimmed one) has empty fields."""
    if not reply:
        return []
    return [(entry_id, fields or {}) for entry_id, fields in reply[0][1] if entry_id is not None]
