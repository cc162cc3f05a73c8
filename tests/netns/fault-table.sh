#!/usr/bin/env bash
# The fault table of docs/results.md: each scenario of faults.sh RUNS times
# (and the fault-free cross-host mission), then one markdown row per
# scenario, mean (min-max) over the runs.
#
#   tests/netns/fault-table.sh [RUNS] [OUT]
set -uo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
runs=${1:-3}
out=$(realpath -m "${2:-$root/target/fault-table}")
mkdir -p "$out"
: > "$out/rows.jsonl"
for s in cross-host late-joiner partition router-restart loss flood; do
    for i in $(seq "$runs"); do
        if [ "$s" = cross-host ]; then
            bash "$root/tests/netns/cross-host.sh" "$out/$s-$i" > "$out/$s-$i.log" 2>&1
        else
            bash "$root/tests/netns/faults.sh" "$s" "$out/$s-$i" > "$out/$s-$i.log" 2>&1
        fi
        echo "$s run $i: exit $?"
        grep '^row: ' "$out/$s-$i.log" | sed 's/^row: //' >> "$out/rows.jsonl"
    done
done
python3 - "$out/rows.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
def cell(vals, fmt):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    m = sum(vals) / len(vals)
    return f"{fmt.format(m)} ({fmt.format(min(vals))}-{fmt.format(max(vals))})"
print("| fault | runs | detected after (s) | converged after (s) | coverage | photos | duplicate photos | records lost | mission (s) | wall (s) |")
print("|---|---|---|---|---|---|---|---|---|---|")
for s in dict.fromkeys(r["scenario"] for r in rows):
    rs = [r for r in rows if r["scenario"] == s]
    c = lambda k, f: cell([r[k] for r in rs], f)
    print(f"| {s} | {len(rs)} | {c('detect_s', '{:.1f}')} | {c('converge_s', '{:.2f}')} | {c('coverage', '{:.3f}')} | "
          f"{c('photos', '{:.1f}')} | {c('duplicates', '{:.1f}')} | {c('records_lost', '{:.0f}')} | "
          f"{c('mission_s', '{:.0f}')} | {c('wall_s', '{:.0f}')} |")
PY
