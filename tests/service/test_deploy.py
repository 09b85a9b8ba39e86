"""deploy/ agrees with the code: every command exists in the CLI, every ABSTAND_* variable is a setting."""

from __future__ import annotations

import json
import re
from pathlib import Path
from urllib.parse import urlparse

import pytest
import yaml

from services import cli
from services.jobs.settings import Settings

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
FILES = sorted([DEPLOY / "Dockerfile", DEPLOY / "compose.yaml", DEPLOY / "abstand.env.example",
                *(DEPLOY / "k8s").glob("*.yaml")])
VARIABLE = re.compile(r"\bABSTAND_[A-Z0-9_]+")
SETTINGS = {f"ABSTAND_{name.upper()}" for name in Settings.model_fields}


def k8s_documents() -> list[dict]:
    return [doc for path in sorted((DEPLOY / "k8s").glob("*.yaml"))
            for doc in yaml.safe_load_all(path.read_text()) if doc]


def by_kind(kind: str) -> list[dict]:
    return [doc for doc in k8s_documents() if doc["kind"] == kind]


def containers(deployment: dict) -> list[dict]:
    return deployment["spec"]["template"]["spec"]["containers"]


def commands() -> list[list[str]]:
    """Every command line deploy/ runs: compose services, the Dockerfile's CMD, the k8s containers."""
    found = []
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    for service in compose["services"].values():
        if isinstance(service.get("command"), list):
            found.append(service["command"])
    for line in (DEPLOY / "Dockerfile").read_text().splitlines():
        if line.startswith("CMD "):
            found.append(json.loads(line[4:]))
    for deployment in by_kind("Deployment"):
        for container in containers(deployment):
            found.append(container.get("command", []) + container.get("args", []))
    return found


def test_the_deploy_files_parse_and_hold_the_kubernetes_set():
    assert {path.name for path in FILES} >= {"Dockerfile", "compose.yaml", "api.yaml", "worker.yaml", "keda.yaml"}
    kinds = sorted(doc["kind"] for doc in k8s_documents())
    assert kinds == ["ConfigMap", "Deployment", "Deployment", "ScaledObject", "Secret", "Secret", "Service", "Service",
                     "StatefulSet"]


def test_every_abstand_command_in_deploy_exists_in_the_cli():
    runs = [argv for argv in commands() if argv and argv[0] == "abstand"]
    assert {argv[1] for argv in runs} == {"api", "worker"}
    for argv in runs:
        try:
            cli._parser().parse_args(argv[1:])
        except SystemExit:
            pytest.fail(f"deploy/ runs {' '.join(argv)!r}, which the abstand CLI refuses")


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.relative_to(DEPLOY).as_posix())
def test_every_abstand_variable_in_deploy_is_a_setting(path):
    unknown = sorted(set(VARIABLE.findall(path.read_text())) - SETTINGS)
    assert not unknown, f"{path.name} uses {unknown}, which services/settings.Settings does not read"


def named(kind: str, name: str) -> dict:
    (found,) = [doc for doc in by_kind(kind) if doc["metadata"]["name"] == name]
    return found


def test_the_kubernetes_configuration_is_valid_settings(monkeypatch):
    (config,), secret = by_kind("ConfigMap"), named("Secret", "abstand-secrets")
    for deployment in by_kind("Deployment"):
        refs = [ref for container in containers(deployment) for ref in container["envFrom"]]
        assert {"configMapRef": {"name": config["metadata"]["name"]}} in refs
        assert {"secretRef": {"name": secret["metadata"]["name"]}} in refs
    for name, value in {**config["data"], **secret["stringData"]}.items():
        monkeypatch.setenv(name, value)
    settings = Settings()  # raises for a bad value or a broken rule (e.g. visibility timeout <= hard limit)
    assert settings.tenants_by_key() and settings.webhook_secret


def test_the_index_url_reaches_the_postgres_statefulset_with_its_own_credentials():
    database = urlparse(named("Secret", "abstand-secrets")["stringData"]["ABSTAND_DATABASE_URL"])
    service, server = named("Service", "postgres"), named("StatefulSet", "postgres")
    credentials = named("Secret", "abstand-postgres")["stringData"]
    (container,) = server["spec"]["template"]["spec"]["containers"]
    assert database.scheme == "postgresql+psycopg" and database.hostname == service["metadata"]["name"]
    assert database.port == service["spec"]["ports"][0]["port"]
    assert service["spec"]["selector"].items() <= server["spec"]["template"]["metadata"]["labels"].items()
    assert any(p["name"] == service["spec"]["ports"][0]["targetPort"] and p["containerPort"] == 5432
               for p in container["ports"])
    assert {"secretRef": {"name": "abstand-postgres"}} in container["envFrom"]
    assert (database.username, database.password, database.path.lstrip("/")) == (
        credentials["POSTGRES_USER"], credentials["POSTGRES_PASSWORD"], credentials["POSTGRES_DB"])
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    assert mounts["data"] == "/var/lib/postgresql/data"  # the claim template's volume holds the data
    assert [t["metadata"]["name"] for t in server["spec"]["volumeClaimTemplates"]] == ["data"]


def test_keda_scales_the_worker_deployment_on_the_queue_the_api_submits_to():
    (scaled,), (config,) = by_kind("ScaledObject"), by_kind("ConfigMap")
    target = next(d for d in by_kind("Deployment") if d["metadata"]["name"] == scaled["spec"]["scaleTargetRef"]["name"])
    assert containers(target)[0]["command"][:2] == ["abstand", "worker"]
    (trigger,) = scaled["spec"]["triggers"]
    broker = urlparse(config["data"]["ABSTAND_BROKER_URL"])
    assert trigger["type"] == "redis"
    assert trigger["metadata"]["listName"] == config["data"]["ABSTAND_QUEUE"]
    assert trigger["metadata"]["address"] == f"{broker.hostname}:{broker.port}"
    assert trigger["metadata"]["databaseIndex"] == broker.path.strip("/")
    assert int(trigger["metadata"]["listLength"]) >= 1


def test_the_api_service_and_probes_reach_routes_that_exist():
    from api.app import create_app

    paths = set(create_app(Settings(broker_url="memory://", redis_url="memory://")).openapi()["paths"])
    service = named("Service", "abstand-api")
    (api,) = [d for d in by_kind("Deployment") if containers(d)[0]["command"][:2] == ["abstand", "api"]]
    assert service["spec"]["selector"].items() <= api["spec"]["template"]["metadata"]["labels"].items()
    container = containers(api)[0]
    port = next(p["containerPort"] for p in container["ports"] if p["name"] == service["spec"]["ports"][0]["targetPort"])
    assert str(port) == container["command"][container["command"].index("--port") + 1]
    for probe in ("readinessProbe", "livenessProbe"):
        assert container[probe]["httpGet"]["path"] in paths
    assert service["metadata"]["annotations"]["prometheus.io/path"] in paths
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    assert "/readyz" in " ".join(compose["services"]["api"]["healthcheck"]["test"]) and "/readyz" in paths
