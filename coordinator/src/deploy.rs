//! `coordinator deploy-config`: per-node Zenoh configurations and credentials for a scenario.
//!
//! A deployment is one Zenoh router (`lfc-router`) and one Zenoh peer per node (coordinator,
//! plant i, controller i). The router's address is the only configuration the hosts share: every
//! peer connects to it, learns the others from its gossip and connects to them directly, so data
//! take one hop. Every link is TLS 1.3 with mutual authentication against a CA generated here
//! (`transport/link/tls/enable_mtls`); the certificate common name is the process's identity
//! (`router`, `coordinator`, `plant-3`, `controller-3`). Zenoh's own access control
//! (`access_control`, `default_permission: "deny"`), the same rules in every process, then
//! decides per link, per direction and per key what may pass:
//!
//! - a process accepts a put only from the identity that owns the key (controller i:
//!   `area/i/cmd`; plant i: `area/i/meas`, `area/i/freq`, `area/i/record`; the coordinator: `clock`,
//!   `disturbance/*`; everybody its own `status/<role>/<i>`), a liveliness token only on the
//!   sender's own `alive/<role>/<i>`, and a subscription only on what the sender's role reads;
//! - a query on the clock only from a controller (a restarted one fetching the run's `Start`),
//!   and the clock's queryable declaration and replies only from the coordinator;
//! - it sends data to an identity only on the keys that identity reads (so a certificate of
//!   another area does not even see this area's measurements);
//! - the router is trusted with declarations and liveliness only, never with data: a process
//!   that could only reach another through the router gets nothing through.
//!
//! A process without a certificate of the CA fails the TLS handshake; one with a certificate of
//! an unknown name (`--extra-cert`) or of another area connects and is denied. Denied messages
//! are dropped silently by Zenoh; the receivers' counters show it.
//!
//! Zenoh 1.10's TLS link reads and writes one rustls connection from two tasks without mutual
//! exclusion; when they run on two threads at once the link fails ("handshake not complete")
//! under load. Every process of a TLS deployment must therefore run Zenoh with one I/O thread:
//! `ZENOH_RUNTIME` = [`crate::launch::ZENOH_RUNTIME_HANDOVER`] (the coordinator and `lfc-router`
//! set it themselves; scripts and units set it for the nodes). docs/deploy.md.
//!
//! Layout written to `--out DIR`:
//!
//! | file | content |
//! | --- | --- |
//! | `ca.pem` | the deployment's CA certificate (trust anchor of every process) |
//! | `ca.key` | its private key (mode 0600; needed only to issue more certificates) |
//! | `certs/<name>.pem`, `certs/<name>.key` | each identity's certificate and key (0600) |
//! | `<name>.json5` | the Zenoh configuration of that process (`router.json5`, `plant-1.json5` ...) |
//! | `deployment.json` | what was generated: identities, keys, router endpoints, options |
//!
//! Key expressions in the rules use `lfc/*/...` (any run id) unless `--run-id` pins one, so one
//! deployment serves many runs. Peers listen on `tls/0.0.0.0:0` unless given `--listen`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use proto::keys::{self, RunId};
use proto::Role;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{json, Value};

use crate::output::{create_dir, write_file};
use crate::scenario::Scenario;

/// Default port of the router.
pub const ROUTER_PORT: u16 = 7447;

