# The agents: an indexed Job, one pod per robot, the robot id from the pod's completion
# index. Each pod is an independent agent process that senses only its own robot; a pod
# killed or evicted is a fault the swarm survives, and the Job starts it again
# (a new pod for the same index) to rejoin. A finished run ends every agent with exit 0.
apiVersion: batch/v1
kind: Job
metadata:
  name: nodswarm-agents
  namespace: nodswarm
  labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: agent }
spec:
  completionMode: Indexed
  # Both equal to the ConfigMap's `agents`.
  completions: 12
  parallelism: 12
  # A pod that fails is replaced by a new one for the same index, up to 10 times.
  backoffLimitPerIndex: 10
  template:
    metadata:
      labels: { app.kubernetes.io/name: nodswarm, app.kubernetes.io/component: agent }
    spec:
      restartPolicy: Never
      containers:
        - name: agent
          image: nodswarm:latest
          args:
            - agent
            - --id=$(JOB_COMPLETION_INDEX)
            - --run=$(NODSWARM_RUN)
            - --connect=tls/nodswarm-world.nodswarm.svc:7447
            - --config=/etc/nodswarm/secure/agent-$(JOB_COMPLETION_INDEX).json5
          env:
            - name: NODSWARM_RUN
              valueFrom: { configMapKeyRef: { name: nodswarm, key: run } }
          resources:
            requests: { cpu: 50m, memory: 16Mi }
          volumeMounts:
            - { name: secure-agents, mountPath: /etc/nodswarm/secure, readOnly: true }
      volumes:
        # Every agent's credentials are in one Secret, mounted into every agent pod; a
        # pod can read the others' passwords. For agents that must not, make one Secret
        # per robot and one Job per robot instead (see README.md).
        - name: secure-agents
          secret: { secretName: nodswarm-secure-agents, defaultMode: 0400 }
