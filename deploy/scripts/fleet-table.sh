#!/usr/bin/env bash
# Re-measures the fleet tables of docs/results.md ("Fleet on one host"):
# for each row, `bestshot sim` over seeds 1..5 (or SEEDS), REPS repetitions
# each, and prints one markdown row per configuration.
#
#   deploy/scripts/fleet-table.sh OUT [REPS] [BIN]
#   ROWS="fleet-district:8: ..." deploy/scripts/fleet-table.sh OUT      # other rows
#   EXTRA="--stop-at-coverage 0.95" deploy/scripts/fleet-table.sh OUT   # the judge's stop
#   SEEDS="$(seq -s ' ' 1 10)" deploy/scripts/fleet-table.sh OUT         # other seeds
#   SCENARIOS=DIR deploy/scripts/fleet-table.sh OUT   # scenario files from DIR
#
# REPS defaults to 1: lockstep runs are deterministic since issue 16 (one
# seed, one mission); before, 3 (15 runs per row). BIN defaults to
# target/release/bestshot. A row is SCENARIO:ROBOTS:FLAG.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=$1
reps=${2:-1}
bin=${3:-target/release/bestshot}
rows=${ROWS:-"paper-2d:1: paper-2d:4: paper-2d:4:--shared-start fleet-campus:1: fleet-campus:4:"}
extra=${EXTRA:-}
seeds=${SEEDS:-"1 2 3 4 5"}
scenarios=${SCENARIOS:-deploy/scenarios}
mkdir -p "$out"
for row in $rows; do
    IFS=: read -r scenario robots flag <<<"$row"
    for rep in $(seq 1 "$reps"); do
        for seed in $seeds; do
            dir="$out/$scenario-$robots${flag:+-shared}-s$seed-r$rep"
            # shellcheck disable=SC2086
            "$bin" sim --scenario "$scenarios/$scenario.toml" --robots "$robots" --seed "$seed" $flag $extra \
                --out "$dir" >/dev/null 2>"$dir.log" || { echo "failed: $dir.log" >&2; exit 1; }
        done
    done
    echo "== $scenario $robots $flag done" >&2
done
python3 - "$out" <<'PY'
import glob, json, os, sys
out = sys.argv[1]
groups = {}
for f in sorted(glob.glob(f"{out}/*/report.json")):
    name = os.path.basename(os.path.dirname(f))
    key = name.rsplit("-s", 1)[0]
    groups.setdefault(key, []).append(json.load(open(f)))
def within(a, b):
    # Region a is b or a part split from it (coordinator/src/lib.rs: the
    # low 8 bits name the base region, the rest its heap index minus one).
    if a & 0xff != b & 0xff:
        return False
    ha, hb = (a >> 8) + 1, (b >> 8) + 1
    while ha > hb:
        ha //= 2
    return ha == hb
def held_twice(r):
    # Replays the assignment history: a region (or a region and a part of
    # it) held by two agents at once.
    holder = {}
    for a in r["assignments"]:
        holder.pop(a["agent"], None)
        if a["region"] is not None:
            if any(within(a["region"], h) or within(h, a["region"]) for h in holder.values()):
                return 1
            holder[a["agent"]] = a["region"]
    return 0
print("| scenario | starts | robots | runs | mission time (s), mean (min-max) | photos, mean | duplicate photos, mean | total path (m), mean | coverage, mean (min) | collisions | regions held twice | wall (s), mean | x real time, mean | fleet kB per robot per s |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for key, rs in groups.items():
    shared = key.endswith("-shared")
    parts = key.replace("-shared", "").rsplit("-", 1)
    scenario, robots = parts[0], int(parts[1])
    starts = "-" if robots == 1 else ("shared" if shared else "staged")
    t = [r["mission_time_s"] for r in rs]
    mean = lambda xs: sum(xs) / len(xs)
    print(f"| {scenario} | {starts} | {robots} | {len(rs)} | {mean(t):.1f} ({min(t):.1f}-{max(t):.1f}) | "
          f"{mean([len(r['photos']) for r in rs]):.1f} | {mean([r['duplicate_photos'] for r in rs]):.1f} | "
          f"{mean([r['path_length_m'] for r in rs]):.0f} | {mean([r['coverage'] for r in rs]):.3f} ({min(r['coverage'] for r in rs):.3f}) | "
          f"{sum(r['collisions'] for r in rs)} | {sum(held_twice(r) for r in rs)} | "
          f"{mean([r['wall_time_s'] for r in rs]):.1f} | {mean([r['mission_time_s'] / r['wall_time_s'] for r in rs]):.1f} | "
          f"{mean([mean([x['fleet_bytes_per_s'] for x in r['robots']]) for r in rs]) / 1000:.2f} |")
PY