/// Options of `coordinator deploy-config`.
#[derive(Debug, Clone)]
pub struct DeployOptions {
    pub out: PathBuf,
    /// Endpoints the nodes connect to, e.g. `tls/10.77.0.1:7447` (the router's addresses; its
    /// certificate names these hosts). Default `tls/127.0.0.1:7447`.
    pub routers: Vec<String>,
    /// Endpoints the router listens on. Default `tls/0.0.0.0:<port of the first router>`.
    pub router_listen: Vec<String>,
    /// Pin the rules to one run id instead of `*`.
    pub run_id: Option<String>,
    /// Write `access_control` enabled (the deployment) or disabled (a baseline with TLS only).
    pub acl: bool,
    /// Directory the configs name for the certificates (default: `OUT`, absolute). Use it when
    /// the files are installed elsewhere, e.g. `/etc/lfc`.
    pub cert_dir: Option<PathBuf>,
    /// Validity of the certificates, in days from yesterday.
    pub valid_days: u32,
    /// Extra certificates of the CA with no rights at all (e.g. for a monitoring tool, or the
    /// rogue of the access-control test): they pass the TLS handshake, and the access control
    /// denies them everything.
    pub extra_certs: Vec<String>,
}

impl DeployOptions {
    pub fn new(out: impl Into<PathBuf>) -> Self {
        DeployOptions {
            out: out.into(),
            routers: vec![],
            router_listen: vec![],
            run_id: None,
            acl: true,
            cert_dir: None,
            valid_days: 365,
            extra_certs: vec![],
        }
    }
}

/// One identity of a deployment: a certificate common name and what that node does on the wire.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Identity {
    /// Certificate common name and file stem: `coordinator`, `plant-1`, `controller-1`.
    pub name: String,
    pub role: String,
    /// 1-based area (0 for the coordinator).
    pub area: u16,
    /// Keys this node alone may put on.
    pub puts: Vec<String>,
    /// Keys this node subscribes to (and the router forwards to it).
    pub reads: Vec<String>,
    /// Its liveliness token key.
    pub token: String,
    /// Keys it answers queries on (the coordinator: the clock, whose queryable hands a late
    /// joiner the run's `Start`).
    pub serves: Vec<String>,
    /// Keys it may query (controllers: the clock, to rejoin a run after a restart).
    pub asks: Vec<String>,
}

/// The file name of a node's Zenoh configuration in a deployment directory
/// (`role` as in the key scheme: `plant`, `controller`, `coordinator`).
pub fn node_config_path(dir: &Path, role: &str, area: usize) -> PathBuf {
    if role == "coordinator" {
        dir.join("coordinator.json5")
    } else {
        dir.join(format!("{role}-{area}.json5"))
    }
}

/// The run-id chunk of the rules: the pinned id or `*` (any single chunk).
fn run_chunk(run_id: Option<&str>) -> Result<String> {
    match run_id {
        Some(r) => {
            RunId::new(r).map_err(|e| anyhow::anyhow!("--run-id {r}: {e}"))?;
            Ok(r.to_string())
        }
        None => Ok("*".to_string()),
    }
}

/// Builds a key with the proto crate's builders on a placeholder run id, then swaps in `run`
/// (`*` is not a valid run id for the builders, on purpose).
fn key(run: &str, build: impl Fn(&RunId) -> String) -> String {
    const PLACEHOLDER: &str = "RUNIDPLACEHOLDER";
    let placeholder = RunId::new(PLACEHOLDER).expect("valid placeholder");
    let k = build(&placeholder);
    k.replacen(PLACEHOLDER, run, 1)
}

