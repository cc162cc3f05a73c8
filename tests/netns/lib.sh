# Shared by the network-namespace tests (sourced): one namespace per host,
# joined by veth pairs to a bridge in a namespace of its own, every link
# mutual TLS through the base station's router with access control on,
# configured by `bestshot certs` and `bestshot deploy` from a fleet file.
# The caller sets: root (the repository), bin (the bestshot binary), out
# (an absolute output directory). `netns_start` traps EXIT: every
# namespace and process of the run goes, whatever happens.

fail() { echo "netns test: $*" >&2; exit 1; }

netns_check() {
    [ "$(id -u)" = 0 ] || fail "must run as root to make network namespaces (ip netns)"
    command -v ip >/dev/null || fail "ip (iproute2) is not installed"
    [ -x "$bin" ] || fail "$bin is not built (cargo build --release --bin bestshot)"
    command -v python3 >/dev/null || fail "python3 is needed to check the report"
}

# netns_start HOST=ADDR ...: the namespaces, the bridge, the cleanup.
netns_start() {
    tag=bs$(( ($$ + RANDOM) % 100000 ))
    hosts=()
    addrs=()
    pids=()
    trap netns_cleanup EXIT
    rm -rf "$out"
    mkdir -p "$out/logs"
    ip netns add "$tag-sw" || fail "cannot make a network namespace (ip netns add): is this kernel built with network namespaces?"
    ip -n "$tag-sw" link add br0 type bridge
    ip -n "$tag-sw" link set br0 up
    local i=0
    for pair in "$@"; do
        local h=${pair%%=*} a=${pair#*=}
        hosts+=("$h")
        addrs+=("$a")
        ip netns add "$tag-$h"
        ip link add "${tag}v${i}a" type veth peer name "${tag}v${i}b"
        ip link set "${tag}v${i}a" netns "$tag-$h"
        ip link set "${tag}v${i}b" netns "$tag-sw"
        ip -n "$tag-$h" link set "${tag}v${i}a" name eth0
        ip -n "$tag-$h" addr add "$a/24" dev eth0
        ip -n "$tag-$h" link set eth0 up
        ip -n "$tag-$h" link set lo up
        ip -n "$tag-sw" link set "${tag}v${i}b" master br0
        ip -n "$tag-sw" link set "${tag}v${i}b" up
        i=$((i + 1))
    done
}

netns_cleanup() {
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

on() { local h=$1; shift; ip netns exec "$tag-$h" "$@"; }
# In the background, `exec`: $! is then the process itself, not a subshell.
bg() { local h=$1; shift; exec ip netns exec "$tag-$h" "$@"; }

# The bridge-side end of HOST's link (to cut it, or to count its bytes).
switch_port() {
    local i
    for i in "${!hosts[@]}"; do [ "${hosts[$i]}" = "$1" ] && echo "${tag}v${i}b" && return; done
    fail "no host $1"
}

# netns_fleet ROBOTS ROUTERS: the fleet file for robots r0..r(ROBOTS-1) on
# hosts robot-K at 10.77.0.(10+K), a base station at 10.77.0.1, a viewer
# `ops`; ROUTERS=true gives each robot a router of its own (its agent and
# vehicle keep talking when its radio link drops). Then certificates and
# the per-host deployment.
netns_fleet() {
    local n=$1 routers=$2
    fleet="netns-$tag"
    {
        echo "fleet = \"$fleet\""
        echo "mission = \"$root/deploy/missions/paper-2d.toml\""
        echo "binary = \"$bin\""
        echo "install_dir = \"$out/hosts/{host}\""
        echo "lease_ms = 3000"
        echo "[base]"
        echo "host = \"base\""
        echo "address = \"10.77.0.1\""
        echo "port = 7447"
        for k in $(seq 0 $((n - 1))); do
            echo "[[robots]]"
            echo "id = \"r$k\""
            echo "host = \"robot-$k\""
            echo "address = \"10.77.0.$((10 + k))\""
            echo "seed = $((k + 1))"
            echo "router = $routers"
        done
        echo "[[viewers]]"
        echo "id = \"ops\""
    } > "$out/fleet.toml"
    "$bin" certs --fleet "$out/fleet.toml" --out "$out/certs" > /dev/null
    "$bin" deploy --fleet "$out/fleet.toml" --certs "$out/certs" --out "$out/hosts" > "$out/logs/deploy.log"
}

# The base station's router (its pid in $router_pid) and coordinator.
start_router() {
    # The router logs why it closes a link (a failure's first clue).
    bg base env RUST_LOG="${RUST_LOG:-info},zenoh_transport::unicast::universal=debug" \
        "$bin" router --config "$out/hosts/base/router.json5" 2>> "$out/logs/router.log" &
    router_pid=$!
    pids+=("$router_pid")
}
start_base() {
    start_router
    bg base "$bin" coordinator --config "$out/hosts/base/coordinator.toml" 2> "$out/logs/coordinator.log" &
    coordinator_pid=$!
    pids+=($!)
}

# start_robot K SCALE: robot K's own router (if it has one), its agent and
# its simulated robot (vehicle, sensor, camera; free-running at SCALE
# times real time), all with the robot's identity.
start_robot() {
    local k=$1 scale=$2 h=robot-$1
    local connect="tls/10.77.0.1:7447"
    if [ -f "$out/hosts/$h/router.json5" ]; then
        bg "$h" "$bin" router --config "$out/hosts/$h/router.json5" 2> "$out/logs/r$k-router.log" &
        pids+=($!)
        connect="tls/localhost:7447"
    fi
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
connect = ["$connect"]
connect_timeout_ms = -1
[zenoh.tls]
root_ca = "$out/hosts/$h/ca.pem"
certificate = "$out/hosts/$h/r$k.pem"
private_key = "$out/hosts/$h/r$k.key"
EOF
    bg "$h" "$bin" agent --config "$out/hosts/$h/agent.toml" 2> "$out/logs/r$k.log" &
    agent_pids[$k]=$!
    pids+=($!)
    bg "$h" "$bin" sim-robot --config "$out/hosts/$h/sim-robot.toml" 2> "$out/logs/r$k-robot.log" &
    pids+=($!)
}

# start_judge ROBOTS: the judge (ground truth) on the viewer host, in the
# background (its pid in $judge_pid); it ends the mission.
start_judge() {
    timeout 600 ip netns exec "$tag-viewer" "$bin" judge --scenario "$root/deploy/scenarios/paper-2d.toml" \
        --fleet "$fleet" --robots "$1" --zenoh "$out/hosts/viewer-ops/zenoh.toml" --out "$out/judge" \
        2> "$out/logs/judge.log" &
    judge_pid=$!
}

# What the base station recorded, asked for as a viewer.
query_base() {
    on viewer "$bin" status --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" --topic photos > "$out/photos.json" \
        2> "$out/logs/status.log"
    on viewer "$bin" status --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" --topic fleet --json > "$out/fleet.json" \
        2>> "$out/logs/status.log"
    on viewer "$bin" status --fleet "$fleet" --zenoh "$out/hosts/viewer-ops/zenoh.toml" > "$out/status.txt" 2>> "$out/logs/status.log"
}

now() { date +%s.%N; }

# The peak resident memory of a process, kB.
peak_kb() { awk '/VmHWM/ { print $2 }' "/proc/$1/status" 2>/dev/null || echo 0; }
