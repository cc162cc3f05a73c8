"""Does watching a simulation slow it? And how far behind the fleet is the
page's data?

    python3 deploy/scripts/dashboard-load.py BESTSHOT OUT [--pairs 5] [--clients 50] [--robots 4]

Runs `BESTSHOT sim --robots 4` back to back, in turns: with no viewer (no
dashboard at all), and with `--dashboard` and CLIENTS clients on its event
stream from before the mission starts to its end. One client parses every
frame and measures how old the newest data of each working robot is when
the frame arrives (`now - t_ms + age_ms`, one host's clock); the others
read and discard, as browsers elsewhere would (their rendering is not this
host's work). Pair k runs seed 1 + k both ways. Runs of one seed are not
repeatable yet (messages' arrival order), so the summary compares wall
time per simulated second as well as wall time. Prints a JSON summary on
the last line.
"""
import argparse, json, os, selectors, shutil, socket, statistics, subprocess, sys, threading, time


def sse_clients(addr, n, stop, lags):
    """n clients on /api/events; the first parses frames into `lags`."""
    host, port = addr
    sel = selectors.DefaultSelector()
    socks = []
    for k in range(n):
        s = socket.create_connection((host, port))
        s.sendall(f"GET /api/events HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        socks.append(s)
    buf, received = b"", [0] * n
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.2):
            try:
                data = key.fileobj.recv(1 << 16)
            except BlockingIOError:
                continue
            received[key.data] += len(data)
            if key.data != 0:
                continue
            buf += data
            while b"\n\n" in buf:
                event, buf = buf.split(b"\n\n", 1)
                for line in event.split(b"\n"):
                    if line.startswith(b"data: "):
                        now = time.time() * 1000
                        f = json.loads(line[6:])
                        s = f.get("status") or {}
                        working = {a["id"] for a in s.get("agents", []) if a["mode"] != "done" and a["alive"]}
                        ages = [r["age_ms"] for r in f["robots"] if r["id"] in working]
                        if ages:
                            lags.append(now - f["t_ms"] + max(ages))
    for s in socks:
        s.close()
    return received


def run(bestshot, out, robots, clients, seed, scenario):
    shutil.rmtree(out, ignore_errors=True)
    fleet = f"load-{os.getpid()}-{int(time.time() * 1000) % 100000}"
    cmd = [bestshot, "sim", "--robots", str(robots), "--fleet", fleet, "--out", out, "--seed", str(seed)]
    if scenario:
        cmd += ["--scenario", scenario]
    if clients is not None:
        cmd += ["--dashboard", "--dashboard-listen", "127.0.0.1:0"]
    log = open(out + ".log", "w")
    p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    lags, stop, got = [], threading.Event(), {}
    t = None
    if clients:
        until = time.time() + 60
        while not os.path.exists(f"{out}/dashboard.txt"):
            if time.time() > until or p.poll() is not None:
                sys.exit(f"no dashboard: see {out}.log")
            time.sleep(0.05)
        url = open(f"{out}/dashboard.txt").read().strip()
        host, port = url[len("http://"):].rstrip("/").rsplit(":", 1)
        t = threading.Thread(target=lambda: got.update(bytes=sse_clients((host, int(port)), clients, stop, lags)))
        t.start()
    rc = p.wait()
    stop.set()
    if t:
        t.join()
    if rc != 0:
        sys.exit(f"the simulation failed ({rc}): see {out}.log")
    r = json.load(open(f"{out}/report.json"))
    return r, lags, got.get("bytes")