/// The identities of a scenario's nodes and the keys each owns and reads.
pub fn identities(scenario: &Scenario, run_id: Option<&str>) -> Result<Vec<Identity>> {
    let run = run_chunk(run_id)?;
    let n = scenario.area_count();
    let mut out = vec![Identity {
        name: "coordinator".into(),
        role: "coordinator".into(),
        area: 0,
        puts: std::iter::once(key(&run, keys::clock))
            .chain((1..=n as u16).map(|i| key(&run, |r| keys::disturbance(r, i))))
            .chain(std::iter::once(key(&run, |r| {
                keys::status(r, Role::Coordinator, 0)
            })))
            .collect(),
        reads: vec![key(&run, keys::all)],
        token: key(&run, |r| keys::alive(r, Role::Coordinator, 0)),
        serves: vec![key(&run, keys::clock)],
        asks: vec![],
    }];
    for (i, model) in scenario.system.model.areas.iter().enumerate() {
        let a = u16::try_from(i + 1).context("too many areas")?;
        let mut plant_reads = vec![
            key(&run, |r| keys::command(r, a)),
            key(&run, |r| keys::disturbance(r, a)),
            key(&run, keys::clock),
        ];
        for nb in &model.neighbours {
            let w = u16::try_from(nb.area + 1).context("neighbour index too large")?;
            plant_reads.push(key(&run, |r| keys::frequency(r, w)));
        }
        out.push(Identity {
            name: format!("plant-{a}"),
            role: "plant".into(),
            area: a,
            puts: vec![
                key(&run, |r| keys::measurement(r, a)),
                key(&run, |r| keys::frequency(r, a)),
                key(&run, |r| keys::record(r, a)),
                key(&run, |r| keys::status(r, Role::Plant, a)),
            ],
            reads: plant_reads,
            token: key(&run, |r| keys::alive(r, Role::Plant, a)),
            // A plant lost ends the run: it never rejoins, so it never asks.
            serves: vec![],
            asks: vec![],
        });
        out.push(Identity {
            name: format!("controller-{a}"),
            role: "controller".into(),
            area: a,
            puts: vec![
                key(&run, |r| keys::command(r, a)),
                key(&run, |r| keys::status(r, Role::Controller, a)),
            ],
            reads: vec![
                key(&run, |r| keys::measurement(r, a)),
                key(&run, keys::clock),
            ],
            token: key(&run, |r| keys::alive(r, Role::Controller, a)),
            serves: vec![],
            asks: vec![key(&run, keys::clock)],
        });
    }
    Ok(out)
}

fn rule(id: &str, messages: &[&str], flows: &[&str], key_exprs: &[String]) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "messages": messages,
        "flows": flows,
        "key_exprs": key_exprs,
    })
}

