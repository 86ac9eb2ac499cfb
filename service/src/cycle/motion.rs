//! The motion of the cloud whose map is in use: every point's position, risk value
//! and velocity (m/s, world frame, as perception sent it), in parallel arrays, for
//! the moving-risk terms of the planner (issue #22). The fit does not use it; it is
//! filled when a cloud's map is installed, from the points still held in shared
//! memory, into buffers that grow only when a cloud is larger than every cloud
//! before (a steady stream of clouds allocates nothing).

use glam::DVec2;
use riskplan_types::wire::LabeledPoint;

use super::config::RiskConfig;

/// The points of one cloud with their velocities (see the module docs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CloudMotion {
    positions: Vec<DVec2>,
    velocities: Vec<DVec2>,
    risks: Vec<f64>,
    moving: usize,
    sequence: u64,
    timestamp_ns: u64,
}

impl CloudMotion {
    /// Refills from a validated cloud (`class id -> risk` from `risk`; an unknown id,
    /// which validation refuses, reads as risk 0).
    pub(crate) fn fill(
        &mut self,
        points: &[LabeledPoint],
        risk: &RiskConfig,
        sequence: u64,
        timestamp_ns: u64,
    ) {
        self.positions.clear();
        self.velocities.clear();
        self.risks.clear();
        self.positions.extend(
            points
                .iter()
                .map(|p| DVec2::new(f64::from(p.x), f64::from(p.y))),
        );
        self.velocities.extend(
            points
                .iter()
                .map(|p| DVec2::new(f64::from(p.vx), f64::from(p.vy))),
        );
        self.risks
            .extend(points.iter().map(|p| risk.risk_of(p.class).unwrap_or(0.0)));
        self.moving = self
            .velocities
            .iter()
            .filter(|v| **v != DVec2::ZERO)
            .count();
        self.sequence = sequence;
        self.timestamp_ns = timestamp_ns;
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no points (no map yet).
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Positions (m), in the cloud's order.
    pub fn positions(&self) -> &[DVec2] {
        &self.positions
    }

    /// Velocities (m/s, world frame), parallel to [`CloudMotion::positions`].
    pub fn velocities(&self) -> &[DVec2] {
        &self.velocities
    }

    /// Risk values of the points' classes (the planner's risk table), parallel to
    /// [`CloudMotion::positions`].
    pub fn risks(&self) -> &[f64] {
        &self.risks
    }

    /// Number of points with a non-zero velocity (0: a static scene).
    pub fn moving_count(&self) -> usize {
        self.moving
    }

    /// The moving points: `(position, velocity, risk)` of each point whose velocity
    /// is not zero.
    pub fn moving(&self) -> impl Iterator<Item = (DVec2, DVec2, f64)> + '_ {
        self.positions
            .iter()
            .zip(&self.velocities)
            .zip(&self.risks)
            .filter(|((_, v), _)| **v != DVec2::ZERO)
            .map(|((p, v), r)| (*p, *v, *r))
    }

    /// Sequence number of the cloud.
    pub fn sequence(&self) -> u64 {
        self.sequence
    }

