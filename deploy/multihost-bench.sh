#!/usr/bin/env bash
# Figures for docs/deploying.md's table, in one run: tick rate of a lockstep swarm
# (8 agents in 2 processes, 2 000 ticks) on loopback (`nodswarm run`), across network
# namespaces with agents connected to the world's router (direct) and behind a stock Zenoh
# router per agent host (routers); and how long after a fault the world declares the
# agents dead: a killed agent process (its connection closes) and a cut link (its lease,
# 3 s, runs out), on loopback (a hung agent, SIGSTOP, stands for the cut) and across the
# namespaces. Three repetitions each; medians. Run as root from the repository's root:
#   deploy/multihost-bench.sh [--bin PATH] [--zenohd PATH] [--reps N]
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bin="$here/target/release/nodswarm" zenohd="$(command -v zenohd || true)" reps=3
while [ $# -gt 0 ]; do
    case "$1" in
        --bin) bin="$2"; shift 2 ;;
        --zenohd) zenohd="$2"; shift 2 ;;
        --reps) reps="$2"; shift 2 ;;
        *) echo "multihost-bench: unknown argument '$1'" >&2; exit 2 ;;
    esac
done
[ -n "$zenohd" ] || { echo "multihost-bench: needs zenohd (--zenohd PATH)" >&2; exit 2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
mh=(bash "$here/deploy/multihost.sh" --bin "$bin" --agents 8)

# ticks/s of a run's folder; ms from the fault to the first death after it.
rate() { python3 -c "import json,sys; print(json.load(open(sys.argv[1]+'/summary.json'))['wall']['ticks_per_s'])" "$1"; }
detect() { # DIR FAULT_MS
    python3 - "$1" "$2" <<'PY'
import csv, sys
rows = [r for r in csv.DictReader(open(sys.argv[1] + "/events.csv")) if r["event"] == "died"]
t = int(sys.argv[2])
print(min(int(r["wall_ms"]) - t for r in rows if int(r["wall_ms"]) >= t))
PY
}
fault_ms() { awk -v w="$2" '$2 == w { print $1; exit }' "$1/faults.log"; }
chaos_ms() { # DIR: wall_ms of the injected fault
    python3 -c "import csv,sys; print(next(r['wall_ms'] for r in csv.DictReader(open(sys.argv[1]+'/events.csv')) if r['event']=='fault'))" "$1"
}
median() { sort -n | awk '{ a[NR] = $1 } END { print a[int((NR + 1) / 2)] }'; }

declare -A r
for i in $(seq 1 "$reps"); do
    d="$tmp/loop-$i"; "$bin" run --agents 8 --agents-per-process 4 --duration 100 --quiet --out "$d" >/dev/null
    r[loop_rate]+="$(rate "$d") "
    d="$tmp/direct-$i"; "${mh[@]}" --duration 100 --out "$d" >/dev/null
    r[direct_rate]+="$(rate "$d") "
    d="$tmp/routers-$i"; "${mh[@]}" --topology routers --zenohd "$zenohd" --duration 100 --out "$d" >/dev/null
    r[routers_rate]+="$(rate "$d") "

    d="$tmp/loop-kill-$i"; "$bin" run --agents 8 --agents-per-process 4 --realtime --duration 12 --quiet \
        --chaos "kill agent 0 at 5s" --out "$d" >/dev/null || true
    r[loop_kill]+="$(detect "$d" "$(chaos_ms "$d")") "
    d="$tmp/loop-hang-$i"; "$bin" run --agents 8 --agents-per-process 4 --realtime --duration 14 --quiet \
        --chaos "stop agent 0 at 5s, cont after 6s" --out "$d" >/dev/null || true
    r[loop_cut]+="$(detect "$d" "$(chaos_ms "$d")") "
    for topo in direct routers; do
        d="$tmp/$topo-kill-$i"; "${mh[@]}" --topology "$topo" --zenohd "$zenohd" --realtime --duration 12 \
            --kill-agents-at 5 --out "$d" >/dev/null || true
        r[${topo}_kill]+="$(detect "$d" "$(fault_ms "$d" kill-agents)") "
        d="$tmp/$topo-cut-$i"; "${mh[@]}" --topology "$topo" --zenohd "$zenohd" --realtime --duration 16 \
            --cut-at 5 --cut-for 6 --out "$d" >/dev/null
        r[${topo}_cut]+="$(detect "$d" "$(fault_ms "$d" cut)") "
    done
done
m() { tr ' ' '\n' <<<"${r[$1]}" | grep . | median; }
echo "multihost-bench: $(nproc) cores, $reps repetitions, medians (all values: loopback ${r[loop_rate]}| direct ${r[direct_rate]}| routers ${r[routers_rate]})"
printf '%-36s %12s %12s %12s\n' "" loopback direct routers
printf '%-36s %12.0f %12.0f %12.0f\n' "ticks/s (8 agents, 2 processes)" "$(m loop_rate)" "$(m direct_rate)" "$(m routers_rate)"
printf '%-36s %12s %12s %12s\n' "killed agent process: death after ms" "$(m loop_kill)" "$(m direct_kill)" "$(m routers_kill)"
printf '%-36s %12s %12s %12s\n' "hung agent / cut link: death after ms" "$(m loop_cut)" "$(m direct_cut)" "$(m routers_cut)"
