"""The rules that file tests by what they need (tests/conftest.py, tests/unit/conftest.py)."""

from __future__ import annotations

import socket

import pytest
import redis

from tests.unit.conftest import NetworkInUnitTest


def test_a_unit_test_gets_the_unit_marker_from_its_folder(request: pytest.FixtureRequest) -> None:
    # this module sets no pytestmark: the marker comes from tests/conftest.py
    assert request.node.get_closest_marker("unit") is not None
    assert request.node.get_closest_marker("integration") is None


def test_a_unit_test_cannot_open_a_network_connection() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s, pytest.raises(NetworkInUnitTest) as e:
            s.connect(listener.getsockname())
    assert "tests/integration" in str(e.value)


def test_a_unit_test_cannot_reach_redis() -> None:
    client = redis.Redis(host="127.0.0.1", port=6379, socket_connect_timeout=1)
    with pytest.raises(Exception, match="tests/integration"):
        client.ping()
    client.close()


def test_local_sockets_still_work() -> None:
    a, b = socket.socketpair()
    with a, b:
        a.sendall(b"ok")
        assert b.recv(2) == b"ok"
