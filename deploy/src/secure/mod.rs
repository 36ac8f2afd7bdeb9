//! `nodswarm secure init`: the configuration that closes the bus to processes that do not
//! belong. It writes, into one folder:
//!
//! - a certificate authority (`ca.pem`; its key is not kept) and the router's TLS
//!   certificate and key (`router-cert.pem`, `router-key.pem`) for the names and addresses
//!   given with `--host` (always `localhost` and `127.0.0.1`);
//! - one user and a random password per agent, for the world, the monitor and the operator
//!   (the launcher's own view), in the router's dictionary `users.txt`;
//! - `world.json5`, the router's Zenoh configuration: TLS listener, user/password
//!   authentication, and access control that denies by default and allows each user only
//!   its own keys (below); and one client configuration per role (`agent-N.json5`,
//!   `monitor.json5`, `operator.json5`, `world-client.json5`) with its credentials and the CA;
//! - `manifest.json`: how many agents the folder serves.
//!
//! Agent N may publish only `agent/N/cmd` and `agent/N/telemetry`, subscribe only to
//! `agent/N/obs`, query only `world/join/N` and hold only the token `alive/agent/N`; the
//! router sends it nothing else. The monitor may read state, events, the event log and
//! telemetry and publish its statistics; the operator may read state and statistics,
//! report faults and see the world's and the agents' tokens (to pace the start). Keys are matched under any run name (`nodswarm/*/...`), spelled only by
//! `protocol/src/keys.rs` (`Keys::any_run`). Secrets are written with mode 0600. The
//! folder's file names and manifest are in `layout.rs`; nothing here opens a session.

use std::io::Write as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_protocol::keys::Keys;
use rand::TryRngCore as _;
use serde_json::{json, Value};

pub(crate) mod layout;

use layout::{world_config, Manifest, MANIFEST};

use crate::cli::secure::{InitArgs, SecureCommand};
use nodswarm_lab::UsageError;

pub(crate) fn run(cmd: SecureCommand) -> Result<()> {
    match cmd {
        SecureCommand::Init(a) => init(&a),
    }
}

fn password() -> Result<String> {
    const ALPHABET: &[u8] = b"ABCDEFGHJKLMNPQRSTUVWXYZabcdefghijkmnopqrstuvwxyz23456789";
    let mut bytes = [0u8; 24];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .context("reading the OS random source")?;
    Ok(bytes
        .iter()
        .map(|b| ALPHABET[*b as usize % ALPHABET.len()] as char)
        .collect())
}

fn write_file(path: &Path, contents: &[u8], secret: bool) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create_new(true)
        .write(true)
        .mode(if secret { 0o600 } else { 0o644 })
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    f.write_all(contents)
        .with_context(|| format!("writing {}", path.display()))
}

/// Where the generated configurations listen and connect: the router on loopback, TLS.
/// Other machines override it with `--listen` and `--connect`.
const ENDPOINT: &str = "tls/127.0.0.1:7447";

/// An ACL rule allowing `messages` in `flows` on `keys` (patterns of `Keys::any_run`).
fn rule(id: String, messages: &[&str], flows: &[&str], keys: Vec<String>) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "messages": messages,
        "flows": flows,
        "key_exprs": keys,
    })
}

/// Putting on `keys` (rule `id`), and learning of the subscribers that route the puts
/// there, on `routes` (`id-routes`): subscribers declared with wildcards must be named.
/// A route declaration carries no data and grants nothing.
fn publish(id: &str, keys: Vec<String>, routes: Vec<String>) -> Vec<Value> {
    vec![
        rule(id.to_owned(), &["put"], &["ingress"], keys),
        rule(
            format!("{id}-routes"),
            &["declare_subscriber"],
            &["egress"],
            routes,
        ),
    ]
}

/// Subscribing to `keys` (rule `id`) and being sent what is put there (`sent_id`).
fn subscribe(id: &str, sent_id: &str, keys: Vec<String>) -> Vec<Value> {
    vec![
        rule(
            id.to_owned(),
            &["declare_subscriber"],
            &["ingress"],
            keys.clone(),
        ),
        rule(sent_id.to_owned(), &["put"], &["egress"], keys),
    ]
}

/// Querying `keys` (rule `id`), learning of the queryables on `routes` (`id-routes`) and
/// being sent their replies (`reply_id`).
fn query(id: &str, reply_id: &str, keys: Vec<String>, routes: Vec<String>) -> Vec<Value> {
    vec![
        rule(id.to_owned(), &["query"], &["ingress"], keys.clone()),
        rule(
            format!("{id}-routes"),
            &["declare_queryable"],
            &["egress"],
            routes,
        ),
        rule(reply_id.to_owned(), &["reply"], &["egress"], keys),
    ]
}

/// Holding the liveliness token `key`.
fn token(id: &str, key: String) -> Vec<Value> {
    vec![rule(
        id.to_owned(),
        &["liveliness_token"],
        &["ingress"],
        vec![key],
    )]
}

