"""Deployment artefacts: Dockerfile, docker-compose.yml, deploy/k8s, deploy/prometheus.

No Docker engine or cluster runs here, so the files are checked offline: the
compose files against the Compose Specification schema (check-jsonschema's
vendored ``vendor.compose-spec``), the Kubernetes manifests against the
Kubernetes OpenAPI schemas bundled with kubernetes-validate (strict: unknown
fields fail), and both by structural checks that a schema cannot express —
health checks, start-up order, ports and URLs that must agree across files.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from fnmatch import fnmatch
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml

REPO = Path(__file__).resolve().parents[3]
COMPOSE = REPO / "docker-compose.yml"
COMPOSE_VARIANTS = sorted((REPO / "deploy" / "compose").glob("*.yml"))
K8S = REPO / "deploy" / "k8s"
K8S_MANIFESTS = sorted(p for p in K8S.glob("*.yaml") if p.name != "kustomization.yaml")
REDIS_CONF = REPO / "deploy" / "redis" / "redis.conf"
PROMETHEUS = REPO / "deploy" / "prometheus" / "prometheus.yml"
DOCKERFILE = REPO / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"

# Kubernetes version the manifests must be valid for; kubernetes-validate
# bundles its schemas offline (1.25-1.37 in 1.37.0).
K8S_VERSION = "1.30.0"

# The services and the port each listens on (the contract of the stack).
STAGE_PORTS = {"gateway": 8080, "grounding": 8081, "perception": 8082, "augmentation": 8083}
GRPC_PORT = 50051
APP_UID = 10001


def _tool(name: str) -> str | None:
    """The validator next to the running interpreter (the venv), else on PATH."""
    beside = Path(sys.executable).parent / name
    if beside.is_file():
        return str(beside)
    return shutil.which(name)


CHECK_JSONSCHEMA = _tool("check-jsonschema")
KUBERNETES_VALIDATE = _tool("kubernetes-validate")
_MISSING = "{} is not installed (it comes with the dev extra: pip install -e '.[dev]')"
needs_check_jsonschema = pytest.mark.skipif(
    CHECK_JSONSCHEMA is None, reason=_MISSING.format("check-jsonschema")
)
needs_kubernetes_validate = pytest.mark.skipif(
    KUBERNETES_VALIDATE is None, reason=_MISSING.format("kubernetes-validate")
)


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, check=False, timeout=120)


# ---------------------------------------------------------------- loaders


def _compose(path: Path = COMPOSE) -> dict[str, Any]:
    data = yaml.safe_load(path.read_text())
    assert isinstance(data, dict), f"{path.name}: not a mapping"
    return data


def _services() -> dict[str, dict[str, Any]]:
    services: dict[str, dict[str, Any]] = _compose()["services"]
    return services


def _k8s_docs() -> list[dict[str, Any]]:
    docs: list[dict[str, Any]] = []
    for path in K8S_MANIFESTS:
        for doc in yaml.safe_load_all(path.read_text()):
            if doc is not None:
                doc["__file__"] = path.name
                docs.append(doc)
    return docs


def _kind(kind: str) -> dict[str, dict[str, Any]]:
    found = {d["metadata"]["name"]: d for d in _k8s_docs() if d["kind"] == kind}
    assert found, f"no {kind} in deploy/k8s"
    return found


def _workloads() -> dict[str, dict[str, Any]]:
    return {
        f"{d['kind']}/{d['metadata']['name']}": d
        for d in _k8s_docs()
        if d["kind"] in ("Deployment", "StatefulSet")
    }


def _containers(workload: dict[str, Any]) -> list[dict[str, Any]]:
    containers: list[dict[str, Any]] = workload["spec"]["template"]["spec"]["containers"]
    return containers


def _env_default(value: str) -> str:
    """``${VAR:-default}`` -> ``default``; a literal stays as it is."""
    match = re.fullmatch(r"\$\{\w+:-(.*)\}", value)
    return match.group(1) if match else value


def _env(service: dict[str, Any]) -> dict[str, Any]:
    env = service.get("environment", {})
    assert isinstance(env, dict), "use the mapping form of `environment`"
    return env


def _command_port(command: list[str]) -> int:
    return int(command[command.index("--port") + 1])


def _redis_conf(text: str) -> dict[str, str]:
    directives = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            key, _, value = line.partition(" ")
            directives[key.lower()] = value.strip()
    return directives


def _quantity(value: str | int) -> float:
    """A Kubernetes CPU or memory quantity in cores or bytes."""
    text = str(value)
    units = {"m": 1e-3, "Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40,
             "k": 1e3, "M": 1e6, "G": 1e9}
    for suffix in sorted(units, key=len, reverse=True):
        if text.endswith(suffix):
            return float(text[: -len(suffix)]) * units[suffix]
    return float(text)


# ---------------------------------------------------------------- validators


@needs_check_jsonschema
@pytest.mark.parametrize("path", [COMPOSE, *COMPOSE_VARIANTS], ids=lambda p: p.name)
def test_compose_file_validates_against_the_compose_spec(path: Path) -> None:
    assert CHECK_JSONSCHEMA is not None
    proc = _run([CHECK_JSONSCHEMA, "--builtin-schema", "vendor.compose-spec", str(path)])
    assert proc.returncode == 0, proc.stdout + proc.stderr


@needs_kubernetes_validate
@pytest.mark.parametrize("path", K8S_MANIFESTS, ids=lambda p: p.name)
def test_k8s_manifest_validates_strictly(path: Path) -> None:
    assert KUBERNETES_VALIDATE is not None
    proc = _run([KUBERNETES_VALIDATE, "--strict", "-k", K8S_VERSION, str(path)])
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    # An unknown kind passes with only a warning; every resource here has a schema.
    assert "Couldn't find schema" not in output, output
    assert "passed" in output, output


@needs_kubernetes_validate
def test_kubernetes_validate_rejects_an_unknown_field(tmp_path: Path) -> None:
    """The strict validation above can fail: a misspelt field is an error."""
    assert KUBERNETES_VALIDATE is not None
    text = (K8S / "perception.yaml").read_text().replace("revisionHistoryLimit", "revisionHistory")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    proc = _run([KUBERNETES_VALIDATE, "--strict", "-k", K8S_VERSION, str(bad)])
    assert proc.returncode != 0
    assert "revisionHistory" in proc.stdout + proc.stderr


# ---------------------------------------------------------------- compose


def test_compose_default_stack_is_the_four_services_and_redis() -> None:
    default = {name for name, svc in _services().items() if not svc.get("profiles")}
    assert default == {*STAGE_PORTS, "redis"}
    # Nothing in the default stack waits on a service behind a profile, so a
    # plain `docker compose up` starts.
    for name in default:
        assert set(_services()[name].get("depends_on", {})) <= default, name


def test_every_compose_service_has_a_healthcheck_or_waits_on_one() -> None:
    services = _services()
    for name, svc in services.items():
        if "test" in svc.get("healthcheck", {}):
            continue
        deps = svc.get("depends_on", {})
        assert deps, f"{name}: neither a healthcheck nor a dependency with one"
        for dep, spec in deps.items():
            assert spec["condition"] == "service_healthy", f"{name} -> {dep}"
            assert "test" in services[dep].get("healthcheck", {}), f"{name} -> {dep}"


def test_every_depends_on_condition_can_be_met() -> None:
    services = _services()
    for path in [COMPOSE, *COMPOSE_VARIANTS]:
        for name, svc in _compose(path)["services"].items():
            for dep, spec in svc.get("depends_on", {}).items():
                assert dep in services, f"{path.name}: {name} depends on unknown {dep}"
                if spec["condition"] == "service_healthy":
                    assert "test" in services[dep].get("healthcheck", {}), f"{name} -> {dep}"


def test_gateway_waits_for_redis_and_every_stage_to_be_healthy() -> None:
    deps = _services()["gateway"]["depends_on"]
    for dep in ("redis", "grounding", "perception", "augmentation"):
        assert deps[dep] == {"condition": "service_healthy"}, dep


@pytest.mark.parametrize("name", list(STAGE_PORTS))
def test_pgg_service_runs_its_uvicorn_app_on_its_port(name: str) -> None:
    svc = _services()[name]
    port = STAGE_PORTS[name]
    assert svc["command"] == [
        "uvicorn", f"services.{name}.app:create_app", "--factory",
        "--host", "0.0.0.0", "--port", str(port),
    ]
    # One image for all four, built from the Dockerfile by `docker compose up`.
    assert svc["image"] == _services()["gateway"]["image"]
    assert svc["build"]["context"] == "."
    env = _env(svc)
    assert env["PGG_PORT"] == str(port)
    assert env["PGG_SERVICE"] == name
    health = " ".join(svc["healthcheck"]["test"])
    assert f"http://127.0.0.1:{port}/healthz" in health
    assert "urllib" in health and "curl" not in health


def test_gateway_publishes_rest_and_grpc() -> None:
    gateway = _services()["gateway"]
    targets = {int(str(p).rsplit(":", 1)[1]) for p in gateway["ports"]}
    assert targets == {STAGE_PORTS["gateway"], GRPC_PORT}
    assert _env(gateway)["PGG_GRPC_PORT"] == str(GRPC_PORT)
    # Only the gateway is reachable from the host.
    for name, svc in _services().items():
        if name not in ("gateway", "prometheus"):
            assert "ports" not in svc, name


def test_gateway_urls_point_at_compose_services_and_their_ports() -> None:
    services = _services()
    env = _env(services["gateway"])
    for stage in ("grounding", "perception", "augmentation"):
        url = urlsplit(env[f"PGG_{stage.upper()}_URL"])
        assert url.scheme == "http"
        assert url.hostname == stage
        assert url.port == _command_port(services[stage]["command"])
    redis = urlsplit(_env_default(env["PGG_REDIS_URL"]))
    assert (redis.scheme, redis.hostname, redis.port) == ("redis", "redis", 6379)
    # Unset (None) = passed through from the host only when set there.
    assert env["PGG_MAP"] is None


def test_redis_has_aof_on_a_named_volume_and_a_ping_healthcheck() -> None:
    compose = _compose()
    redis = compose["services"]["redis"]
    assert str(redis["image"]).startswith("redis:7")
    conf = _redis_conf(REDIS_CONF.read_text())
    assert conf["appendonly"] == "yes"
    assert conf["appendfsync"] in ("everysec", "always")
    assert conf["maxmemory-policy"] == "noeviction"
    assert conf["dir"] == "/data"
    mounts = dict(str(v).split(":")[:2] for v in redis["volumes"])
    conf_path = redis["command"][1]
    assert mounts["./deploy/redis/redis.conf"] == conf_path
    assert redis["command"][0] == "redis-server"
    assert mounts["redis-data"] == "/data"
    assert "redis-data" in compose["volumes"]
    assert "redis-cli ping" in " ".join(redis["healthcheck"]["test"])


def test_optional_services_sit_behind_their_profiles() -> None:
    services = _services()
    assert services["ollama"]["profiles"] == ["llm"]
    assert services["ollama-pull"]["profiles"] == ["llm"]
    assert services["prometheus"]["profiles"] == ["monitoring"]
    mounts = dict(str(v).split(":")[:2] for v in services["prometheus"]["volumes"])
    assert mounts["./deploy/prometheus/prometheus.yml"] == "/etc/prometheus/prometheus.yml"


def test_llm_variant_points_augmentation_at_ollama() -> None:
    variant = _compose(REPO / "deploy" / "compose" / "llm.yml")["services"]["augmentation"]
    url = urlsplit(variant["environment"]["PGG_LLM_URL"])
    assert (url.hostname, url.port, url.path) == ("ollama", 11434, "/v1")
    assert "11434" in _services()["ollama"]["expose"]
    assert variant["depends_on"]["ollama-pull"]["condition"] == "service_completed_successfully"


def test_compose_bind_mounts_exist() -> None:
    for path in [COMPOSE, *COMPOSE_VARIANTS]:
        for svc in _compose(path)["services"].values():
            for volume in svc.get("volumes", []):
                source = str(volume).split(":")[0]
                if source.startswith("./"):
                    assert (REPO / source).is_file(), f"{path.name}: {source}"


# ---------------------------------------------------------------- Dockerfile


def _dockerfile_stages() -> list[list[tuple[str, str]]]:
    """Instructions (KEYWORD, arguments) per build stage; the ARGs before FROM are stage 0."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    stages: list[list[tuple[str, str]]] = [[]]
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        keyword, _, args = line.partition(" ")
        if keyword.upper() == "FROM":
            stages.append([])
        stages[-1].append((keyword.upper(), args.strip()))
    return stages


