//! Every decoder of the wire codec and the snapshot reader on arbitrary bytes: an error is
//! fine, a panic, a hang or an unbounded allocation is a bug. libFuzzer's -rss_limit_mb
//! (2048 by default) turns an allocation beyond the codec's 16 MiB limit into a crash.

#![no_main]

use libfuzzer_sys::fuzz_target;
use nodswarm_protocol::*;

fuzz_target!(|bytes: &[u8]| {
    let _ = decode::<JoinRequest>(bytes);
    let _ = decode::<JoinReply>(bytes);
    let _ = decode::<Observation>(bytes);
    let _ = decode::<Command>(bytes);
    let _ = decode::<Telemetry>(bytes);
    let _ = decode::<WorldState>(bytes);
    let _ = decode::<WorldEvent>(bytes);
    let _ = decode::<FaultReport>(bytes);
    let _ = decode::<FaultAck>(bytes);
    let _ = decode::<EventLogChunk>(bytes);
    let _ = decode::<StateChunk>(bytes);
    let _ = snapshot::from_bytes::<WorldState>(snapshot::SnapshotKind::WorldCheckpoint, bytes);
    // Whatever decodes must encode again.
    if let Ok(cmd) = decode::<Command>(bytes) {
        let again = encode(&cmd).expect("a decoded command re-encodes");
        assert_eq!(decode::<Command>(&again).ok().map(|c| c.tick), Some(cmd.tick));
    }
});
