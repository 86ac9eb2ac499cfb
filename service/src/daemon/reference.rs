//! The reference-line topic: lines of the drive objective's lateral term, sent by the
//! route planning when the route changes. Each is read in place (the shared-memory
//! sample), checked ([`ReferenceLine::check`]: no allocation) and, if usable, built
//! into the planner's rounded polyline for the cycles after it. Applying a line
//! allocates, once per line change, like a new map area: the polyline's pieces, and
//! the subproblems when a line appears or goes (their Hessian pattern changes). A
//! refused line changes nothing: the line in use stays; it is counted and logged, and
//! the status names why.

use riskplan_types::wire::{ReferenceLine, ReferenceLineStatus};
use tracing::{info, warn};

use super::{Daemon, ipc};
use crate::Result;

impl Daemon {
    /// Takes every reference line that arrived and applies them in order (so the
    /// newest usable one is in use); publishes a status after (`status_due`).
    pub(super) fn take_reference_lines(&mut self) -> Result<()> {
        while let Some(sample) = self
            .line_sub
            .receive()
            .map_err(|e| ipc("receiving reference line", e))?
        {
            let msg: &ReferenceLine = sample.payload();
            let status = self.planner.set_reference_line(msg);
            self.account_line(msg, status);
        }
        Ok(())
    }

    fn account_line(&mut self, msg: &ReferenceLine, status: ReferenceLineStatus) {
        let s = &mut self.status;
        s.reference_lines_received += 1;
        s.last_reference_line_sequence = msg.sequence;
        s.last_reference_line_status = status.code();
        s.reference_line_points = self.planner.reference_line_points() as u32;
        self.status_due = true;
        if status.is_applied() {
            info!(
                sequence = msg.sequence,
                points = msg.count,
                ?status,
                "reference line applied from the next cycle"
            );
        } else {
            s.reference_lines_rejected += 1;
            warn!(
                sequence = msg.sequence,
                points = msg.count,
                version = msg.version,
                ?status,
                in_use = s.reference_line_points,
                "reference line refused: the line in use stays"
            );
        }
    }
}