def _instructions(stage: list[tuple[str, str]], keyword: str) -> list[str]:
    return [args for kw, args in stage if kw == keyword]


def test_dockerfile_is_multi_stage_on_python_3_11_slim() -> None:
    stages = _dockerfile_stages()
    assert len(stages) >= 3, "expected a builder and a runtime stage"
    global_args = dict(a.split("=", 1) for a in _instructions(stages[0], "ARG") if "=" in a)
    runtime_from = _instructions(stages[-1], "FROM")[0].split()[0]
    image = re.sub(r"\$\{(\w+)\}", lambda m: global_args[m.group(1)], runtime_from)
    assert image == "python:3.11-slim"
    copies = _instructions(stages[-1], "COPY")
    assert any(c.startswith("--from=builder") and "/opt/venv" in c for c in copies)


def test_dockerfile_installs_the_project_without_torch() -> None:
    runs = " ".join(_instructions(_dockerfile_stages()[1], "RUN"))
    assert "pip install ." in runs
    assert "torch" not in runs


def test_dockerfile_runs_as_a_non_root_user() -> None:
    users = _instructions(_dockerfile_stages()[-1], "USER")
    assert users, "no USER in the runtime stage"
    user = users[-1].split(":")[0]
    assert user not in ("root", "0")
    assert user == str(APP_UID)


