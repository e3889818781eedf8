"""A worker's optional capabilities: probed once, a broken probe reported as missing, and the
required ones that are missing named (services.capabilities)."""

from __future__ import annotations

import pytest

from services import capabilities
from services.capabilities import Capability, missing_required, probe

pytestmark = pytest.mark.unit


def test_a_probe_that_raises_reports_its_capability_missing_with_the_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken() -> tuple[bool, str]:
        raise OSError("libEGL.so.1: cannot open shared object file")

    monkeypatch.setitem(capabilities.PROBES, "renderer", broken)
    monkeypatch.setitem(capabilities.PROBES, "embeddings", lambda: (True, "MiniLM"))
    found = probe(["renderer", "embeddings"])
    assert found["renderer"] == Capability("renderer", False, "OSError: libEGL.so.1: cannot open shared object file")
    assert found["embeddings"].available and found["embeddings"].as_dict() == {"available": True, "detail": "MiniLM"}


def test_missing_required_names_the_missing_and_the_unprobed() -> None:
    found = {"renderer": Capability("renderer", True, "egl"), "detector": Capability("detector", False, "no model")}
    assert missing_required(found, []) == []
    assert [c.name for c in missing_required(found, ["renderer", "detector"])] == ["detector"]
    (unprobed,) = missing_required(found, ["body_model"])
    assert not unprobed.available and "not a capability this stage uses" in unprobed.detail


def test_every_stage_probes_known_capabilities_and_settings_refuse_unknown_ones() -> None:
    from pydantic import ValidationError

    from services.runtime import WorkerSettings

    assert all(set(c) <= set(capabilities.CAPABILITIES) for c in capabilities.STAGE_CAPABILITIES.values())
    assert set(capabilities.PROBES) == set(capabilities.CAPABILITIES)
    assert WorkerSettings(require="renderer, body_model").require == ["renderer", "body_model"]
    with pytest.raises(ValidationError, match="unknown capabilities gpu"):
        WorkerSettings(require="gpu")
