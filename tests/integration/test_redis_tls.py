"""The queue over TLS (``rediss://``) and as an ACL user, against a ``redis-server`` this test starts.

The certificates are made here with the ``openssl`` CLI (a throw-away CA, a server certificate for
127.0.0.1 and a client certificate); the server listens only on a TLS port and asks every client
for a certificate signed by that CA (mutual TLS), and has an ACL user limited to the test's keys.
The ``cryptography`` package is not installed in this environment, so the CLI is the one tool.
"""

from __future__ import annotations

import asyncio
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
from pydantic import ValidationError

from favor.errors import FavorError
from favor.queue import QueueConfig, StageWorker
from favor.queue.connection import RedisSettings, async_client, check, explain, sync_client
from tests.integration.job_store import JobStore

pytestmark = pytest.mark.integration

PREFIX = "tlsq"
USER, PASSWORD = "queue", "s3cret-pass"
REQUEST = {"scene": {"schema": "favor.scene/v1", "objects": []}, "instruction": "put it down", "options": {"seed": 3}}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _certificates(d: Path) -> None:
    """ca.crt/key, server.crt/key (for 127.0.0.1 and localhost), client.crt/key, all EC P-256."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", "-new", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
             "-subj", "/CN=favor-test-ca", cwd=d)  # fmt: skip
    exts = {
        "server": "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\n",
        "client": "extendedKeyUsage=clientAuth\n",
    }
    for name, ext in exts.items():
        (d / f"{name}.ext").write_text(ext)
        _openssl("req", "-new", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN=favor-{name}",
                 cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.crt", "-days", "2", "-extfile", f"{name}.ext", cwd=d)  # fmt: skip


@pytest.fixture(scope="module")
def tls_redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A TLS-only redis-server on a free port: (its rediss:// URL, the certificate folder)."""
    if shutil.which("redis-server") is None or shutil.which("openssl") is None:
        pytest.skip("needs redis-server and openssl")
    d = tmp_path_factory.mktemp("tls")
    _certificates(d)
    port = _free_port()
    acl = f"user {USER} on >{PASSWORD} resetkeys ~{PREFIX}:* resetchannels -@all +@read +@write +@stream "
    acl += "+@scripting +@connection +@keyspace +time -@dangerous"  # TIME: the scripts stamp with the server clock
    (d / "users.acl").write_text(acl + "\nuser default on nopass ~* &* +@all\n")
    proc = subprocess.Popen(
        ["redis-server", "--port", "0", "--tls-port", str(port), "--bind", "127.0.0.1",
         "--tls-cert-file", str(d / "server.crt"), "--tls-key-file", str(d / "server.key"),
         "--tls-ca-cert-file", str(d / "ca.crt"), "--tls-auth-clients", "yes",
         "--aclfile", str(d / "users.acl"), "--save", "", "--appendonly", "no", "--dir", str(d)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    url = f"rediss://127.0.0.1:{port}/0"
    good = _settings(d)
    deadline = time.monotonic() + 15
    try:
        while True:
            try:
                sync_client(url, good, socket_timeout=2).ping()
                break
            except redis.ConnectionError:
                if proc.poll() is not None:
                    out = proc.stdout.read().decode() if proc.stdout else ""
                    if "TLS" in out and ("not supported" in out or "Bad directive" in out):
                        pytest.skip(f"this redis-server has no TLS: {out[-300:]}")
                    raise AssertionError(f"redis-server exited: {out[-2000:]}") from None
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield url, d
    finally:
        proc.terminate()
        proc.wait(10)


def _settings(d: Path, **kw: Any) -> RedisSettings:
    base: dict[str, Any] = {"ca_file": d / "ca.crt", "cert_file": d / "client.crt", "key_file": d / "client.key"}
    base.update(kw)
    return RedisSettings(**{k: v for k, v in base.items() if v is not None})


def _cfg() -> QueueConfig:
    return QueueConfig(prefix=PREFIX, lease_s=2.0, block_ms=100, reclaim_interval_s=0.2, job_ttl_s=600)


def _round_trip(url: str, conn: RedisSettings) -> None:
    """A job created, run by a worker and awaited by the gateway's store, all over ``conn``."""
    from gateway.store import AsyncJobStore

    cfg = _cfg()
    client = sync_client(url, conn, socket_timeout=5)
    store = JobStore(client, cfg)
    job = store.create(REQUEST, ["grounding"]).job_id

    def stage(job_id: str, request: Any, previous: dict[str, Any]) -> dict[str, Any]:
        return {"seed": request["options"]["seed"], "over": "tls"}

    worker = StageWorker("grounding", stage, client, "tls-1", cfg)
    assert worker.run(max_entries=1, idle_exit_s=10) == 1

    async def wait() -> Any:
        aclient = async_client(url, conn, socket_timeout=10)
        astore = AsyncJobStore(aclient, cfg)
        try:
            return await astore.wait_result(job, 5, 1)
        finally:
            await astore.close()

    st, blob, _ = asyncio.run(wait())
    assert st is not None and st.status == "succeeded" and blob == b'{"seed":3,"over":"tls"}'
    assert store.output(job, "grounding") == {"seed": 3, "over": "tls"}
    client.close()


def test_a_job_round_trip_over_mutual_tls(tls_redis: tuple[str, Path]) -> None:
    url, d = tls_redis
    _round_trip(url, _settings(d))


def test_an_untrusted_server_certificate_fails_with_the_setting_to_fix(tls_redis: tuple[str, Path]) -> None:
    url, d = tls_redis
    # no CA bundle: the system's store does not know the test CA
    client = sync_client(url, _settings(d, ca_file=None), socket_timeout=2, socket_connect_timeout=2)
    with pytest.raises(FavorError) as err:
        check(client)
    assert err.value.type == "redis-tls-untrusted" and "FAVOR_REDIS_CA_FILE" in err.value.detail
    assert "certificate verify failed" in err.value.detail
    # a trusted server that wants a client certificate, asked without one
    client = sync_client(url, _settings(d, cert_file=None, key_file=None), socket_timeout=2, socket_connect_timeout=2)
    with pytest.raises((FavorError, redis.ConnectionError)) as failed:
        check(client)
    if isinstance(failed.value, FavorError):
        assert failed.value.type == "redis-tls-failed"
    # plain text to a TLS port: a connection error, never a reply
    with pytest.raises(redis.ConnectionError):
        check(redis.Redis.from_url(url.replace("rediss://", "redis://"), socket_timeout=2, socket_connect_timeout=2))


def test_an_acl_user_runs_the_queue_on_its_keys_only(tls_redis: tuple[str, Path]) -> None:
    url, d = tls_redis
    user = _settings(d, username=USER, password=PASSWORD)
    _round_trip(url, user)
    # the user may touch only the queue's prefix
    client = sync_client(url, user, socket_timeout=2)
    with pytest.raises(redis.ResponseError) as denied:
        client.get("other:key")
    problem = explain(denied.value)
    assert problem is not None and problem.type == "redis-permission-denied"
    # a command a script needs that the user lacks (the scripts stamp times with TIME)
    lacking = redis.ResponseError("The user executing the script can't run this command or subcommand script: ab")
    assert getattr(explain(lacking), "type", None) == "redis-permission-denied"
    # a wrong password
    wrong = sync_client(url, _settings(d, username=USER, password="nope"), socket_timeout=2)
    with pytest.raises(FavorError) as err:
        check(wrong)
    assert err.value.type == "redis-auth-failed" and "FAVOR_REDIS_PASSWORD" in err.value.detail


def test_redis_settings_refuse_tls_files_on_a_plain_url_and_half_pairs(tmp_path: Path) -> None:
    ca = tmp_path / "ca.crt"
    ca.write_text("x")
    with pytest.raises(FavorError) as err:
        sync_client("redis://127.0.0.1:6379/0", RedisSettings(ca_file=ca))
    assert err.value.type == "invalid-redis-settings" and "rediss://" in err.value.detail
    with pytest.raises(ValidationError, match="go together"):
        RedisSettings(cert_file=ca)
    with pytest.raises(ValidationError, match="PASSWORD"):
        RedisSettings(username="u")
    with pytest.raises(ValidationError):
        RedisSettings(ca_file=tmp_path / "missing.crt")
    with pytest.raises(FavorError, match="redis://, rediss:// or unix://"):
        sync_client("http://127.0.0.1:6379", RedisSettings())
