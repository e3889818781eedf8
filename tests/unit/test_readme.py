"""The README's quick-start commands run as written (from the repository root)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]


def quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    commands = []
    for block in blocks:
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                commands.append(line)
    return commands


def test_readme_has_quick_start_and_setup_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "make demo" in text and "make test" in text
    assert quick_start_commands(), "the Quick start section has no commands"


@pytest.mark.timeout(400)
@pytest.mark.parametrize("command", quick_start_commands())
def test_quick_start_command_runs(command):
    """Commands run in README order (render-motion reads the motion rearrange wrote)."""
    argv = shlex.split(command)
    assert argv[0] == ".venv/bin/favor", "quick-start commands use the installed favor command"
    argv[0] = str(Path(sys.executable).with_name("favor"))
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
