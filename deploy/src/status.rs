//! `bestshot status` and `bestshot watch`: a fleet's state from a Zenoh
//! query to its coordinator's `status/<topic>` queryables (JSON, so any
//! Zenoh client can do the same).

use std::time::Duration;

use bestshot_link::fleet::ZenohParams;
use bestshot_proto::dashboard::{from_json, FleetStatus};
use bestshot_proto::keys::{self, Name, StatusTopic};

/// Queries `bestshot/<fleet>/status/<topic>` through `connect`; returns
/// the raw JSON reply.
pub async fn query_json(fleet: &Name, params: &ZenohParams, topic: StatusTopic) -> anyhow::Result<Vec<u8>> {
    let connect = &params.connect;
    let session = zenoh::open(params.to_config()?).await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let key = keys::status(fleet, topic);
    let replies = session.get(&key).timeout(Duration::from_secs(5)).await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let mut answer = None;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            answer = Some(sample.payload().to_bytes().into_owned());
            break;
        }
    }
    let _ = session.close().await;
    answer.ok_or_else(|| anyhow::anyhow!("no coordinator of fleet {fleet} answered on {key} (through {connect:?})"))
}

/// Queries and decodes the fleet status.
pub async fn query(fleet: &Name, params: &ZenohParams) -> anyhow::Result<FleetStatus> {
    let bytes = query_json(fleet, params, StatusTopic::Fleet).await?;
    Ok(from_json(&bytes)?)
}

/// How a tool joins a fleet: a plain client of `connect`, or the Zenoh
/// section a file holds (a viewer's `zenoh.toml` from `bestshot deploy`,
/// with its TLS identity), its endpoints replaced by `connect` if given.
pub fn client_params(connect: &[String], file: Option<&std::path::Path>) -> anyhow::Result<ZenohParams> {
    let mut params = match file {
        Some(f) => {
            let text = std::fs::read_to_string(f).map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", f.display()))?;
            let mut p: ZenohParams = toml::from_str(&text)
                .map_err(|e| anyhow::anyhow!("{}: {}", f.display(), e.to_string().trim_end().replace('\n', " | ")))?;
            if let Some(tls) = p.tls.as_mut() {
                tls.resolve(f.parent().unwrap_or(std::path::Path::new(".")));
            }
            p
        }
        None => ZenohParams { mode: "client".into(), listen: Vec::new(), ..Default::default() },
    };
    if !connect.is_empty() {
        params.connect = connect.to_vec();
    }
    anyhow::ensure!(!params.connect.is_empty(), "--connect: where is the fleet's router?");
    params.to_config().map_err(|e| match file {
        Some(f) => anyhow::anyhow!("{}: {e}", f.display()),
        None => anyhow::anyhow!("{e}"),
    })?;
    Ok(params)
}

/// The status as a table for people.
pub fn table(s: &FleetStatus) -> String {
    let mut out = format!(
        "fleet {}: coverage {:.1} % ({} of {} target points), {} photos, {} agents\n",
        s.fleet,
        100.0 * s.coverage,
        s.covered_points,
        s.target_points,
        s.photos,
        s.agents.len()
    );
    let l = &s.link;
    out.push_str(&format!(
        "maps and coverage {}; coordinator's link: {} reconnects, {} gaps, {} snapshots, {} dropped\n",
        if s.converged { "converged" } else { "not converged yet" },
        l.reconnects,
        l.gaps,
        l.snapshots,
        l.dropped
    ));
    out.push_str(&format!(
        "{:<12} {:<6} {:<10} {:<18} {:>6} {:>7} {:>9} {:>6} {:>10} {:>5} {:>9} {:>7}\n",
        "agent",
        "alive",
        "mode",
        "position",
        "region",
        "photos",
        "path (m)",
        "epoch",
        "reconnects",
        "gaps",
        "snapshots",
        "dropped"
    ));
    for a in &s.agents {
        let pos: Vec<String> = a.position.iter().map(|v| format!("{v:.1}")).collect();
        out.push_str(&format!(
            "{:<12} {:<6} {:<10} {:<18} {:>6} {:>7} {:>9.1} {:>6} {:>10} {:>5} {:>9} {:>7}\n",
            a.id,
            if a.alive { "yes" } else { "no" },
            format!("{:?}", a.mode).to_lowercase(),
            pos.join(", "),
            a.region.map(|r| r.to_string()).unwrap_or_else(|| "-".into()),
            a.photos,
            a.path_length_m,
            a.assignment_epoch,
            a.link.reconnects,
            a.link.gaps,
            a.link.snapshots,
            a.link.dropped
        ));
    }
    out
}
