//! Deploying a fleet across hosts: the fleet file ([`fleet_file`]), its
//! certificates ([`certs`]), the router's access control ([`acl`]), and
//! `bestshot deploy`, which writes every host's configuration: Zenoh
//! (TLS endpoints, mutual TLS, lease, connect retries), its agent,
//! coordinator or router file, and a systemd unit per process.
//!
//! Topology: one Zenoh router at the base station (optionally one on each
//! robot); agents, the coordinator and viewers are clients of a router;
//! multicast scouting is off and no peer links to another directly, since
//! a direct link would bypass the router's access control.

pub mod acl;
pub mod certs;
pub mod fleet_file;

use std::path::{Path, PathBuf};

use anyhow::Context;
use bestshot_link::config::{AgentConfig, CoordinatorConfig};
use bestshot_link::fleet::{TlsParams, ZenohParams};
use bestshot_link::shm::SensorConfig;
use serde_json::{json, Value};

use fleet_file::{FleetFile, ROUTER_ID};

/// The TLS files of one node, as installed on its host.
pub fn tls_files(dir: &Path, id: &str) -> TlsParams {
    TlsParams {
        root_ca: dir.join("ca.pem"),
        certificate: dir.join(format!("{id}.pem")),
        private_key: dir.join(format!("{id}.key")),
    }
}

/// A Zenoh router's configuration: TLS listening on `listen`, mutual
/// TLS with the fleet's CA, scouting off, the fleet's access control.
pub fn router_config(fleet: &FleetFile, tls: &TlsParams, listen: &[String], connect: &[String]) -> Value {
    let robots: Vec<String> = fleet.robots.iter().map(|r| r.id.to_string()).collect();
    let viewers: Vec<String> = fleet.viewers.iter().map(|v| v.id.to_string()).collect();
    let p = |p: &Path| p.display().to_string();
    json!({
        "mode": "router",
        "listen": { "endpoints": listen },
        "connect": { "endpoints": connect, "timeout_ms": -1, "exit_on_failure": false },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "transport": {
            "link": {
                "tx": { "lease": fleet.lease_ms, "keep_alive": 4 },
                "tls": {
                    "root_ca_certificate": p(&tls.root_ca),
                    "listen_certificate": p(&tls.certificate),
                    "listen_private_key": p(&tls.private_key),
                    "connect_certificate": p(&tls.certificate),
                    "connect_private_key": p(&tls.private_key),
                    "enable_mtls": true,
                    "close_link_on_expiration": true,
                },
            },
        },
        "access_control": acl::access_control(&fleet.fleet, &robots, &viewers),
    })
}

/// How a fleet node joins: a client of `router`, over mutual TLS, trying
/// forever (a robot may boot before its base station).
pub fn client_zenoh(fleet: &FleetFile, router: &str, tls: TlsParams) -> ZenohParams {
    ZenohParams {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![router.to_string()],
        multicast_scouting: false,
        lease_ms: fleet.lease_ms,
        connect_timeout_ms: Some(-1),
        connect_retry_ms: [500, 4000],
        tls: Some(tls),
        ..ZenohParams::default()
    }
}

