# More tuning machines for one Optuna study: N pods, each `ilsg tune --study NAME` against the shared
# PostgreSQL study (every trial is claimed in the database, so together they run exactly --trials).
# Each pod has its own data root (emptyDir, its own writer lock) with a copy of the MDP dataset
# from the shared volume, read only. Set the study's name (the `crr_tuning` asset's metadata names it),
# then: kubectl apply -n ilsg -f deploy/k8s/tune-workers.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: ilsg-tune-workers
spec:
  parallelism: 4
  completions: 4
  backoffLimit: 2
  template:
    spec:
      restartPolicy: OnFailure
      initContainers:
        - name: dataset
          image: registry.example.org/ilsg:0.1.0
          command: ["sh", "-c", "mkdir -p /data/lake && cp -r /shared/lake/mdp_dataset /data/lake/"]
          volumeMounts:
            - {name: shared, mountPath: /shared, readOnly: true}
            - {name: data, mountPath: /data}
      containers:
        - name: tune
          image: registry.example.org/ilsg:0.1.0
          command: ["ilsg", "--profile", "paper", "tune", "--study", "crr-DATASET-paper", "--trials", "100"]
          env:
            - {name: ILSG_HOME, value: /data}
          envFrom:
            - secretRef:
                name: ilsg-postgres
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: shared
          persistentVolumeClaim:
            claimName: ilsg-data
        - name: data
          emptyDir: {}
