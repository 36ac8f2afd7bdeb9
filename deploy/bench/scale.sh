#!/usr/bin/env bash
# Scale benchmark: lockstep ticks per second and memory per agent process for swarms of
# several sizes, each a real `nodswarm run` (one OS process per agent) in release mode.
# Usage: deploy/bench/scale.sh [N ...]   (default: 12 50 200)
# Extra flags for every run in NODSWARM_RUN_FLAGS (e.g. "--no-checkpoint").
# Prints one row per size; figures come from each run's summary.json (ticks/s over the
# run) and resources.json (PSS/RSS of every agent process, sampled mid-run).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --quiet
sizes=("$@")
[ ${#sizes[@]} -gt 0 ] || sizes=(12 50 200)
tmp=$(mktemp -d)
printf '%8s %10s %10s %14s %14s %12s\n' agents duration_s ticks ticks_per_s agent_pss_MiB agent_rss_MiB
for n in "${sizes[@]}"; do
  # About the same wall time per size: fewer simulated seconds for bigger swarms.
  if [ "$n" -le 20 ]; then d=120; elif [ "$n" -le 100 ]; then d=60; else d=20; fi
  out="$tmp/n$n"
  # shellcheck disable=SC2086
  ./target/release/nodswarm run --agents "$n" --duration "$d" --out "$out" --quiet ${NODSWARM_RUN_FLAGS:-} >/dev/null 2>"$tmp/n$n.stderr"
  python3 - "$out" "$n" "$d" <<'PY'
import json, sys
out, n, d = sys.argv[1], sys.argv[2], sys.argv[3]
s = json.load(open(f"{out}/summary.json"))
r = json.load(open(f"{out}/resources.json"))
print(f"{n:>8} {d:>10} {s['ticks']:>10} {s['wall']['ticks_per_s']:>14.1f} "
      f"{r['agent_pss_kib_median']/1024:>14.2f} {r['agent_rss_kib_median']/1024:>12.2f}")
PY
done
rm -rf "$tmp"