/// A systemd unit running `bestshot <args>`.
fn unit(description: &str, binary: &Path, args: &str, after: &str, cores: &[u32]) -> String {
    let after = if after.is_empty() { String::new() } else { format!(" {after}") };
    let affinity = if cores.is_empty() {
        String::new()
    } else {
        format!(
            "# The sensor driver and the agent share these cores (BENCHMARKS.md: frame latency).\nCPUAffinity={}\n",
            cores.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(" ")
        )
    };
    format!(
        "[Unit]\nDescription={description}\nAfter=network-online.target{after}\nWants=network-online.target\n\n\
         [Service]\nExecStart={} {args}\nRestart=on-failure\nRestartSec=2\nKillSignal=SIGTERM\nTimeoutStopSec=10\n\
         {affinity}NoNewPrivileges=true\nProtectSystem=strict\nReadWritePaths=/var/lib/bestshot /dev/shm /tmp\n\
         StateDirectory=bestshot\n\n[Install]\nWantedBy=multi-user.target\n",
        binary.display()
    )
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// What `bestshot deploy` wrote for one host.
#[derive(Debug, Clone)]
pub struct HostFiles {
    /// The host.
    pub host: String,
    /// Its directory in the output.
    pub dir: PathBuf,
    /// The files, relative to it.
    pub files: Vec<String>,
}

/// `bestshot deploy --fleet FILE --certs DIR --out DIR`: every host's
/// files under `out/<host>/`, to install in the fleet file's
/// `install_dir`. The certificates must exist (`bestshot certs`); each
/// host gets the CA's certificate and its own node's, never the CA's key.
pub fn deploy(fleet: &FleetFile, certs_dir: &Path, out: &Path) -> anyhow::Result<Vec<HostFiles>> {
    // Every certificate and key first: nothing is written if one is missing.
    let mut needed = vec![certs_dir.join("ca.pem")];
    for (id, _) in fleet.nodes() {
        needed.push(certs_dir.join(format!("{id}.pem")));
        needed.push(certs_dir.join(format!("{id}.key")));
    }
    for f in &needed {
        let text = std::fs::read_to_string(f).with_context(|| {
            format!("{}: cannot read (make the fleet's certificates with `bestshot certs`)", f.display())
        })?;
        let kind = if f.extension().is_some_and(|e| e == "key") { "PRIVATE KEY" } else { "CERTIFICATE" };
        anyhow::ensure!(text.contains(&format!("BEGIN {kind}")), "{}: not a PEM {kind}", f.display());
    }
    // `install_dir` may name the host (`/srv/{host}`): hosts sharing a file system.
    let install_for = |host: &str| PathBuf::from(fleet.install_dir.display().to_string().replace("{host}", host));
    let mission_name = "mission.toml";
    let mission_text =
        std::fs::read_to_string(&fleet.mission).with_context(|| format!("{}: cannot read", fleet.mission.display()))?;
    let router = fleet.router_endpoint();
    let mut hosts = Vec::new();
    let copy_certs = |dir: &Path, ids: &[&str]| -> anyhow::Result<Vec<String>> {
        let mut files = vec!["ca.pem".to_string()];
        std::fs::create_dir_all(dir)?;
        std::fs::copy(certs_dir.join("ca.pem"), dir.join("ca.pem"))?;
        for id in ids {
            for ext in ["pem", "key"] {
                let name = format!("{id}.{ext}");
                std::fs::copy(certs_dir.join(&name), dir.join(&name))
                    .with_context(|| format!("cannot copy {}", certs_dir.join(&name).display()))?;
                files.push(name);
            }
        }
        Ok(files)
    };
    // The base station: the router and the coordinator.
    {
        let install = &install_for(&fleet.base.host);
        let dir = out.join(&fleet.base.host);
        let mut files = copy_certs(&dir, &[ROUTER_ID, "coordinator"])?;
        let listen = [format!("tls/0.0.0.0:{}", fleet.base.port)];
        let rc = router_config(fleet, &tls_files(install, ROUTER_ID), &listen, &[]);
        write(&dir.join("router.json5"), &serde_json::to_string_pretty(&rc)?)?;
        write(&dir.join(mission_name), &mission_text)?;
        // The coordinator is on the router's host: it connects over loopback.
        let local = format!("tls/localhost:{}", fleet.base.port);
        let cc = CoordinatorConfig {
            fleet: fleet.fleet.clone(),
            mission: install.join(mission_name),
            zenoh: client_zenoh(fleet, &local, tls_files(install, "coordinator")),
            lockstep: false,
        };
        write(&dir.join("coordinator.toml"), &toml::to_string(&cc)?)?;
        let b = &fleet.binary;
        let cfg = |f: &str| install.join(f).display().to_string();
        write(
            &dir.join("bestshot-router.service"),
            &unit("bestshot fleet router", b, &format!("router --config {}", cfg("router.json5")), "", &[]),
        )?;
        write(
            &dir.join("bestshot-coordinator.service"),
            &unit(
                "bestshot coordinator",
                b,
                &format!("coordinator --config {}", cfg("coordinator.toml")),
                "bestshot-router.service",
                &[],
            ),
        )?;
        files.extend(
            [
                "router.json5",
                mission_name,
                "coordinator.toml",
                "bestshot-router.service",
                "bestshot-coordinator.service",
            ]
            .map(String::from),
        );
        hosts.push(HostFiles { host: fleet.base.host.clone(), dir, files });
    }
    for r in &fleet.robots {
        let install = &install_for(&r.host);
        let dir = out.join(&r.host);
        let id = r.id.as_str();
        let mut files = copy_certs(&dir, &[id])?;
        write(&dir.join(mission_name), &mission_text)?;
        files.push(mission_name.into());
        // With a router of its own, the robot's processes talk to it, and
        // it to the base station.
        let connect_to = if r.router {
            let listen = [format!("tls/127.0.0.1:{}", fleet.base.port)];
            let rc = router_config(fleet, &tls_files(install, id), &listen, std::slice::from_ref(&router));
            write(&dir.join("router.json5"), &serde_json::to_string_pretty(&rc)?)?;
            write(
                &dir.join("bestshot-router.service"),
                &unit(
                    "bestshot robot router",
                    &fleet.binary,
                    &format!("router --config {}", install.join("router.json5").display()),
                    "",
                    &[],
                ),
            )?;
            files.extend(["router.json5".to_string(), "bestshot-router.service".to_string()]);
            format!("tls/localhost:{}", fleet.base.port)
        } else {
            router.clone()
        };
        let ac = AgentConfig {
            fleet: fleet.fleet.clone(),
            id: r.id.clone(),
            mission: install.join(mission_name),
            seed: r.seed,
            zenoh: client_zenoh(fleet, &connect_to, tls_files(install, id)),
            sensor: SensorConfig::default(),
            lockstep: false,
            // The unit's StateDirectory: a restarted agent resumes from it.
            state_dir: Some(PathBuf::from("/var/lib/bestshot").join(fleet.fleet.as_str())),
        };
        write(&dir.join("agent.toml"), &toml::to_string(&ac)?)?;
        let after = if r.router { "bestshot-router.service" } else { "" };
        write(
            &dir.join("bestshot-agent.service"),
            &unit(
                &format!("bestshot agent {id}"),
                &fleet.binary,
                &format!("agent --config {}", install.join("agent.toml").display()),
                after,
                &r.cores,
            ),
        )?;
        // The robot's own sensor driver: a template to fill in, pinned with its agent.
        let driver = unit(
            &format!("{id}'s sensor driver (publishes its frames to the agent over iceoryx2)"),
            Path::new("/usr/local/bin/YOUR-SENSOR-DRIVER"),
            "--fleet FLEET --robot ID  # replace: your driver, opening the agent's [sensor] service",
            "",
            &r.cores,
        )
        .replace("FLEET", fleet.fleet.as_str())
        .replace("--robot ID", &format!("--robot {id}"));
        write(&dir.join("bestshot-sensor-driver.service.example"), &driver)?;
        files.extend([
            "agent.toml".to_string(),
            "bestshot-agent.service".to_string(),
            "bestshot-sensor-driver.service.example".to_string(),
        ]);
        hosts.push(HostFiles { host: r.host.clone(), dir, files });
    }
    for v in &fleet.viewers {
        let host = format!("viewer-{}", v.id);
        let install = &install_for(&host);
        let dir = out.join(&host);
        let mut files = copy_certs(&dir, &[v.id.as_str()])?;
        let z = client_zenoh(fleet, &router, tls_files(install, v.id.as_str()));
        write(&dir.join("zenoh.toml"), &toml::to_string(&z)?)?;
        files.push("zenoh.toml".into());
        hosts.push(HostFiles { host, dir, files });
    }
    Ok(hosts)
}