def test_dockerfile_healthcheck_uses_python_urllib() -> None:
    stage = _dockerfile_stages()[-1]
    (health,) = _instructions(stage, "HEALTHCHECK")
    assert "urllib" in health and "/healthz" in health
    assert "curl" not in health and "wget" not in health


def test_dockerfile_exposes_rest_and_grpc_and_defaults_to_the_gateway() -> None:
    stage = _dockerfile_stages()[-1]
    exposed = {int(p) for e in _instructions(stage, "EXPOSE") for p in e.split()}
    assert {STAGE_PORTS["gateway"], GRPC_PORT} <= exposed
    args = dict(a.split("=", 1) for a in _instructions(stage, "ARG") if "=" in a)
    assert args["PGG_SERVICE"] == "gateway"
    env = " ".join(_instructions(stage, "ENV"))
    assert "PGG_SERVICE=${PGG_SERVICE}" in env
    assert f"PGG_PORT={STAGE_PORTS['gateway']}" in env
    (cmd,) = _instructions(stage, "CMD")
    assert "services.${PGG_SERVICE}.app:create_app" in cmd and "--factory" in cmd


def _copy_sources() -> list[str]:
    sources = []
    for stage in _dockerfile_stages():
        for args in _instructions(stage, "COPY"):
            if args.startswith("--from"):
                continue
            *srcs, _dest = args.split()
            sources.extend(s.rstrip("/") for s in srcs)
    return sources


