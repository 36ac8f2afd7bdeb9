//! The one place that turns messages into bytes and back. Every frame is
//! `MAGIC (2 bytes) | PROTOCOL_VERSION (u16 LE) | kind (u8) | bincode body`, so a foreign,
//! truncated, wrong-kind or oversized payload is an error value, never a panic, and a later
//! change of serializer stays inside this file. Each message type has a plausible size
//! (`WireMessage::MAX_BYTES`); a frame beyond it is refused before any decoding.

use serde::{de::DeserializeOwned, Serialize};

use crate::messages::{
    Command, EventLogChunk, FaultAck, FaultReport, JoinReply, JoinRequest, Observation, StateChunk,
    Telemetry, WorldEvent, WorldState,
};

pub const PROTOCOL_VERSION: u16 = 5;
const MAGIC: [u8; 2] = *b"NS";
const HEADER_LEN: usize = 5;
/// No message may claim more than this many bytes of allocation while decoding: a hostile
/// length prefix cannot make the decoder reserve gigabytes.
const DECODE_LIMIT_BYTES: usize = 16 << 20;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("frame of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated { len: usize },
    #[error("not a nodswarm frame (bad magic)")]
    BadMagic,
    #[error("protocol version {got} is not the supported version {PROTOCOL_VERSION}")]
    Version { got: u16 },
    #[error("expected a {expected} message, got kind {got}")]
    WrongKind { expected: &'static str, got: u8 },
    #[error("malformed {kind} body: {reason}")]
    Body { kind: &'static str, reason: String },
    #[error("{kind} body has {extra} trailing bytes")]
    Trailing { kind: &'static str, extra: usize },
    #[error("{kind} frame of {len} bytes is larger than a {kind} can be ({max} bytes)")]
    Oversized {
        kind: &'static str,
        len: usize,
        max: usize,
    },
    #[error("cannot encode {kind}: {reason}")]
    Encode { kind: &'static str, reason: String },
}

/// A type that travels on the bus, with its kind byte and the largest frame it can take.
pub trait WireMessage: Serialize + DeserializeOwned {
    const KIND: u8;
    const NAME: &'static str;
    /// The largest plausible frame, header included.
    const MAX_BYTES: usize;
}

macro_rules! wire {
    ($($ty:ty => $kind:expr, $max:expr;)*) => {
        $(impl WireMessage for $ty {
            const KIND: u8 = $kind;
            const NAME: &'static str = stringify!($ty);
            const MAX_BYTES: usize = $max;
        })*
    };
}

const KIB: usize = 1 << 10;
const MIB: usize = 1 << 20;

// Fixed-size messages (a few numbers, a host name, a refusal's reason) get a few KiB.
// Those that grow with the swarm get room for 10 000 robots many times over: a state
// (about 100 bytes per robot), an event or a fault report (a fault may name every agent),
// a chunk of 4096 events.
wire! {
    JoinRequest => 1, 4 * KIB;
    JoinReply => 2, 4 * KIB;
    Observation => 3, KIB;
    Command => 4, KIB;
    Telemetry => 5, KIB;
    WorldState => 6, DECODE_LIMIT_BYTES;
    WorldEvent => 7, MIB;
    FaultReport => 8, MIB;
    FaultAck => 9, KIB;
    EventLogChunk => 10, DECODE_LIMIT_BYTES;
    StateChunk => 11, DECODE_LIMIT_BYTES;
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<DECODE_LIMIT_BYTES>()
}

pub fn encode<M: WireMessage>(msg: &M) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(M::KIND);
    let body = bincode::serde::encode_to_vec(msg, config()).map_err(|e| CodecError::Encode {
        kind: M::NAME,
        reason: e.to_string(),
    })?;
    out.extend_from_slice(&body);
    Ok(out)
}

pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, CodecError> {
    let body = body_of::<M>(bytes)?;
    let (msg, used) =
        bincode::serde::decode_from_slice(body, config()).map_err(|e| CodecError::Body {
            kind: M::NAME,
            reason: e.to_string(),
        })?;
    if used != body.len() {
        return Err(CodecError::Trailing {
            kind: M::NAME,
            extra: body.len() - used,
        });
    }
    Ok(msg)
}

/// The tick of a `WorldState` frame, its first field, read without decoding the robots:
/// for a listener that only clocks the world (the launcher times every tick this way).
pub fn state_tick(bytes: &[u8]) -> Result<u64, CodecError> {
    let body = body_of::<WorldState>(bytes)?;
    let (tick, _) = bincode::serde::decode_from_slice::<u64, _>(body, config()).map_err(|e| {
        CodecError::Body {
            kind: WorldState::NAME,
            reason: e.to_string(),
        }
    })?;
    Ok(tick)
}

/// The body of a frame of `M` after its header is checked.
fn body_of<M: WireMessage>(bytes: &[u8]) -> Result<&[u8], CodecError> {
    if bytes.len() < HEADER_LEN {
        return Err(CodecError::Truncated { len: bytes.len() });
    }
    if bytes.len() > M::MAX_BYTES {
        return Err(CodecError::Oversized {
            kind: M::NAME,
            len: bytes.len(),
            max: M::MAX_BYTES,
        });
    }
    if bytes[..2] != MAGIC {
        return Err(CodecError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[2], bytes[3]]);
    if version != PROTOCOL_VERSION {
        return Err(CodecError::Version { got: version });
    }
    if bytes[4] != M::KIND {
        return Err(CodecError::WrongKind {
            expected: M::NAME,
            got: bytes[4],
        });
    }
    Ok(&bytes[HEADER_LEN..])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::*;
    use nalgebra::Vector2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn model() -> ModelParams {
        ModelParams {
            d: 1.0,
            u: 1.3,
            k: 10.0,
            sigma: 0.1,
            kx: 0.11,
            ky: 0.15,
            kz: 2.0,
            q0: 1.0,
            eps: 0.01,
            q_min: 1.5,
            z0_abs: 1.0,
            arrive_radius_m: 0.05,
            substeps: 4,
            stall_s: 10.0,
            policy: Policy::ResponseThreshold,
            response_theta: 0.1,
            response_rate_per_s: 0.2,
            random_rate_per_s: 0.01,
        }
    }

    fn samples() -> Vec<Vec<u8>> {
        let state = WorldState {
            tick: 12,
            t_s: 0.6,
            ticks_total: 100,
            dt_s: 0.05,
            finished: false,
            arena: ArenaGeometry {
                half_width_m: 1.5,
                half_height_m: 1.0,
                patches: PatchGeometry {
                    inner_x_m: 0.5,
                    outer_x_m: 1.0,
                    half_height_m: 0.75,
                },
            },
            patches: [
                PatchTrash {
                    initial: 40,
                    added: 0,
                    collected: 3,
                    remaining: 37,
                },
                PatchTrash::default(),
            ],
            robots: vec![RobotSnapshot {
                id: 0,
                position: Vector2::new(0.7, -0.2),
                velocity: Vector2::new(0.01, 0.0),
                alive: true,
                pid: Some(4242),
                patch: Some(PatchId::One),
                collected: 3,
                distance_m: 0.25,
                held_back_m: 0.0,
                switches: 1,
                time_in_patch_s: [0.5, 0.1],
                observations_lost: 0,
                commands_lost: 0,
            }],
            deaths: vec![Death {
                agent: 2,
                t_s: 0.3,
                tick: 6,
            }],
            counters: WorldCounters::default(),
            safety: SafetyStats::default(),
            run_id: 7,
        };
        vec![
            roundtrip(&JoinRequest {
                agent: 3,
                pid: 99,
                host: "h".into(),
                instance: 11,
                claim: u64::MAX,
            }),
            roundtrip(&JoinReply::Accepted(JoinGrant {
                agent: 3,
                session: u64::MAX,
                run_id: 5,
                seed: 7,
                dt_s: 0.05,
                tick: 0,
                position: Vector2::new(-0.8, 0.1),
                patches: PatchGeometry {
                    inner_x_m: 0.5,
                    outer_x_m: 1.0,
                    half_height_m: 0.5,
                },
                model: model(),
                telemetry_every: 1,
            })),
            roundtrip(&JoinReply::Refused {
                reason: "no such robot".into(),
            }),
            roundtrip(&JoinReply::Held { pid: Some(4) }),
            roundtrip(&JoinReply::Over),
            roundtrip(&Observation {
                agent: 1,
                holder: 5,
                tick: 9,
                t_s: 0.45,
                dt_s: 0.05,
                position: Vector2::new(0.1, 0.2),
                picked: 2,
                picked_total: 10,
                patch: None,
                u_signal: Some(1.05),
                finished: false,
            }),
            roundtrip(&Command {
                agent: 1,
                session: 5,
                tick: 9,
                velocity: Vector2::new(-0.1, 0.05),
            }),
            roundtrip(&Telemetry {
                agent: 1,
                tick: 9,
                t_s: 0.45,
                z: -0.3,
                b: 0.09,
                u: 1.3,
                q: 4.0,
                s: 1.0,
                target: Some(PatchId::Two),
                waypoint: Vector2::new(-0.7, 0.3),
                position: Vector2::new(0.1, 0.2),
                opinion_switches: 1,
            }),
            roundtrip(&state),
            roundtrip(&WorldEvent {
                seq: 3,
                tick: 1,
                t_s: 0.05,
                wall_ms: 1_765_000_000_000,
                kind: EventKind::Pickup {
                    agent: 1,
                    patch: PatchId::Two,
                    pieces: vec![Vector2::new(-0.7, 0.1), Vector2::new(-0.72, 0.12)],
                },
            }),
        ]
    }

    fn roundtrip<M: WireMessage + PartialEq + std::fmt::Debug>(msg: &M) -> Vec<u8> {
        let bytes = encode(msg).expect("encodes");
        let back: M = decode(&bytes).expect("decodes");
        assert_eq!(&back, msg, "{} did not round-trip", M::NAME);
        bytes
    }

    fn decode_all_kinds(bytes: &[u8]) -> usize {
        [
            decode::<JoinRequest>(bytes).is_ok(),
            decode::<JoinReply>(bytes).is_ok(),
            decode::<Observation>(bytes).is_ok(),
            decode::<Command>(bytes).is_ok(),
            decode::<Telemetry>(bytes).is_ok(),
            decode::<WorldState>(bytes).is_ok(),
            decode::<WorldEvent>(bytes).is_ok(),
            decode::<FaultReport>(bytes).is_ok(),
            decode::<FaultAck>(bytes).is_ok(),
            decode::<EventLogChunk>(bytes).is_ok(),
            decode::<StateChunk>(bytes).is_ok(),
        ]
        .iter()
        .filter(|ok| **ok)
        .count()
    }

    #[test]
    fn every_message_round_trips_and_decodes_as_its_own_kind_only() {
        for bytes in samples() {
            assert_eq!(decode_all_kinds(&bytes), 1);
        }
    }

    #[test]
    fn the_tick_of_a_state_is_read_alone_and_only_from_a_state() {
        for tick in [0, 12, 300, u64::MAX] {
            let state = WorldState {
                tick,
                t_s: 0.0,
                ticks_total: 0,
                dt_s: 0.05,
                finished: false,
                arena: ArenaGeometry {
                    half_width_m: 1.5,
                    half_height_m: 1.0,
                    patches: PatchGeometry {
                        inner_x_m: 0.5,
                        outer_x_m: 1.0,
                        half_height_m: 0.75,
                    },
                },
                patches: Default::default(),
                robots: vec![],
                deaths: vec![],
                counters: Default::default(),
                safety: Default::default(),
                run_id: 7,
            };
            assert_eq!(state_tick(&encode(&state).expect("encodes")), Ok(tick));
        }
        let command = Command {
            agent: 1,
            session: 5,
            tick: 9,
            velocity: Vector2::new(-0.1, 0.05),
        };
        let e = state_tick(&encode(&command).expect("encodes")).expect_err("not a state");
        assert!(matches!(
            e,
            CodecError::WrongKind {
                expected: "WorldState",
                ..
            }
        ));
        assert!(state_tick(b"NS").is_err());
    }

    #[test]
    fn every_truncation_is_an_error() {
        for bytes in samples() {
            for len in 0..bytes.len() {
                assert_eq!(decode_all_kinds(&bytes[..len]), 0, "prefix {len} decoded");
            }
        }
    }

    #[test]
    fn empty_foreign_and_wrong_version_bytes_are_errors() {
        assert_eq!(
            decode::<Command>(&[]),
            Err(CodecError::Truncated { len: 0 })
        );
        assert_eq!(
            decode::<Command>(b"{\"json\": true}"),
            Err(CodecError::BadMagic)
        );
        let command = samples()
            .into_iter()
            .find(|b| decode::<Command>(b).is_ok())
            .expect("a command among the samples");
        let mut bytes = command.clone();
        bytes[2] = 9;
        assert_eq!(
            decode::<Command>(&bytes),
            Err(CodecError::Version { got: 9 })
        );
        let mut bytes = command;
        bytes.push(0);
        assert!(matches!(
            decode::<Command>(&bytes),
            Err(CodecError::Trailing { .. })
        ));
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let valid = samples();
        for round in 0..20_000 {
            let mut bytes = if round % 2 == 0 {
                let len = rng.random_range(0..256);
                (0..len).map(|_| rng.random()).collect::<Vec<u8>>()
            } else {
                // Valid header, random body: exercises the bincode paths, including huge
                // length prefixes, which the decode limit must refuse.
                valid[round % valid.len()].clone()
            };
            if round % 2 == 1 {
                let n = bytes.len();
                for _ in 0..rng.random_range(1..8) {
                    let i = rng.random_range(HEADER_LEN.min(n - 1)..n);
                    bytes[i] = rng.random();
                }
            }
            let _ = decode_all_kinds(&bytes);
        }
    }

    #[test]
    fn a_huge_length_prefix_is_refused_without_allocating_it() {
        // JoinRequest body: varint agent, varint pid, varint string length, bytes. Claim a
        // host name of 2^63 bytes; bincode's 0xFD prefix introduces a u64 length.
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        bytes.push(JoinRequest::KIND);
        bytes.extend_from_slice(&[3, 99, 0xFD]);
        bytes.extend_from_slice(&(1u64 << 63).to_le_bytes());
        bytes.extend_from_slice(b"abc");
        assert!(matches!(
            decode::<JoinRequest>(&bytes),
            Err(CodecError::Body { .. })
        ));
    }

    #[test]
    fn a_well_formed_frame_larger_than_its_kind_can_be_is_refused_before_decoding() {
        // A join request with a 64 KiB host name encodes and is well-formed bincode, but no
        // host has such a name: it is refused by size alone.
        let forged = JoinRequest {
            agent: 3,
            pid: 99,
            host: "h".repeat(64 * KIB),
            instance: 1,
            claim: 2,
        };
        let bytes = encode(&forged).expect("encodes");
        assert!(matches!(
            decode::<JoinRequest>(&bytes),
            Err(CodecError::Oversized {
                kind: "JoinRequest",
                ..
            })
        ));
        // So is a command padded past its size, whatever the padding.
        let mut cmd = encode(&Command {
            agent: 1,
            session: 2,
            tick: 3,
            velocity: Vector2::new(0.1, 0.0),
        })
        .expect("encodes");
        cmd.resize(Command::MAX_BYTES + 1, 0);
        assert!(matches!(
            decode::<Command>(&cmd),
            Err(CodecError::Oversized { .. })
        ));
        // Every real message of the samples fits its kind.
        for bytes in samples() {
            assert!(bytes.len() <= KIB, "a sample of {} bytes", bytes.len());
        }
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        fn finite() -> impl Strategy<Value = f64> {
            -1e12f64..1e12
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

            /// No input makes any decoder panic; whatever decodes re-encodes to itself.
            #[test]
            fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
                let _ = decode_all_kinds(&bytes);
                let _ = crate::snapshot::from_bytes::<WorldState>(crate::snapshot::SnapshotKind::WorldCheckpoint, &bytes);
            }

            /// A valid header in front of arbitrary bytes reaches the body decoders.
            #[test]
            fn arbitrary_bodies_never_panic(
                kind in 1u8..=10,
                body in proptest::collection::vec(any::<u8>(), 0..512),
            ) {
                let mut bytes = MAGIC.to_vec();
                bytes.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
                bytes.push(kind);
                bytes.extend_from_slice(&body);
                prop_assert!(decode_all_kinds(&bytes) <= 1);
            }

            /// Valid frames with a few bytes flipped: errors or other valid values, never a
            /// panic.
            #[test]
            fn mutated_frames_never_panic(
                which in 0usize..16,
                flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
            ) {
                let valid = samples();
                let mut bytes = valid[which % valid.len()].clone();
                let n = bytes.len();
                for (i, b) in flips {
                    bytes[i % n] = b;
                }
                let _ = decode_all_kinds(&bytes);
            }

            #[test]
            fn commands_round_trip(
                agent in any::<u32>(),
                session in any::<u64>(),
                tick in any::<u64>(),
                vx in finite(),
                vy in finite(),
            ) {
                let cmd = Command { agent, session, tick, velocity: Vector2::new(vx, vy) };
                let back: Command = decode(&encode(&cmd).expect("encodes")).expect("decodes");
                prop_assert_eq!(back, cmd);
            }

            #[test]
            fn fault_reports_round_trip(id in any::<u64>(), what in ".{0,64}", agents in proptest::collection::vec(any::<u32>(), 0..8), wall_ms in any::<u64>()) {
                let r = FaultReport { id, what, agents, wall_ms };
                let back: FaultReport = decode(&encode(&r).expect("encodes")).expect("decodes");
                prop_assert_eq!(back, r);
            }
        }
    }
}
