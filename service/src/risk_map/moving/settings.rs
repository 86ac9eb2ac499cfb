//! Settings of the moving-object risk: [`MovingRiskSettings`], its builder and defaults.

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::validate;

/// Default speed (m/s) above which a point counts as moving: below the noise of a
/// tracker's velocity at standstill, above that of a parked car.
pub const DEFAULT_MOVING_SPEED: f64 = 0.3;
/// Default velocity tolerance (m/s) within which two neighbouring points belong to one
/// object (the points of one rigid tracked object share its velocity).
pub const DEFAULT_VELOCITY_TOLERANCE: f64 = 0.5;
/// Default link distance (m): moving points closer than this (with alike velocities)
/// are one object. Four times the default point spacing of `riskplan points` (0.25 m).
pub const DEFAULT_LINK_DISTANCE: f64 = 1.0;
/// Default inflation at prediction time 0 (m).
pub const DEFAULT_INFLATION_BASE: f64 = 0.0;
/// Default inflation rate (m/s): after 2.5 s of prediction an object's box has grown by
/// 1.25 m on every side (a speed error of +-0.5 m/s, or 1 m/s^2 over 1.6 s).
pub const DEFAULT_INFLATION_RATE: f64 = 0.5;
/// Default transition width (m): the risk falls from its level to 0 over this distance
/// outside the box, the static map's default knot spacing
/// ([`crate::risk_map::DEFAULT_KNOT_SPACING`]), so both parts are equally steep.
pub const DEFAULT_TRANSITION_WIDTH: f64 = 0.5;
/// Default exposure speed `v_e` (m/s): moving-object risk is weighted `(v + v_e)`, so a
/// standing ego in an object's path pays as much as one driving at 1.5 m/s into a
/// static object of the same risk.
pub const DEFAULT_EXPOSURE_SPEED: f64 = 1.5;

/// How moving points are grouped into objects, predicted and weighted in J1. Build
/// with [`MovingRiskSettings::builder`] or deserialize (every field has a default);
/// check with [`MovingRiskSettings::validate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MovingRiskSettings {
    /// A point is moving if its speed exceeds this (m/s, > 0).
    pub moving_speed: f64,
    /// Neighbouring moving points are one object if their velocities differ by at most
    /// this (m/s, > 0).
    pub velocity_tolerance: f64,
    /// Moving points at most this far apart are neighbours (m, > 0).
    pub link_distance: f64,
    /// Inflation `r0` of every half extent at prediction time 0 (m, >= 0).
    pub inflation_base: f64,
    /// Growth `k` of the inflation with prediction time, `m(t) = r0 + k t` (m/s, >= 0).
    pub inflation_rate: f64,
    /// Width `W` of the smooth fall from an object's risk to 0 outside its box (m, > 0).
    pub transition_width: f64,
    /// Exposure speed `v_e` of J1's moving-object residuals `(v + v_e) risk_m` (m/s,
    /// >= 0; 0 gives the paper's `v risk` weighting for moving objects too).
    pub exposure_speed: f64,
}

impl Default for MovingRiskSettings {
    fn default() -> Self {
        Self {
            moving_speed: DEFAULT_MOVING_SPEED,
            velocity_tolerance: DEFAULT_VELOCITY_TOLERANCE,
            link_distance: DEFAULT_LINK_DISTANCE,
            inflation_base: DEFAULT_INFLATION_BASE,
            inflation_rate: DEFAULT_INFLATION_RATE,
            transition_width: DEFAULT_TRANSITION_WIDTH,
            exposure_speed: DEFAULT_EXPOSURE_SPEED,
        }
    }
}

impl MovingRiskSettings {
    /// A builder starting from the defaults.
    pub fn builder() -> MovingRiskSettingsBuilder {
        MovingRiskSettingsBuilder(Self::default())
    }

    /// Checks every field; the error names the field.
    pub fn validate(&self) -> Result<()> {
        validate::positive("moving.moving_speed", self.moving_speed)?;
        validate::positive("moving.velocity_tolerance", self.velocity_tolerance)?;
        validate::positive("moving.link_distance", self.link_distance)?;
        validate::non_negative("moving.inflation_base", self.inflation_base)?;
        validate::non_negative("moving.inflation_rate", self.inflation_rate)?;
        validate::positive("moving.transition_width", self.transition_width)?;
        validate::non_negative("moving.exposure_speed", self.exposure_speed)?;
        // a link distance far below any point spacing would make every point an object
        // of its own; far above, a whole scene one object. Neither is a typo we can
        // tell from a choice, so only the sign and finiteness are checked.
        Ok(())
    }

    /// True if a point with this velocity counts as moving (false for NaN).
    pub fn is_moving(&self, velocity: DVec2) -> bool {
        velocity.length_squared() > self.moving_speed * self.moving_speed
    }
}

/// Builder of [`MovingRiskSettings`]; [`MovingRiskSettingsBuilder::build`] validates.
#[derive(Debug, Clone)]
pub struct MovingRiskSettingsBuilder(MovingRiskSettings);

crate::builder::setters!(
    MovingRiskSettingsBuilder,
    MovingRiskSettings {
        moving_speed: f64,
        velocity_tolerance: f64,
        link_distance: f64,
        inflation_base: f64,
        inflation_rate: f64,
        transition_width: f64,
        exposure_speed: f64,
    }
);

impl MovingRiskSettingsBuilder {
    /// Validates and returns the settings.
    pub fn build(self) -> Result<MovingRiskSettings> {
        self.0.validate()?;
        Ok(self.0)
    }
}
