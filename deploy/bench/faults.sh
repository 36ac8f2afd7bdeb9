#!/usr/bin/env bash
# Fault detection benchmark: runs the full chaos plan several times (release, 10 agents,
# lease 1000 ms, agents with their own state folders) and prints, from each run's events.csv, how long the world took to notice
# a SIGKILLed agent and a SIGSTOPped one, how long a world restart left the swarm without
# a world (kill to resumed), and how long a restarted agent took to rejoin.
# Usage: deploy/bench/faults.sh [REPEATS]   (default 5)
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --quiet
repeats=${1:-5}
tmp=$(mktemp -d)
plan="kill world at 8s, restart after 1s; kill agent 3 at 30s, restart after 2s; stop agent 5 at 50s, cont after 3s; kill monitor at 70s, restart after 1s; kill 20% agents at 80s"
for i in $(seq 1 "$repeats"); do
  ./target/release/nodswarm run --agents 10 --duration 100 --lease-ms 1000 --seed "$i" --agent-state \
    --chaos "$plan" --out "$tmp/r$i" --quiet >/dev/null 2>"$tmp/r$i.stderr"
done
python3 - "$tmp" "$repeats" <<'PY'
import csv, statistics, sys
tmp, n = sys.argv[1], int(sys.argv[2])
kill, stop, down, rejoin, mass = [], [], [], [], []
for i in range(1, n + 1):
    rows = list(csv.DictReader(open(f"{tmp}/r{i}/events.csv")))
    ms = lambda r: int(r["wall_ms"])
    def fault(prefix, agent=""):
        return next(r for r in rows if r["event"] == "fault" and r["detail"].startswith(prefix) and (not agent or r["agent"] == agent))
    def after(event, agent, t):
        return next(r for r in rows if r["event"] == event and r["agent"] == agent and ms(r) >= t)
    k = fault("kill agent 3", "3"); kill.append(ms(after("died", "3", ms(k))) - ms(k))
    s = fault("stop agent 5", "5"); stop.append(ms(after("died", "5", ms(s))) - ms(s))
    w = fault("kill world"); resumed = next(r for r in rows if r["event"] == "resumed")
    down.append(ms(resumed) - ms(w))
    r = fault("restart agent 3", "3"); rejoin.append(ms(after("rejoined", "3", ms(r))) - ms(r))
    m = fault("kill 20% agents")
    deaths = [ms(x) - ms(m) for x in rows if x["event"] == "died" and ms(x) >= ms(m)]
    mass.append(max(deaths))
def show(name, v):
    print(f"{name:<44} median {statistics.median(v):>7.0f} ms   min {min(v):>6} ms   max {max(v):>6} ms")
print(f"{n} runs of the full chaos plan, 10 agents, lease 1000 ms")
show("SIGKILLed agent: kill -> death noticed", kill)
show("SIGSTOPped agent: stop -> declared dead", stop)
show("killed world: kill -> resumed (restart 1 s)", down)
show("restarted agent: restart -> rejoined", rejoin)
show("20% of agents killed: kill -> last death", mass)
PY
rm -rf "$tmp"
