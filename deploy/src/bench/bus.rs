//! The bare bus: the round trip of one observation-sized frame between the world's side
//! (a router session in this process, listening on loopback as the world does) and one
//! agent's side (a client process, `nodswarm bench echo`, with an agent's Zenoh
//! configuration and runtime), on the keys of robot 0's observation and command. The echo
//! takes each frame as an agent takes an observation (Zenoh's callback hands it to the
//! task that answers) and publishes it back with an agent's command publisher. So 1/RTT
//! is what one lockstep agent could tick at if nodswarm cost nothing. The echo is started
//! as the launcher starts an agent process (`launch::proc`): it logs to `logs/echo.log`
//! and ends with the benchmark however the benchmark ends.

use std::path::Path;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::Histogram;
use nodswarm_protocol::{codec, Observation, PatchId};
use serde::Serialize;
use tokio::sync::watch;
use tokio::time::Instant;
use zenoh::qos::{CongestionControl, Priority};

use crate::cli::bench::EchoArgs;
use crate::cli::{flag, ZenohArgs};
use crate::launch::proc::{Kind, Proc};
use crate::zenoh_cfg::{self, Role};

/// The bare bus's round trip.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct RoundTrip {
    pub frame_bytes: usize,
    pub rounds: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    /// 1 / p50: the most ticks per second one lockstep agent could run at.
    pub ceiling_ticks_per_s: f64,
}

/// An observation as big as the world sends (every optional field present), for tick
/// `tick`: the tick tells each echo apart.
fn frame(tick: u64) -> Result<Vec<u8>> {
    let obs = Observation {
        agent: 0,
        holder: u64::MAX,
        tick,
        t_s: 12.35,
        dt_s: 0.05,
        position: [0.71, -0.18].into(),
        picked: 1,
        picked_total: 17,
        patch: Some(PatchId::One),
        u_signal: Some(1.3),
        finished: false,
    };
    Ok(codec::encode(&obs)?)
}

/// Times `rounds` round trips after as many to warm up; the echo process is started here,
/// logging into `out/logs`, and stopped at the end.
pub(crate) async fn round_trip(rounds: u64, out: &Path) -> Result<RoundTrip> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free port")?
        .port();
    let args = ZenohArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        run: format!("bench-bus-{}", std::process::id()),
        ..ZenohArgs::default()
    };
    let keys = zenoh_cfg::keys(&args)?;
    let session = zenoh::open(zenoh_cfg::config(&args, Role::World)?)
        .await
        .map_err(|e| anyhow!("{e}"))
        .context("opening the benchmark's router session")?;
    let pongs = session
        .declare_subscriber(keys.command(0))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let pings = session
        .declare_publisher(keys.observation(0))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut echo = start_echo(&args, out)?;
    // The echo is there when it answers; until then, ask every 100 ms (30 s at most).
    let ready_by = Instant::now() + Duration::from_secs(30);
    let mut tick = 0u64;
    loop {
        if Instant::now() > ready_by {
            bail!(
                "the echo process did not answer within 30 s; last lines of {}:\n{}",
                echo.log.display(),
                echo.tail(15)
            );
        }
        pings.put(frame(tick)?).await.map_err(|e| anyhow!("{e}"))?;
        if tokio::time::timeout(Duration::from_millis(100), pongs.recv_async())
            .await
            .is_ok()
        {
            break;
        }
        tick += 1;
    }
    let mut us = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).expect("static bounds");
    let bytes = frame(0)?.len();
    for i in 0..2 * rounds {
        tick += 1;
        let ping = frame(tick)?;
        let t0 = Instant::now();
        pings.put(ping).await.map_err(|e| anyhow!("{e}"))?;
        // Skip the late answers of the warm-up pings.
        loop {
            let pong = tokio::time::timeout(Duration::from_secs(5), pongs.recv_async())
                .await
                .map_err(|_| anyhow!("no echo within 5 s"))?
                .map_err(|e| anyhow!("{e}"))?;
            if codec::decode::<Observation>(&pong.payload().to_bytes())?.tick == tick {
                break;
            }
        }
        if i >= rounds {
            us.saturating_record(u64::try_from(t0.elapsed().as_micros()).unwrap_or(u64::MAX));
        }
    }
    // An empty frame ends the echo.
    pings.put(Vec::new()).await.map_err(|e| anyhow!("{e}"))?;
    if tokio::time::timeout(Duration::from_secs(5), echo.child.wait())
        .await
        .is_err()
    {
        let _ = echo.child.kill().await;
    }
    let _ = session.close().await;
    let p50 = us.value_at_quantile(0.5) as f64;
    Ok(RoundTrip {
        frame_bytes: bytes,
        rounds,
        p50_us: p50,
        p99_us: us.value_at_quantile(0.99) as f64,
        ceiling_ticks_per_s: 1e6 / p50,
    })
}

/// Starts `nodswarm bench echo` on the benchmark's router (`bus`) as the launcher starts an
/// agent process: an agent's Zenoh runtime, its own log (`out/logs/echo.log`), and a child
/// that ends with this process, `kill -9` included (`roles::end_with_launcher`).
fn start_echo(bus: &ZenohArgs, out: &Path) -> Result<Proc> {
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let args = [
        "bench".to_owned(),
        "echo".to_owned(),
        flag("--connect", &bus.listen[0]),
        flag("--run", &bus.run),
    ];
    Proc::spawn(
        &exe,
        "the echo process".into(),
        &args,
        logs.join("echo.log"),
        Kind::Agent { nice: 0 },
        false,
    )
}

/// `nodswarm bench echo`: answers every frame on robot 0's observation key with the same
/// frame on its command key, the way an agent answers, until an empty frame arrives.
pub(crate) async fn echo(a: &EchoArgs) -> Result<()> {
    let args = ZenohArgs {
        connect: vec![a.connect.clone()],
        run: a.run.clone(),
        ..ZenohArgs::default()
    };
    let keys = zenoh_cfg::keys(&args)?;
    let session = zenoh::open(zenoh_cfg::config(&args, Role::Agent { lease_ms: 3000 })?)
        .await
        .map_err(|e| anyhow!("{e}"))
        .context("opening the echo's session")?;
    let (tx, mut latest) = watch::channel::<Option<Vec<u8>>>(None);
    let _pings = session
        .declare_subscriber(keys.observation(0))
        .callback(move |sample| {
            tx.send_replace(Some(sample.payload().to_bytes().into_owned()));
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let pongs = session
        .declare_publisher(keys.command(0))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    while latest.changed().await.is_ok() {
        let Some(frame) = latest.borrow_and_update().clone() else {
            continue;
        };
        if frame.is_empty() {
            break;
        }
        pongs.put(frame).await.map_err(|e| anyhow!("{e}"))?;
    }
    let _ = session.close().await;
    Ok(())
}