    /// Acquisition time of the cloud (ns, vehicle clock): prediction time 0 of its
    /// velocities.
    pub fn timestamp_ns(&self) -> u64 {
        self.timestamp_ns
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use glam::DVec2;
    use riskplan_types::wire::{
        CloudHeader, LabeledPoint, MAX_POINT_SPEED, PlanStatus, Trajectory, VehicleState,
        WIRE_VERSION,
    };

    use crate::cycle::{Planner, PlannerConfig};

    fn header(seq: u64, n: usize) -> CloudHeader {
        CloudHeader {
            version: WIRE_VERSION,
            reserved: 0,
            sequence: seq,
            timestamp_ns: seq * 1_000_000,
            x_min: -25.0,
            x_max: 35.0,
            y_min: -5.0,
            y_max: 39.0,
            num_points: n as u64,
        }
    }

    /// A road grid with a car (class 4) moving at (-3, 0.5) m/s around (5, 17).
    fn moving_cloud() -> Vec<LabeledPoint> {
        let mut pts = Vec::new();
        for i in 0..=60 {
            for j in 0..=44 {
                let (x, y) = (-25.0 + i as f32, -5.0 + j as f32);
                let p = if (3.0..=7.0).contains(&x) && (16.0..=18.0).contains(&y) {
                    LabeledPoint::new(x, y, 4).with_velocity(-3.0, 0.5)
                } else {
                    LabeledPoint::new(x, y, if (10.0..24.0).contains(&y) { 0 } else { 1 })
                };
                pts.push(p);
            }
        }
        pts
    }

    fn plan(p: &mut Planner, s: &VehicleState) -> Trajectory {
        let mut out = Trajectory::default();
        p.plan(s, Duration::from_millis(500), &mut out);
        assert!(out.is_finite());
        out
    }

    #[test]
    fn the_map_s_cloud_keeps_its_velocities_and_bad_velocities_are_refused() {
        let mut p = Planner::new(PlannerConfig::default()).expect("planner");
        assert!(p.cloud_motion().is_none());
        let pts = moving_cloud();
        assert_eq!(p.on_cloud(&header(1, pts.len()), &pts).rejected, None);
        let m = p.cloud_motion().expect("a map");
        assert_eq!(
            (m.len(), m.sequence(), m.timestamp_ns()),
            (pts.len(), 1, 1_000_000)
        );
        assert_eq!(m.moving_count(), 5 * 3);
        for (k, q) in pts.iter().enumerate() {
            assert_eq!(m.positions()[k], DVec2::new(q.x.into(), q.y.into()));
            assert_eq!(m.velocities()[k], DVec2::new(q.vx.into(), q.vy.into()));
        }
        let car_risk = p.config().risk.risk_of(4).expect("car");
        for (pos, vel, risk) in m.moving() {
            assert_eq!((vel, risk), (DVec2::new(-3.0, 0.5), car_risk), "{pos}");
        }
        // A NaN or an absurd velocity rejects the cloud; the motion in use stays.
        let bad = [
            (f32::NAN, 0.0),
            (0.0, f32::INFINITY),
            (MAX_POINT_SPEED + 1.0, 0.0),
            (1e30, -1e30),
        ];
        for (i, (vx, vy)) in bad.into_iter().enumerate() {
            let mut q = pts.clone();
            q[100] = q[100].with_velocity(vx, vy);
            let r = p.on_cloud(&header(2 + i as u64, q.len()), &q);
            assert_eq!(r.rejected, Some(PlanStatus::PointsOutsideArea), "{vx} {vy}");
            assert_eq!(p.cloud_motion().expect("kept").sequence(), 1);
        }
        // A static cloud: nothing moves.
        let still: Vec<_> = pts.iter().map(|q| q.with_velocity(0.0, 0.0)).collect();
        assert_eq!(p.on_cloud(&header(9, still.len()), &still).rejected, None);
        assert_eq!(p.cloud_motion().expect("map").moving_count(), 0);
    }

    #[test]
    fn v_ref_is_checked_and_kept_with_the_planned_state() {
        let mut p = Planner::new(PlannerConfig::default()).expect("planner");
        let pts = moving_cloud();
        assert_eq!(p.on_cloud(&header(1, pts.len()), &pts).rejected, None);
        let s = |seq: u64| {
            VehicleState::new(
                seq,
                1_000_000 + seq * 100_000_000,
                [27.0, 17.0, std::f64::consts::PI, 10.0, 0.0],
            )
        };
        let max = p.config().cycle.max_speed;
        for (k, (v_ref, status)) in [
            (f64::NAN, PlanStatus::NonFinite),
            (f64::INFINITY, PlanStatus::NonFinite),
            (max + 1.0, PlanStatus::InvalidState),
        ]
        .into_iter()
        .enumerate()
        {
            let t = plan(&mut p, &s(k as u64 + 1).with_v_ref(v_ref));
            assert_eq!(t.plan_status(), Some(status), "{v_ref}");
            assert_eq!(p.desired_speed(), None, "a rejected state is not kept");
        }
        let t = plan(&mut p, &s(10).with_v_ref(8.5));
        assert!(
            t.plan_status().is_some_and(|s| s.is_planned()),
            "{:?}",
            t.status
        );
        assert_eq!(p.desired_speed(), Some(8.5));
        assert_eq!(p.last_planned_state().map(|s| s.v_ref), Some(8.5));
        // Not given: the state's own speed.
        let t = plan(&mut p, &s(11));
        assert!(t.plan_status().is_some_and(|s| s.is_planned()));
        assert_eq!(p.desired_speed(), Some(10.0));
    }
}
