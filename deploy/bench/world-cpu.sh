#!/usr/bin/env bash
# The world's CPU per agent-step by topology, across the network-namespace hosts of
# deploy/multihost.sh: single-agent processes on two agent hosts (half the robots each),
# connected straight to the world's router (direct), then behind each agent host's stock
# Zenoh router (routers), where the world's router holds one session per host. For each
# topology it runs a lockstep swarm and reads the world's CPU time (/proc/PID/stat, user
# and system) when the world logs that the run started and when the world exits, and prints
# the world's CPU per agent-step over the ticks run, with the run's tick rate. Run as root
# from the repository's root, with a release build:
#   deploy/bench/world-cpu.sh [--agents N] [--duration S] [--bin PATH] [--zenohd PATH]
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
bin="$here/target/release/nodswarm" zenohd="$(command -v zenohd || true)" agents=400 duration=20
while [ $# -gt 0 ]; do
    case "$1" in
        --agents) agents="$2"; shift 2 ;;
        --duration) duration="$2"; shift 2 ;;
        --bin) bin="$2"; shift 2 ;;
        --zenohd) zenohd="$2"; shift 2 ;;
        *) echo "world-cpu: unknown argument '$1'" >&2; exit 2 ;;
    esac
done
[ -n "$zenohd" ] || { echo "world-cpu: needs zenohd (--zenohd PATH)" >&2; exit 2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
hz="$(getconf CLK_TCK)"

# The world's user + system CPU time in clock ticks, or nothing once it has exited.
cpu_of() { awk '{ print $14 + $15 }' "/proc/$1/stat" 2>/dev/null || true; }

for topo in direct routers; do
    out="$tmp/$topo"
    bash "$here/deploy/multihost.sh" --bin "$bin" --zenohd "$zenohd" --topology "$topo" \
        --process-per-agent --agents "$agents" --duration "$duration" --lease-ms 10000 \
        --out "$out" >"$tmp/$topo.log" 2>&1 &
    runner=$!
    pid="" start="" last=""
    while kill -0 "$runner" 2>/dev/null; do
        [ -n "$pid" ] || pid="$(pgrep -f -- "--state-dir $out/world-state" | head -n 1 || true)"
        if [ -n "$pid" ] && [ -z "$start" ] && grep -q "run started" "$out/logs/world.log" 2>/dev/null; then
            start="$(cpu_of "$pid")"
        fi
        if [ -n "$start" ]; then
            now="$(cpu_of "$pid")"
            [ -z "$now" ] || last="$now"
        fi
        sleep 0.2
    done
    wait "$runner" || { echo "world-cpu: the $topo run failed:" >&2; tail -n 20 "$tmp/$topo.log" >&2; exit 1; }
    python3 - "$out" "$topo" "$agents" "$start" "$last" "$hz" <<'PY'
import json, sys
out, topo, agents, start, last, hz = sys.argv[1:]
s = json.load(open(out + "/summary.json"))
ticks, alive = s["ticks"], s["agents_alive"]
cpu_s = (int(last) - int(start)) / int(hz)
per_step_us = 1e6 * cpu_s / (ticks * int(agents))
print(f"world-cpu {topo}: {agents} single-agent processes on 2 hosts, {ticks} ticks at "
      f"{s['wall']['ticks_per_s']:.1f} ticks/s, {alive} alive, world CPU {cpu_s:.1f} s: "
      f"{per_step_us:.1f} us per agent-step")
PY
done
