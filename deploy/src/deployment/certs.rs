//! `bestshot certs --fleet FILE --out DIR`: the fleet's CA and one
//! certificate per node (rcgen, ECDSA P-256). A node's common name is its
//! id: the router enforces access control by it. Every certificate serves
//! both ends of a TLS link (server and client authentication), since a
//! Zenoh node listens and connects with the same identity.
//!
//! `DIR/ca.pem` and `DIR/ca.key` are the CA (keep `ca.key` off the
//! robots); `DIR/<id>.pem` and `DIR/<id>.key` each node's. With an existing
//! CA in `DIR`, only missing node certificates are made, or with `--only
//! ID`, that one re-issued: the CA stays, so nothing else changes.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use time::{Duration, OffsetDateTime};

use super::fleet_file::{FleetFile, NodeRole};

/// The CA's parameters: a fleet's CA is named after the fleet, so its
/// parameters can be rebuilt to sign with its key again.
fn ca_params(fleet: &str, not_before: OffsetDateTime, days: u32) -> CertificateParams {
    let mut p = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, format!("bestshot fleet {fleet} CA"));
    dn.push(DnType::OrganizationName, "bestshot");
    p.distinguished_name = dn;
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    p.not_before = not_before;
    p.not_after = not_before + Duration::days(i64::from(days));
    p
}

/// A fleet CA: its certificate and key, PEM.
#[derive(Debug, Clone)]
pub struct Ca {
    /// The fleet's name.
    pub fleet: String,
    /// Certificate, PEM.
    pub cert_pem: String,
    /// Private key, PEM.
    pub key_pem: String,
}

/// A node's certificate and key, PEM.
#[derive(Debug, Clone)]
pub struct NodeCert {
    /// Certificate, PEM.
    pub cert_pem: String,
    /// Private key, PEM.
    pub key_pem: String,
}

impl Ca {
    /// A new CA for `fleet`, valid `days` from now.
    pub fn new(fleet: &str, days: u32) -> anyhow::Result<Self> {
        let key = KeyPair::generate()?;
        let now = OffsetDateTime::now_utc() - Duration::minutes(5);
        let cert = ca_params(fleet, now, days).self_signed(&key)?;
        Ok(Ca { fleet: fleet.to_string(), cert_pem: cert.pem(), key_pem: key.serialize_pem() })
    }

    /// Signs a certificate for node `id`: common name `id`, the given
    /// names and addresses as subject alternative names, valid from
    /// `not_before` for `days` days.
    pub fn issue(&self, id: &str, names: &[String], not_before: OffsetDateTime, days: i64) -> anyhow::Result<NodeCert> {
        let ca_key = KeyPair::from_pem(&self.key_pem).context("the CA's key")?;
        let issuer = Issuer::new(ca_params(&self.fleet, OffsetDateTime::now_utc(), 1), ca_key);
        let mut p = CertificateParams::new(names.to_vec())?;
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, id);
        dn.push(DnType::OrganizationName, format!("bestshot fleet {}", self.fleet));
        p.distinguished_name = dn;
        p.is_ca = IsCa::ExplicitNoCa;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        p.not_before = not_before;
        p.not_after = not_before + Duration::days(days);
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &issuer)?;
        Ok(NodeCert { cert_pem: cert.pem(), key_pem: key.serialize_pem() })
    }

    /// [`Self::issue`], valid from now for `days`.
    pub fn issue_now(&self, id: &str, names: &[String], days: u32) -> anyhow::Result<NodeCert> {
        self.issue(id, names, OffsetDateTime::now_utc() - Duration::minutes(5), i64::from(days))
    }

    /// Reads the CA in `dir` (`ca.pem`, `ca.key`).
    pub fn load(fleet: &str, dir: &Path) -> anyhow::Result<Self> {
        let read = |f: &str| {
            let p = dir.join(f);
            std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))
        };
        let (cert_pem, key_pem) = (read("ca.pem")?, read("ca.key")?);
        KeyPair::from_pem(&key_pem).with_context(|| format!("{}: not a private key", dir.join("ca.key").display()))?;
        Ok(Ca { fleet: fleet.to_string(), cert_pem, key_pem })
    }
}

/// The names a node's certificate carries: its host and address where it
/// listens (the base station's router and coordinator, a robot's own
/// router), and loopback for processes on the same host.
fn names_of(fleet: &FleetFile, id: &str, role: NodeRole) -> Vec<String> {
    let mut names = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    let mut add = |host: &str, address: IpAddr| {
        names.push(host.to_string());
        names.push(address.to_string());
    };
    match role {
        NodeRole::Router | NodeRole::Coordinator => add(&fleet.base.host, fleet.base.address),
        NodeRole::Robot => {
            if let Some(r) = fleet.robots.iter().find(|r| r.id.as_str() == id) {
                add(&r.host, r.address);
            }
        }
        NodeRole::Viewer => {}
    }
    names
}

fn write(path: &Path, text: &str, secret: bool) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    if secret {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("cannot restrict {}", path.display()))?;
    }
    Ok(())
}

/// `bestshot certs`: makes the CA (unless `out` has one) and the missing
/// node certificates, or re-issues `only`. Returns the files written.
pub fn make(fleet: &FleetFile, out: &Path, only: Option<&str>) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    let ca = if out.join("ca.key").exists() {
        Ca::load(fleet.fleet.as_str(), out)?
    } else {
        anyhow::ensure!(only.is_none(), "--only: {} holds no CA (ca.pem, ca.key) to re-issue with", out.display());
        let ca = Ca::new(fleet.fleet.as_str(), fleet.ca_days)?;
        write(&out.join("ca.pem"), &ca.cert_pem, false)?;
        write(&out.join("ca.key"), &ca.key_pem, true)?;
        written.extend([out.join("ca.pem"), out.join("ca.key")]);
        ca
    };
    let nodes = fleet.nodes();
    if let Some(id) = only {
        anyhow::ensure!(
            nodes.iter().any(|(n, _)| n == id),
            "--only: {id:?} is not a node of the fleet file ({})",
            nodes.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
    for (id, role) in nodes {
        let (cert, key) = (out.join(format!("{id}.pem")), out.join(format!("{id}.key")));
        let wanted = match only {
            Some(o) => o == id,
            None => !cert.exists() || !key.exists(),
        };
        if !wanted {
            continue;
        }
        let c = ca.issue_now(&id, &names_of(fleet, &id, role), fleet.cert_days)?;
        write(&cert, &c.cert_pem, false)?;
        write(&key, &c.key_pem, true)?;
        written.extend([cert, key]);
    }
    Ok(written)
}
