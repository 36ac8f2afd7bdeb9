# The world and its Zenoh router: one pod with a stable name (a StatefulSet of one) and
# a volume for its state folder, so that a killed or rescheduled world resumes its run
# (--resume-if-any). Agents and the monitor reach it through the Service.
apiVersion: v1
kind: Service
metadata:
  name: nodswarm-world
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: world }
spec:
  selector: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: world }
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: nodswarm-world
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: world }
spec:
  serviceName: nodswarm-world
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: world }
  template:
    metadata:
      labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: world }
    spec:
      # The image runs as nobody (65534); the volume is made writable for that group.
      securityContext: { runAsUser: 65534, runAsGroup: 65534, fsGroup: 65534 }
      containers:
        - name: world
          image: nodswarm:latest
          args:
            - world
            - --run=$(NODSWARM_RUN)
            - --agents=$(NODSWARM_AGENTS)
            - --listen=tls/0.0.0.0:7447
            - --config=/etc/nodswarm/secure/world.json5
            - --state-dir=/var/lib/nodswarm/world
            - --resume-if-any
            - --wait-monitor
          env:
            - name: NODSWARM_RUN
              valueFrom: { configMapKeyRef: { name: nodswarm, key: run } }
            - name: NODSWARM_AGENTS
              valueFrom: { configMapKeyRef: { name: nodswarm, key: agents } }
          ports:
            - { name: zenoh, containerPort: 7447, protocol: TCP }
          # Listening is all the world needs to take connections; the run itself decides
          # when it is over (exit 0, and the pod is not restarted as a failure). The probe
          # looks for the listening socket (port 7447 = 1D17 hex, state 0A) instead of
          # connecting: a connection that never speaks TLS is a failed handshake, a
          # warning in the world's log every period.
          readinessProbe:
            exec:
              command: [sh, -c, "grep -q ':1D17 00000000:0000 0A' /proc/net/tcp"]
            periodSeconds: 2
          resources:
            requests: { cpu: "1", memory: 256Mi }
          volumeMounts:
            - { name: state, mountPath: /var/lib/nodswarm }
            - { name: secure-world, mountPath: /etc/nodswarm/secure, readOnly: true }
      volumes:
        # From `nodswarm secure init --host nodswarm-world.nodswarm.svc --agents N`:
        # the world's files only (see README.md).
        - name: secure-world
          secret: { secretName: nodswarm-secure-world, defaultMode: 0400 }
  volumeClaimTemplates:
    - metadata: { name: state }
      spec:
        accessModes: [ReadWriteOnce]
        resources: { requests: { storage: 1Gi } }