/// The access control of every process (router and nodes alike): every identity is a subject
/// (by certificate common name) with exactly its own keys; the router may only pass on
/// declarations and liveliness, never data.
pub fn mesh_acl(ids: &[Identity], run: &str, enabled: bool) -> Value {
    let all = format!("lfc/{run}/**");
    let alive = format!("lfc/{run}/alive/**");
    let mut rules = vec![
        // Declarations the router passes on to anyone of the deployment: metadata only (which
        // keys have subscribers / which nodes are alive), never data.
        rule(
            "any-declarations-out",
            &["declare_subscriber"],
            &["egress"],
            std::slice::from_ref(&all),
        ),
        rule(
            "any-liveliness",
            &[
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &["egress"],
            std::slice::from_ref(&alive),
        ),
        rule(
            "any-watch-liveliness",
            &["declare_liveliness_subscriber", "liveliness_query"],
            &["ingress"],
            std::slice::from_ref(&alive),
        ),
    ];
    let mut subjects = Vec::new();
    let mut policies = vec![];
    let mut everyone: Vec<String> = ids.iter().map(|i| i.name.clone()).collect();
    everyone.push("router".to_string());
    subjects.push(json!({"id": "router", "cert_common_names": ["router"]}));
    policies.push(json!({
        "id": "everyone",
        "rules": ["any-declarations-out", "any-liveliness", "any-watch-liveliness"],
        "subjects": everyone,
    }));
    for id in ids {
        subjects.push(json!({"id": id.name, "cert_common_names": [id.name]}));
        rules.push(rule(
            &format!("{}-puts", id.name),
            &["put"],
            &["ingress"],
            &id.puts,
        ));
        rules.push(rule(
            &format!("{}-reads", id.name),
            &["put"],
            &["egress"],
            &id.reads,
        ));
        rules.push(rule(
            &format!("{}-subscribes", id.name),
            &["declare_subscriber"],
            &["ingress"],
            &id.reads,
        ));
        rules.push(rule(
            &format!("{}-token", id.name),
            &["liveliness_token"],
            &["ingress"],
            std::slice::from_ref(&id.token),
        ));
        let mut own = vec![
            format!("{}-puts", id.name),
            format!("{}-reads", id.name),
            format!("{}-subscribes", id.name),
            format!("{}-token", id.name),
        ];
        // Queries (a restarted controller fetching the Start): the server's queryable
        // declaration and replies come in only from the server, the queries only from those
        // allowed to ask; each process sends them only to those same identities.
        let queryable = ["declare_queryable", "reply"];
        for (keys, (incoming, incoming_messages), (outgoing, outgoing_messages)) in [
            (
                &id.serves,
                ("serves", &queryable[..]),
                ("is-asked", &["query"][..]),
            ),
            (
                &id.asks,
                ("asks", &["query"][..]),
                ("is-answered", &queryable[..]),
            ),
        ] {
            if keys.is_empty() {
                continue;
            }
            for (suffix, messages, flow) in [
                (incoming, incoming_messages, "ingress"),
                (outgoing, outgoing_messages, "egress"),
            ] {
                let rule_id = format!("{}-{suffix}", id.name);
                rules.push(rule(&rule_id, messages, &[flow], keys));
                own.push(rule_id);
            }
        }
        policies.push(json!({
            "id": id.name,
            "rules": own,
            "subjects": [id.name],
        }));
    }
    json!({
        "enabled": enabled,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// `tls/10.0.0.1:7447` -> (`10.0.0.1`, 7447).
fn endpoint_host_port(endpoint: &str) -> Result<(String, u16)> {
    let rest = endpoint
        .split_once('/')
        .map(|(proto, rest)| {
            if proto != "tls" {
                bail!("router endpoint {endpoint}: a deployment uses tls/HOST:PORT")
            }
            Ok(rest)
        })
        .transpose()?
        .with_context(|| format!("router endpoint {endpoint}: expected tls/HOST:PORT"))?;
    let rest = rest.split('#').next().unwrap_or(rest);
    let (host, port) = rest
        .rsplit_once(':')
        .with_context(|| format!("router endpoint {endpoint}: no port"))?;
    let host = host
        .trim_start_matches('[')
        .trim_end_matches(']')
        .to_string();
    let port = port
        .parse()
        .with_context(|| format!("router endpoint {endpoint}: bad port"))?;
    Ok((host, port))
}

struct Ca {
    cert_pem: String,
    key_pem: String,
    issuer: Issuer<'static, KeyPair>,
}

fn validity(params: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(days.max(1) as i64);
}

fn new_ca(days: u32) -> Result<Ca> {
    let mut params = CertificateParams::new(Vec::<String>::new())?;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params
        .distinguished_name
        .push(DnType::CommonName, "lfc-testbed deployment CA");
    params
        .distinguished_name
        .push(DnType::OrganizationName, "lfc-testbed");
    params.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
    ];
    validity(&mut params, days);
    let key = KeyPair::generate()?;
    let cert = params.self_signed(&key)?;
    let key_pem = key.serialize_pem();
    Ok(Ca {
        cert_pem: cert.pem(),
        key_pem,
        issuer: Issuer::new(params, key),
    })
}

/// A leaf certificate with common name `cn`, usable as TLS client and server, signed by the
/// CA. Returns (certificate PEM, key PEM).
fn leaf(
    issuer: &Issuer<'_, KeyPair>,
    cn: &str,
    sans: &[String],
    days: u32,
) -> Result<(String, String)> {
    let mut params = CertificateParams::new(sans.to_vec())
        .with_context(|| format!("subject alt names {sans:?}"))?;
    params.distinguished_name.push(DnType::CommonName, cn);
    params
        .distinguished_name
        .push(DnType::OrganizationName, "lfc-testbed");
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    validity(&mut params, days);
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, issuer)?;
    Ok((cert.pem(), key.serialize_pem()))
}

fn write_secret(path: &Path, content: &str) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("writing {}", path.display()))?;
    f.write_all(content.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn path_str(p: &Path) -> String {
    p.display().to_string()
}

/// The TLS part of a process's configuration: the same certificate when listening and when
/// connecting, the other side's certificate required and checked against the deployment's CA.
/// Peers connect to each other at addresses gossip tells them, which no certificate can list in
/// advance, so `verify_name_on_connect` is off: identity is the chain to the deployment's CA
/// plus the common name, which the access control checks.
fn tls_config(cert_dir: &Path, name: &str) -> Value {
    let ca = path_str(&cert_dir.join("ca.pem"));
    let cert = path_str(&cert_dir.join("certs").join(format!("{name}.pem")));
    let key = path_str(&cert_dir.join("certs").join(format!("{name}.key")));
    json!({
        "root_ca_certificate": ca,
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": true,
        "verify_name_on_connect": false,
    })
}

/// What [`write_deployment`] produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Deployment {
    pub schema: &'static str,
    pub scenario: String,
    pub dir: PathBuf,
    pub routers: Vec<String>,
    pub router_listen: Vec<String>,
    pub access_control: bool,
    pub run_id: String,
    pub identities: Vec<Identity>,
    pub files: Vec<PathBuf>,
}

/// Writes the CA, one certificate per identity (router, coordinator, plants, controllers) and
/// one Zenoh configuration per process into `opts.out`.
pub fn write_deployment(scenario: &Scenario, opts: &DeployOptions) -> Result<Deployment> {
    let run = run_chunk(opts.run_id.as_deref())?;
    let ids = identities(scenario, opts.run_id.as_deref())?;
    let routers = if opts.routers.is_empty() {
        vec![format!("tls/127.0.0.1:{ROUTER_PORT}")]
    } else {
        opts.routers.clone()
    };
    let mut router_hosts = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    let mut first_port = None;
    for r in &routers {
        let (host, port) = endpoint_host_port(r)?;
        first_port.get_or_insert(port);
        if !router_hosts.contains(&host) {
            router_hosts.push(host);
        }
    }
    let router_listen = if opts.router_listen.is_empty() {
        vec![format!("tls/0.0.0.0:{}", first_port.unwrap_or(ROUTER_PORT))]
    } else {
        opts.router_listen.clone()
    };
    for l in &router_listen {
        endpoint_host_port(l)?;
    }

    create_dir(&opts.out.join("certs"))?;
    let out = opts
        .out
        .canonicalize()
        .with_context(|| format!("resolving {}", opts.out.display()))?;
    let cert_dir = opts.cert_dir.clone().unwrap_or_else(|| out.clone());
    let mut files = Vec::new();

    let ca = new_ca(opts.valid_days)?;
    write_file(&out.join("ca.pem"), &ca.cert_pem)?;
    write_secret(&out.join("ca.key"), &ca.key_pem)?;
    files.push(out.join("ca.pem"));
    files.push(out.join("ca.key"));
    let mut names: Vec<(&str, Vec<String>)> = vec![("router", router_hosts)];
    names.extend(ids.iter().map(|i| (i.name.as_str(), vec![])));
    for extra in &opts.extra_certs {
        if extra == "router" || ids.iter().any(|i| &i.name == extra) {
            bail!("--extra-cert {extra}: that name is an identity of the deployment");
        }
        names.push((extra.as_str(), vec![]));
    }
    for (name, sans) in &names {
        let (cert, key) = leaf(&ca.issuer, name, sans, opts.valid_days)?;
        let c = out.join("certs").join(format!("{name}.pem"));
        let k = out.join("certs").join(format!("{name}.key"));
        write_file(&c, cert)?;
        write_secret(&k, &key)?;
        files.push(c);
        files.push(k);
    }

    let common = |mode: &str| {
        json!({
            "mode": mode,
            "scouting": {
                "multicast": {"enabled": false},
                // One link per pair of peers, not two racing ones (transport's reason).
                "gossip": {
                    "enabled": true,
                    "autoconnect_strategy": transport::gossip_autoconnect_strategy(),
                },
            },
        })
    };
    let mut router = common("router");
    router["listen"] = json!({"endpoints": router_listen});
    router["connect"] = json!({"endpoints": []});
    router["transport"] = json!({"link": {"tls": tls_config(&cert_dir, "router")}});
    let acl = mesh_acl(&ids, &run, opts.acl);
    router["access_control"] = acl.clone();
    let path = out.join("router.json5");
    write_file(
        &path,
        header_comment("router", scenario, opts) + &serde_json::to_string_pretty(&router)?,
    )?;
    files.push(path);

    for id in &ids {
        let mut c = common("peer");
        c["connect"] = json!({"endpoints": routers});
        c["listen"] = json!({"endpoints": [format!("tls/0.0.0.0:0")]});
        c["transport"] = json!({"link": {"tls": tls_config(&cert_dir, &id.name)}});
        c["access_control"] = acl.clone();
        let path = node_config_path(&out, &id.role, id.area as usize);
        write_file(
            &path,
            header_comment(&id.name, scenario, opts) + &serde_json::to_string_pretty(&c)?,
        )?;
        files.push(path);
    }
    let deployment = Deployment {
        schema: "lfc-deployment/1",
        scenario: scenario.name().to_string(),
        dir: out.clone(),
        routers,
        router_listen,
        access_control: opts.acl,
        run_id: run,
        identities: ids,
        files,
    };
    write_file(
        &out.join("deployment.json"),
        serde_json::to_string_pretty(&deployment)?,
    )?;
    Ok(deployment)
}

/// `coordinator deploy-config`: writes the deployment and says what is where.
pub fn cmd_deploy_config(scenario: &Scenario, opts: &DeployOptions) -> Result<()> {
    let d = write_deployment(scenario, opts)?;
    crate::outln!(
        "deployment for scenario {} in {} ({} identities + router, access control {})",
        d.scenario,
        d.dir.display(),
        d.identities.len(),
        if d.access_control { "on" } else { "OFF" }
    );
    crate::outln!(
        "  router:      lfc-router --zenoh-config {}",
        d.dir.join("router.json5").display()
    );
    crate::outln!(
        "  coordinator: coordinator run SCENARIO --attach --zenoh-config {}",
        d.dir.join("coordinator.json5").display()
    );
    crate::outln!(
        "  nodes:       plant-node|controller-node --area I --config RUN_OUT/nodes/ROLE-I.json \\"
    );
    crate::outln!(
        "                 --zenoh-config {}/ROLE-I.json5",
        d.dir.display()
    );
    crate::outln!("  nodes connect to {}", d.routers.join(", "));
    Ok(())
}

fn header_comment(name: &str, scenario: &Scenario, opts: &DeployOptions) -> String {
    format!(
        "// Zenoh configuration of `{name}`, written by `coordinator deploy-config` for scenario \
         `{}`\n// (access control {}). Regenerate instead of editing; see docs/deploy.md.\n",
        scenario.name(),
        if opts.acl { "on" } else { "OFF" }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse() {
        assert_eq!(
            endpoint_host_port("tls/10.0.0.1:7447").unwrap(),
            ("10.0.0.1".into(), 7447)
        );
        assert!(endpoint_host_port("tcp/10.0.0.1:7447").is_err());
        assert!(endpoint_host_port("tls/10.0.0.1").is_err());
    }

    #[test]
    fn keys_follow_the_proto_builders() {
        let k = key("*", |r| keys::command(r, 3));
        assert_eq!(k, "lfc/*/area/3/cmd");
        let k = key("run7", keys::all);
        assert_eq!(k, "lfc/run7/**");
    }
}
