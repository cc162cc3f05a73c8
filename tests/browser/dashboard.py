"""The dashboard in a real browser: Debian's Chromium, driven by its
ChromeDriver over the W3C WebDriver protocol (plain HTTP and JSON, so
nothing but the Python standard library is needed).

    python3 tests/browser/dashboard.py BESTSHOT OUT [--robots N] [--scenario FILE] [--screenshot FILE]

Runs `BESTSHOT sim --robots N --dashboard` (4 robots by default), loads the
page once the mission is over and the fleet is held up, and checks:

- the page shows every robot;
- the coverage it shows equals `bestshot status --json`'s;
- the map canvas is not blank (pixels of its screenshot);
- a photo thumbnail loads, and a click opens the photo with its metrics;
- the browser's console has no errors (and, so that this check can fail,
  that an image the server refuses does show up there).

Exit status 0 when every check holds. The sim runs in a process group of
its own, killed at the end whatever happens.
"""
import argparse, base64, json, os, shutil, signal, socket, struct, subprocess, sys, time, urllib.request, zlib

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--window-size=1400,1250", "--hide-scrollbars"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http(method, url, body=None, timeout=60):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


class Driver:
    """A ChromeDriver session."""

    def __init__(self, port, user_data):
        self.base = f"http://127.0.0.1:{port}"
        caps = {"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": shutil.which("chromium") or "/usr/bin/chromium",
                                   "args": CHROMIUM_ARGS + [f"--user-data-dir={user_data}"]},
            "goog:loggingPrefs": {"browser": "ALL"},
        }}}
        status, body = http("POST", f"{self.base}/session", caps)
        if status != 200:
            raise RuntimeError(f"chromedriver refused a session: {status} {body[:500]!r}")
        self.sid = json.loads(body)["value"]["sessionId"]

    def call(self, method, path, body=None):
        status, raw = http(method, f"{self.base}/session/{self.sid}{path}", body)
        value = json.loads(raw)["value"] if raw else None
        if status != 200:
            raise RuntimeError(f"webdriver {method} {path}: {status} {value}")
        return value

    def js(self, script, *args):
        return self.call("POST", "/execute/sync", {"script": script, "args": list(args)})

    def element(self, css):
        v = self.call("POST", "/element", {"using": "css selector", "value": css})
        return next(iter(v.values()))

    def console(self):
        return self.call("POST", "/se/log", {"type": "browser"})

    def quit(self):
        try:
            http("DELETE", f"{self.base}/session/{self.sid}", timeout=10)
        except Exception:
            pass


