#!/usr/bin/env bash
# A mission across hosts (see lib.sh) under one network fault, then its
# checks and measurements (check.py):
#
#   late-joiner     a third robot starts 20 s of mission time in, after
#                   the fleet's first photo; it must hold the others' map
#                   and coverage, and photograph none of what they covered
#                   as if it were new before it had heard their photos
#   partition       robot-1's link is cut for longer than the lease, then
#                   healed; robots have routers of their own
#   router-restart  the base station's router is killed (SIGKILL) mid-
#                   mission and started again; every client reconnects
#   loss            10 % of the packets on robot-1's link are dropped
#                   (nftables), for the whole mission
#   flood           with robot-1's identity, `bestshot flood` publishes
#                   every message of r1's agent 10 times: the others keep
#                   their liveliness and bounded memory, and count drops
#
# Every mission must complete with coverage >= 0.95, no region held twice
# and every photo the cameras took on record exactly once.
#
#   tests/netns/faults.sh SCENARIO [OUT]   (BESTSHOT=path/to/bestshot)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BESTSHOT:-$root/target/release/bestshot}
scenario=${1:?usage: faults.sh late-joiner|partition|router-restart|loss|flood [OUT]}
out=$(realpath -m "${2:-$root/target/netns-$scenario}")
. "$root/tests/netns/lib.sh"
netns_check

robots=2
routers=false
scale=4
case "$scenario" in
    late-joiner) robots=3 ;;
    partition) routers=true; scale=2 ;;
    router-restart) scale=2 ;;
    loss) command -v nft >/dev/null || fail "nft (nftables) is needed to drop packets" ;;
    flood) ;;
    *) fail "unknown scenario $scenario" ;;
esac
hostlist=(base=10.77.0.1 viewer=10.77.0.20)
for k in $(seq 0 $((robots - 1))); do hostlist+=("robot-$k=10.77.0.$((10 + k))"); done
netns_start "${hostlist[@]}"
netns_fleet "$robots" "$routers"
ids=$(seq -s, -f 'r%g' 0 $((robots - 1)))
if [ "$scenario" = loss ]; then
    # Both directions of robot-1's link, inside its host.
    on robot-1 nft add table inet lossy
    on robot-1 nft add chain inet lossy in '{ type filter hook input priority 0; }'
    on robot-1 nft add chain inet lossy out '{ type filter hook output priority 0; }'
    on robot-1 nft add rule inet lossy in iifname eth0 numgen random mod 100 '<' 10 counter drop
    on robot-1 nft add rule inet lossy out oifname eth0 numgen random mod 100 '<' 10 counter drop
fi
start_base
first=$robots
[ "$scenario" = late-joiner ] && first=$((robots - 1))
for k in $(seq 0 $((first - 1))); do start_robot "$k" "$scale"; done
start_judge "$ids"
events="{}"
case "$scenario" in
    late-joiner)
        # 20 s of mission time after the others start (they start once the
        # judge sees them and the coordinator; the agents come up in ~1 s),
        # and not before the base station has a photo on record: the judge
        # waits for the whole fleet, and must still judge what was taken
        # before it saw the late joiner.
        sleep $(python3 -c "print(1 + 20 / $scale)")
        for _ in $(seq 150); do
            query_base
            [ "$(python3 -c "import json; print(len(json.load(open('$out/photos.json'))['photos']))")" -ge 1 ] && break
            sleep 0.2
        done
        t=$(now)
        start_robot $((robots - 1)) "$scale"
        events="{\"late\": \"r$((robots - 1))\", \"started_late\": $t}"
        ;;
    partition)
        sleep 6
        port=$(switch_port robot-1)
        t0=$(now)
        ip -n "$tag-sw" link set "$port" down
        echo "partition: robot-1 cut off at $t0"
        sleep 8
        t1=$(now)
        ip -n "$tag-sw" link set "$port" up
        echo "partition: healed at $t1"
        events="{\"robot\": \"r1\", \"cut\": $t0, \"healed\": $t1}"
        ;;
    router-restart)
        sleep 6
        t0=$(now)
        kill -KILL "$router_pid"
        echo "router-restart: router killed at $t0"
        sleep 2
        t1=$(now)
        start_router
        echo "router-restart: router started again at $t1"
        events="{\"killed\": $t0, \"restarted\": $t1}"
        ;;
    loss) events="{\"robot\": \"r1\"}" ;;
    flood)
        bg robot-1 "$bin" flood --config "$out/hosts/robot-1/agent.toml" --times 10 2> "$out/logs/flood.log" &
        flood_pid=$!
        pids+=("$flood_pid")
        ;;
esac
wait "$judge_pid" || fail "the judge failed or the mission did not end within 600 s"
if [ "$scenario" = loss ]; then
    dropped=$(on robot-1 nft list table inet lossy | grep -o 'packets [0-9]*' | awk '{s += $2} END {print s}')
    events="{\"robot\": \"r1\", \"dropped\": $dropped}"
fi
if [ "$scenario" = flood ]; then
    kill -TERM "$flood_pid" 2>/dev/null || true
    sleep 0.5
    sent=$(grep -o '[0-9]* messages sent' "$out/logs/flood.log" | awk '{print $1}' | tail -1)
    events="{\"robot\": \"r1\", \"sent\": ${sent:-0}, \"peak_kb\": {\"r0\": $(peak_kb "${agent_pids[0]}"), \"coordinator\": $(peak_kb "$coordinator_pid"), \"router\": $(peak_kb "$router_pid")}}"
fi
echo "$events" > "$out/events.json"
query_base
# The simulated robots write what their cameras took when they stop.
pkill -TERM -f "sim-robot --config $out/hosts/" || true
for _ in $(seq 50); do
    [ "$(ls "$out"/hosts/robot-*/r*.json 2>/dev/null | wc -l)" -ge "$robots" ] && break
    sleep 0.2
done
python3 "$root/tests/netns/check.py" "$out" "$scenario"
