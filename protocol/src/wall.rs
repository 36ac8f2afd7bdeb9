//! What every process's shell takes from the machine besides the bus (feature `shell`):
//! the wall clock that stamps events and names output folders, and the unpredictable
//! tokens that bind an agent's commands to its join. Never for a core: simulated time and
//! the seeded streams are all a core may see.

use rand::TryRngCore as _;

/// Milliseconds since the Unix epoch (0 if the clock is before it).
pub fn now_ms() -> u64 {
    since_epoch().map_or(0, |d| d.as_millis() as u64)
}

/// Whole seconds since the Unix epoch (0 if the clock is before it).
pub fn now_s() -> u64 {
    since_epoch().map_or(0, |d| d.as_secs())
}

fn since_epoch() -> Option<std::time::Duration> {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()
}

/// A fresh token from the OS's random source: session tokens, run ids, fault-report ids.
/// Tokens never enter the simulation, so they cannot break determinism.
pub fn session_token() -> u64 {
    rand::rngs::OsRng.try_next_u64().unwrap_or_else(|_| {
        // Without an OS random source, fall back to the clock: tokens stay distinct,
        // only unpredictability is lost.
        since_epoch().map_or(1, |d| d.as_nanos() as u64)
    })
}
