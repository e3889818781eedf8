"""Test-wide settings: deterministic, single-threaded torch (the machines have 2 shared cores),
and tests filed by what they need: the folder a test sits in is its kind.

- ``tests/unit``: the library alone, no Redis, no network, no service processes (a test may run
  a short-lived child of its own, such as the ``favor`` command); ``make test-unit``;
  ``tests/unit/conftest.py`` refuses network connections there.
- ``tests/integration``: real Redis and real processes (workers, the gateway, a TLS Redis).
- ``tests/e2e``: the HTTP API driven the way a client does, against a running stack.

Each test gets its folder's marker (``-m unit`` selects exactly ``tests/unit``); a test marked
for another kind than its folder's is a collection error, so it is moved rather than mislabelled.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest

KINDS = ("unit", "integration", "e2e")
_TESTS = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    misfiled = []
    for item in items:
        try:
            kind = item.path.resolve().relative_to(_TESTS).parts[0]
        except ValueError:
            continue
        if kind not in KINDS:
            continue
        others = sorted({m.name for m in item.iter_markers() if m.name in KINDS and m.name != kind})
        if others:
            misfiled.append(f"{item.nodeid}: marked {', '.join(others)} but filed under tests/{kind}")
        item.add_marker(getattr(pytest.mark, kind))
    if misfiled:
        raise pytest.UsageError("tests filed under the wrong kind:\n  " + "\n  ".join(misfiled))


@pytest.fixture(autouse=True, scope="session")
def _torch_threads() -> None:
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)
