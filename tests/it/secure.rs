//! `nodswarm run --secure`: a real second Zenoh client tries to get in without credentials,
//! and with agent 3's credentials tries to drive and watch agent 4.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nodswarm_protocol::{codec, Command, JoinRequest};

use crate::harness::*;

/// The value after `flag` on the command line of process `pid`.
fn arg_after(pid: u32, flag: &str) -> String {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).expect("process exists");
    let args: Vec<String> = cmdline
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    // `--flag=VALUE`, as the launcher writes it, or `--flag VALUE`.
    let joined = format!("{flag}=");
    if let Some(v) = args.iter().find_map(|a| a.strip_prefix(&joined)) {
        return v.to_owned();
    }
    let i = args.iter().position(|a| a == flag).expect("flag present");
    args[i + 1].clone()
}

fn client(base: Option<&Path>, endpoint: &str, ca: &Path) -> zenoh::Config {
    let mut c = match base {
        Some(file) => zenoh::Config::from_file(file).expect("client config"),
        None => zenoh::Config::default(),
    };
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).expect("config key");
    set("mode", "\"client\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("connect/endpoints", format!("[\"{endpoint}\"]"));
    set(
        "transport/link/tls/root_ca_certificate",
        format!("\"{}\"", ca.display()),
    );
    c
}

async fn open(c: zenoh::Config) -> zenoh::Result<zenoh::Session> {
    tokio::time::timeout(Duration::from_secs(20), zenoh::open(c))
        .await
        .unwrap_or_else(|_| Err("open timed out".into()))
}

