//! A secured fleet on real Zenoh sessions through a real router, in the
//! style of Zenoh's own `acl.rs` and `authentication.rs`: the router is
//! configured exactly as `bestshot deploy` configures it (mutual TLS with
//! the fleet's CA, access control by certificate common name, default
//! deny), and every client is a `FleetLink` with its node's certificate.

use std::path::{Path, PathBuf};
use std::time::Duration;

use bestshot::deployment::certs::Ca;
use bestshot::deployment::fleet_file::FleetFile;
use bestshot::deployment::{client_zenoh, router_config, tls_files};
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, TlsParams, ZenohParams};
use bestshot_proto::keys::{self, AgentTopic, Name, StatusTopic};
use bestshot_proto::{encode, Assignment, Cell, MapDelta, Message};

fn name(s: &str) -> Name {
    Name::new("test", s).unwrap()
}

/// A fleet of robots r0, r1, a viewer `ops`, and certificates for all in
/// a fresh directory, plus a second CA's certificate for `r0` and an
/// expired one.
struct Fixture {
    dir: PathBuf,
    fleet: FleetFile,
    port: u16,
}

fn fixture(tag: &str) -> Fixture {
    let dir = std::env::temp_dir().join(format!("bestshot-sec-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/missions/paper-2d.toml");
    let text = format!(
        "fleet = \"sec-{tag}-{}\"\nmission = {mission:?}\n[base]\nhost = \"base\"\naddress = \"127.0.0.1\"\nport = {port}\n\
         [[robots]]\nid = \"r0\"\nhost = \"robot-0\"\naddress = \"10.1.0.10\"\n\
         [[robots]]\nid = \"r1\"\nhost = \"robot-1\"\naddress = \"10.1.0.11\"\n[[viewers]]\nid = \"ops\"\n",
        std::process::id()
    );
    std::fs::write(dir.join("fleet.toml"), text).unwrap();
    let fleet = FleetFile::load(&dir.join("fleet.toml")).unwrap();
    bestshot::deployment::certs::make(&fleet, &dir, None).unwrap();
    Fixture { dir, fleet, port }
}

impl Fixture {
    fn fleet_name(&self) -> Name {
        self.fleet.fleet.clone()
    }

    fn router(&self) -> String {
        format!("tls/localhost:{}", self.port)
    }

    /// Opens the router as `bestshot deploy` configures it.
    async fn start_router(&self) -> zenoh::Session {
        let listen = [format!("tls/127.0.0.1:{}", self.port)];
        let json = router_config(&self.fleet, &tls_files(&self.dir, "router"), &listen, &[]);
        let file = self.dir.join("router.json5");
        std::fs::write(&file, serde_json::to_string_pretty(&json).unwrap()).unwrap();
        let config = zenoh::Config::from_file(&file).unwrap();
        zenoh::open(config).await.unwrap()
    }

    fn params(&self, tls: TlsParams) -> ZenohParams {
        // One try: a refused session must fail, not retry forever.
        ZenohParams { connect_timeout_ms: Some(3000), ..client_zenoh(&self.fleet, &self.router(), tls) }
    }

    async fn link(&self, id: &str, role: Role) -> (FleetLink, FleetEvents) {
        let p = self.params(tls_files(&self.dir, id));
        let id = if role == Role::Observer && id == "ops" { name("ops") } else { name(id) };
        FleetLink::open(&p, self.fleet_name(), id, role).await.unwrap()
    }
}

fn delta(source: &str, seq: u64) -> Message {
    Message::Map(MapDelta {
        source: name(source),
        seq,
        dimension: 2,
        resolution: 1.0,
        cells: vec![Cell { key: [1, 2, 0], log_odds: 0.5 }],
    })
}

/// Collects the fleet messages that arrive within `quiet` of each other,
/// until `done` says enough (or 20 s pass).
async fn collect(rx: &mut FleetEvents, mut done: impl FnMut(&[Message]) -> bool) -> Vec<Message> {
    let mut got = Vec::new();
    let until = tokio::time::Instant::now() + Duration::from_secs(20);
    while !done(&got) && tokio::time::Instant::now() < until {
        if let Ok(Some(FleetEvent::Message(m))) = tokio::time::timeout(Duration::from_millis(200), rx.recv()).await {
            got.push(m);
        }
    }
    got
}

fn is_map(m: &Message, source: &str, seq: u64) -> bool {
    matches!(m, Message::Map(d) if d.source.as_str() == source && d.seq == seq)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_can_publish_only_as_itself_and_never_as_the_coordinator() {
    let fx = fixture("impersonate");
    let router = fx.start_router().await;
    let (coord, mut coord_rx) = fx.link("coordinator", Role::Observer).await;
    coord.subscribe(keys::all_assignments(&fx.fleet_name())).await.unwrap();
    let (mut r0, mut r0_rx) = fx.link("r0", Role::Agent).await;
    r0.announce().await.unwrap();
    let (mut r1, _r1_rx) = fx.link("r1", Role::Agent).await;
    r1.announce().await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let f = fx.fleet_name();
    // r1 on r0's keys, and as the coordinator: valid messages, wrong keys.
    r1.publish_raw(&keys::agent(&f, &name("r0"), AgentTopic::Map), encode(&delta("r0", 77)).unwrap()).await.unwrap();
    let forged = Message::Assignment(Assignment { agent: name("r0"), epoch: 99, region: None });
    r1.publish_raw(&keys::assignment(&f, &name("r0")), encode(&forged).unwrap()).await.unwrap();
    // Then each its own: the markers that the links work.
    r1.publish(&delta("r1", 1)).await.unwrap();
    r0.publish(&delta("r0", 1)).await.unwrap();
    let seen =
        collect(&mut coord_rx, |got| got.iter().any(|m| is_map(m, "r1", 1)) && got.iter().any(|m| is_map(m, "r0", 1)))
            .await;
    assert!(seen.iter().any(|m| is_map(m, "r1", 1)), "r1's own delta reaches the coordinator: {seen:?}");
    assert!(seen.iter().any(|m| is_map(m, "r0", 1)), "r0's own delta reaches the coordinator: {seen:?}");
    assert!(!seen.iter().any(|m| is_map(m, "r0", 77)), "r1 published as r0: {seen:?}");
    assert!(!seen.iter().any(|m| matches!(m, Message::Assignment(_))), "r1 published as the coordinator: {seen:?}");
    // r0 heard r1's own delta, but neither forgery.
    let heard = collect(&mut r0_rx, |got| got.iter().any(|m| is_map(m, "r1", 1))).await;
    assert!(heard.iter().any(|m| is_map(m, "r1", 1)), "{heard:?}");
    assert!(
        !heard.iter().any(|m| matches!(m, Message::Assignment(a) if a.epoch == 99)),
        "a forged assignment reached r0"
    );
    // The coordinator's own assignment does reach r0.
    coord.publish(&Message::Assignment(Assignment { agent: name("r0"), epoch: 1, region: None })).await.unwrap();
    let heard = collect(&mut r0_rx, |got| got.iter().any(|m| matches!(m, Message::Assignment(_)))).await;
    assert!(heard.iter().any(|m| matches!(m, Message::Assignment(a) if a.epoch == 1)), "{heard:?}");
    for l in [r0, r1, coord] {
        l.close().await.unwrap();
    }
    router.close().await.unwrap();
    std::fs::remove_dir_all(&fx.dir).ok();
}

fn write_cert(dir: &Path, id: &str, ca: &Ca, past: bool) -> TlsParams {
    let names = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    let c = if past {
        // Valid for a day, a year ago.
        ca.issue(id, &names, time::OffsetDateTime::now_utc() - time::Duration::days(365), 1).unwrap()
    } else {
        ca.issue_now(id, &names, 30).unwrap()
    };
    let tag = if past { "expired" } else { "other" };
    let (cert, key) = (dir.join(format!("{id}-{tag}.pem")), dir.join(format!("{id}-{tag}.key")));
    std::fs::write(&cert, c.cert_pem).unwrap();
    std::fs::write(&key, c.key_pem).unwrap();
    let root_ca = if past { dir.join("ca.pem") } else { dir.join(format!("{tag}-ca.pem")) };
    if !past {
        std::fs::write(&root_ca, &ca.cert_pem).unwrap();
    }
    TlsParams { root_ca, certificate: cert, private_key: key }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_session_without_a_certificate_of_the_fleets_ca_that_is_valid_now() {
    let fx = fixture("refused");
    let router = fx.start_router().await;
    let f = fx.fleet_name();
    // The fleet's own certificate opens a session (the control).
    let ok = FleetLink::open(&fx.params(tls_files(&fx.dir, "r0")), f.clone(), name("r0"), Role::Agent).await;
    assert!(ok.is_ok(), "{:?}", ok.err());
    ok.unwrap().0.close().await.unwrap();
    // Plain TCP against the TLS port.
    let tcp = ZenohParams {
        connect: vec![format!("tcp/127.0.0.1:{}", fx.port)],
        tls: None,
        ..fx.params(tls_files(&fx.dir, "r0"))
    };
    assert!(FleetLink::open(&tcp, f.clone(), name("r0"), Role::Agent).await.is_err(), "plain TCP got a session");
    // A certificate from another CA (with that CA as its root: it trusts
    // itself, the router does not).
    let other = Ca::new("intruders", 30).unwrap();
    let foreign = write_cert(&fx.dir, "r0", &other, false);
    let e = FleetLink::open(&fx.params(foreign), f.clone(), name("r0"), Role::Agent).await;
    assert!(e.is_err(), "a certificate of another CA got a session");
    // A certificate of the fleet's CA that expired.
    let ca = Ca::load(f.as_str(), &fx.dir).unwrap();
    let expired = write_cert(&fx.dir, "r0", &ca, true);
    let e = FleetLink::open(&fx.params(expired), f.clone(), name("r0"), Role::Agent).await;
    assert!(e.is_err(), "an expired certificate got a session");
    // A client that offers no certificate at all: mutual TLS refuses it.
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[\"{}\"]", fx.router())),
        ("scouting/multicast/enabled", "false".into()),
        ("transport/link/tls/root_ca_certificate", format!("{:?}", fx.dir.join("ca.pem").display().to_string())),
    ] {
        config.insert_json5(k, &v).unwrap();
    }
    assert!(zenoh::open(config).await.is_err(), "a client without a certificate got a session");
    router.close().await.unwrap();
    std::fs::remove_dir_all(&fx.dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_viewers_query_is_answered_and_its_puts_reach_nobody() {
    let fx = fixture("viewer");
    let router = fx.start_router().await;
    let f = fx.fleet_name();
    // The coordinator serves status/fleet.
    let (coord, mut coord_rx) = fx.link("coordinator", Role::Observer).await;
    let _q = coord
        .session()
        .declare_queryable(keys::status(&f, StatusTopic::Fleet))
        .callback(|q| {
            let key = q.key_expr().clone();
            tokio::spawn(async move {
                let _ = q.reply(key, "{\"protocol_version\":3}").await;
            });
        })
        .await
        .unwrap();
    let (mut r0, _r0_rx) = fx.link("r0", Role::Agent).await;
    r0.announce().await.unwrap();
    let (viewer, mut viewer_rx) = fx.link("ops", Role::Observer).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Its query is answered.
    let replies = viewer.session().get(keys::status(&f, StatusTopic::Fleet)).await.unwrap();
    let reply = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
    let body = reply.result().unwrap().payload().to_bytes().to_vec();
    assert_eq!(body, b"{\"protocol_version\":3}");
    // It hears the fleet...
    r0.publish(&delta("r0", 1)).await.unwrap();
    let heard = collect(&mut viewer_rx, |got| got.iter().any(|m| is_map(m, "r0", 1))).await;
    assert!(heard.iter().any(|m| is_map(m, "r0", 1)), "the viewer hears r0: {heard:?}");
    // ...but what it puts reaches nobody, under any key.
    viewer
        .publish_raw(&keys::agent(&f, &name("r0"), AgentTopic::Map), encode(&delta("r0", 55)).unwrap())
        .await
        .unwrap();
    let forged = Message::Assignment(Assignment { agent: name("r0"), epoch: 42, region: None });
    viewer.publish_raw(&keys::assignment(&f, &name("r0")), encode(&forged).unwrap()).await.unwrap();
    r0.publish(&delta("r0", 2)).await.unwrap();
    let seen = collect(&mut coord_rx, |got| got.iter().any(|m| is_map(m, "r0", 2))).await;
    assert!(seen.iter().any(|m| is_map(m, "r0", 2)), "{seen:?}");
    assert!(!seen.iter().any(|m| is_map(m, "r0", 55)), "a viewer's put reached the coordinator: {seen:?}");
    for l in [r0, viewer, coord] {
        l.close().await.unwrap();
    }
    router.close().await.unwrap();
    std::fs::remove_dir_all(&fx.dir).ok();
}

#[test]
fn a_bad_fleet_file_or_a_missing_certificate_is_named_before_anything_is_written() {
    let dir = std::env::temp_dir().join(format!("bestshot-sec-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/missions/paper-2d.toml");
    let good = format!(
        "fleet = \"f\"\nmission = {mission:?}\n[base]\nhost = \"base\"\naddress = \"10.0.0.1\"\n\
         [[robots]]\nid = \"r0\"\nhost = \"robot-0\"\naddress = \"10.0.0.2\"\n"
    );
    let cases = [
        (good.replace("id = \"r0\"", "id = \"coordinator\""), "robots[0].id"),
        (good.replace("address = \"10.0.0.2\"", "address = \"10.0.0.1\""), "robots[0].address"),
        (good.replace("address = \"10.0.0.2\"", "address = \"ten\""), "address"),
        (good.replace(&format!("{mission:?}"), "\"nowhere.toml\""), "mission"),
        (good.replace("host = \"robot-0\"", "host = \"base\""), "robots[0].host"),
        (format!("{good}cert_days = 0\n").replacen("[base]", "cert_days = 0\n[base]", 1), "cert_days"),
        (format!("{good}[[viewers]]\nid = \"r0\"\n"), "viewers[0].id"),
        (good.replace("[base]", "colour = 1\n[base]"), "colour"),
        (good.replace("[base]", "install_dir = \"etc/bestshot\"\n[base]"), "install_dir"),
    ];
    for (k, (text, key)) in cases.iter().enumerate() {
        let file = dir.join(format!("bad{k}.toml"));
        std::fs::write(&file, text).unwrap();
        let e = FleetFile::load(&file).unwrap_err().to_string();
        assert!(e.contains(&*file.to_string_lossy()) && e.contains(key), "case {k}: {e}");
    }
    // A good file, its certificates, one key gone: deploy names it and writes nothing.
    std::fs::write(dir.join("fleet.toml"), &good).unwrap();
    let fleet = FleetFile::load(&dir.join("fleet.toml")).unwrap();
    let certs = dir.join("certs");
    bestshot::deployment::certs::make(&fleet, &certs, None).unwrap();
    std::fs::remove_file(certs.join("r0.key")).unwrap();
    let out = dir.join("out");
    let e = bestshot::deployment::deploy(&fleet, &certs, &out).unwrap_err().to_string();
    assert!(e.contains("r0.key") && e.contains("bestshot certs"), "{e}");
    assert!(!out.exists(), "nothing is written");
    // An unreadable (corrupt) key.
    std::fs::write(certs.join("r0.key"), "garbage").unwrap();
    let e = bestshot::deployment::deploy(&fleet, &certs, &out).unwrap_err().to_string();
    assert!(e.contains("r0.key") && e.contains("PRIVATE KEY"), "{e}");
    // Re-issuing one certificate keeps the CA and the others.
    let ca_before = std::fs::read(certs.join("ca.pem")).unwrap();
    let r0_before = std::fs::read(certs.join("r0.pem")).unwrap();
    let coord_before = std::fs::read(certs.join("coordinator.pem")).unwrap();
    bestshot::deployment::certs::make(&fleet, &certs, Some("r0")).unwrap();
    assert_eq!(std::fs::read(certs.join("ca.pem")).unwrap(), ca_before);
    assert_eq!(std::fs::read(certs.join("coordinator.pem")).unwrap(), coord_before);
    assert_ne!(std::fs::read(certs.join("r0.pem")).unwrap(), r0_before);
    std::fs::remove_dir_all(&dir).ok();
}
