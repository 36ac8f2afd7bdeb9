//! The agent's Zenoh shell: joins the world, then answers each observation of its own robot
//! with one command. It subscribes to nothing but its own observation key: no peer
//! communication. When the world goes quiet it holds still (it sends nothing) and keeps its
//! liveliness token, and it re-joins if the world no longer knows it.

use std::time::Duration;

use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{
    codec, Command, DropCounter, DropKind, JoinGrant, JoinReply, JoinRequest, Observation,
};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};
use zenoh::handlers::RingChannel;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use nodswarm_protocol::slots::Slots;
use nodswarm_protocol::snapshot::SnapshotKind;

use nodswarm_agent_core::AgentCore;

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub keys: Keys,
    pub id: u32,
    /// Each join query waits this long for the world's answer.
    pub join_timeout: Duration,
    /// After this long without an observation the agent asks the world whether it still
    /// knows it (a re-join with the same pid keeps the session when it does).
    pub silence_before_rejoin: Duration,
    /// The robot's own disk: the agent saves its decision state here after every step and
    /// resumes from it when restarted. Without it, a restarted agent starts afresh from its
    /// position (sign z(0) = sign x(0)).
    pub state_dir: Option<std::path::PathBuf>,
}

const STATE_KIND: SnapshotKind = SnapshotKind::AgentState;

/// The saved state if one fits the grant, else a fresh core; and where to save from now
/// on (two files rewritten in turn, `agent-N-a.snap` and `agent-N-b.snap`).
fn initial_core(opts: &AgentOptions, grant: &JoinGrant) -> (AgentCore, Option<Slots>) {
    let id = opts.id;
    let Some(dir) = &opts.state_dir else {
        return (AgentCore::new(grant), None);
    };
    let stem = format!("agent-{id}");
    if let Err(e) = std::fs::create_dir_all(dir) {
        warn!(agent = id, dir = %dir.display(), "cannot create the state folder: {e}");
    }
    let (saved, damaged) = Slots::load::<AgentCore>(dir, &stem, STATE_KIND);
    for d in damaged {
        warn!(agent = id, "unusable saved state: {d}");
    }
    let next_commit = saved.first().map_or(0, |(c, _)| c + 1);
    let core = match saved.into_iter().next() {
        Some((_, mut core)) if core.fits(grant) => {
            info!(agent = id, z = core.z(), "resumed from its saved state");
            core.rebind(grant);
            core
        }
        Some(_) => {
            warn!(
                agent = id,
                "saved state is for another robot or run: starting afresh"
            );
            AgentCore::new(grant)
        }
        None => AgentCore::new(grant),
    };
    let slots = match Slots::open(dir, &stem, STATE_KIND, next_commit, false) {
        Ok(s) => Some(s),
        Err(e) => {
            warn!(agent = id, "cannot save its state: {e}");
            None
        }
    };
    (core, slots)
}

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("agent {id}: zenoh failed to {what}: {source}")]
    Zenoh {
        id: u32,
        what: &'static str,
        source: zenoh::Error,
    },
    #[error("agent {id}: the world refused the join: {reason}")]
    Refused { id: u32, reason: String },
    #[error("agent {id}: encoding failed: {source}")]
    Encode { id: u32, source: codec::CodecError },
}

/// How an agent's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The world said the run is over.
    Finished,
    /// Shut down from outside (signal) before the end.
    Interrupted,
}

