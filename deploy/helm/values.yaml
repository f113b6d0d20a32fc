# Values for Dagster's official Helm chart (`dagster/dagster`, the chart of the Dagster release the
# project pins): the ilsg definitions as a user code deployment, every run in its own Kubernetes Job
# (K8sRunLauncher), the instance and the Optuna studies in one PostgreSQL database.
#   helm upgrade --install ilsg dagster/dagster -n ilsg -f deploy/helm/values.yaml
# Before: the image (deploy/Dockerfile) in your registry, the data root's volume claim `ilsg-data`
# (ReadWriteMany), and two secrets: `dagster-postgresql-secret` (key postgresql-password, read by the
# chart) and `ilsg-postgres` (key ILSG_POSTGRES_URL, the same database, read by ilsg's Optuna studies).
# README "Past one machine" says it step by step.
global:
  postgresqlSecretName: dagster-postgresql-secret

dagster-user-deployments:
  enabled: true
  enableSubchart: true
  deployments:
    - name: ilsg
      image:
        repository: registry.example.org/ilsg
        tag: "0.1.0"
        pullPolicy: IfNotPresent
      dagsterApiGrpcArgs: ["-m", "ilsg_assets.definitions"]
      port: 3030
      env:
        - name: ILSG_HOME
          value: /data
        - name: ILSG_PROFILE
          value: quick
      envSecrets:
        - name: ilsg-postgres
      # Runs launched from this deployment get the same environment, secrets and volumes.
      includeConfigInLaunchedRuns:
        enabled: true
      volumes:
        - name: ilsg-data
          persistentVolumeClaim:
            claimName: ilsg-data
      volumeMounts:
        - name: ilsg-data
          mountPath: /data

runLauncher:
  # Each run in its own pod; inside it Dagster's multiprocess executor runs the steps, and the
  # data root's writer lock (a file on the shared volume) holds for the whole run, as on one machine.
  type: K8sRunLauncher
  config:
    k8sRunLauncher:
      imagePullPolicy: IfNotPresent
      loadInclusterConfig: true
      envConfigMaps: []
      envSecrets:
        - name: ilsg-postgres
      envVars: []
      volumes:
        - name: ilsg-data
          persistentVolumeClaim:
            claimName: ilsg-data
      volumeMounts:
        - name: ilsg-data
          mountPath: /data
      runK8sConfig:
        containerConfig:
          resources:
            requests:
              cpu: "4"
              memory: 8Gi

# An external PostgreSQL (the database ILSG_POSTGRES_URL names); the chart builds Dagster's storage
# settings from these fields and the password secret above.
postgresql:
  enabled: false
  postgresqlHost: postgres.ilsg.svc.cluster.local
  postgresqlUsername: ilsg
  postgresqlPassword: ""
  postgresqlDatabase: ilsg
  postgresqlParams: {}
  service:
    port: 5432
generatePostgresqlPasswordSecret: false

dagsterDaemon:
  runCoordinator:
    enabled: true
    type: QueuedRunCoordinator
    config:
      # The limits are in `concurrency` below.
      queuedRunCoordinator: {}

concurrency:
  enabled: true
  runs:
    # One writer per data root (README "Guarantees"): one run at a time writes to the shared volume.
    maxConcurrentRuns: 1
  pools:
    # The SUMO pool (assets with pool="sumo"): episodes at once, one per requested core of a run pod.
    defaultLimit: 4
