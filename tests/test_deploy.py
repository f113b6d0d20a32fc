"""The deployment files load: every dagster.yaml variant through Dagster's own instance config
loading, the Docker Compose file and the Kubernetes Job as what they declare, and the Helm values
against the fields Dagster's official chart expects (its values schema, helm/dagster/schema in the
dagster repository). No Docker engine or cluster runs here: the files are read, not run."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from dagster._config import validate_config
from dagster._core.instance.config import dagster_instance_config
from dagster._core.instance.ref import InstanceRef

from pipelines.paths import REPO_ROOT

DEPLOY = REPO_ROOT / "deploy"
URL = "postgresql+psycopg2://ilsg:secret@db.example:5432/ilsg"
#: Every instance-config variant and the storage it must give.
VARIANTS = {REPO_ROOT / "dagster.yaml": None, REPO_ROOT / "dagster-postgres.yaml": "DagsterPostgresStorage",
            DEPLOY / "dagster.yaml": "DagsterPostgresStorage"}


def _load(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


@pytest.mark.parametrize("path", list(VARIANTS), ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_every_instance_config_variant_loads_with_dagsters_own_loader(path, tmp_path, monkeypatch):
    monkeypatch.setenv("ILSG_POSTGRES_URL", URL)
    shutil.copyfile(path, tmp_path / "dagster.yaml")
    config, custom_class = dagster_instance_config(str(tmp_path))
    assert custom_class is None and config["telemetry"]["enabled"] is False
    assert config["concurrency"]["runs"]["max_concurrent_runs"] == 1  # one writer per data root
    ref = InstanceRef.from_dir(str(tmp_path))
    storage = ref.storage_data.class_name if ref.storage_data else None
    if VARIANTS[path] is None:
        assert "storage" not in config and type(ref.run_storage_data).__name__ == "ConfigurableClassData"
        assert "Sqlite" in ref.run_storage_data.class_name
        return
    assert storage == VARIANTS[path]
    # The storage's own config schema accepts it, the URL read from the environment by Dagster.
    from dagster_postgres import DagsterPostgresStorage

    checked = validate_config(DagsterPostgresStorage.config_type(), ref.storage_data.config_dict)
    assert checked.success, checked.errors
    assert config["storage"]["postgres"]["postgres_url"] == {"env": "ILSG_POSTGRES_URL"}


def test_the_postgresql_variant_is_dagster_yaml_with_postgresql_storage():
    base, pg = _load(REPO_ROOT / "dagster.yaml"), _load(REPO_ROOT / "dagster-postgres.yaml")
    assert {k: v for k, v in pg.items() if k != "storage"} == base


def test_the_compose_file_runs_postgresql_the_code_server_the_webserver_and_the_daemon():
    compose = _load(DEPLOY / "docker-compose.yaml")
    services = compose["services"]
    assert set(services) == {"postgres", "code", "webserver", "daemon"}
    assert services["postgres"]["image"].startswith("postgres:15")
    url = services["code"]["environment"]["ILSG_POSTGRES_URL"]
    for name in ("code", "webserver", "daemon"):
        s = services[name]
        assert s["environment"]["ILSG_POSTGRES_URL"] == url and s["environment"]["DAGSTER_HOME"] == "/opt/dagster/home"
        assert s["depends_on"]["postgres"]["condition"] == "service_healthy"
        assert (DEPLOY / s["build"]["context"] / s["build"]["dockerfile"]).exists()
        for volume in s["volumes"]:
            source = volume.split(":")[0]
            assert source in compose["volumes"] or (DEPLOY / source).exists(), volume
    assert url.startswith("postgresql+psycopg2://") and "@postgres:5432/" in url
    code = services["code"]["command"]
    assert code[:3] == ["dagster", "code-server", "start"] and code[code.index("-m") + 1] == "ilsg_assets.definitions"
    assert "ilsg-data:/data" in services["code"]["volumes"]  # launched runs execute there, beside the data root
    assert services["webserver"]["command"][0] == "dagster-webserver" and services["daemon"]["command"][:2] == \
        ["dagster-daemon", "run"]
    (location,) = _load(DEPLOY / "workspace.yaml")["load_from"]
    assert location["grpc_server"] == {"host": "code", "port": int(code[code.index("-p") + 1]), "location_name": "ilsg"}


# The fields of Dagster's chart that these values use, as its values schema declares them
# (helm/dagster/schema/schema/charts/…: values.py, subschema/run_launcher.py, concurrency.py,
# postgresql.py, daemon.py and dagster_user_deployments/subschema/user_deployments.py).
CHART_TOP = {"dagsterWebserver", "dagster-user-deployments", "postgresql", "generatePostgresqlPasswordSecret",
             "generateCeleryConfigSecret", "rabbitmq", "redis", "flower", "ingress", "imagePullSecrets",
             "computeLogManager", "scheduler", "runLauncher", "pythonLogs", "dagsterDaemon", "busybox", "migrate",
             "telemetry", "serviceAccount", "global", "retention", "concurrency", "additionalInstanceConfig"}
RUN_LAUNCHERS = {"K8sRunLauncher": "k8sRunLauncher", "CeleryK8sRunLauncher": "celeryK8sRunLauncher",
                 "CustomRunLauncher": "customRunLauncher"}
K8S_LAUNCHER = {"image", "labels", "failPodOnRunFailure", "resources", "schedulerName", "securityContext",
                "runK8sConfig", "jobNamespace", "kubeconfigFile", "imagePullPolicy", "loadInclusterConfig",
                "envConfigMaps", "envSecrets", "envVars", "volumeMounts", "volumes"}
K8S_LAUNCHER_REQUIRED = {"imagePullPolicy", "loadInclusterConfig", "envConfigMaps", "envSecrets", "envVars",
                         "volumeMounts", "volumes"}
RUN_K8S_CONFIG = {"containerConfig", "podSpecConfig", "podTemplateSpecMetadata", "jobSpecConfig", "jobMetadata"}
CONCURRENCY = {"enabled": bool, "pools": {"defaultLimit", "granularity", "opGranularityRunBuffer"},
               "runs": {"maxConcurrentRuns", "tagConcurrencyLimits"}}
POSTGRESQL = {"postgresqlScheme", "image", "enabled", "postgresqlHost", "postgresqlUsername", "postgresqlPassword",
              "postgresqlDatabase", "postgresqlParams", "service"}
USER_DEPLOYMENT = {"name", "image", "port", "dagsterApiGrpcArgs", "codeServerArgs", "includeConfigInLaunchedRuns",
                   "env", "envConfigMaps", "envSecrets", "annotations", "nodeSelector", "affinity", "tolerations",
                   "podSecurityContext", "securityContext", "resources", "livenessProbe", "readinessProbe",
                   "startupProbe", "labels", "volumeMounts", "volumes", "schedulerName"}
GLOBAL = {"postgresqlSecretName", "dagsterHome", "serviceAccountName", "celeryConfigSecretName",
          "dagsterInstanceConfigMap"}


def test_the_helm_values_fit_dagsters_chart_with_the_k8s_run_launcher_the_sumo_pool_and_postgresql():
    values = _load(DEPLOY / "helm" / "values.yaml")
    assert set(values) <= CHART_TOP, set(values) - CHART_TOP
    assert set(values["global"]) <= GLOBAL
    launcher = values["runLauncher"]
    assert launcher["type"] == "K8sRunLauncher" and set(launcher["config"]) == {RUN_LAUNCHERS[launcher["type"]]}
    k8s = launcher["config"]["k8sRunLauncher"]
    assert K8S_LAUNCHER_REQUIRED <= set(k8s) <= K8S_LAUNCHER and set(k8s["runK8sConfig"]) <= RUN_K8S_CONFIG
    assert {"name": "ilsg-postgres"} in k8s["envSecrets"]  # ILSG_POSTGRES_URL in every run pod
    concurrency = values["concurrency"]
    assert set(concurrency) <= set(CONCURRENCY) and concurrency["enabled"] is True
    assert set(concurrency["pools"]) <= CONCURRENCY["pools"] and set(concurrency["runs"]) <= CONCURRENCY["runs"]
    assert concurrency["pools"]["defaultLimit"] >= 1 and concurrency["runs"]["maxConcurrentRuns"] == 1
    postgresql = values["postgresql"]
    assert set(postgresql) <= POSTGRESQL and postgresql["enabled"] is False and postgresql["postgresqlHost"]
    coordinator = values["dagsterDaemon"]["runCoordinator"]
    assert coordinator["type"] == "QueuedRunCoordinator" and set(coordinator["config"]) == {"queuedRunCoordinator"}
    user = values["dagster-user-deployments"]
    assert user["enabled"] and user["enableSubchart"]
    (deployment,) = user["deployments"]
    assert {"name", "image", "port"} <= set(deployment) <= USER_DEPLOYMENT
    assert deployment["dagsterApiGrpcArgs"] == ["-m", "ilsg_assets.definitions"]
    assert {"name": "ilsg-postgres"} in deployment["envSecrets"]
    mounts = {m["mountPath"] for m in deployment["volumeMounts"]} & {m["mountPath"] for m in k8s["volumeMounts"]}
    home = {e["value"] for e in deployment["env"] if e["name"] == "ILSG_HOME"}
    assert home == {"/data"} and home <= mounts  # the same data root in the code server and in every run


def test_the_tuning_workers_job_runs_ilsg_tune_on_one_study_with_its_own_data_roots():
    job = _load(DEPLOY / "k8s" / "tune-workers.yaml")
    assert job["kind"] == "Job" and job["spec"]["parallelism"] >= 2
    pod = job["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    command = container["command"]
    assert command[0] == "ilsg" and "tune" in command and "--study" in command
    assert container["envFrom"] == [{"secretRef": {"name": "ilsg-postgres"}}]
    volumes = {v["name"]: v for v in pod["volumes"]}
    data = next(m for m in container["volumeMounts"] if m["mountPath"] == "/data")
    assert "emptyDir" in volumes[data["name"]]  # each worker its own data root, its own writer lock