/// Runs agent `opts.id` until the world finishes the run or `shutdown` fires.
pub async fn run(
    session: Session,
    opts: AgentOptions,
    shutdown: CancellationToken,
) -> Result<AgentExit, AgentError> {
    let id = opts.id;
    let keys = &opts.keys;
    let zerr = |what: &'static str| move |source| AgentError::Zenoh { id, what, source };
    let _token = session
        .liveliness()
        .declare_token(keys.alive_agent(id))
        .await
        .map_err(zerr("declare its liveliness token"))?;
    // Latest-wins: an agent that fell behind wants the newest observation, and a full
    // channel must never block Zenoh's receive thread.
    let observations = session
        .declare_subscriber(keys.observation(id))
        .with(RingChannel::new(1))
        .await
        .map_err(zerr("subscribe to its observations"))?;
    let commands = session
        .declare_publisher(keys.command(id))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .await
        .map_err(zerr("declare its command publisher"))?;
    let telemetry = session
        .declare_publisher(keys.telemetry(id))
        // Block: the monitor records the opinion trajectories from telemetry.
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr("declare its telemetry publisher"))?;

    let Some(mut grant) = join(&session, &opts, &shutdown).await? else {
        return Ok(AgentExit::Interrupted);
    };
    let (mut core, mut save_to) = initial_core(&opts, &grant);
    let mut rolled_back_warned = false;
    // The last command sent: a repeated observation of the same tick gets the same bytes.
    let mut last: Option<(u64, Vec<u8>)> = None;
    let mut drops = DropCounter::default();
    let mut last_seen = Instant::now();
    loop {
        let sample = tokio::select! {
            _ = shutdown.cancelled() => return Ok(AgentExit::Interrupted),
            s = tokio::time::timeout(opts.silence_before_rejoin, observations.recv_async()) => s,
        };
        let sample = match sample {
            Ok(Ok(sample)) => sample,
            Ok(Err(e)) => {
                warn!(agent = id, "observation channel closed: {e}");
                return Ok(AgentExit::Interrupted);
            }
            Err(_elapsed) => {
                // The world is quiet: hold still (send nothing), keep the token, and check
                // that the world still counts this agent as live.
                info!(
                    agent = id,
                    silent_s = last_seen.elapsed().as_secs_f64(),
                    "no observation; asking the world"
                );
                let Some(g) = join(&session, &opts, &shutdown).await? else {
                    return Ok(AgentExit::Interrupted);
                };
                if g.session != grant.session {
                    info!(agent = id, tick = g.tick, "re-joined with a new session");
                    // With its own saved state the robot keeps its opinion; without, it
                    // starts afresh from where it stands.
                    if opts.state_dir.is_none() {
                        core = AgentCore::new(&g);
                    } else {
                        core.rebind(&g);
                    }
                    last = None;
                    grant = g;
                }
                continue;
            }
        };
        let obs = match codec::decode::<Observation>(&sample.payload().to_bytes()) {
            Ok(obs) => obs,
            Err(e) => {
                if drops.record(DropKind::MalformedObservation) {
                    warn!(agent = id, "dropped a malformed observation: {e}");
                }
                continue;
            }
        };
        if obs.agent != id || obs.session != grant.session {
            if drops.record(DropKind::ForeignObservation) {
                warn!(
                    agent = id,
                    "dropped an observation for another agent or session"
                );
            }
            continue;
        }
        last_seen = Instant::now();
        if obs.finished {
            info!(agent = id, tick = obs.tick, "the world finished the run");
            return Ok(AgentExit::Finished);
        }
        let bytes = match &last {
            // Asked again for a tick it answered (a resend, or a world resumed from its
            // checkpoint of that tick): the same command, without stepping twice.
            Some((tick, bytes)) if *tick == obs.tick => bytes.clone(),
            _ => {
                if let Some((tick, _)) = &last {
                    if *tick > obs.tick && !rolled_back_warned {
                        // Only a world resumed from an older checkpoint (its state lost in
                        // a power cut) asks for an earlier tick: the opinion cannot rewind,
                        // so the agent steps on, and the run is no longer reproducible.
                        warn!(
                            agent = id,
                            answered = *tick,
                            asked = obs.tick,
                            "the world went back in time"
                        );
                        rolled_back_warned = true;
                    }
                }
                let decision = core.step(&obs);
                if let Some(slots) = &mut save_to {
                    if let Err(e) = slots.save(&core) {
                        warn!(agent = id, "state not saved: {e}");
                    }
                }
                let cmd = Command {
                    agent: id,
                    session: grant.session,
                    tick: obs.tick,
                    velocity: decision.velocity,
                };
                let bytes =
                    codec::encode(&cmd).map_err(|source| AgentError::Encode { id, source })?;
                if obs.tick % u64::from(grant.telemetry_every.max(1)) == 0 {
                    let t = codec::encode(&decision.telemetry)
                        .map_err(|source| AgentError::Encode { id, source })?;
                    if let Err(e) = telemetry.put(t).await {
                        debug!(agent = id, "telemetry not sent: {e}");
                    }
                }
                last = Some((obs.tick, bytes.clone()));
                bytes
            }
        };
        commands
            .put(bytes)
            .await
            .map_err(zerr("publish its command"))?;
    }
}

/// Asks the world to join until it answers (or `shutdown`). `None` means interrupted.
async fn join(
    session: &Session,
    opts: &AgentOptions,
    shutdown: &CancellationToken,
) -> Result<Option<JoinGrant>, AgentError> {
    let id = opts.id;
    let request = JoinRequest {
        agent: id,
        pid: std::process::id(),
        host: hostname(),
    };
    let payload = codec::encode(&request).map_err(|source| AgentError::Encode { id, source })?;
    let started = Instant::now();
    let mut attempt = 0u32;
    loop {
        attempt += 1;
        let replies = session
            .get(opts.keys.join(id))
            .payload(payload.clone())
            .timeout(opts.join_timeout)
            .await
            .map_err(|source| AgentError::Zenoh {
                id,
                what: "query the world",
                source,
            })?;
        let answer = tokio::select! {
            _ = shutdown.cancelled() => return Ok(None),
            r = replies.recv_async() => r,
        };
        if let Ok(reply) = answer {
            match reply.result() {
                Ok(sample) => match codec::decode::<JoinReply>(&sample.payload().to_bytes()) {
                    Ok(JoinReply::Accepted(grant)) if grant.agent == id => {
                        info!(agent = id, tick = grant.tick, attempt, "joined the world");
                        return Ok(Some(grant));
                    }
                    Ok(JoinReply::Accepted(grant)) => {
                        warn!(
                            agent = id,
                            "the world granted agent {} instead", grant.agent
                        )
                    }
                    Ok(JoinReply::Refused { reason }) => {
                        return Err(AgentError::Refused { id, reason })
                    }
                    Err(e) => warn!(agent = id, "undecodable join reply: {e}"),
                },
                Err(e) => warn!(agent = id, "join query failed: {e:?}"),
            }
        }
        if attempt % 10 == 1 {
            info!(
                agent = id,
                waited_s = started.elapsed().as_secs(),
                "no world answered yet; retrying"
            );
        }
        // No world yet (or it is busy): back off a little, bounded.
        let pause = Duration::from_millis(100 * u64::from(attempt.min(10)));
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(None),
            _ = tokio::time::sleep(pause) => {}
        }
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_default()
}
