#!/usr/bin/env bash
# A multi-host swarm on one machine: network namespaces stand in for hosts, joined by a
# bridge in a namespace of their own, so nothing outside the namespaces this script makes
# is touched. Run as root.
#
#   world host  10.77.0.1  the world (its Zenoh router on :7447)
#   monitor     10.77.0.2  the monitor
#   agents-1    10.77.0.3  the first half of the robots, one `agent --ids` process
#   agents-2    10.77.0.4  the second half
#
# Topologies (--topology):
#   direct   every agent connects to the world's router across the link;
#   routers  each agent host runs a stock Zenoh router (zenohd of the same Zenoh version,
#            --zenohd PATH), its agents connect to it, and it links to the world's router.
#
# Faults (wall-clock seconds after the agents start):
#   --cut-at S --cut-for D   take agents-1's link down at S for D seconds;
#   --restart-world-at S     kill the world host's world (SIGKILL) at S and restart it
#                            one second later (it resumes from its state folder);
#   --kill-agents-at S       kill agents-1's agent processes (SIGKILL) at S, for good.
#
# With no arguments: 12 robots, 30 simulated seconds, topology direct. It prints one line
# (`multihost ...`) and leaves the run's folder (--out); it removes its namespaces on exit,
# on failure and on Ctrl-C. Exit code 0 when the run finished.
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'
    cat <<'EOF'
Options: --topology direct|routers  --agents N (even, >= 2)  --duration S  --seed N
         --secure (TLS, users and access control across the links; direct only)
         --agent-state  --realtime (fixed wall-clock ticks instead of lockstep)
         --process-per-agent (one agent process per robot; always so with --secure)
         --lease-ms MS (agents' lease, default 3000)  --deadline-ms MS (default 2000)
         --out DIR  --bin PATH (nodswarm)  --zenohd PATH  --cut-at S --cut-for D
         --restart-world-at S  --kill-agents-at S
EOF
}

topology=direct agents=12 duration=30 seed=1 secure=0 agent_state=0 lease_ms=3000 realtime=0
per_agent=0
deadline_ms=2000 out="" bin="" zenohd="" cut_at="" cut_for="" restart_at="" kill_at=""
while [ $# -gt 0 ]; do
    case "$1" in
        --topology) topology="$2"; shift 2 ;;
        --agents) agents="$2"; shift 2 ;;
        --duration) duration="$2"; shift 2 ;;
        --seed) seed="$2"; shift 2 ;;
        --secure) secure=1; shift ;;
        --agent-state) agent_state=1; shift ;;
        --realtime) realtime=1; shift ;;
        --process-per-agent) per_agent=1; shift ;;
        --lease-ms) lease_ms="$2"; shift 2 ;;
        --deadline-ms) deadline_ms="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --bin) bin="$2"; shift 2 ;;
        --zenohd) zenohd="$2"; shift 2 ;;
        --cut-at) cut_at="$2"; shift 2 ;;
        --cut-for) cut_for="$2"; shift 2 ;;
        --restart-world-at) restart_at="$2"; shift 2 ;;
        --kill-agents-at) kill_at="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "multihost: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done

die() { echo "multihost: $*" >&2; exit 2; }
is_uint() { [[ "$1" =~ ^[0-9]+$ ]]; }
case "$topology" in direct|routers) ;; *) die "--topology: direct or routers, not '$topology'" ;; esac
is_uint "$agents" && [ "$agents" -ge 2 ] && [ $((agents % 2)) -eq 0 ] \
    || die "--agents: an even number of at least 2, not '$agents'"
is_uint "$lease_ms" || die "--lease-ms: a number of milliseconds, not '$lease_ms'"
if [ -n "$cut_at$cut_for" ]; then
    is_uint "$cut_at" && is_uint "$cut_for" || die "--cut-at and --cut-for: whole seconds, both"
fi
[ -z "$restart_at" ] || is_uint "$restart_at" || die "--restart-world-at: whole seconds"
[ -z "$kill_at" ] || is_uint "$kill_at" || die "--kill-agents-at: whole seconds"
[ "$secure" = 0 ] || [ "$topology" = direct ] || die "--secure: with --topology direct only"
[ "$(id -u)" -eq 0 ] || die "needs root (it makes network namespaces)"
command -v ip >/dev/null || die "needs the ip command (iproute2)"

here="$(cd "$(dirname "$0")/.." && pwd)"
bin="${bin:-$here/target/release/nodswarm}"
[ -x "$bin" ] || die "no nodswarm binary at $bin (cargo build --release, or --bin PATH)"
if [ "$topology" = routers ]; then
    zenohd="${zenohd:-$(command -v zenohd || true)}"
    [ -n "$zenohd" ] && [ -x "$zenohd" ] || die "--topology routers needs zenohd (--zenohd PATH)"
