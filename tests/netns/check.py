"""Checks and measurements of a netns run (used by cross-host.sh and faults.sh).

    python3 check.py OUT SCENARIO [key=value ...]

OUT holds judge/report.json, judge/timeline.jsonl, photos.json, fleet.json,
hosts/robot-K/rK.json (each simulated robot's summary) and events.json (what
the script did, with wall-clock times). Prints one JSON row for the fault
table on the last line, after `row: `.
"""
import json, sys, glob, os

out, scenario = sys.argv[1], sys.argv[2]
r = json.load(open(f"{out}/judge/report.json"))
base = json.load(open(f"{out}/photos.json"))["photos"]
fleet = json.load(open(f"{out}/fleet.json"))
timeline = [json.loads(l) for l in open(f"{out}/judge/timeline.jsonl")]
events = json.load(open(f"{out}/events.json")) if os.path.exists(f"{out}/events.json") else {}
cameras = {os.path.basename(f)[:-5]: json.load(open(f)) for f in glob.glob(f"{out}/hosts/robot-*/r*.json")}
states = [e for e in timeline if "agent" in e]
robots = sorted({e["agent"] for e in states})
problems = []

def check(ok, what):
    if not ok:
        problems.append(what)

taken = sum(c["photos"] for c in cameras.values())
judged = [(p["robot"], p["photo"]) for p in r["photos"]]
on_record = [(p["source"], p["photo"]) for p in base]
print(f"{scenario}: coverage {r['coverage']:.3f}, {taken} photos taken by the cameras, {len(judged)} judged, "
      f"{len(on_record)} on record at the base station, {r['duplicate_photos']} duplicates, "
      f"{r['mission_time_s']:.0f} s mission, {r['wall_time_s']:.0f} s wall")
check(r["coverage"] >= 0.95, f"coverage {r['coverage']}: {r['end_reason']}")
check(len(cameras) == len(robots) or not cameras, f"summaries from {sorted(cameras)} for robots {robots}")
# Every photo a camera took reaches the judge and the base station's record, once.
check(len(set(judged)) == len(judged), f"a photo judged twice: {judged}")
check(len(set(on_record)) == len(on_record), f"a record twice at the base station: {on_record}")
check(set(judged) == set(on_record), f"judged {sorted(set(judged) - set(on_record))} not on record, "
      f"on record {sorted(set(on_record) - set(judged))} not judged")
check(not cameras or taken == len(on_record), f"{taken} photos taken, {len(on_record)} on record")
lost_records = max(0, taken - len(set(on_record)))

# No region held by two robots at once (a release, a lost robot's
# included, is an assignment of no region).
holder = {}
last_epoch = {}
for a in r["assignments"]:
    check(a["epoch"] > last_epoch.get(a["agent"], 0), f"epoch {a['epoch']} for {a['agent']} is not newer")
    last_epoch[a["agent"]] = a["epoch"]
    holder = {k: v for k, v in holder.items() if v != a["agent"]}
    if a["region"] is not None:
        check(a["region"] not in holder, f"region {a['region']} held by {holder.get(a['region'])} and {a['agent']}")
        holder[a["region"]] = a["agent"]
for rob in r["robots"]:
    check(rob["photos"] > 0 or rob["path_length_m"] > 1, f"{rob['id']} did nothing")

def converged_after(t0, agents):
    """Seconds from t0 until every agent holds, of every other, what that one
    had published when it was first heard from after t0 (by their states;
    a robot cut off publishes on, and is heard again after the heal); None
    if never."""
    worst = 0.0
    for b in agents:
        after = [e for e in states if e["agent"] == b and e["unix_s"] >= t0]
        if not after:
            continue
        want = (after[0]["map_seq"], after[0]["photos"])
        for a in agents:
            if a == b:
                continue
            got = next((e["unix_s"] for e in states if e["agent"] == a and e["unix_s"] >= t0 and any(
                h["source"] == b and h["map_seq"] >= want[0] and h["photos"] >= want[1] for h in e["heard"])), None)
            if got is None:
                return None
            worst = max(worst, got - t0)
    return worst

def first(pred, after):
    return next((e["unix_s"] for e in timeline if e["unix_s"] >= after and pred(e)), None)

row = {"scenario": scenario, "coverage": r["coverage"], "photos": len(judged), "duplicates": r["duplicate_photos"],
       "records_lost": lost_records, "mission_s": r["mission_time_s"], "wall_s": r["wall_time_s"],
       "detect_s": None, "converge_s": None}
links = {a["id"]: a["link"] for a in fleet["agents"]}
print(f"{scenario}: links {links}; coordinator {fleet['link']}")

