//! The drive-in-traffic criteria of issue #22, judged per scene and run from the
//! validator's verdicts of the planner and the two baselines of the same run. A scene
//! passes when none fails. "Collision-free" here is the world in motion: objects move
//! along their recordings (or velocities), the others stand (`collision_moving`).

use serde::{Deserialize, Serialize};

use super::validate::Verdict;

/// Below this final speed the ego is standing (m/s).
pub const STANDING: f64 = 0.5;
/// The least share of the constant-speed baseline's distance where it is safe.
pub const MIN_PROGRESS: f64 = 0.6;

/// A criterion the planner failed on one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// A collision with a moving object where braking or keeping speed avoids every one.
    AvoidableCollision,
    /// Hit from behind where keeping speed is collision-free.
    HitFromBehind,
    /// Less than `MIN_PROGRESS` of the distance of a collision-free constant speed.
    LittleProgress,
    /// Standing at the end where keeping speed is collision-free and on the road.
    Standing,
}

fn safe(v: &Verdict) -> bool {
    v.valid && v.collision_moving.is_none()
}

/// The criteria the `planner` verdict fails against the baselines of the same run.
pub fn failures(planner: &Verdict, brake: &Verdict, constant: &Verdict) -> Vec<Failure> {
    let mut out = Vec::new();
    let hit = planner.collision_moving.as_ref();
    if hit.is_some() && (safe(brake) || safe(constant)) {
        out.push(Failure::AvoidableCollision);
    }
    if hit.is_some_and(|c| c.kind == "hit_from_behind") && safe(constant) {
        out.push(Failure::HitFromBehind);
    }
    if safe(constant) && planner.distance < MIN_PROGRESS * constant.distance {
        out.push(Failure::LittleProgress);
    }
    if safe(constant) && constant.on_road && planner.final_speed < STANDING {
        out.push(Failure::Standing);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::validate::Contact;

    fn verdict(distance: f64, final_speed: f64, hit: Option<&str>) -> Verdict {
        Verdict {
            valid: true,
            dynamics_error: 0.0,
            dynamics_error_other: 0.0,
            bound_violation: 0.0,
            collision_frozen: None,
            collision_moving: hit.map(|kind| Contact {
                t: 1.0,
                object: 0,
                class: "car".into(),
                kind: kind.into(),
            }),
            collision_free: hit.is_none(),
            on_road: true,
            off_road_t: None,
            clearance_frozen: None,
            clearance_moving: None,
            distance,
            final_speed,
        }
    }

    #[test]
    fn each_criterion_fails_only_where_a_baseline_shows_better() {
        let constant = verdict(50.0, 20.0, None);
        let brake = verdict(20.0, 0.0, Some("hit_from_behind"));
        let stop = verdict(20.0, 0.0, Some("hit_from_behind"));
        assert_eq!(
            failures(&stop, &brake, &constant),
            [
                Failure::AvoidableCollision,
                Failure::HitFromBehind,
                Failure::LittleProgress,
                Failure::Standing
            ]
        );
        assert!(failures(&verdict(31.0, 8.0, None), &brake, &constant).is_empty());
        // keeping speed collides: slowing down and standing are no failures
        let crash = verdict(50.0, 20.0, Some("drove_into"));
        assert!(failures(&verdict(5.0, 0.0, None), &brake, &crash).is_empty());
        // both baselines collide: the planner's collision is not avoidable by them
        assert!(failures(&verdict(5.0, 0.0, Some("drove_into")), &brake, &crash).is_empty());
    }
}