/// Agent `n`: its own command and telemetry out, its own observations in, its own join,
/// its own token.
fn agent_rules(k: &Keys, n: u32) -> Vec<Value> {
    let u = format!("agent-{n}");
    let own = vec![k.command(n), k.telemetry(n)];
    let routes = [own.clone(), vec![k.commands_all(), k.telemetry_all()]].concat();
    [
        publish(&format!("{u}-publish"), own, routes),
        subscribe(
            &format!("{u}-observe"),
            &format!("{u}-observations"),
            vec![k.observation(n)],
        ),
        query(
            &format!("{u}-join"),
            &format!("{u}-join-reply"),
            vec![k.join(n)],
            vec![k.join(n), k.join_all()],
        ),
        token(&format!("{u}-token"), k.alive_agent_any(n)),
    ]
    .concat()
}

/// The monitor: state, events and telemetry in, the state and the event log on request,
/// its statistics out.
fn monitor_rules(k: &Keys) -> Vec<Value> {
    let asks = vec![k.world_state(), k.world_state_ring(), k.world_event_log()];
    [
        subscribe(
            "monitor-read",
            "monitor-receive",
            vec![k.world_state(), k.world_events(), k.telemetry_all()],
        ),
        query("monitor-ask", "monitor-answers", asks.clone(), asks),
        publish(
            "monitor-stats",
            vec![k.monitor_stats()],
            vec![k.monitor_stats()],
        ),
        token("monitor-token", k.alive_monitor()),
    ]
    .concat()
}

/// The operator (the launcher's own view): state and statistics in, the state and fault
/// reports on request, the world's and the agents' tokens seen (to pace the start).
fn operator_rules(k: &Keys) -> Vec<Value> {
    let asks = vec![k.world_state(), k.world_fault()];
    [
        subscribe(
            "operator-read",
            "operator-receive",
            vec![k.world_state(), k.monitor_stats()],
        ),
        query("operator-ask", "operator-answers", asks.clone(), asks),
        vec![
            rule(
                "operator-arrivals".into(),
                &["declare_liveliness_subscriber"],
                &["ingress"],
                vec![k.alive_world(), k.alive_agents_all()],
            ),
            rule(
                "operator-arrived".into(),
                &["liveliness_token"],
                &["egress"],
                vec![k.alive_world(), k.alive_agents_all()],
            ),
        ],
    ]
    .concat()
}

/// A world that is not the router itself (behind a zenohd) needs all of the run's keys.
fn world_rules(k: &Keys) -> Vec<Value> {
    let all = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "declare_queryable",
        "reply",
        "liveliness_token",
        "declare_liveliness_subscriber",
        "liveliness_query",
    ];
    vec![rule(
        "world-all".into(),
        &all,
        &["ingress", "egress"],
        vec![k.everything()],
    )]
}

