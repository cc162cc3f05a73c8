#!/usr/bin/env bash
# Runs `bestshot run --seed 1` for every scenario and strategy of
# docs/results.md and compares each report.json with the one in a reference
# directory, field by field, wall time aside.
#
#   deploy/scripts/compare-runs.sh record DIR [BIN]    # write DIR/<scenario>-<strategy>/report.json
#   deploy/scripts/compare-runs.sh compare REF NEW     # exit 1 if any report differs
#
# BIN defaults to target/release/bestshot. Old binaries call the strategy
# option --planner and the report's field "planner"; both are accepted.
set -euo pipefail
cd "$(dirname "$0")/../.."
scenarios="paper-2d paper-3d paper-3d-all-faces t-obstacle slash-obstacle house-mesh"
strategies="bestshot orbit frontier"
case "${1:-}" in
record)
    dir=$2
    bin=${3:-target/release/bestshot}
    flag=--strategy
    "$bin" run --help | grep -q -- '--strategy' || flag=--planner
    for s in $scenarios; do
        for p in $strategies; do
            echo "== $s $p"
            "$bin" run --scenario "deploy/scenarios/$s.toml" "$flag" "$p" --seed 1 --out "$dir/$s-$p" 2>"$dir.$s-$p.log" >/dev/null \
                || { echo "failed: see $dir.$s-$p.log" >&2; exit 1; }
        done
    done
    ;;
compare)
    python3 - "$2" "$3" $scenarios -- $strategies <<'PY'
import json, sys
ref, new = sys.argv[1], sys.argv[2]
rest = sys.argv[3:]
cut = rest.index("--")
scenarios, strategies = rest[:cut], rest[cut + 1:]
def load(d, s, p):
    r = json.load(open(f"{d}/{s}-{p}/report.json"))
    r.pop("wall_time_s", None)
    if "planner" in r:
        r["strategy"] = r.pop("planner")
    return r
bad = 0
for s in scenarios:
    for p in strategies:
        a, b = load(ref, s, p), load(new, s, p)
        if a == b:
            print(f"same      {s:20} {p:9} photos {len(a['photos']):3} coverage {a['coverage']:.4f}")
        else:
            bad += 1
            keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            print(f"DIFFERENT {s:20} {p:9} fields {keys}")
print(f"{18 - bad if len(scenarios) * len(strategies) == 18 else '?'} same, {bad} different")
sys.exit(1 if bad else 0)
PY
    ;;
*)
    sed -n '2,10p' "$0"
    exit 2
    ;;
esac