def test_dockerfile_copies_what_pyproject_builds() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    include = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = {pattern.rstrip("*") for pattern in include}
    sources = set(_copy_sources())
    assert packages <= sources, packages - sources
    assert {"pyproject.toml", "README.md"} <= sources
    for source in sources - packages:
        assert (REPO / source).exists(), source


def _dockerignore() -> list[str]:
    lines = DOCKERIGNORE.read_text().splitlines()
    return [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]


def _match(path: str, pattern: str) -> bool:
    if pattern.startswith("**/"):
        parts = path.split("/")
        return any(fnmatch("/".join(parts[i:]), pattern[3:]) for i in range(len(parts)))
    return fnmatch(path, pattern)


def _ignored(path: str, patterns: list[str]) -> bool:
    """Docker's rule, closely enough: the last matching pattern wins, and an
    excluded directory excludes everything below it."""
    parts = Path(path).parts
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    ignored = False
    for raw in patterns:
        pattern = raw.removeprefix("!").strip("/")
        if any(_match(prefix, pattern) for prefix in prefixes):
            ignored = not raw.startswith("!")
    return ignored


def test_dockerignore_keeps_the_sources_and_the_bundled_map() -> None:
    patterns = _dockerignore()
    for name in (".git", ".venv", ".mypy_cache", ".pytest_cache", "tests"):
        assert _ignored(name, patterns), name
    for source in [*_copy_sources(), "pgg/data/vaduz_centre.osm.gz", "pgg/data"]:
        assert not _ignored(source, patterns), source


