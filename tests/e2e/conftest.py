"""End-to-end tests drive the HTTP API of a running stack the way a client does."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration.stack import Stack


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(Path(tmp_path_factory.mktemp("e2e")))
    s.up()
    try:
        yield s
    finally:
        s.down()
