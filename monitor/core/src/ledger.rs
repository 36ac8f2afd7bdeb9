//! The trash ledger (`trash.csv`): every piece of trash, followed from the world's
//! placement and pickup events. It reads events only; the world's counters, not this
//! ledger, are the totals of the summary.

use std::collections::HashMap;

use nodswarm_protocol::{EventKind, PatchId, WorldEvent};
use serde::{Deserialize, Serialize};

/// One piece of trash over the run: one row of `trash.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    pub x: f64,
    pub y: f64,
    pub patch: PatchId,
    pub placed_t_s: f64,
    /// When and by which agent it was picked up.
    pub picked: Option<(f64, u32)>,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct TrashLedger {
    pieces: Vec<Piece>,
    /// Unpicked pieces by exact position (the world reports the same bits it placed).
    lying: HashMap<(u64, u64), Vec<usize>>,
}

impl TrashLedger {
    /// Follows one event (in seq order); events other than placements and pickups are
    /// ignored.
    pub fn on_event(&mut self, e: &WorldEvent) {
        match &e.kind {
            EventKind::TrashPlaced { patch, pieces, .. } => {
                for p in pieces {
                    self.lying
                        .entry((p.x.to_bits(), p.y.to_bits()))
                        .or_default()
                        .push(self.pieces.len());
                    self.pieces.push(Piece {
                        x: p.x,
                        y: p.y,
                        patch: *patch,
                        placed_t_s: e.t_s,
                        picked: None,
                    });
                }
            }
            EventKind::Pickup { agent, pieces, .. } => {
                for p in pieces {
                    let key = (p.x.to_bits(), p.y.to_bits());
                    if let Some(i) = self.lying.get_mut(&key).and_then(|v| v.pop()) {
                        self.pieces[i].picked = Some((e.t_s, *agent));
                    }
                }
            }
            _ => {}
        }
    }

    /// Every piece seen placed, in placement order.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }
}
