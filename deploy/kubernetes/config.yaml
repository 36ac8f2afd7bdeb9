# The run's name and size, shared by every pod. The world runs the built-in default
# scenario with `agents` robots; for another scenario, put its file in this ConfigMap,
# mount it into the world's pod and add --scenario to its args.
apiVersion: v1
kind: Namespace
metadata:
  name: nodswarm
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: nodswarm
  namespace: nodswarm
data:
  run: demo
  # Equal to the agents Job's completions and parallelism.
  agents: "12"