# ---------------------------------------------------------------- Kubernetes


def test_kustomization_lists_every_manifest() -> None:
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    assert kustomization["kind"] == "Kustomization"
    assert kustomization["namespace"] == "pgg"
    assert sorted(kustomization["resources"]) == sorted(p.name for p in K8S_MANIFESTS)
    assert {"pgg"} == {i["name"] for i in kustomization["images"]}


def test_each_stage_has_a_deployment_and_a_service() -> None:
    deployments = _kind("Deployment")
    services = _kind("Service")
    for stage, port in STAGE_PORTS.items():
        assert stage in deployments, stage
        assert port in {p["port"] for p in services[stage]["spec"]["ports"]}, stage
    assert {p["port"] for p in services["gateway"]["spec"]["ports"]} == {8080, GRPC_PORT}


@pytest.mark.parametrize("stage", list(STAGE_PORTS))
def test_k8s_commands_match_compose(stage: str) -> None:
    (container,) = _containers(_kind("Deployment")[stage])
    assert container["command"] == _services()[stage]["command"]
    assert container["image"].split(":")[0] == "pgg"
    env = {e["name"]: e.get("value") for e in container.get("env", [])}
    assert env["PGG_PORT"] == str(STAGE_PORTS[stage])


def _resolve_port(container: dict[str, Any], port: str | int) -> int:
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    if isinstance(port, int):
        assert port in ports.values(), port
        return port
    assert port in ports, f"{container['name']}: no port named {port}"
    return int(ports[port])


def _probe_target(
    container: dict[str, Any], probe: dict[str, Any]
) -> tuple[str | None, int | None]:
    if "httpGet" in probe:
        get = probe["httpGet"]
        return get["path"], _resolve_port(container, get["port"])
    if "tcpSocket" in probe:
        return None, _resolve_port(container, probe["tcpSocket"]["port"])
    assert "exec" in probe, probe
    return None, None


@pytest.mark.parametrize("workload", list(_workloads()))
def test_workload_has_probes_and_resources(workload: str) -> None:
    for container in _containers(_workloads()[workload]):
        for probe in ("readinessProbe", "livenessProbe"):
            assert probe in container, f"{workload}: {container['name']} has no {probe}"
            _probe_target(container, container[probe])
        resources = container["resources"]
        for key in ("cpu", "memory"):
            request = _quantity(resources["requests"][key])
            limit = _quantity(resources["limits"][key])
            assert 0 < request <= limit, f"{workload}: {key} {request} > {limit}"


@pytest.mark.parametrize("stage", list(STAGE_PORTS))
def test_stage_probes_use_the_health_endpoints(stage: str) -> None:
    (container,) = _containers(_kind("Deployment")[stage])
    port = STAGE_PORTS[stage]
    ready = "/readyz" if stage == "gateway" else "/healthz"
    assert _probe_target(container, container["readinessProbe"]) == (ready, port)
    assert _probe_target(container, container["livenessProbe"]) == ("/healthz", port)


