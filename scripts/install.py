"""Install a target of deploy/install.toml: ``make setup`` (target ``dev``) and the Dockerfile (one service).

    python scripts/install.py pip TARGET [--editable] [--dry-run]   the pip installs, with this interpreter
    python scripts/install.py apt TARGET                            its Debian packages, one line
    python scripts/install.py requirements TARGET                   every pinned package it installs

One definition for both, so an image cannot drift from the local install: the same extras, the
same packages installed without their metadata's dependencies, torch first for a target with the
``torch`` extra (from ``PIP_TORCH_INDEX_URL`` when set: the CPU wheels in images; the gateway
has none).  Standard library only: it runs
before anything is installed.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DEFINITION = ROOT / "deploy" / "install.toml"
PIP_VERSION = "25.3"


def load(root: Path = ROOT) -> dict[str, Any]:
    with (root / "deploy" / "install.toml").open("rb") as f:
        spec: dict[str, Any] = tomllib.load(f)
    return spec


def target(spec: dict[str, Any], name: str) -> dict[str, Any]:
    targets: dict[str, Any] = spec["targets"]
    if name not in targets:
        raise SystemExit(f"install.py: no target {name!r} in deploy/install.toml; targets: {', '.join(targets)}")
    t: dict[str, Any] = targets[name]
    return t


def _name(req: str) -> str:
    """The normalised project name of a requirement (``PyOpenGL==3.1.10`` -> ``pyopengl``)."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req)
    if m is None:
        raise ValueError(f"not a requirement: {req!r}")
    return re.sub(r"[-_.]+", "-", m.group(1)).lower()


def requirements(spec: dict[str, Any], name: str, root: Path = ROOT) -> dict[str, str]:
    """name -> pinned requirement of every package the target asks for by name: the core
    dependencies, its extras', torch (with the ``torch`` extra) and its no-deps packages (not
    their own dependencies, which pip resolves; every one of ours is pinned exactly)."""
    with (root / "pyproject.toml").open("rb") as f:
        project = tomllib.load(f)["project"]
    t = target(spec, name)
    reqs = list(project["dependencies"])
    for extra in t["extras"]:
        if extra not in project["optional-dependencies"]:
            raise SystemExit(f"install.py: target {name} names extra {extra!r}, which pyproject.toml lacks")
        reqs += project["optional-dependencies"][extra]
    if has_torch(t):
        reqs.append(f"torch=={spec['torch']['version']}")
    reqs += [spec["no_deps"][k] for k in t["no_deps"]]
    out: dict[str, str] = {}
    for r in reqs:
        r = r.split(";")[0].strip()
        held = out.setdefault(_name(r), r)
        if held.replace(" ", "") != r.replace(" ", ""):
            raise SystemExit(f"install.py: {name} pins {_name(r)} twice, differently: {held} and {r}")
    return out


def has_torch(t: dict[str, Any]) -> bool:
    """Whether a target installs torch (its ``torch`` extra)."""
    return "torch" in t["extras"]


def pip_commands(spec: dict[str, Any], name: str, editable: bool, project: Path = ROOT) -> list[list[str]]:
    t = target(spec, name)
    pip = [sys.executable, "-m", "pip", "install", "-q"]
    cmds = [[*pip, f"pip=={PIP_VERSION}"]]
    if has_torch(t):
        torch = [*pip, f"torch=={spec['torch']['version']}"]
        if os.environ.get("PIP_TORCH_INDEX_URL"):
            torch += ["--index-url", os.environ["PIP_TORCH_INDEX_URL"]]
        cmds.append(torch)
    extras = ",".join(t["extras"])
    cmds.append([*pip, *(["-e"] if editable else []), f"{project}[{extras}]"])
    if t["no_deps"]:
        cmds.append([*pip, "--no-deps", *(spec["no_deps"][k] for k in t["no_deps"])])
    return cmds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["pip", "apt", "requirements"])
    p.add_argument("target")
    p.add_argument("--editable", action="store_true", help="pip: install the project editable (make setup)")
    p.add_argument("--dry-run", action="store_true", help="pip: print the commands only")
    p.add_argument("--project", type=Path, default=ROOT, help="pip: the source tree to install")
    a = p.parse_args(argv)
    spec = load()
    t = target(spec, a.target)
    if a.what == "apt":
        print(" ".join(t["apt"]))
    elif a.what == "requirements":
        print("\n".join(sorted(requirements(spec, a.target).values())))
    else:
        for cmd in pip_commands(spec, a.target, a.editable, a.project):
            print("+", " ".join(cmd[2:]), flush=True)
            if not a.dry_run:
                subprocess.run(cmd, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
