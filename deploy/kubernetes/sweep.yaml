# A nodswarm sweep as an indexed Job: pod I runs part I of N of the sweep
# (`nodswarm sweep SPEC --shard I/N`, I = the pod's completion index) into its own folder
# of a shared volume; a pod that fails is replaced and resumes its part (finished runs are
# kept). When the Job is complete, join the parts and write the report, for example:
#   kubectl -n nodswarm run merge --rm -i --image=nodswarm:latest --overrides=... -- \
#     sweep --merge /results/part-0 ... /results/part-3 --out /results/all --report
# The spec comes from the ConfigMap below (deploy/sweeps/compare.toml):
#   kubectl -n nodswarm create configmap nodswarm-sweep --from-file=deploy/sweeps/compare.toml
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: nodswarm-sweep-results
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: sweep }
spec:
  # Every pod of the Job writes its own folder on it at once.
  accessModes: [ReadWriteMany]
  resources:
    requests: { storage: 1Gi }
---
apiVersion: batch/v1
kind: Job
metadata:
  name: nodswarm-sweep
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: sweep }
spec:
  completionMode: Indexed
  # N parts: both equal to the N of --shard below.
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  template:
    metadata:
      labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: sweep }
    spec:
      restartPolicy: Never
      # The image runs as nobody (65534): the shared volume's files are its group's.
      securityContext: { fsGroup: 65534 }
      containers:
        - name: sweep
          image: nodswarm:latest
          args:
            - sweep
            - /etc/nodswarm/sweep/compare.toml
            - --shard=$(JOB_COMPLETION_INDEX)/4
            - --out=/results/part-$(JOB_COMPLETION_INDEX)
            - --jobs=2
          resources:
            requests: { cpu: "2", memory: 1Gi }
            limits: { cpu: "2", memory: 2Gi }
          volumeMounts:
            - { name: spec, mountPath: /etc/nodswarm/sweep, readOnly: true }
            - { name: results, mountPath: /results }
      volumes:
        - name: spec
          configMap: { name: nodswarm-sweep }
        - name: results
          persistentVolumeClaim: { claimName: nodswarm-sweep-results }
