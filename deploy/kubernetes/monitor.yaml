# The monitor: statistics on the bus and the run's files on its own volume; restarted, it
# continues from its last snapshot (--resume).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: nodswarm-monitor
  namespace: nodswarm
spec:
  accessModes: [ReadWriteOnce]
  resources: { requests: { storage: 1Gi } }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nodswarm-monitor
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: monitor }
spec:
  replicas: 1
  # Never two monitors writing the same files.
  strategy: { type: Recreate }
  selector:
    matchLabels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: monitor }
  template:
    metadata:
      labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: monitor }
    spec:
      # The image runs as nobody (65534); the volume is made writable for that group.
      securityContext: { runAsUser: 65534, runAsGroup: 65534, fsGroup: 65534 }
      containers:
        - name: monitor
          image: nodswarm:latest
          args:
            - monitor
            - --run=$(NODSWARM_RUN)
            - --connect=tls/nodswarm-world.nodswarm.svc:7447
            - --config=/etc/nodswarm/secure/monitor.json5
            - --out=/var/lib/nodswarm/monitor
            - --resume
          env:
            - name: NODSWARM_RUN
              valueFrom: { configMapKeyRef: { name: nodswarm, key: run } }
          resources:
            requests: { cpu: 100m, memory: 64Mi }
          volumeMounts:
            - { name: out, mountPath: /var/lib/nodswarm }
            - { name: secure-monitor, mountPath: /etc/nodswarm/secure, readOnly: true }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: nodswarm-monitor }
        - name: secure-monitor
          secret: { secretName: nodswarm-secure-monitor, defaultMode: 0400 }
