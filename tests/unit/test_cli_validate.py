"""`favor validate`: exit 0 when valid, exit 2 with the problem JSON on stdout."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from favor.cli import main

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip() else None


def test_valid_example(capsys):
    code, doc = run(["validate", str(ROOT / "examples" / "kitchen_counter.json")], capsys)
    assert code == 0
    assert doc["valid"] is True and doc["objects"] == 6


@pytest.mark.parametrize(
    ("content", "loc"),
    [
        ("not json at all", "(root)"),
        (
            '{"schema": "favor.scene/v1", "objects": [{"id": "t", "category": "table", "static": true, '
            '"shape": {"type": "box", "size": [1, 1, -1]}, "position": [0, 0, 0]}]}',
            "objects.0.shape.size",
        ),
        (
            '{"schema": "favor.scene/v1", "objects": [{"id": "t", "category": "table", "static": true, '
            '"shape": {"type": "box", "size": [1, 1, 1]}, "position": [0, 0, NaN]}]}',
            "objects.0.position.2",
        ),
    ],
)
def test_invalid_scene_exit_2_with_problem(tmp_path, capsys, content, loc):
    path = tmp_path / "scene.json"
    path.write_text(content)
    code, doc = run(["validate", str(path)], capsys)
    assert code == 2
    assert doc["type"].endswith("/invalid-scene") and doc["status"] == 422
    assert loc in [e["loc"] for e in doc["errors"]]


def test_missing_file(tmp_path, capsys):
    code, doc = run(["validate", str(tmp_path / "nope.json")], capsys)
    assert code == 2 and "cannot read" in doc["detail"]


def test_installed_entry_point(tmp_path):
    """The console script behaves the same as main() (no traceback on bad input)."""
    favor = Path(sys.executable).with_name("favor")
    bad = tmp_path / "bad.json"
    bad.write_text("[")
    proc = subprocess.run([str(favor), "validate", str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert json.loads(proc.stdout)["type"].endswith("/invalid-scene")


def test_torch_threads_default_to_one_and_follow_the_setting(monkeypatch, capsys):
    from favor.cli import torch_threads

    monkeypatch.delenv("FAVOR_TORCH_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    torch_threads()
    assert os.environ["OMP_NUM_THREADS"] == "1"
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's own setting stands
    torch_threads()
    assert os.environ["OMP_NUM_THREADS"] == "3"
    monkeypatch.setenv("FAVOR_TORCH_THREADS", "2")
    torch_threads()
    assert os.environ["OMP_NUM_THREADS"] == "2"
    monkeypatch.setenv("FAVOR_TORCH_THREADS", "two")
    code, doc = run(["validate", str(ROOT / "examples" / "kitchen_counter.json")], capsys)
    assert code == 2 and doc["type"].endswith("invalid-request") and "FAVOR_TORCH_THREADS" in doc["detail"]


def test_a_command_without_torch_installed_says_what_to_install(monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    """An install without the `torch` extra (the gateway's) answers a problem naming the extra, not a traceback;
    a missing module of another name is a bug and still raises."""
    import argparse

    import favor.cli as cli

    class Parser:  # a command whose import of ``name`` fails
        def __init__(self, name: str) -> None:
            self.name = name

        def parse_args(self, argv):  # type: ignore[no-untyped-def]
            def run(args):  # type: ignore[no-untyped-def]
                raise ModuleNotFoundError(f"No module named '{self.name}'", name=self.name)

            return argparse.Namespace(handler=run)

    monkeypatch.setattr(cli, "build_parser", lambda: Parser("torch"))
    assert cli.main(["rearrange"]) == 2
    problem = json.loads(capsys.readouterr().out)
    assert problem["type"].endswith("/stage-unavailable") and "favorite-service[torch]" in problem["detail"]
    monkeypatch.setattr(cli, "build_parser", lambda: Parser("not_a_favor_module"))
    with pytest.raises(ModuleNotFoundError):
        cli.main(["rearrange"])
