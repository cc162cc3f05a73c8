"""What a viewer's dashboard shows at the end of a netns mission.

    python3 dashboard_check.py URL ROBOTS

Checks that its newest frame names every robot with the coordinator's
status, holds photos, and that the map and one photo's image (fetched by
the dashboard from the robot that took it, across hosts) come back as PNG.
"""
import json, sys, time, urllib.request

url, robots = sys.argv[1].rstrip("/"), int(sys.argv[2])


def get(path):
    with urllib.request.urlopen(url + path, timeout=30) as r:
        return r.read()


until, frame = time.time() + 30, None
while time.time() < until:
    try:
        frame = json.loads(get("/api/frame"))
        if frame.get("status") and len(frame["status"]["agents"]) == robots and frame["photos"] and frame["map_version"]:
            break
    except OSError:
        pass
    time.sleep(0.5)
assert frame and frame.get("status"), f"no fleet status in the dashboard's frame: {frame}"
ids = sorted(a["id"] for a in frame["status"]["agents"])
assert ids == [f"r{k}" for k in range(robots)], ids
assert frame["photos"], "no photo on the dashboard"
p = frame["photos"][0]
image = get(f"/api/photo/{p['source']}/{p['photo']}")
assert image.startswith(b"\x89PNG"), image[:40]
assert get(f"/api/map.png?v={frame['map_version']}").startswith(b"\x89PNG")
print(f"netns: the viewer's dashboard shows {ids}, coverage {frame['status']['coverage']:.3f}, "
      f"{len(frame['photos'])} photos; {p['source']}'s photo {p['photo']} fetched from its robot ({len(image)} B)")