/// The access-control section for `agents` agents: deny by default, and one policy per
/// user binding it to its own rules.
pub(crate) fn access_control(agents: u32) -> Value {
    let k = Keys::any_run();
    let users = (0..agents)
        .map(|n| (format!("agent-{n}"), agent_rules(&k, n)))
        .chain([
            ("monitor".to_owned(), monitor_rules(&k)),
            ("operator".to_owned(), operator_rules(&k)),
            ("world".to_owned(), world_rules(&k)),
        ]);
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (user, user_rules) in users {
        let ids: Vec<Value> = user_rules.iter().map(|r| r["id"].clone()).collect();
        rules.extend(user_rules);
        subjects.push(json!({ "id": user, "usernames": [user] }));
        policies.push(json!({ "id": format!("{user}-policy"), "rules": ids, "subjects": [user] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

fn init(a: &InitArgs) -> Result<()> {
    if a.agents == 0 || a.agents > nodswarm_world_core::scenario::MAX_ROBOTS {
        return Err(UsageError(format!(
            "--agents: must be 1 to {}",
            nodswarm_world_core::scenario::MAX_ROBOTS
        ))
        .into());
    }
    if a.out.join(MANIFEST).exists() {
        return Err(UsageError(format!(
            "--out {}: already holds a secure configuration",
            a.out.display()
        ))
        .into());
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let dir = std::fs::canonicalize(&a.out).context("resolving --out")?;
    let p = |name: &str| dir.join(name).display().to_string();

    // The CA signs the router's certificate; clients trust only the CA.
    let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
    names.extend(a.hosts.iter().cloned());
    let ca_key = rcgen::KeyPair::generate().context("generating the CA key")?;
    let mut ca_params =
        rcgen::CertificateParams::new(Vec::<String>::new()).context("CA parameters")?;
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "nodswarm CA");
    ca_params.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
    ];
    let ca = ca_params.self_signed(&ca_key).context("signing the CA")?;
    let router_key = rcgen::KeyPair::generate().context("generating the router key")?;
    let mut router_params = rcgen::CertificateParams::new(names.clone())
        .map_err(|e| UsageError(format!("--host: {e}")))?;
    router_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "nodswarm router");
    let router = router_params
        .signed_by(&router_key, &ca, &ca_key)
        .context("signing the router certificate")?;
    write_file(&dir.join("ca.pem"), ca.pem().as_bytes(), false)?;
    write_file(&dir.join("router-cert.pem"), router.pem().as_bytes(), false)?;
    write_file(
        &dir.join("router-key.pem"),
        router_key.serialize_pem().as_bytes(),
        true,
    )?;

    let mut users: Vec<(String, String)> = (0..a.agents)
        .map(|n| Ok((format!("agent-{n}"), password()?)))
        .collect::<Result<_>>()?;
    for u in ["world", "monitor", "operator"] {
        users.push((u.to_owned(), password()?));
    }
    let dictionary: String = users.iter().map(|(u, pw)| format!("{u}:{pw}\n")).collect();
    write_file(&dir.join("users.txt"), dictionary.as_bytes(), true)?;

    let router = json!({
        "mode": "router",
        "listen": { "endpoints": [ENDPOINT] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": {
            "link": { "tls": {
                "listen_certificate": p("router-cert.pem"),
                "listen_private_key": p("router-key.pem"),
                "root_ca_certificate": p("ca.pem"),
            } },
            "auth": { "usrpwd": { "dictionary_file": p("users.txt") } },
        },
        "access_control": access_control(a.agents),
    });
    write_file(
        &world_config(&dir),
        serde_json::to_string_pretty(&router)?.as_bytes(),
        true,
    )?;
    for (user, pw) in &users {
        let client = json!({
            "mode": "client",
            "connect": { "endpoints": [ENDPOINT] },
            "scouting": { "multicast": { "enabled": false } },
            "transport": {
                "link": { "tls": { "root_ca_certificate": p("ca.pem") } },
                "auth": { "usrpwd": { "user": user, "password": pw } },
            },
        });
        let file = match user.as_str() {
            "world" => dir.join("world-client.json5"),
            other => dir.join(format!("{other}.json5")),
        };
        write_file(
            &file,
            serde_json::to_string_pretty(&client)?.as_bytes(),
            true,
        )?;
    }
    write_file(
        &dir.join(MANIFEST),
        serde_json::to_string_pretty(&Manifest { agents: a.agents })?.as_bytes(),
        false,
    )?;
    println!(
        "wrote a secure configuration for {} agents to {} (certificate for {})",
        a.agents,
        dir.display(),
        names.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_agent_is_allowed_only_its_own_keys() {
        let acl = access_control(3);
        assert_eq!(acl["default_permission"], "deny");
        let rules = acl["rules"].as_array().expect("rules");
        // What agent 1 may send, and the data it may be sent (route declarations aside,
        // which carry no data).
        let keys_of = |prefix: &str| -> Vec<String> {
            rules
                .iter()
                .filter(|r| r["id"].as_str().is_some_and(|id| id.starts_with(prefix)))
                .filter(|r| {
                    let m = &r["messages"][0];
                    r["flows"][0] == "ingress" || m == "put" || m == "reply"
                })
                .flat_map(|r| r["key_exprs"].as_array().expect("keys").clone())
                .map(|k| k.as_str().expect("key").to_owned())
                .collect()
        };
        let agent1 = keys_of("agent-1-");
        assert!(!agent1.is_empty());
        for k in &agent1 {
            assert!(
                k.contains("/agent/0/1/") || k.ends_with("/join/0/1"),
                "agent 1 may touch {k}"
            );
        }
        // Route declarations are the only egress rules with wildcards, beside the
        // operator's view of the agents' tokens (which carry no data).
        for r in rules {
            let keys = r["key_exprs"].to_string();
            if keys.contains("agent/*") || keys.contains("join/*") {
                let id = r["id"].as_str().expect("id");
                assert!(
                    id.ends_with("-routes")
                        || id.starts_with("monitor-")
                        || id.starts_with("operator-arriv")
                        || id == "world-all",
                    "wildcard in {id}"
                );
            }
        }
        // Every rule allows, and every policy binds its own user only.
        assert!(rules.iter().all(|r| r["permission"] == "allow"));
        for p in acl["policies"].as_array().expect("policies") {
            assert_eq!(p["subjects"].as_array().expect("subjects").len(), 1);
        }
        // The shipped example is what the generator writes.
        let shipped: Value =
            serde_json::from_str(include_str!("../../zenoh/secure-example/world.json5"))
                .expect("the shipped example is JSON");
        assert_eq!(shipped["access_control"], access_control(2));
        // The configuration is what Zenoh itself accepts.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.to_string())
            .expect("zenoh accepts the access-control section");
    }
}
