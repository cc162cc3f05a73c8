//! The router's access control (Zenoh's `access_control`, default deny),
//! by certificate common name. Zenoh checks each message twice at the
//! router: where it comes in (`ingress`, from its sender) and where it
//! goes out (`egress`, to each receiver), so every identity has rules for
//! what it may send and for what it may be sent.
//!
//! - a robot `rX` may put under `agent/rX/**` and `robot/rX/**`, declare
//!   the token `alive/rX`, and subscribe to the agents' topics, its own
//!   assignment and its own robot's keys; it is sent the agents' topics,
//!   its assignment and its robot's keys, nothing else;
//! - the coordinator may put under `coordinator/**` (assignments), serve
//!   `status/**`, declare `alive/coordinator`, and subscribe to everything
//!   of the fleet;
//! - a viewer may subscribe and query `status/**`, and put nothing;
//! - a robot serves its own snapshot (`agent/rX/snapshot`) and its
//!   photos' images (`agent/rX/photo/<n>/image`), and every identity may
//!   ask any agent for either (catch-up, dashboards); the
//!   coordinator's acknowledgements of a robot's photo records
//!   (`coordinator/ack/rX`) reach that robot only;
//! - the base station's router (common name `router`), linked to a
//!   robot's own router, passes everything of the fleet (it enforces these
//!   rules itself);
//! - every identity sees the fleet's liveliness tokens and declarations
//!   (a publisher learns from them whether anyone listens);
//! - a revoked robot, or any other common name, may do nothing.

use bestshot_proto::keys::{self, Name};
use serde_json::{json, Value};

/// Every kind of message Zenoh's access control knows.
const DECLARATIONS: [&str; 3] = ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"];

fn rule(id: &str, flow: &str, messages: &[&str], keys: &[String]) -> Value {
    json!({ "id": id, "flows": [flow], "messages": messages, "key_exprs": keys, "permission": "allow" })
}

/// The access-control section of a router's configuration for `fleet`.
pub fn access_control(fleet: &Name, robots: &[String], viewers: &[String]) -> Value {
    let f = keys::fleet_root(fleet);
    let k = |s: &str| format!("{f}/{s}");
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    // What everyone in the fleet may see: tokens, declarations, and the
    // replies to liveliness queries.
    rules.push(rule("all-see", "egress", &["liveliness_token", "reply"], &[k("alive/**")]));
    rules.push(rule("all-declarations", "egress", &DECLARATIONS, &[k("**")]));
    rules.push(rule(
        "all-watch-alive",
        "ingress",
        &["declare_liveliness_subscriber", "liveliness_query"],
        &[k("alive/**")],
    ));
    // Catch-up: anyone may ask an agent for its snapshot; dashboards, for
    // its photos' images.
    let served = [k("agent/*/snapshot"), k("agent/*/photo/*/image")];
    rules.push(rule("all-fetch", "ingress", &["query"], &served));
    rules.push(rule("all-fetched", "egress", &["reply"], &served));
    let mut everyone: Vec<String> = vec!["coordinator".into()];
    everyone.extend(robots.iter().cloned());
    everyone.extend(viewers.iter().cloned());
    for id in robots {
        let mine = [k(&format!("agent/{id}/**")), k(&format!("robot/{id}/**"))];
        rules.push(rule(&format!("{id}-put"), "ingress", &["put"], &mine));
        rules.push(rule(&format!("{id}-token"), "ingress", &["liveliness_token"], &[k(&format!("alive/{id}"))]));
        let hears = [
            k("agent/**"),
            k(&format!("coordinator/assignment/{id}")),
            k(&format!("coordinator/ack/{id}")),
            k(&format!("robot/{id}/**")),
        ];
        rules.push(rule(&format!("{id}-subscribe"), "ingress", &["declare_subscriber"], &hears));
        rules.push(rule(&format!("{id}-hear"), "egress", &["put"], &hears));
        let snapshot = [k(&format!("agent/{id}/snapshot")), k(&format!("agent/{id}/photo/*/image"))];
        rules.push(rule(&format!("{id}-serve"), "ingress", &["declare_queryable", "reply"], &snapshot));
        rules.push(rule(&format!("{id}-asked"), "egress", &["query"], &snapshot));
        subjects.push(json!({ "id": id, "cert_common_names": [id] }));
        policies.push(json!({
            "id": format!("{id}-policy"),
            "rules": [
                format!("{id}-put"),
                format!("{id}-token"),
                format!("{id}-subscribe"),
                format!("{id}-hear"),
                format!("{id}-serve"),
                format!("{id}-asked"),
            ],
            "subjects": [id],
        }));
    }
    // The coordinator.
    rules.push(rule("coordinator-put", "ingress", &["put"], &[k("coordinator/**")]));
    rules.push(rule("coordinator-token", "ingress", &["liveliness_token"], &[k("alive/coordinator")]));
    rules.push(rule("coordinator-subscribe", "ingress", &["declare_subscriber"], &[k("**")]));
    rules.push(rule("coordinator-serve", "ingress", &["declare_queryable", "reply"], &[k("status/**")]));
    rules.push(rule("coordinator-asked", "egress", &["query"], &[k("status/**")]));
    rules.push(rule("coordinator-hear", "egress", &["put"], &[k("agent/**"), k("robot/**")]));
    subjects.push(json!({ "id": "coordinator", "cert_common_names": ["coordinator"] }));
    policies.push(json!({
        "id": "coordinator-policy",
        "rules": ["coordinator-put", "coordinator-token", "coordinator-subscribe", "coordinator-serve", "coordinator-asked", "coordinator-hear"],
        "subjects": ["coordinator"],
    }));
    // Viewers: read only.
    if !viewers.is_empty() {
        rules.push(rule("viewer-subscribe", "ingress", &["declare_subscriber"], &[k("**")]));
        rules.push(rule("viewer-query", "ingress", &["query"], &[k("status/**")]));
        rules.push(rule("viewer-answered", "egress", &["reply"], &[k("status/**")]));
        rules.push(rule("viewer-hear", "egress", &["put"], &[k("agent/**"), k("coordinator/**"), k("robot/**")]));
        for id in viewers {
            subjects.push(json!({ "id": id, "cert_common_names": [id] }));
        }
        policies.push(json!({
            "id": "viewer-policy",
            "rules": ["viewer-subscribe", "viewer-query", "viewer-answered", "viewer-hear"],
            "subjects": viewers,
        }));
    }
    policies.push(json!({
        "id": "fleet-policy",
        "rules": ["all-see", "all-declarations", "all-watch-alive", "all-fetch", "all-fetched"],
        "subjects": everyone,
    }));
    // The base station's router, seen from a robot's own router.
    let all = ["put", "delete", "query", "reply", "liveliness_token", "liveliness_query"];
    let mut base = DECLARATIONS.to_vec();
    base.extend(all);
    rules.push(rule("router-in", "ingress", &base, &[k("**")]));
    rules.push(rule("router-out", "egress", &base, &[k("**")]));
    subjects.push(json!({ "id": "router", "cert_common_names": [super::fleet_file::ROUTER_ID] }));
    policies.push(json!({ "id": "router-policy", "rules": ["router-in", "router-out"], "subjects": ["router"] }));
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}