fi
out="${out:-out/multihost-$topology-$(date +%s)}"
mkdir -p "$out/logs"
out="$(cd "$out" && pwd)"
run="mh$$"
half=$((agents / 2))

# Namespace names unique to this invocation, so that runs side by side do not collide;
# the same addresses in each, as every run has its own bridge.
tag="nsw$$"
# Interface names hold at most 15 bytes: "e3-" and a pid of up to 7 digits fit.
if_tag="n$$"
ns_br="$tag-br" ns_w="$tag-w" ns_m="$tag-m" ns_a1="$tag-a1" ns_a2="$tag-a2"
hosts=("$ns_w" "$ns_m" "$ns_a1" "$ns_a2")
addrs=(10.77.0.1 10.77.0.2 10.77.0.3 10.77.0.4)
world_ep="tcp/10.77.0.1:7447"
pids=()

cleanup() {
    local code=$?
    trap - EXIT INT TERM
    for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
    # Every process left in a namespace of ours, then the namespaces (their veths go too).
    for ns in "${hosts[@]}" "$ns_br"; do
        for p in $(ip netns pids "$ns" 2>/dev/null); do kill -KILL "$p" 2>/dev/null || true; done
        ip netns del "$ns" 2>/dev/null || true
    done
    exit "$code"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

ip netns add "$ns_br"
ip -n "$ns_br" link add br0 type bridge
ip -n "$ns_br" link set br0 up
ip -n "$ns_br" link set lo up
for i in 0 1 2 3; do
    ns="${hosts[$i]}"
    ip netns add "$ns"
    ip link add "e$i-$if_tag" type veth peer name "p$i-$if_tag"
    ip link set "e$i-$if_tag" netns "$ns"
    ip link set "p$i-$if_tag" netns "$ns_br"
    ip -n "$ns" link set "e$i-$if_tag" name eth0
    ip -n "$ns" addr add "${addrs[$i]}/24" dev eth0
    ip -n "$ns" link set eth0 up
    ip -n "$ns" link set lo up
    ip -n "$ns_br" link set "p$i-$if_tag" master br0
    ip -n "$ns_br" link set "p$i-$if_tag" up
done

# On a host: `on NS LOG cmd...` starts cmd in the background in namespace NS.
on() {
    local ns="$1" log="$2"
    shift 2
    ip netns exec "$ns" "$@" >>"$out/logs/$log.log" 2>&1 &
    pids+=($!)
    last_pid=$!
    # Faults kill these on purpose: no job reports from bash; `kill -0` polls them.
    disown "$last_pid"
}

common=(--run "$run")
world_flags=(--seed "$seed" --agents "$agents" --duration "$duration" --deadline-ms "$deadline_ms"
    --wait-monitor --state-dir "$out/world-state" --resume-if-any)
[ "$realtime" = 1 ] && world_flags+=(--realtime)
sec_world=() sec_monitor=() sec_agent=()
if [ "$secure" = 1 ]; then
    "$bin" secure init --out "$out/secure" --agents "$agents" --host 10.77.0.1 \
        >"$out/logs/secure-init.log" 2>&1 || die "secure init failed: see $out/logs/secure-init.log"
    world_ep="tls/10.77.0.1:7447"
    sec_world=(--config "$out/secure/world.json5")
    sec_monitor=(--config "$out/secure/monitor.json5")
fi

# The same command line starts the world and restarts it: `--resume-if-any` resumes the
# run its state folder holds, as a service manager would restart it.
start_world() {
    on "$ns_w" world "$bin" world "${common[@]}" "${sec_world[@]}" --listen "$world_ep" \
        --resume-grace-s 30 "${world_flags[@]}"
    world_pid=$last_pid
}
start_world
# The world takes joins once its port is open (it declares its keys first; a few seconds
# at most for a small swarm).
for _ in $(seq 1 600); do
    ip netns exec "$ns_w" bash -c "exec 3<>/dev/tcp/10.77.0.1/7447" 2>/dev/null && break
    sleep 0.1
done

on "$ns_m" monitor "$bin" monitor "${common[@]}" "${sec_monitor[@]}" --connect "$world_ep" \
    --out "$out"
monitor_pid=$last_pid

# Agents of host k (1 or 2): robots lo..hi-1, connected to the world's router or to their
# host's own router.
start_agents() {
    local k="$1" lo="$2" hi="$3" ns="$4" addr="$5" ep="$world_ep"
    if [ "$topology" = routers ]; then
        # The router's link to the world has the agents' lease, so that a cut link is
        # noticed as fast as a cut agent would be.
        on "$ns" "zenohd-$k" "$zenohd" --no-multicast-scouting \
            --listen "tcp/$addr:7447" --connect "$world_ep" \
            --cfg "transport/link/tx/lease:$lease_ms" --cfg "plugins_loading/enabled:false"
        ep="tcp/$addr:7447"
    fi
    local flags=(--ids "$lo..$hi" --lease-ms "$lease_ms")
    [ "$agent_state" = 1 ] && flags+=(--state-dir "$out/agent-state-$k")
    if [ "$secure" = 1 ] || [ "$per_agent" = 1 ]; then
        # One process per robot; with --secure each is its own user, with its own
        # credentials.
        for id in $(seq "$lo" $((hi - 1))); do
            local own=(--id "$id" --lease-ms "$lease_ms")
            [ "$secure" = 1 ] && own+=(--config "$out/secure/agent-$id.json5")
            [ "$agent_state" = 1 ] && own+=(--state-dir "$out/agent-state-$k")
            on "$ns" "agent-$id" "$bin" agent "${common[@]}" "${own[@]}" --connect "$ep"
            if [ "$k" = 1 ]; then host1_pids+=("$last_pid"); fi
        done
    else
        on "$ns" "agents-$k" "$bin" agent "${common[@]}" "${flags[@]}" --connect "$ep"
        if [ "$k" = 1 ]; then host1_pids+=("$last_pid"); fi
    fi
}
host1_pids=()
start_agents 1 0 "$half" "$ns_a1" 10.77.0.3
start_agents 2 "$half" "$agents" "$ns_a2" 10.77.0.4
t0=$(date +%s.%N)
ms_now() { date +%s%3N; }

# The fault schedule, in the background; each step is written to faults.log with its
# wall-clock time in ms, for the checks that read the run's folder.
faults() {
    local a=()
    [ -n "$cut_at" ] && a+=("$cut_at cut" "$((cut_at + cut_for)) restore")
    [ -n "$restart_at" ] && a+=("$restart_at kill-world" "$((restart_at + 1)) resume-world")
    [ -n "$kill_at" ] && a+=("$kill_at kill-agents")
    printf '%s\n' "${a[@]}" | sort -n | while read -r at what; do
        [ -n "$at" ] || continue
        local wait
        wait=$(awk -v t0="$t0" -v at="$at" -v now="$(date +%s.%N)" 'BEGIN { w = t0 + at - now; print (w > 0 ? w : 0) }')
        sleep "$wait"
        # The time of a step is taken just before it is done: a killed process's agents
        # can be declared dead before the kill command returns.
        local t
        t=$(ms_now)
        case "$what" in
            cut) ip -n "$ns_br" link set "p2-$if_tag" down ;;
            restore) ip -n "$ns_br" link set "p2-$if_tag" up ;;
            kill-world) kill -KILL "$world_pid" 2>/dev/null || true ;;
            kill-agents) for p in "${host1_pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done ;;
            resume-world) ;;
        esac
        echo "$t $what" >>"$out/faults.log"
        [ "$what" = resume-world ] && echo "$t resume-world" >"$out/.resume"
    done
}
: >"$out/faults.log"
if [ -n "$cut_at$restart_at$kill_at" ]; then
    faults &
    pids+=($!)
