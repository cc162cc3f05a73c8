//! `bestshot status` and `bestshot watch`: a fleet's state from a Zenoh
//! query to its coordinator's `status/<topic>` queryables (JSON, so any
//! Zenoh client can do the same).

use std::time::Duration;

use bestshot_link::fleet::ZenohParams;
use bestshot_proto::dashboard::{from_json, FleetStatus};
use bestshot_proto::keys::{self, Name, StatusTopic};

/// Queries `bestshot/<fleet>/status/<topic>` through `connect`; returns
/// the raw JSON reply.
pub async fn query_json(fleet: &Name, connect: &[String], topic: StatusTopic) -> anyhow::Result<Vec<u8>> {
    let params =
        ZenohParams { mode: "client".into(), listen: Vec::new(), connect: connect.to_vec(), ..Default::default() };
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
pub async fn query(fleet: &Name, connect: &[String]) -> anyhow::Result<FleetStatus> {
    let bytes = query_json(fleet, connect, StatusTopic::Fleet).await?;
    Ok(from_json(&bytes)?)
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
    out.push_str(&format!(
        "{:<12} {:<6} {:<10} {:<18} {:>6} {:>7} {:>9}\n",
        "agent", "alive", "mode", "position", "region", "photos", "path (m)"
    ));
    for a in &s.agents {
        let pos: Vec<String> = a.position.iter().map(|v| format!("{v:.1}")).collect();
        out.push_str(&format!(
            "{:<12} {:<6} {:<10} {:<18} {:>6} {:>7} {:>9.1}\n",
            a.id,
            if a.alive { "yes" } else { "no" },
            format!("{:?}", a.mode).to_lowercase(),
            pos.join(", "),
            a.region.map(|r| r.to_string()).unwrap_or_else(|| "-".into()),
            a.photos,
            a.path_length_m
        ));
    }
    out
}