@pytest.mark.parametrize("workload", list(_workloads()))
def test_pods_run_as_non_root_without_privileges(workload: str) -> None:
    pod = _workloads()[workload]["spec"]["template"]["spec"]
    context = pod["securityContext"]
    assert context["runAsNonRoot"] is True
    assert context["runAsUser"] != 0
    if _containers(_workloads()[workload])[0]["image"].startswith("pgg"):
        assert context["runAsUser"] == APP_UID  # the Dockerfile's USER
    for container in _containers(_workloads()[workload]):
        assert container["securityContext"]["allowPrivilegeEscalation"] is False
        assert container["securityContext"]["capabilities"]["drop"] == ["ALL"]


def _selects(selector: dict[str, str]) -> list[dict[str, Any]]:
    return [
        w for w in _workloads().values()
        if selector.items() <= w["spec"]["template"]["metadata"]["labels"].items()
    ]


def test_services_select_one_workload_and_target_its_ports() -> None:
    for name, service in _kind("Service").items():
        selected = _selects(service["spec"]["selector"])
        assert len(selected) == 1, f"Service {name} selects {len(selected)} workloads"
        (container,) = _containers(selected[0])
        for port in service["spec"]["ports"]:
            _resolve_port(container, port["targetPort"])


def test_workload_selectors_match_their_pod_labels() -> None:
    for name, workload in _workloads().items():
        labels = workload["spec"]["template"]["metadata"]["labels"]
        assert workload["spec"]["selector"]["matchLabels"].items() <= labels.items(), name


def test_pdbs_and_network_policies_select_workloads() -> None:
    for pdb in _kind("PodDisruptionBudget").values():
        assert _selects(pdb["spec"]["selector"]["matchLabels"]), pdb["metadata"]["name"]
    for policy in _kind("NetworkPolicy").values():
        (target,) = _selects(policy["spec"]["podSelector"]["matchLabels"])
        for rule in policy["spec"]["ingress"]:
            for peer in rule["from"]:
                assert _selects(peer["podSelector"]["matchLabels"])
            for port in rule["ports"]:
                (container,) = _containers(target)
                _resolve_port(container, port["port"])


def test_hpas_target_the_gateway_and_grounding_deployments() -> None:
    hpas = _kind("HorizontalPodAutoscaler")
    deployments = _kind("Deployment")
    targets = set()
    for name, hpa in hpas.items():
        assert hpa["apiVersion"] == "autoscaling/v2"
        ref = hpa["spec"]["scaleTargetRef"]
        assert (ref["apiVersion"], ref["kind"]) == ("apps/v1", "Deployment")
        assert ref["name"] in deployments, name
        # The HPA owns the replica count; a fixed one would be reset on every apply.
        assert "replicas" not in deployments[ref["name"]]["spec"], ref["name"]
        assert 1 <= hpa["spec"]["minReplicas"] <= hpa["spec"]["maxReplicas"]
        (metric,) = hpa["spec"]["metrics"]
        assert metric["resource"]["name"] == "cpu"
        assert metric["resource"]["target"] == {"type": "Utilization", "averageUtilization": 70}
        targets.add(ref["name"])
    assert targets == {"gateway", "grounding"}


def test_config_urls_point_at_services_and_agree_with_compose() -> None:
    data = _kind("ConfigMap")["pgg-config"]["data"]
    services = _kind("Service")
    gateway_env = _env(_services()["gateway"])
    for stage in ("grounding", "perception", "augmentation"):
        key = f"PGG_{stage.upper()}_URL"
        url = urlsplit(data[key])
        assert url.hostname in services, key
        assert url.port in {p["port"] for p in services[url.hostname]["spec"]["ports"]}, key
        assert data[key] == gateway_env[key]
    redis = urlsplit(data["PGG_REDIS_URL"])
    assert redis.hostname in services
    assert redis.port in {p["port"] for p in services[redis.hostname]["spec"]["ports"]}
    assert data["PGG_REDIS_URL"] == _env_default(gateway_env["PGG_REDIS_URL"])
    assert data["PGG_GRPC_PORT"] == str(GRPC_PORT)


