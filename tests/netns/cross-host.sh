#!/usr/bin/env bash
# A whole mission across hosts (lib.sh: one network namespace per host,
# every link mutual TLS through the base station's router with access
# control on, configured by `bestshot certs` and `bestshot deploy`):
#
#   base     10.77.0.1   bestshot router, bestshot coordinator
#   robot-0  10.77.0.10  bestshot agent (r0), bestshot sim-robot (r0, free-running)
#   robot-1  10.77.0.11  bestshot agent (r1), bestshot sim-robot (r1, free-running)
#   viewer   10.77.0.20  bestshot judge (ground truth), bestshot status and
#                        bestshot dashboard (a viewer's queries and subscriptions)
#
# Checks (check.py): coverage >= 0.95 against ground truth, no region held
# by two robots at once, every photo a camera took judged and on record at
# the base station once; the viewer's dashboard shows both robots, the map
# and a photo's image fetched from its robot. Measures the bytes on each
# robot's link.
#
#   tests/netns/cross-host.sh [OUT]      (BESTSHOT=path/to/bestshot to choose the binary)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BESTSHOT:-$root/target/release/bestshot}
out=$(realpath -m "${1:-$root/target/netns}")   # absolute: the configs name their files by it
scale=${TIME_SCALE:-4}
. "$root/tests/netns/lib.sh"
netns_check
netns_start base=10.77.0.1 robot-0=10.77.0.10 robot-1=10.77.0.11 viewer=10.77.0.20
netns_fleet 2 false
start_base
for k in 0 1; do start_robot "$k" "$scale"; done
start_judge r0,r1
# A dashboard on the viewer's host, with the viewer's certificate.
bg viewer "$bin" dashboard --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" --listen 127.0.0.1:8090 \
    > /dev/null 2> "$out/logs/dashboard.log" &
pids+=($!)
wait "$judge_pid" || fail "the judge failed or the mission did not end within 600 s"
# What crossed each robot's link (TLS, Zenoh framing and all).
wall=$(python3 -c "import json; print(json.load(open('$out/judge/report.json'))['wall_time_s'])")
mission=$(python3 -c "import json; print(json.load(open('$out/judge/report.json'))['mission_time_s'])")
for k in 0 1; do
    tx=$(on "robot-$k" cat /sys/class/net/eth0/statistics/tx_bytes)
    rx=$(on "robot-$k" cat /sys/class/net/eth0/statistics/rx_bytes)
    python3 -c "print(f'netns: r$k link: sent $tx B, received $rx B over the whole run; {$tx / $wall:.0f} B/s sent per real second, {$tx / max($mission, 1e-9):.0f} B per mission second')"
done
query_base
on viewer python3 "$root/tests/netns/dashboard_check.py" http://127.0.0.1:8090 2 || fail "the viewer's dashboard"
pkill -TERM -f "sim-robot --config $out/hosts/" || true
for _ in $(seq 50); do
    [ "$(ls "$out"/hosts/robot-*/r*.json 2>/dev/null | wc -l)" -ge 2 ] && break
    sleep 0.2
done
python3 "$root/tests/netns/check.py" "$out" cross-host