if scenario == "late-joiner":
    late = events["late"]
    # Its first word: its token, or its first state (the judge may not be
    # judging yet when its token appears).
    joined = first(lambda e: late in (e.get("alive"), e.get("agent")), events["started_late"])
    check(joined is not None, f"{late} never came up")
    others = [x for x in robots if x != late]
    # It holds what the others had published when it came up.
    t = None
    if joined is not None:
        t = converged_after(joined, robots)
        check(t is not None, f"{late} never held the others' map and coverage")
        row["converge_s"] = t
    mine = [p for p in r["photos"] if p["robot"] == late]

    def heard_all_before(p):
        """Whether the late joiner, in its last state before photo p (the
        last one that counts fewer of its own photos than p's number plus
        one: the robots' clocks differ, states' wall times do not), had
        heard every photo that each other robot had taken 1 s before."""
        before = [e for e in states if e["agent"] == late and e["photos"] <= p["photo"]]
        if not before:
            return False
        last = before[-1]
        for o in others:
            theirs = [e for e in states if e["agent"] == o and e["unix_s"] <= last["unix_s"] - 1.0]
            taken = theirs[-1]["photos"] if theirs else 0
            heard = next((h["photos"] for h in last["heard"] if h["source"] == o), 0)
            if heard < taken:
                return False
        return True

    # A photo mostly of ground the others had covered is a failure to
    # catch up only if the late joiner did not know it: its own predicted
    # gain (its record at the base station) counted that ground as new,
    # and it had not heard every photo the others had taken by then. A
    # photo it knew would add little new (the best view left) is not; nor
    # is one taken with every earlier photo merged, whose points its
    # belief still held uncovered (where a photo's edge leaves the belief
    # below what the judge counts, a lone robot photographs again too).
    predicted = {p["photo"]: p["predicted_gain"] for p in base if p["source"] == late}
    dup = [dict(p, predicted_gain=predicted.get(p["photo"])) for p in mine
           if 2 * p["already_by_others"] > p["captured_points"]
           and (predicted.get(p["photo"]) is None
                or predicted[p["photo"]] > p["new_points"] + 0.5 * p["already_by_others"])
           and not heard_all_before(p)]
    check(not dup, f"{late} photographed what the others covered, as if it were new: {dup}")
    print(f"late-joiner: {late} up {joined - events['started_late'] if joined else None} s after its start, "
          f"held the fleet's map and coverage {t} s later; {len(mine)} photos, {len(dup)} of covered ground")
elif scenario == "partition":
    cut, healed, who = events["cut"], events["healed"], events["robot"]
    lost = first(lambda e: e.get("lost") == who, cut)
    check(lost is not None and lost < healed, f"{who}'s loss was not noticed during the partition")
    row["detect_s"] = None if lost is None else lost - cut
    # Its region went back into the pool, and it came back under a newer epoch.
    releases = [a for a in r["assignments"] if a["agent"] == who and a["region"] is None]
    check(releases, f"{who}'s region was never released")
    back = first(lambda e: e.get("alive") == who, healed)
    check(back is not None, f"{who} never came back")
    t = converged_after(healed, robots) if back else None
    check(t is not None, "maps and coverage never became equal after the heal")
    row["converge_s"] = t
    print(f"partition: {who} lost {row['detect_s']} s after the cut, back {None if back is None else back - healed} s "
          f"after the heal; all coverage sets equal {t} s after the heal")
elif scenario == "router-restart":
    killed, restarted = events["killed"], events["restarted"]
    check(all(l["reconnects"] >= 1 for l in links.values()), f"an agent did not reconnect: {links}")
    check(fleet["link"]["reconnects"] >= 1, f"the coordinator did not reconnect: {fleet['link']}")
    lost = first(lambda e: "lost" in e, killed)
    row["detect_s"] = None if lost is None else lost - killed
    t = converged_after(restarted, robots)
    check(t is not None, "maps and coverage never became equal after the restart")
    row["converge_s"] = t
    print(f"router-restart: the judge saw a loss {row['detect_s']} s after the kill; all equal {t} s after the restart")
elif scenario == "loss":
    who = events["robot"]
    lost = [e for e in timeline if e.get("lost") == who]
    check(not lost, f"{who}'s liveliness was lost on a lossy link: {lost}")
    print(f"loss: {events.get('dropped')} packets dropped on {who}'s link")
elif scenario == "flood":
    lost = [e for e in timeline if "lost" in e]
    check(not lost, f"liveliness lost during the flood: {lost}")
    check(events.get("sent", 0) > 0, "the flood sent nothing")
    # The flood repeats r1's messages as they come: the copies of its
    # newest state are ignored and counted apart (`copies`), not as drops.
    check(fleet.get("copies", 0) > 0,
          f"the coordinator counted no copy of r1's state: {fleet['link']}, copies {fleet.get('copies')}")
    peak = events.get("peak_kb", {})
    check(all(0 < v < 1 << 20 for v in peak.values()), f"memory beyond 1 GiB (or unread): {peak} kB")
    print(f"flood: {events.get('sent')} extra messages; peak memory {peak} kB; coordinator's link dropped "
          f"{fleet['link']['dropped']} and ignored {fleet.get('copies')} copies, r0's dropped "
          f"{links.get('r0', {}).get('dropped')}")
print("row: " + json.dumps(row))
if problems:
    print("netns " + scenario + " FAILED:\n  " + "\n  ".join(problems))
    sys.exit(1)
print(f"netns {scenario}: ok")