def test_grounding_replicas_reach_the_map_registry() -> None:
    """Every grounding replica reads the fleet's map from Redis (:mod:`pgg.state.maps`):
    compose and k8s give it the gateway's PGG_REDIS_URL, and the network lets it in."""
    compose = _services()
    assert _env(compose["grounding"])["PGG_REDIS_URL"] == _env(compose["gateway"])["PGG_REDIS_URL"]
    assert compose["grounding"]["depends_on"]["redis"]["condition"] == "service_healthy"
    (container,) = _containers(_workloads()["Deployment/grounding"])
    (ref,) = [e["valueFrom"]["configMapKeyRef"] for e in container["env"]
              if e["name"] == "PGG_REDIS_URL"]
    assert (ref["name"], ref["key"]) == ("pgg-config", "PGG_REDIS_URL")
    (policy,) = [p for p in _kind("NetworkPolicy").values()
                 if p["spec"]["podSelector"]["matchLabels"]["app.kubernetes.io/component"]
                 == "redis"]
    allowed = {peer["podSelector"]["matchLabels"]["app.kubernetes.io/component"]
               for rule in policy["spec"]["ingress"] for peer in rule["from"]}
    assert allowed == {"gateway", "grounding"}


def _config_map_refs(node: Any) -> Iterator[tuple[str, bool]]:
    """(name, optional) of every ConfigMap a pod spec refers to."""
    if isinstance(node, dict):
        for key in ("configMapRef", "configMapKeyRef", "configMap"):
            if key in node:
                yield node[key]["name"], bool(node[key].get("optional", False))
        for value in node.values():
            yield from _config_map_refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from _config_map_refs(value)


def test_config_maps_referenced_are_defined_or_optional() -> None:
    defined = set(_kind("ConfigMap"))
    for name, workload in _workloads().items():
        for ref, optional in _config_map_refs(workload["spec"]["template"]):
            assert ref in defined or optional, f"{name}: ConfigMap {ref} missing"


def test_redis_statefulset_persists_with_aof() -> None:
    (redis,) = _kind("StatefulSet").values()
    headless = _kind("Service")[redis["spec"]["serviceName"]]
    assert headless["spec"]["clusterIP"] == "None"
    (claim,) = redis["spec"]["volumeClaimTemplates"]
    (container,) = _containers(redis)
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    assert mounts[claim["metadata"]["name"]] == "/data"
    # The k8s config is the compose config, byte for byte.
    config = _kind("ConfigMap")["redis-config"]["data"]["redis.conf"]
    assert config == REDIS_CONF.read_text()
    assert _redis_conf(config)["appendonly"] == "yes"
    assert container["command"][:2] == ["redis-server", f"{mounts['config']}/redis.conf"]


@pytest.mark.parametrize("stage", list(STAGE_PORTS))
def test_pods_are_annotated_for_prometheus(stage: str) -> None:
    template = _kind("Deployment")[stage]["spec"]["template"]
    annotations = template["metadata"]["annotations"]
    (container,) = template["spec"]["containers"]
    assert annotations["prometheus.io/scrape"] == "true"
    assert annotations["prometheus.io/path"] == "/metrics"
    assert int(annotations["prometheus.io/port"]) == _resolve_port(container, "http")


# ---------------------------------------------------------------- Prometheus


def test_prometheus_scrapes_every_service_metrics() -> None:
    config = yaml.safe_load(PROMETHEUS.read_text())
    targets = set()
    for job in config["scrape_configs"]:
        if job.get("metrics_path", "/metrics") != "/metrics":
            continue
        for static in job.get("static_configs", []):
            targets.update(static["targets"])
        for dns in job.get("dns_sd_configs", []):
            targets.update(f"{name}:{dns['port']}" for name in dns["names"])
    for stage, port in STAGE_PORTS.items():
        assert f"{stage}:{port}" in targets, stage
