//! `bestshot sim --dashboard`: the page's server, as a script or a browser
//! sees it over HTTP. A real simulation (two agent processes and a
//! coordinator over Zenoh on loopback) feeds it; the browser test is
//! `tests/browser/dashboard.py` (in `.ci/run`, with Debian's Chromium).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One HTTP/1.1 GET, `Connection: close`: status, headers, body.
fn get(addr: SocketAddr, path: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("an HTTP head");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = head.split(' ').nth(1).and_then(|c| c.parse().ok()).expect("a status code");
    (status, head, raw[split + 4..].to_vec())
}

fn get_json(addr: SocketAddr, path: &str) -> (u16, serde_json::Value) {
    let (status, head, body) = get(addr, path);
    assert!(head.to_ascii_lowercase().contains("content-type: application/json"), "{path}: {head}");
    (status, serde_json::from_slice(&body).unwrap_or_else(|e| panic!("{path}: {e}: {body:?}")))
}

/// The simulation, killed if the test fails before it ends.
struct Sim(Child, PathBuf);

impl Drop for Sim {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let until = Instant::now() + limit;
    loop {
        if let Some(t) = f() {
            return t;
        }
        assert!(Instant::now() < until, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn the_dashboard_serves_the_fleet_and_refuses_bad_requests_clearly() {
    let out = std::env::temp_dir().join(format!("bestshot-dashboard-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let fleet = format!("test-dash-{}", std::process::id());
    let child = Command::new(env!("CARGO_BIN_EXE_bestshot"))
        .args(["sim", "--robots", "2", "--fleet", &fleet, "--hold", "30", "--dashboard"])
        .args(["--dashboard-listen", "127.0.0.1:0", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut sim = Sim(child, out.clone());
    let url = wait_for("DIR/dashboard.txt", Duration::from_secs(60), || {
        std::fs::read_to_string(out.join("dashboard.txt")).ok()
    });
    let addr: SocketAddr = url.trim().trim_start_matches("http://").trim_end_matches('/').parse().unwrap();

    // The page, with its assets inside.
    let (status, head, body) = get(addr, "/");
    assert_eq!(status, 200, "{head}");
    let page = String::from_utf8(body).unwrap();
    assert!(page.contains("<canvas id=\"map\"") && page.contains("new EventSource(\"/api/events\")"));
    assert!(!page.contains("http://") && !page.contains("https://"), "the page loads nothing from elsewhere");

    // Frames fill up as the fleet works: both robots, and a photo.
    let frame = wait_for("a frame with a photo", Duration::from_secs(240), || {
        let (_, f) = get_json(addr, "/api/frame");
        (f["status"]["agents"].as_array().is_some_and(|a| a.len() == 2) && !f["photos"].as_array()?.is_empty())
            .then_some(f)
    });
    assert_eq!(frame["fleet"], fleet.as_str());
    assert_eq!(frame["target_ready"], true);
    let p = &frame["photos"][0];
    let (source, n) = (p["source"].as_str().unwrap().to_string(), p["photo"].as_u64().unwrap());

    // The photo's image, fetched from its agent over Zenoh.
    let (status, head, body) = get(addr, &format!("/api/photo/{source}/{n}"));
    assert_eq!(status, 200, "{head}");
    assert!(head.contains("image/png") && body.starts_with(b"\x89PNG"), "{head}");
    let (status, head, thumb) = get(addr, &format!("/api/photo/{source}/{n}?size=thumb"));
    assert_eq!(status, 200, "{head}");
    assert!(thumb.starts_with(b"\x89PNG") && thumb.len() < body.len(), "{} B of {} B", thumb.len(), body.len());
    // The map, drawn from the agents' map deltas.
    let (status, head, body) = get(addr, &format!("/api/map.png?v={}", frame["map_version"]));
    assert_eq!(status, 200, "{head}");
    assert!(body.starts_with(b"\x89PNG"));
    // The coordinator's replies, verbatim.
    let (status, fleet_status) = get_json(addr, "/api/status/fleet");
    assert_eq!(status, 200);
    assert_eq!(fleet_status["fleet"], fleet.as_str());
    assert_eq!(fleet_status["target_points"], frame["status"]["target_points"]);
    let (status, target) = get_json(addr, "/api/target");
    assert_eq!(status, 200);
    assert_eq!(target["points"].as_array().unwrap().len() as u64, fleet_status["target_points"].as_u64().unwrap());

    // Bad requests: a 4xx that says what was wrong.
    let bad = [
        ("/nowhere", 404, "no such page: /nowhere"),
        ("/api/status/weather", 404, "no status topic \"weather\""),
        ("/api/map.png?v=soon", 400, "v: \"soon\" is not a map version"),
        ("/api/map.png?zoom=2", 400, "has no parameter \"zoom\" (it takes v)"),
        ("/api/map.png?v=1&v=2", 400, "\"v\" is given twice"),
        ("/api/frame?x=1", 400, "/api/frame has no parameter \"x\" (it takes no parameters)"),
        ("/api/photo/r0/0?size=huge", 400, "size: \"huge\" is not thumb or full"),
        ("/api/photo/r0/first", 400, "photo number \"first\" is not a whole number"),
        ("/api/photo/r%2A/0", 400, "agent id \"r*\" is not a valid name"),
        ("/api/photo/r0/4000", 404, "r0 has no photo 4000"),
    ];
    for (path, code, says) in bad {
        let (status, e) = get_json(addr, path);
        assert_eq!(status, code, "{path}: {e}");
        let message = e["error"].as_str().unwrap();
        assert!(message.contains(says), "{path}: {message:?} does not say {says:?}");
    }

    // A client on the event stream gets frames; when it goes, its stream
    // is freed.
    let (_, h) = get_json(addr, "/api/health");
    let before = h["clients"].as_u64().unwrap();
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    write!(s, "GET /api/events HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut line = String::new();
    let data = loop {
        line.clear();
        assert!(r.read_line(&mut line).unwrap() > 0, "the stream ended");
        if let Some(d) = line.strip_prefix("data: ") {
            break serde_json::from_str::<serde_json::Value>(d.trim_end()).unwrap();
        }
    };
    assert_eq!(data["fleet"], fleet.as_str());
    wait_for("the client on the stream to be counted", Duration::from_secs(10), || {
        (get_json(addr, "/api/health").1["clients"].as_u64() == Some(before + 1)).then_some(())
    });
    drop(r);
    drop(s);
    wait_for("the client that left to be freed", Duration::from_secs(15), || {
        (get_json(addr, "/api/health").1["clients"].as_u64() == Some(before)).then_some(())
    });

    let status = sim.0.wait().unwrap();
    assert!(status.success(), "the simulation failed: see {}", sim.1.display());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_dashboard_arguments_are_clear_errors() {
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_bestshot")).arg("dashboard").args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run(&["--fleet", "a b", "--connect", "tcp/127.0.0.1:1"]);
    assert!(e.contains("--fleet") && e.contains("\"a b\""), "{e}");
    let e = run(&["--fleet", "f", "--connect", "tcp/127.0.0.1:1", "--listen", "localhost"]);
    assert!(e.contains("--listen"), "{e}");
    let e = run(&["--fleet", "f"]);
    assert!(e.contains("--connect"), "{e}");
    // A port someone else holds.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let e = run(&["--fleet", "f", "--connect", "tcp/127.0.0.1:1", "--listen", &addr]);
    assert!(e.contains(&format!("the dashboard cannot listen on {addr}")), "{e}");
}