def png_pixels(data):
    """Decodes an 8-bit RGB or RGBA, non-interlaced PNG: (width, height, rows of pixel tuples)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, width = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        chunk = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", chunk)
            assert depth == 8 and colour in (2, 6) and interlace == 0, (depth, colour, interlace)
            bpp = 3 if colour == 2 else 4
        elif kind == b"IDAT":
            idat += chunk
        pos += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), width * bpp, [], bytearray(width * bpp)
    for y in range(height):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append([tuple(line[i:i + 3]) for i in range(0, stride, bpp)])
        prev = line
    return width, height, rows


def wait(what, limit, f):
    until = time.time() + limit
    while True:
        v = f()
        if v:
            return v
        if time.time() > until:
            raise RuntimeError(f"gave up waiting for {what}")
        time.sleep(0.3)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bestshot")
    ap.add_argument("out")
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--screenshot", help="also save the whole page's screenshot here")
    ap.add_argument("--scenario", help="scenario file (default: the built-in paper-2d)")
    a = ap.parse_args()
    shutil.rmtree(a.out, ignore_errors=True)
    os.makedirs(a.out)
    fleet = f"browser-{os.getpid()}"
    log = open(f"{a.out}/sim.log", "w")
    sim = subprocess.Popen([a.bestshot, "sim", "--robots", str(a.robots), "--fleet", fleet, "--out", f"{a.out}/sim",
                            "--hold", "90", "--dashboard", "--dashboard-listen", "127.0.0.1:0"]
                           + (["--scenario", a.scenario] if a.scenario else []),
                           stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                           env={**os.environ, "RUST_LOG": "info"})
    port = free_port()
    driver_proc = subprocess.Popen([shutil.which("chromedriver") or "/usr/bin/chromedriver", f"--port={port}"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    problems, driver = [], None

    def check(ok, what):
        print(("ok: " if ok else "FAILED: ") + what)
        if not ok:
            problems.append(what)

    try:
        url = wait("the dashboard's URL", 120, lambda: os.path.exists(f"{a.out}/sim/dashboard.txt")
                   and open(f"{a.out}/sim/dashboard.txt").read().strip()).strip()
        endpoint = open(f"{a.out}/sim/endpoint.txt").read().strip()
        print(f"dashboard at {url}, fleet {fleet} on {endpoint}")
        # The mission over, the fleet held up: what the page shows stops changing.
        def mission_over():
            if sim.poll() is not None:
                raise RuntimeError(f"the simulation ended before it held the fleet up: see {a.out}/sim.log")
            return "holding the fleet" in open(f"{a.out}/sim.log").read()
        wait("the end of the mission", 900, mission_over)
        wait("chromedriver", 30, lambda: http("GET", f"http://127.0.0.1:{port}/status", timeout=5)[0] == 200)
        driver = Driver(port, f"{a.out}/chromium-profile")
        driver.call("POST", "/url", {"url": url})
        # Three frames in, the target drawn, and every thumbnail decoded.
        page = wait("the page to fill", 60, lambda: (lambda s: s if s["frames"] >= 3 and s["target"] and s["thumbs"]
                                                     and all(t["done"] for t in s["thumbs"]) else None)(driver.js("""
            const s = window.bestshot;
            return {frames: s.frames, target: !!s.target, map: s.mapVersion,
                    rows: [...document.querySelectorAll('#robots tr[data-robot]')].map(r => r.dataset.robot),
                    coverage: document.getElementById('coverage').dataset.value,
                    thumbs: [...document.querySelectorAll('#gallery img')].map(i => ({src: i.src, done: i.complete, w: i.naturalWidth}))};
        """)))
        robots = [f"r{k}" for k in range(a.robots)]
        check(page["rows"] == robots, f"the robot table shows {page['rows']} (the fleet: {robots})")
        status = json.loads(subprocess.run([a.bestshot, "status", "--fleet", fleet, "--connect", endpoint, "--json"],
                                           capture_output=True, check=True, text=True).stdout)
        check(abs(float(page["coverage"]) - status["coverage"]) < 1e-12,
              f"the page's coverage {page['coverage']} equals status/fleet's {status['coverage']}")
        loaded = [t for t in page["thumbs"] if t["w"] > 0]
        check(len(loaded) == len(page["thumbs"]) == status["photos"],
              f"{len(loaded)} of {len(page['thumbs'])} thumbnails loaded; the fleet took {status['photos']} photos")
        # The map canvas, as the screen shows it.
        shot = base64.b64decode(driver.call("GET", f"/element/{driver.element('#map')}/screenshot"))
        w, h, rows = png_pixels(shot)
        counts = {}
        for row in rows:
            for p in row:
                counts[p] = counts.get(p, 0) + 1
        background = max(counts, key=counts.get)
        drawn = 1 - counts[background] / (w * h)
        free = sum(n for p, n in counts.items() if min(p) >= 245)
        occupied = sum(n for p, n in counts.items() if max(p) < 80)
        target = sum(n for p, n in counts.items() if p[1] > 140 and p[0] < 80 and p[2] < 120)
        check(len(counts) >= 20 and drawn > 0.05 and free > 0.05 * w * h and occupied > 100 and target > 50,
              f"the map is drawn: {w}x{h} px, {len(counts)} colours, {100 * drawn:.0f} % off its commonest colour, "
              f"{100 * free / (w * h):.0f} % free space, {occupied} px of obstacles, {target} px of captured target")
        # A click on a thumbnail opens the photo with its metrics.
        driver.call("POST", f"/element/{driver.element('#gallery figure')}/click", {})
        info = wait("the photo viewer", 10, lambda: driver.js(
            "const v = document.getElementById('viewer'); const i = document.getElementById('viewer-img');"
            "return v.className === 'open' && i.complete && i.naturalWidth > 0 && document.getElementById('viewer-info').textContent;"))
        check("γ_d" in info and "γ_s" in info and "predicted gain" in info and "achieved" in info,
              f"the viewer shows the photo's metrics: {info[:120]!r}")
        if a.screenshot:
            driver.call("POST", "/element/" + driver.element("#viewer") + "/click", {})
            time.sleep(1.5)
            open(a.screenshot, "wb").write(base64.b64decode(driver.call("GET", "/screenshot")))
            print(f"saved {a.screenshot}")
        errors = [e for e in driver.console() if e.get("level") == "SEVERE"]
        check(not errors, f"no console errors: {errors[:5]}")
        # That the check above can fail: an image the server refuses is a console error.
        driver.js("const i = new Image(); i.src = '/api/photo/r0/999999'; document.body.append(i);")
        seen = wait("the refused image in the console", 20,
                    lambda: [e for e in driver.console() if e.get("level") == "SEVERE" and "404" in e.get("message", "")])
        check(bool(seen), f"a refused image shows in the console: {seen[0]['message'][:100]!r}")
    except Exception as e:
        problems.append(f"{type(e).__name__}: {e}")
        print(f"FAILED: {type(e).__name__}: {e}")
    finally:
        if driver:
            driver.quit()
        for p in (sim, driver_proc):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
    if problems:
        print(f"dashboard in Chromium: {len(problems)} problems; the sim's log: {a.out}/sim.log")
        sys.exit(1)
    print("dashboard in Chromium: every check holds")


if __name__ == "__main__":
    main()