def cpu_seconds(pid):
    """utime + stime of a process, s."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def standalone(bestshot, out, robots, clients, scenario):
    """One run watched by a `bestshot dashboard` process of its own: its CPU
    time over the run, with `clients` on its stream."""
    shutil.rmtree(out, ignore_errors=True)
    fleet = f"cpu-{os.getpid()}"
    cmd = [bestshot, "sim", "--robots", str(robots), "--fleet", fleet, "--out", out, "--hold", "3"]
    if scenario:
        cmd += ["--scenario", scenario]
    sim = subprocess.Popen(cmd, stdout=open(out + ".log", "w"), stderr=subprocess.STDOUT)
    while not os.path.exists(f"{out}/endpoint.txt"):
        time.sleep(0.02)
    endpoint = open(f"{out}/endpoint.txt").read().strip()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dash = subprocess.Popen([bestshot, "dashboard", "--fleet", fleet, "--connect", endpoint,
                             "--listen", f"127.0.0.1:{port}"], stdout=subprocess.DEVNULL, stderr=open(out + ".dash.log", "w"))
    until = time.time() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port)).close()
            break
        except OSError:
            if time.time() > until:
                sys.exit("the dashboard did not come up")
            time.sleep(0.05)
    start, cpu0 = time.time(), cpu_seconds(dash.pid)
    lags, stop, got = [], threading.Event(), {}
    t = threading.Thread(target=lambda: got.update(bytes=sse_clients(("127.0.0.1", port), clients, stop, lags)))
    t.start()
    sim.wait()
    wall, cpu = time.time() - start, cpu_seconds(dash.pid) - cpu0
    stop.set()
    t.join()
    dash.terminate()
    dash.wait()
    return {"clients": clients, "wall_s": round(wall, 2), "dashboard_cpu_s": round(cpu, 3),
            "dashboard_cores": round(cpu / wall, 4), "frames_timed": len(lags)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bestshot")
    ap.add_argument("out")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--scenario", help="scenario file (default: the built-in paper-2d)")
    ap.add_argument("--cpu", action="store_true",
                    help="instead: the CPU a `bestshot dashboard` process of its own spends, with 0 and with CLIENTS clients")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    if a.cpu:
        rows = [standalone(a.bestshot, f"{a.out}/cpu-{c}", a.robots, c, a.scenario) for c in (0, a.clients, 0, a.clients)]
        for r in rows:
            print(json.dumps(r))
        print("summary: " + json.dumps({"dashboard_cores_0_clients": [r["dashboard_cores"] for r in rows if not r["clients"]],
                                        f"dashboard_cores_{a.clients}_clients": [r["dashboard_cores"] for r in rows if r["clients"]]}))
        return
    bare, watched, all_lags, rows = [], [], [], []
    for k in range(a.pairs):
        # In turns, so drift on the machine falls on both alike.
        order = [None, a.clients] if k % 2 == 0 else [a.clients, None]
        for clients in order:
            r, lags, sent = run(a.bestshot, f"{a.out}/run-{k}-{clients or 0}", a.robots, clients, 1 + k, a.scenario)
            # Runs are not repeatable yet (arrival order): compare wall time
            # per simulated second, as well as wall time.
            (watched if clients else bare).append((r["wall_time_s"], r["wall_time_s"] / r["mission_time_s"]))
            all_lags += lags
            row = {"pair": k, "clients": clients or 0, "wall_s": round(r["wall_time_s"], 3),
                   "mission_s": r["mission_time_s"], "coverage": round(r["coverage"], 4), "photos": len(r["photos"])}
            if sent:
                row["bytes_per_client"] = int(statistics.mean(sent))
                row["frames_timed"] = len(lags)
            rows.append(row)
            print(json.dumps(row), flush=True)
    lags = sorted(all_lags)
    q = lambda f: round(lags[min(len(lags) - 1, int(f * len(lags)))]) if lags else None
    summary = {
        "robots": a.robots, "clients": a.clients, "pairs": a.pairs,
        "scenario": a.scenario or "paper-2d",
        "wall_s_no_viewer": [round(x[0], 2) for x in bare], "wall_s_watched": [round(x[0], 2) for x in watched],
        "wall_ratio": round(statistics.mean(x[0] for x in watched) / statistics.mean(x[0] for x in bare), 4),
        "wall_per_mission_s_ratio": round(statistics.mean(x[1] for x in watched) / statistics.mean(x[1] for x in bare), 4),
        "median_wall_ratio": round(statistics.median(x[0] for x in watched) / statistics.median(x[0] for x in bare), 4),
        "median_wall_per_mission_s_ratio":
            round(statistics.median(x[1] for x in watched) / statistics.median(x[1] for x in bare), 4),
        "lag_ms": {"frames": len(lags), "p50": q(0.5), "p99": q(0.99), "max": round(lags[-1]) if lags else None},
    }
    print("summary: " + json.dumps(summary))


if __name__ == "__main__":
    main()
