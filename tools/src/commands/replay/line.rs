//! The scenario's reference line (`ego.reference_line`), sent to the service once
//! before the first frame, so the drive objective's lateral term plans the replay as
//! `riskplan plan` plans the scenario. A scenario without one clears the service's
//! line (a running service may hold another client's).

use std::time::Duration;

use anyhow::{Context, Result, bail};
use glam::DVec2;
use riskplan_client::PlannerClient;
use riskplan_types::scenario::Scenario;
use riskplan_types::wire::{MAX_REFERENCE_POINTS, ReferenceLineStatus};

/// Points of the line kept behind the vertex nearest the ego (so the line covers it).
const BEHIND: usize = 4;

/// The part of `line` the wire carries: all of it if it fits, else
/// [`MAX_REFERENCE_POINTS`] points from just behind the vertex nearest `ego`.
pub(super) fn window(line: &[[f64; 2]], ego: DVec2) -> &[[f64; 2]] {
    if line.len() <= MAX_REFERENCE_POINTS {
        return line;
    }
    let nearest = line
        .iter()
        .enumerate()
        .map(|(i, &p)| (i, DVec2::from(p).distance_squared(ego)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(i, _)| i);
    let start = nearest
        .saturating_sub(BEHIND)
        .min(line.len() - MAX_REFERENCE_POINTS);
    &line[start..start + MAX_REFERENCE_POINTS]
}

/// Sends the scenario's line (or clears the service's) and waits until the service
/// has applied it; returns the points of the line in use (0: none). A line the
/// service refuses is an error.
pub(super) fn send(client: &mut PlannerClient, s: &Scenario, timeout: f64) -> Result<u32> {
    let before = client.status()?.map_or(0, |st| st.reference_lines_received);
    let sequence = match &s.reference_line {
        Some(line) => {
            let part = window(line, DVec2::new(s.ego.x, s.ego.y));
            if part.len() < line.len() {
                tracing::warn!(
                    points = line.len(),
                    sent = part.len(),
                    "the scenario's reference line is longer than the wire carries: \
                     sending the part from the ego on"
                );
            }
            client
                .send_reference_line(part)
                .context("sending the scenario's reference line")?
        }
        None => client
            .clear_reference_line()
            .context("clearing the service's reference line")?,
    };
    let st = client
        .wait_status(Duration::from_secs_f64(timeout), |st| {
            st.reference_lines_received > before && st.last_reference_line_sequence == sequence
        })
        .context("waiting for the service to take the reference line")?;
    match ReferenceLineStatus::from_u32(st.last_reference_line_status) {
        Some(status) if status.is_applied() => Ok(st.reference_line_points),
        status => bail!("the service refused the scenario's reference line: {status:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_line_is_cut_to_the_window_from_the_ego_on() {
        let line: Vec<[f64; 2]> = (0..1000).map(|i| [i as f64, 0.0]).collect();
        let w = window(&line, DVec2::new(300.2, 1.0));
        assert_eq!(w.len(), MAX_REFERENCE_POINTS);
        assert_eq!(w[0], [296.0, 0.0], "a few points behind the ego");
        // near the end: the last MAX points
        let w = window(&line, DVec2::new(990.0, 0.0));
        assert_eq!(w.last(), line.last());
        assert_eq!(w.len(), MAX_REFERENCE_POINTS);
        let short = &line[..10];
        assert_eq!(window(short, DVec2::ZERO), short);
    }
}
