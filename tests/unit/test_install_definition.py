"""deploy/install.toml, the one install definition: every image's packages are the local install's.

The Dockerfile installs ``scripts/install.py pip $SERVICE``; ``make setup`` installs its ``dev``
target.  These tests check, without a Docker engine, that what an image would install (by name
and pin) is installed here at the same version, that the dev target covers every image, and that
the files that name services (compose, the Dockerfile, ``python -m services``) agree with it.
"""

from __future__ import annotations

import importlib.metadata
import re
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))
import install  # noqa: E402

pytestmark = pytest.mark.unit

SPEC = install.load(ROOT)
SERVICES = [t for t in SPEC["targets"] if t != "dev"]


def _pin(req: str) -> str:
    m = re.search(r"==\s*([^\s;]+)", req)
    assert m, f"{req} is not pinned exactly"
    return m.group(1)


@pytest.mark.parametrize("target", [*SERVICES, "dev"])
def test_every_package_a_target_installs_is_installed_here_at_its_pin(target: str) -> None:
    reqs = install.requirements(SPEC, target, ROOT)
    wrong = {}
    for name, req in reqs.items():
        try:
            have = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            have = "missing"
        # a local build label (torch's +cpu in images) is the same release
        if have.split("+")[0] != _pin(req):
            wrong[name] = (req, have)
    assert not wrong, f"the {target} image would install these, this environment has other versions: {wrong}"


def test_the_dev_install_covers_every_image() -> None:
    dev = install.requirements(SPEC, "dev", ROOT)
    dev_apt = set(SPEC["targets"]["dev"]["apt"])
    for name in SERVICES:
        reqs = install.requirements(SPEC, name, ROOT)
        assert {k: dev[k] for k in reqs if k in dev} == reqs, name
        assert set(SPEC["targets"][name]["apt"]) <= dev_apt, name


def test_the_images_carry_what_the_stages_use() -> None:
    grounding = SPEC["targets"]["grounding"]
    # rendered views over EGL, the MiniLM embedder, pyrender: the grounding's `auto` modes
    assert {"pyrender", "minilm"} <= set(grounding["no_deps"]) and "render" in grounding["extras"]
    assert {"libegl1", "libegl-mesa0", "libgl1-mesa-dri"} <= set(grounding["apt"])
    assert "ingest" in SPEC["targets"]["ingest"]["extras"]
    for name in SERVICES:
        extras = SPEC["targets"][name]["extras"]
        assert ("gateway" if name == "gateway" else "worker") in extras, name


def test_pip_commands_install_torch_first_and_the_no_deps_packages_last(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PIP_TORCH_INDEX_URL", "https://download.pytorch.org/whl/cpu")
    cmds = install.pip_commands(SPEC, "grounding", editable=False, project=Path("/src"))
    flat = [" ".join(c[3:]) for c in cmds]
    assert flat[1] == f"install -q torch=={SPEC['torch']['version']} --index-url https://download.pytorch.org/whl/cpu"
    assert flat[2] == "install -q /src[worker,torch,grounding,render]"
    assert flat[3].startswith("install -q --no-deps pyrender==")
    dev = [" ".join(c[3:]) for c in install.pip_commands(SPEC, "dev", editable=True)]
    assert any(c.startswith("install -q -e ") for c in dev)
    with pytest.raises(SystemExit, match="no target"):
        install.target(SPEC, "nope")


def test_compose_the_dockerfile_make_and_python_m_services_follow_the_definition() -> None:
    from services.__main__ import SERVICES as MODULES
    from services.__main__ import health_url

    assert set(MODULES) == set(SERVICES)
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    for name in SERVICES:
        t = SPEC["targets"][name]
        assert MODULES[name] == t["module"], name
        assert compose[name]["command"] == ["python", "-m", t["module"]], name
        assert compose[name]["build"]["args"]["SERVICE"] == name, name
        # compose's default port is the definition's, and the image's healthcheck asks that port
        env = compose[name]["environment"]
        var = "FAVOR_GATEWAY_PORT" if name == "gateway" else f"FAVOR_{name.upper()}_HEALTH_PORT"
        assert f":-{t['port']}}}" in env[var], name
        assert health_url(name, {var: str(t["port"])}) == f"http://127.0.0.1:{t['port']}{t['health']}"
    assert "scripts/install.py pip dev --editable" in (ROOT / "Makefile").read_text()
    assert 'install.py" apt dev' in (ROOT / "scripts" / "setup_system.sh").read_text()


def _closure(reqs: dict[str, str]) -> set[str]:
    """Every distribution ``reqs`` pull in here, following the installed packages' own
    requirements (those without an extra marker) from their metadata."""
    from packaging.requirements import Requirement

    seen: set[str] = set()
    todo = list(reqs)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = importlib.metadata.requires(name) or []
        except importlib.metadata.PackageNotFoundError:
            continue
        for text in requires:
            req = Requirement(text)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                todo.append(install._name(req.name))
    return seen


def test_the_gateway_image_installs_no_torch_and_every_worker_image_does() -> None:
    gateway = install.requirements(SPEC, "gateway", ROOT)
    assert "torch" not in gateway and "roma" not in gateway
    assert not any("torch==" in " ".join(c) for c in install.pip_commands(SPEC, "gateway", editable=False))
    # nor through a dependency of a dependency (the project itself: its core, resolved here)
    pulled = _closure({k: v for k, v in gateway.items() if k != "favorite-service"})
    assert "torch" not in pulled, sorted(pulled)
    for name in SERVICES:
        if name != "gateway":
            assert "torch" in install.requirements(SPEC, name, ROOT), name