#[tokio::test(flavor = "multi_thread")]
async fn only_credentialed_processes_get_in_and_an_agent_reaches_only_its_own_keys() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sec = dir.path().join("secure");
    let out = dir.path().join("out");
    let init = nodswarm()
        .args(["secure", "init", "--agents", "4", "--out"])
        .arg(&sec)
        .output()
        .expect("secure init runs");
    assert!(
        init.status.success(),
        "{}",
        String::from_utf8_lossy(&init.stderr)
    );
    let users = std::fs::metadata(sec.join("users.txt")).expect("users.txt");
    use std::os::unix::fs::PermissionsExt as _;
    assert_eq!(
        users.permissions().mode() & 0o077,
        0,
        "users.txt readable by others"
    );

    let run_name = format!("secure-{}", std::process::id());
    let mut cmd = nodswarm();
    cmd.args(["run", "--run", &run_name, "--quiet", "--realtime"])
        // A long lease: on a loaded machine a starved agent must not count as a victim.
        .args([
            "--agents",
            "4",
            "--duration",
            "30",
            "--lease-ms",
            "10000",
            "--secure",
        ])
        .arg(&sec)
        .arg("--out")
        .arg(&out);
    let launcher = spawn_logged(cmd, &out, "launcher");
    let world = find_process(&["world", "--listen", &run_name], Duration::from_secs(60))
        .expect("world process");
    let endpoint = arg_after(world, "--listen");
    assert!(endpoint.starts_with("tls/"), "not TLS: {endpoint}");
    assert!(
        wait_for_text(
            &out.join("logs/world.log"),
            "run started",
            Duration::from_secs(60)
        ),
        "the secure run never started"
    );
    let ca = sec.join("ca.pem");

    // No credentials, or a wrong password: refused at open.
    assert!(
        open(client(None, &endpoint, &ca)).await.is_err(),
        "a client without credentials got in"
    );
    let mut wrong = client(Some(&sec.join("agent-3.json5")), &endpoint, &ca);
    wrong
        .insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"")
        .expect("key");
    assert!(open(wrong).await.is_err(), "a wrong password got in");

    // Agent 3's credentials.
    let s = open(client(Some(&sec.join("agent-3.json5")), &endpoint, &ca))
        .await
        .expect("agent 3's credentials open a session");
    let root = format!("nodswarm/{run_name}");
    let counter = |key: String| {
        let n = Arc::new(AtomicU64::new(0));
        let m = n.clone();
        let s = s.clone();
        async move {
            let sub = s
                .declare_subscriber(key)
                .callback(move |_| {
                    m.fetch_add(1, Ordering::Relaxed);
                })
                .await
                .expect("declare a subscriber");
            (sub, n)
        }
    };
    let (_own, own_obs) = counter(format!("{root}/agent/0/3/obs")).await;
    let (_other, other_obs) = counter(format!("{root}/agent/0/4/obs")).await;
    // A second session with the same credentials that only subscribes to everything: it
    // may at most receive agent 3's own traffic.
    let s2 = open(client(Some(&sec.join("agent-3.json5")), &endpoint, &ca))
        .await
        .expect("a second session");
    let foreign = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let f = foreign.clone();
    let own_prefix = format!("{root}/agent/0/3/");
    let _all = s2
        .declare_subscriber(format!("{root}/**"))
        .callback(move |sample| {
            let k = sample.key_expr().as_str().to_owned();
            if !k.starts_with(&own_prefix) {
                f.lock().expect("lock").push(k);
            }
        })
        .await
        .expect("declare a wildcard subscriber");
    // Forged commands for agent 4, with any session, and garbage on its key.
    for tick in 0..50u64 {
        let forged = Command {
            agent: 4,
            session: tick.wrapping_mul(0x9e37_79b9_7f4a_7c15),
            tick,
            velocity: nalgebra::Vector2::new(0.2, 0.0),
        };
        s.put(
            format!("{root}/agent/0/4/cmd"),
            codec::encode(&forged).expect("encodes"),
        )
        .await
        .expect("put");
        s.put(format!("{root}/agent/0/4/cmd"), vec![0xAB; 16])
            .await
            .expect("put");
    }
    // The control: garbage on agent 3's own key does reach the world (and is counted).
    for _ in 0..10 {
        s.put(format!("{root}/agent/0/3/cmd"), vec![0xCD; 16])
            .await
            .expect("put");
    }
    // Joining as agent 4 gets no answer.
    let req = JoinRequest {
        agent: 4,
        pid: 1,
        host: "intruder".into(),
        instance: 1,
        claim: 2,
    };
    let replies = s
        .get(format!("{root}/world/join/0/4"))
        .payload(codec::encode(&req).expect("encodes"))
        .timeout(Duration::from_secs(2))
        .await
        .expect("get");
    let mut answers = 0;
    while let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(3), replies.recv_async()).await {
        if r.result().is_ok() {
            answers += 1;
        }
    }
    assert_eq!(answers, 0, "the world answered agent 3's join as agent 4");
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(
        own_obs.load(Ordering::Relaxed) > 0,
        "agent 3's credentials see no own observations (the check could not fail)"
    );
    assert_eq!(
        other_obs.load(Ordering::Relaxed),
        0,
        "agent 3's credentials received agent 4's observations"
    );
    let foreign = foreign.lock().expect("lock").clone();
    assert!(
        foreign.is_empty(),
        "a wildcard subscription received {} foreign samples, e.g. {:?}",
        foreign.len(),
        foreign.first()
    );
    let _ = s.close().await;
    let _ = s2.close().await;

    let r = finish(launcher, &out, "launcher", Duration::from_secs(120));
    assert!(r.status.success(), "secure run failed: {}", r.stderr);
    let summary = summary(&out);
    assert_eq!(summary["finished"], true);
    // Only the 10 control messages reached the world; nothing sent for agent 4 did.
    assert_eq!(
        u(&summary["dropped"], "malformed"),
        10,
        "{}",
        summary["dropped"]
    );
    assert_eq!(
        u(&summary["dropped"], "wrong_session"),
        0,
        "{}",
        summary["dropped"]
    );
    assert_eq!(u(&summary, "agents_alive"), 4);
    assert_eq!(summary["deaths"].as_array().expect("deaths").len(), 0);
    assert_eq!(u(&summary, "rejoins"), 0);
}
