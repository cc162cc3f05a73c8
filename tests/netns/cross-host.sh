#!/usr/bin/env bash
# A whole mission across hosts: one network namespace per host, joined by
# veth pairs to a bridge, every link mutual TLS through the base station's
# router with access control on, configured by `bestshot certs` and
# `bestshot deploy` from a fleet file.
#
#   base     10.77.0.1   bestshot router, bestshot coordinator
#   robot-0  10.77.0.10  bestshot agent (r0), bestshot sim-robot (r0, free-running)
#   robot-1  10.77.0.11  bestshot agent (r1), bestshot sim-robot (r1, free-running)
#   viewer   10.77.0.20  bestshot judge (ground truth), bestshot status (a viewer's queries)
#
# Checks: coverage >= 0.95 against ground truth, no region held by two
# robots at once, every photo a camera took is on record at the base
# station. Removes its namespaces and processes even when it fails. Needs
# root and `ip` (iproute2); says so and fails if either is missing.
#
#   tests/netns/cross-host.sh [OUT]      (BESTSHOT=path/to/bestshot to choose the binary)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BESTSHOT:-$root/target/release/bestshot}
out=$(realpath -m "${1:-$root/target/netns}")   # absolute: the configs name their files by it
scale=${TIME_SCALE:-4}
fail() { echo "netns test: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || fail "must run as root to make network namespaces (ip netns)"
command -v ip >/dev/null || fail "ip (iproute2) is not installed"
[ -x "$bin" ] || fail "$bin is not built (cargo build --release --bin bestshot)"
command -v python3 >/dev/null || fail "python3 is needed to check the report"

tag=bs$(( $$ % 100000 ))
hosts=(base robot-0 robot-1 viewer)
addrs=(10.77.0.1 10.77.0.10 10.77.0.11 10.77.0.20)
pids=()
cleanup() {
    local status=$?
    for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    sleep 1
    for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
    # Anything still running from this run's hosts (a safety net).
    pkill -KILL -f "$out/hosts/" 2>/dev/null || true
    for h in "${hosts[@]}"; do ip netns del "$tag-$h" 2>/dev/null || true; done
    ip netns del "$tag-sw" 2>/dev/null || true
    if [ "$status" != 0 ]; then
        echo "netns test FAILED (status $status); logs in $out/logs:" >&2
        for f in "$out"/logs/*.log; do echo "--- $f" >&2; tail -n 15 "$f" >&2 || true; done
    fi
    exit "$status"
}
trap cleanup EXIT

rm -rf "$out"
mkdir -p "$out/logs"
ip netns add "$tag-sw" || fail "cannot make a network namespace (ip netns add): is this kernel built with network namespaces?"
ip -n "$tag-sw" link add br0 type bridge
ip -n "$tag-sw" link set br0 up
for i in "${!hosts[@]}"; do
    h=${hosts[$i]}
    ip netns add "$tag-$h"
    ip link add "${tag}v${i}a" type veth peer name "${tag}v${i}b"
    ip link set "${tag}v${i}a" netns "$tag-$h"
    ip link set "${tag}v${i}b" netns "$tag-sw"
    ip -n "$tag-$h" link set "${tag}v${i}a" name eth0
    ip -n "$tag-$h" addr add "${addrs[$i]}/24" dev eth0
    ip -n "$tag-$h" link set eth0 up
    ip -n "$tag-$h" link set lo up
    ip -n "$tag-sw" link set "${tag}v${i}b" master br0
    ip -n "$tag-sw" link set "${tag}v${i}b" up
done
on() { local h=$1; shift; ip netns exec "$tag-$h" "$@"; }
# In the background, `exec`: $! is then the process itself, not a subshell.
bg() { local h=$1; shift; exec ip netns exec "$tag-$h" "$@"; }

fleet="netns-$tag"
cat > "$out/fleet.toml" <<EOF
fleet = "$fleet"
mission = "$root/deploy/missions/paper-2d.toml"
binary = "$bin"
install_dir = "$out/hosts/{host}"
lease_ms = 3000
[base]
host = "base"
address = "10.77.0.1"
port = 7447
[[robots]]
id = "r0"
host = "robot-0"
address = "10.77.0.10"
seed = 1
[[robots]]
id = "r1"
host = "robot-1"
address = "10.77.0.11"
seed = 2
[[viewers]]
id = "ops"
EOF
"$bin" certs --fleet "$out/fleet.toml" --out "$out/certs" > /dev/null
"$bin" deploy --fleet "$out/fleet.toml" --certs "$out/certs" --out "$out/hosts" > "$out/logs/deploy.log"

# The base station.
# The router logs why it closes a link (a failure's first clue).
bg base env RUST_LOG="${RUST_LOG:-info},zenoh_transport::unicast::universal=debug" \
    "$bin" router --config "$out/hosts/base/router.json5" 2> "$out/logs/router.log" &
pids+=($!)
bg base "$bin" coordinator --config "$out/hosts/base/coordinator.toml" 2> "$out/logs/coordinator.log" &
pids+=($!)
# The robots: the agent and the simulated robot, both with the robot's identity.
for k in 0 1; do
    h=robot-$k
    cat > "$out/hosts/$h/sim-robot.toml" <<EOF
fleet = "$fleet"
id = "r$k"
scenario = "$root/deploy/scenarios/paper-2d.toml"
time_scale = $scale
photos = "$out/hosts/$h/photos"
seed = $((k + 1))
[zenoh]
mode = "client"
listen = []
connect = ["tls/10.77.0.1:7447"]
connect_timeout_ms = -1
[zenoh.tls]
root_ca = "$out/hosts/$h/ca.pem"
certificate = "$out/hosts/$h/r$k.pem"
private_key = "$out/hosts/$h/r$k.key"
EOF
    bg "$h" "$bin" agent --config "$out/hosts/$h/agent.toml" 2> "$out/logs/r$k.log" &
    pids+=($!)
done
# The simulated robots, on their own clocks; the judge waits for the
# agents and the coordinator, and ends the mission.
for k in 0 1; do
    bg "robot-$k" "$bin" sim-robot --config "$out/hosts/robot-$k/sim-robot.toml" 2> "$out/logs/r$k-robot.log" &
    pids+=($!)
done
timeout 600 ip netns exec "$tag-viewer" "$bin" judge --scenario "$root/deploy/scenarios/paper-2d.toml" \
    --fleet "$fleet" --robots r0,r1 --zenoh "$out/hosts/viewer-ops/zenoh.toml" --out "$out/judge" \
    2> "$out/logs/judge.log" || fail "the judge failed or the mission did not end within 600 s"
# What crossed each robot's link (TLS, Zenoh framing and all).
for k in 0 1; do
    on "robot-$k" cat /sys/class/net/eth0/statistics/tx_bytes > "$out/r$k.tx_bytes"
    on "robot-$k" cat /sys/class/net/eth0/statistics/rx_bytes > "$out/r$k.rx_bytes"
done
# What the base station recorded, asked for as a viewer.
on viewer "$bin" status --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" --topic photos > "$out/photos.json" \
    2> "$out/logs/status.log"
on viewer "$bin" status --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" > "$out/status.txt" 2>> "$out/logs/status.log"
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
r = json.load(open(f"{out}/judge/report.json"))
base = json.load(open(f"{out}/photos.json"))["photos"]
taken = r["photos"]
print(f"netns: coverage {r['coverage']:.3f}, {len(taken)} photos taken, {len(base)} on record at the base station, "
      f"{r['mission_time_s']:.0f} s mission, {r['wall_time_s']:.0f} s wall")
for k in (0, 1):
    tx, rx = (int(open(f"{out}/r{k}.{d}_bytes").read()) for d in ("tx", "rx"))
    print(f"netns: r{k} link: sent {tx} B, received {rx} B over the whole run; "
          f"{tx / r['wall_time_s']:.0f} B/s sent per real second, {tx / max(r['mission_time_s'], 1e-9):.0f} B per mission second")
assert r["coverage"] >= 0.95, f"coverage {r['coverage']}: {r['end_reason']}"
assert taken, "no photo"
on_record = {(p["source"], p["photo"]) for p in base}
for p in taken:
    assert (p["robot"], p["photo"]) in on_record, f"photo {p['robot']}/{p['photo']} is not on record at the base station"
assert len(on_record) == len(taken), f"{len(on_record)} records for {len(taken)} photos"
# No region held by two robots at once.
holder = {}
for a in r["assignments"]:
    holder = {k: v for k, v in holder.items() if v != a["agent"]}
    if a["region"] is not None:
        assert a["region"] not in holder, f"region {a['region']} held by {holder[a['region']]} and {a['agent']}"
        holder[a["region"]] = a["agent"]
for rob in r["robots"]:
    assert rob["photos"] > 0 or rob["path_length_m"] > 1, f"{rob['id']} did nothing"
print("netns: ok")
PY
