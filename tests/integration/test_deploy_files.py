"""docker-compose.yml, the Dockerfiles and deploy/ checked with real tools where present.

- compose: ``docker compose config -q`` or Debian's ``docker-compose config -q``, then structure;
- Kubernetes: ``kubectl kustomize`` builds each overlay; core objects are validated against the
  Kubernetes OpenAPI schemas (kubernetes-validate), KEDA ScaledObjects structurally.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.integration.stack import ROOT

pytestmark = pytest.mark.integration

COMPOSE = ROOT / "docker-compose.yml"
WORKERS = {
    "grounding": "worker,grounding",
    "keyframe": "worker",
    "inbetween": "worker",
    "ingest": "worker,ingest",
    "export": "worker,export",
}
K8S_VERSION = "1.32"


def compose_cli() -> list[str] | None:
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"] if shutil.which("docker-compose") else None


def test_compose_file_is_valid_for_a_real_compose_implementation() -> None:
    cli = compose_cli()
    if cli is None:
        pytest.skip("no compose implementation here (apt-get install docker-compose)")
    proc = subprocess.run([*cli, "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    scaled = subprocess.run([*cli, "-f", str(COMPOSE), "config", "--services"], capture_output=True, text=True)
    assert set(scaled.stdout.split()) == {"redis", "gateway", *WORKERS}


def test_compose_structure() -> None:
    spec = yaml.safe_load(COMPOSE.read_text())
    services = spec["services"]
    assert set(services) == {"redis", "gateway", *WORKERS}
    redis_cmd = " ".join(services["redis"]["command"])
    assert "--appendonly yes" in redis_cmd and "--appendfsync everysec" in redis_cmd
    for name, svc in services.items():
        assert "container_name" not in svc, f"{name}: container_name blocks --scale"
        assert "healthcheck" in svc and svc.get("restart"), name
        if name != "redis":
            assert svc["depends_on"]["redis"]["condition"] == "service_healthy", name
            assert (ROOT / svc["build"]["dockerfile"]).is_file(), name
            assert svc["build"]["args"]["SERVICE"] == name, name
            assert svc["environment"]["FAVOR_REDIS_URL"].endswith("redis://redis:6379/0}")
    for name in WORKERS:
        assert services[name]["command"] == ["python", "-m", f"services.{name}.app"]
        assert services[name]["stop_grace_period"]  # covers a stage on SIGTERM
        # the capabilities a worker must have reach its container (empty: none required)
        var = f"FAVOR_{name.upper()}_REQUIRE"
        assert services[name]["environment"][var] == f"${{{var}:-}}", name
    assert services["gateway"]["ports"][0].startswith("127.0.0.1:")


def test_one_dockerfile_is_slim_non_root_with_healthcheck_and_builds_each_service_from_the_definition() -> None:
    text = (ROOT / "Dockerfile").read_text()
    froms = [line.split()[1] for line in text.splitlines() if line.startswith("FROM ")]
    assert froms and all(f.startswith("python:3.11-slim") for f in froms)
    users = [line.split()[1] for line in text.splitlines() if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert "HEALTHCHECK" in text and "ARG SERVICE" in text
    # the packages come from the install definition make setup uses, for the build's SERVICE
    assert 'scripts/install.py pip "$SERVICE"' in text and 'scripts/install.py apt "$SERVICE"' in text
    assert not list(ROOT.glob("services/*/Dockerfile")) and not (ROOT / "gateway" / "Dockerfile").exists()
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    for name in ["gateway", *WORKERS]:
        build = services[name]["build"]
        assert build["dockerfile"] == "Dockerfile" and build["args"]["SERVICE"] == name, name


def kustomize(overlay: Path) -> list[dict[str, Any]]:
    if not shutil.which("kubectl"):
        pytest.skip("kubectl (with kustomize) is not installed")
    proc = subprocess.run(["kubectl", "kustomize", str(overlay)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return [d for d in yaml.safe_load_all(proc.stdout) if d]


@pytest.mark.parametrize("overlay", ["base", "overlays/production"])
def test_kustomize_builds_and_objects_match_the_kubernetes_schemas(overlay: str) -> None:
    kv = pytest.importorskip("kubernetes_validate")
    docs = kustomize(ROOT / "deploy" / overlay)
    kinds: dict[str, list[dict[str, Any]]] = {}
    for d in docs:
        kinds.setdefault(d["kind"], []).append(d)
        if d["apiVersion"].startswith("keda.sh/"):
            continue
        kv.validate(d, K8S_VERSION, strict=True)
    deployments = {d["metadata"]["name"]: d for d in kinds["Deployment"]}
    assert set(deployments) == {"gateway", *WORKERS}
    pdbs = {d["spec"]["selector"]["matchLabels"]["app.kubernetes.io/name"] for d in kinds["PodDisruptionBudget"]}
    assert pdbs == set(deployments)
    for name, dep in deployments.items():
        pod = dep["spec"]["template"]["spec"]
        c = pod["containers"][0]
        assert c["readinessProbe"] and c["livenessProbe"] and c["resources"]["requests"], name
        assert pod["securityContext"]["runAsNonRoot"] is True
        if name in WORKERS:
            assert pod["terminationGracePeriodSeconds"] >= 300  # covers a stage
    scaled = {d["spec"]["scaleTargetRef"]["name"]: d for d in kinds["ScaledObject"]}
    assert set(scaled) == set(WORKERS)
    for name, so in scaled.items():
        trig = so["spec"]["triggers"][0]
        assert trig["type"] == "redis-streams"
        meta = trig["metadata"]
        assert meta["stream"] == f"favor:stream:{name}" and meta["consumerGroup"] == f"{name}-svc"
        assert (int(meta["lagCount"]) >= 1 and meta.get("addressFromEnv")) or meta.get("address")
        assert 1 <= so["spec"]["minReplicaCount"] <= so["spec"]["maxReplicaCount"]
    if overlay != "base":
        assert {d["metadata"].get("namespace") for d in docs if d["kind"] != "Namespace"} == {"favorite"}
