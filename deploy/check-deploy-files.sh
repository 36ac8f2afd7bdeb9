#!/usr/bin/env bash
# Offline checks of the deployment files: the systemd units with `systemd-analyze verify`
# (against the nodswarm binary given, as units name /usr/local/bin/nodswarm) and the
# Kubernetes manifests against the Kubernetes schema (`python3 -m kubernetes_validate --strict`).
# Any message from either is a failure; then the Prometheus configuration (`promtool`)
# and the Grafana dashboard. Usage: deploy/check-deploy-files.sh NODSWARM_BIN
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
bin="$(realpath "${1:?usage: check-deploy-files.sh NODSWARM_BIN}")"
[ -x "$bin" ] || { echo "check-deploy-files: $bin is not executable" >&2; exit 2; }

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
for unit in "$here"/systemd/*.service; do
    sed "s|/usr/local/bin/nodswarm|$bin|g" "$unit" >"$tmp/$(basename "$unit")"
done
# A template is verified through an instance of it: a robot id and a range of ids.
cp "$tmp/nodswarm-agent@.service" "$tmp/nodswarm-agent@3.service"
cp "$tmp/nodswarm-agent@.service" "$tmp/nodswarm-agent@0..100.service"
report="$(cd "$tmp" && systemd-analyze verify nodswarm-world.service nodswarm-monitor.service \
    nodswarm-agent@3.service nodswarm-agent@0..100.service 2>&1)" || true
if [ -n "$report" ]; then
    echo "systemd units:"; echo "$report"; exit 1
fi
echo "systemd units: verified"

python3 -m kubernetes_validate --strict --quiet "$here"/kubernetes/*.yaml
# The sweep's Job: as many pods as the parts its --shard names.
python3 - "$here/kubernetes/sweep.yaml" <<'PY'
import re, sys, yaml
job = [d for d in yaml.safe_load_all(open(sys.argv[1])) if d["kind"] == "Job"][0]
spec = job["spec"]
args = spec["template"]["spec"]["containers"][0]["args"]
parts = [int(m.group(1)) for a in args for m in [re.search(r"--shard=\$\(JOB_COMPLETION_INDEX\)/(\d+)", a)] if m]
if parts != [spec["completions"]] or spec["parallelism"] > spec["completions"]:
    sys.exit(f"kubernetes/sweep.yaml: --shard names {parts} parts, the Job has {spec['completions']} completions")
PY
echo "kubernetes manifests: valid"

# The SLURM job script parses, and every shipped sweep plans (it is read as a user's would
# be: `nodswarm sweep --plan`).
bash -n "$here/slurm/sweep.sbatch"
for spec in "$here"/sweeps/*.toml; do
    "$bin" sweep "$spec" --plan >/dev/null
done
echo "slurm script and sweep specs: valid"

# The Prometheus scrape configuration, with Prometheus's own checker; the Grafana
# dashboard is JSON whose every query names a nodswarm metric.
promtool check config "$here/prometheus/prometheus.yml" >/dev/null
echo "prometheus configuration: valid"
python3 - "$here/grafana/nodswarm.json" <<'PY'
import json, re, sys
d = json.load(open(sys.argv[1]))
exprs = [t["expr"] for p in d["panels"] for t in p["targets"]]
bad = [e for e in exprs if not re.search(r"\bnodswarm_[a-z_]+", e)]
if not exprs or bad:
    sys.exit(f"grafana dashboard: queries without a nodswarm metric: {bad}")
print(f"grafana dashboard: {len(d['panels'])} panels, {len(exprs)} queries")
PY