fi

# Wait for the monitor (it ends when the world has finished and it has written its files);
# restart the world when the schedule says so.
limit=$(( $(date +%s) + 1800 ))
while kill -0 "$monitor_pid" 2>/dev/null; do
    if [ -f "$out/.resume" ]; then
        rm -f "$out/.resume"
        while kill -0 "$world_pid" 2>/dev/null; do sleep 0.05; done
        start_world
    fi
    [ "$(date +%s)" -lt "$limit" ] || die "the run did not end within 30 min"
    sleep 0.2
done

python3 - "$out" "$topology" "$agents" "$t0" <<'EOF'
import json, sys
out, topology, agents, t0 = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
s = json.load(open(f"{out}/summary.json"))
rate = s.get("wall", {}).get("ticks_per_s", 0)
print(f"multihost {topology}: {agents} agents on 2 hosts, "
      f"{'finished' if s['finished'] else 'NOT finished'}, {s['ticks']} ticks at {rate:.1f} ticks/s, "
      f"collected {s['trash_collected_total']} of {s['trash_initial_total'] + s['trash_added_total']}, "
      f"deaths {len(s['deaths'])}, rejoins {s['rejoins']}, missed commands {s['missed_commands']} "
      f"({out})")
sys.exit(0 if s["finished"] else 1)
EOF
