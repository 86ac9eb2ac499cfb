//! The planner's configuration: one TOML file, every key with a default that serves
//! the paper's cases (`riskplan-service --print-config` prints them).

use riskplan_types::scenario::{Area, Vehicle};
use riskplan_types::wire::{ConfigSummary, DEFAULT_CLASSES};
use serde::{Deserialize, Serialize};

use crate::risk_map::{FitSettings, MovingRiskSettings};
use crate::sqp::SqpSettings;
use crate::{Error, Result, validate};

/// The whole configuration of one planner instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// Instance name and iceoryx2 namespace.
    pub service: ServiceConfig,
    /// The risk table: class id -> name, risk value (paper Table I).
    pub risk: RiskConfig,
    /// Settings of the risk-map fit (order, knot spacing, lambda, method, limits).
    pub fit: FitSettings,
    /// Map area and cloud limits.
    pub map: MapConfig,
    /// Planning horizon.
    pub horizon: HorizonConfig,
    /// The car (paper Sec. III-A, eq. 18).
    pub vehicle: VehicleConfig,
    /// SQP settings (iterations, tolerances, seeds); `max_duration` is set per cycle
    /// from the cycle budget.
    pub sqp: SqpSettings,
    /// Cycle budget, staleness, timer.
    pub cycle: CycleConfig,
    /// `[moving]`: points with a velocity as moving objects predicted over the horizon,
    /// and the exposure speed of J1 (m, m/s; [`MovingRiskSettings`]).
    pub moving: MovingRiskSettings,
}

/// `[service]`: the instance name and iceoryx2 namespace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// Services are `riskplan/<instance>/...`.
    pub instance: String,
    /// iceoryx2 file prefix (`global.prefix`); empty: iceoryx2's default.
    pub iceoryx_prefix: String,
    /// iceoryx2 root directory (`global.root-path`); empty: iceoryx2's default.
    pub iceoryx_root: String,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            instance: "default".into(),
            iceoryx_prefix: String::new(),
            iceoryx_root: String::new(),
        }
    }
}

/// One row of the risk table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RiskClass {
    /// Class id on the wire ([`riskplan_types::wire::LabeledPoint::class`]).
    pub id: u32,
    /// Name (as in the scenario files' `risk_values`).
    pub name: String,
    /// Risk value (>= 0).
    pub risk: f64,
}

impl From<&riskplan_types::stream::RiskClass> for RiskClass {
    /// A stream header's row (the class table a stream was recorded with).
    fn from(r: &riskplan_types::stream::RiskClass) -> Self {
        RiskClass {
            id: r.id,
            name: r.name.clone(),
            risk: r.risk,
        }
    }
}

/// `[risk]`: the risk table. The values are a setting, never code.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RiskConfig {
    /// The classes.
    pub classes: Vec<RiskClass>,
}

impl Default for RiskConfig {
    fn default() -> Self {
        // the paper's Table I with the traffic classes of `traffic_risk_values`
        let traffic = riskplan_types::scenario::traffic_risk_values();
        let risk = |name: &str| traffic.get(name).copied().unwrap_or(0.0);
        Self {
            classes: DEFAULT_CLASSES
                .iter()
                .map(|(id, name)| RiskClass {
                    id: *id,
                    name: name.to_string(),
                    risk: risk(name),
                })
                .collect(),
        }
    }
}

impl RiskConfig {
    /// Risk value of class `id`, if the table has it.
    pub fn risk_of(&self, id: u32) -> Option<f64> {
        self.classes.iter().find(|c| c.id == id).map(|c| c.risk)
    }

    /// Id of class `name`.
    pub fn id_of(&self, name: &str) -> Option<u32> {
        self.classes.iter().find(|c| c.name == name).map(|c| c.id)
    }

    /// The table as an array indexed by class id, for the per-point look-ups of a
    /// cloud (the same values as [`Self::risk_of`]).
    pub fn table(&self) -> RiskTable {
        let mut dense = Vec::new();
        for c in &self.classes {
            let Some(i) = usize::try_from(c.id).ok().filter(|&i| i < RiskTable::DENSE) else {
                continue;
            };
            if dense.len() <= i {
                dense.resize(i + 1, None);
            }
            // The first row of an id wins, as in `risk_of`.
            dense[i] = dense[i].or(Some(c.risk));
        }
        RiskTable {
            dense,
            sparse: self
                .classes
                .iter()
                .filter(|c| c.id as usize >= RiskTable::DENSE)
                .map(|c| (c.id, c.risk))
                .collect(),
        }
    }
}

/// [`RiskConfig`] indexed by class id: a cloud's 42k points each look their class up
/// (a linear search of the named rows per point cost ~1 % of a fit).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RiskTable {
    /// `dense[id]` for ids below [`RiskTable::DENSE`].
    dense: Vec<Option<f64>>,
    /// `(id, risk)` of the larger ids, in the table's order.
    sparse: Vec<(u32, f64)>,
}

impl RiskTable {
    /// Ids below this are looked up by index.
    const DENSE: usize = 256;

    /// Risk value of class `id`, if the table has it ([`RiskConfig::risk_of`]).
    #[inline]
    pub fn risk_of(&self, id: u32) -> Option<f64> {
        match self.dense.get(id as usize) {
            Some(r) => *r,
            None if self.sparse.is_empty() => None,
            None => self.sparse.iter().find(|c| c.0 == id).map(|c| c.1),
        }
    }
}

/// `[map]`: the area and the limits on clouds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// If set, every cloud must carry exactly this area `[x_min, x_max, y_min, y_max]`
    /// (m); if not, the area comes from each cloud's header.
    pub area: Option<[f64; 4]>,
    /// Largest cloud accepted (points).
    pub max_points: usize,
    /// Largest number of B-spline coefficients a cloud's area may need.
    pub max_coefficients: usize,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            area: None,
            max_points: 200_000,
            max_coefficients: 40_000,
        }
    }
}

/// `[horizon]`: `[0, t_final]` in N shooting intervals, and eps of eq. (21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HorizonConfig {
    /// t_final (s).
    pub t_final: f64,
    /// N.
    pub intervals: usize,
    /// eps of the risk constraint J1 <= J1* + eps; unset: `1e-3 max(J1*, 1)`.
    pub epsilon: Option<f64>,
    /// Design top speed (m/s) that fixes the J1 sampling density (the OCP's shape is
    /// built once, so it cannot follow each state's speed).
    pub design_speed: f64,
}

impl Default for HorizonConfig {
    fn default() -> Self {
        Self {
            t_final: 2.5,
            intervals: 50,
            epsilon: None,
            design_speed: 20.0,
        }
    }
}

/// `[vehicle]`: the paper's car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// Wheelbase L (m).
    pub wheelbase: f64,
    /// Steering latency dT (s).
    pub steer_latency: f64,
    /// Body length (m).
    pub length: f64,
    /// Body width (m).
    pub width: f64,
    /// Rear bumper to rear axle (m).
    pub rear_overhang: f64,
    /// Smallest acceleration (m/s^2; negative values brake).
    pub accel_min: f64,
    /// Largest acceleration (m/s^2).
    pub accel_max: f64,
    /// Smallest steering-angle command (rad).
    pub steer_min: f64,
    /// Largest steering-angle command (rad).
    pub steer_max: f64,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            wheelbase: 2.7,
            steer_latency: 0.1,
            length: 4.5,
            width: 1.8,
            rear_overhang: 0.9,
            accel_min: -10.0,
            accel_max: 2.0,
            steer_min: -0.4,
            steer_max: 0.4,
        }
    }
}

impl VehicleConfig {
    /// As the scenario format's vehicle.
    pub fn to_vehicle(&self) -> Vehicle {
        Vehicle {
            wheelbase: self.wheelbase,
            steer_latency: self.steer_latency,
            length: self.length,
            width: self.width,
            rear_overhang: Some(self.rear_overhang),
            accel_min: self.accel_min,
            accel_max: self.accel_max,
            steer_min: self.steer_min,
            steer_max: self.steer_max,
        }
    }
}

/// `[cycle]`: the time budget and the staleness limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CycleConfig {
    /// Wall-time budget of one cycle (ms): the SQP stops at it with its best feasible
    /// iterate, and a cycle longer than it counts as a deadline miss.
    pub budget_ms: f64,
    /// Oldest cloud (relative to the state's timestamp) still planned on (ms).
    pub max_cloud_age_ms: f64,
    /// Fixed-rate timer (ms): re-plan on the newest state at this period even without a
    /// new state; 0 = off (a cycle per state only).
    pub timer_period_ms: f64,
    /// Largest speed (m/s) a state may carry; a faster state is answered with
    /// `InvalidState` (a plausibility check, not an OCP bound).
    pub max_speed: f64,
    /// Fit the risk map on a background thread (default): a state is planned at once
    /// on the newest map whose fit has finished, and waits for a fit only when it has
    /// no usable map. `false`: the daemon fits each cloud on its own thread before it
    /// takes the next state (one core; every state sees the newest cloud).
    pub fit_in_background: bool,
    /// Real-time priority of the cycle thread: 0 = normal scheduling (default);
    /// 1..=99 = `SCHED_FIFO` at that priority, so a state is served before any normal
    /// process on its core (needs `CAP_SYS_NICE` or an `ulimit -r` of at least it; the
    /// planner refuses to start without it). The fit thread keeps its `fit_priority`.
    pub realtime_priority: u8,
    /// Scheduling of the background fit thread (see [`FitPriority`]).
    pub fit_priority: FitPriority,
    /// The longest (ms) a background fit steps aside in all, per cloud, while the cycle
    /// thread plans: it waits at its checkpoints (every thousand points read, each
    /// solver iteration) while a plan runs, so the plan has both cores' caches and
    /// memory to itself (beside a fit it took about 1.3x as long on two cores,
    /// BENCHMARKS.md session 18). Default 50: longer than a cold solve, short beside
    /// the cloud period. 0 = the fit never waits (the behaviour before session 18).
    pub fit_yield_ms: f64,
    /// A CPU latency bound (µs) the daemon holds for its life (Linux PM QoS,
    /// `/dev/cpu_dma_latency`, see [`crate::sys::cpu_latency`]): no idle CPU enters
    /// an idle state slower to leave than this; 0 = idle CPUs poll instead of halting,
    /// which saves the wake-up from a halted CPU (tens of µs on a virtual machine) at the
    /// price of busy idle CPUs, machine-wide. Needs write access to the device (root);
    /// the planner refuses to start without it. Default: none (the kernel's idle states).
    pub cpu_latency_us: Option<u32>,
    /// Busy-poll window of the cycle thread (µs): before it sleeps in its `WaitSet`,
    /// it polls its inputs (states, clouds, the bench's pings, a finished fit) for up to
    /// this long after its last input, so an input that comes meanwhile is taken
    /// without a wake-up through the kernel (which, on a virtual machine, costs tens of
    /// µs at the tail). The CPU stays busy meanwhile: a fit thread that shares it waits
    /// up to this long after each input. 0 = off (default); at most [`MAX_SPIN_US`].
    pub spin_us: u32,
}

/// Default `cycle.fit_yield_ms`.
pub const DEFAULT_FIT_YIELD_MS: f64 = 50.0;

/// Largest `cycle.fit_yield_ms`: ten seconds.
pub const MAX_FIT_YIELD_MS: f64 = 10_000.0;

/// Largest `cycle.spin_us` (µs): one second.
pub const MAX_SPIN_US: u32 = 1_000_000;

/// How the background fit thread is scheduled against the cycle thread and the rest of
/// the machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitPriority {
    /// The process's own priority.
    Normal,
    /// `SCHED_BATCH` at nice 10 (default): the fit keeps about a tenth of a core shared
    /// with a normal thread, so the map stays fresh on a busy machine (and a state that
    /// has no usable map gets it within its wait), and it never preempts the cycle
    /// thread on waking up. At plain nice 10 (before session 19) the fit woken by a new
    /// cloud took the cycle thread's CPU for 4-8 ms in 1-2 % of the bench's cycles
    /// (`service: receive+validate` p99 3.7-5.0 ms, 0.03 ms under `SCHED_BATCH`:
    /// BENCHMARKS.md session 19).
    #[default]
    Low,
    /// `SCHED_IDLE` (needs no privilege): a waking cycle preempts the fit at once, so the
    /// fit never delays a cycle; but on a machine that is busy anyway the fit waits for a
    /// free core and the map ages (BENCHMARKS.md: map age p99 1.8x, max 3.8x of `low`
    /// at load 9), and a state that waits for a map may get `StaleCloud` or `NoCloud`
    /// instead. Linux lets no unprivileged thread leave `SCHED_IDLE` again.
    Idle,
}

impl Default for CycleConfig {
    fn default() -> Self {
        Self {
            budget_ms: 400.0,
            max_cloud_age_ms: 2000.0,
            timer_period_ms: 0.0,
            max_speed: 100.0,
            fit_in_background: true,
            realtime_priority: 0,
            fit_priority: FitPriority::Low,
            fit_yield_ms: DEFAULT_FIT_YIELD_MS,
            cpu_latency_us: None,
            spin_us: 0,
        }
    }
}

fn setting(name: &'static str, reason: impl Into<String>) -> Error {
    Error::InvalidSetting {
        name,
        reason: reason.into(),
    }
}

impl PlannerConfig {
    /// Parses a TOML document (missing keys take their defaults) and validates it.
    pub fn from_toml(text: &str) -> Result<Self> {
        let config: PlannerConfig =
            toml::from_str(text).map_err(|e| Error::InvalidInput(format!("config: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot print config: {e}\n"))
    }

    /// Checks every setting.
    pub fn validate(&self) -> Result<()> {
        riskplan_types::services::validate_instance(&self.service.instance)
            .map_err(|e| setting("service.instance", e.to_string()))?;
        self.validate_risk()?;
        self.fit.validate()?;
        self.moving.validate()?;
        let h = &self.horizon;
        validate::positive("horizon.t_final", h.t_final)?;
        if h.intervals == 0 || h.intervals > riskplan_types::wire::MAX_INTERVALS {
            return Err(setting(
                "horizon.intervals",
                format!(
                    "must be 1..={}, got {}",
                    riskplan_types::wire::MAX_INTERVALS,
                    h.intervals
                ),
            ));
        }
        validate::positive("horizon.design_speed", h.design_speed)?;
        if let Some(e) = h.epsilon {
            validate::non_negative("horizon.epsilon", e)?;
        }
        if let Some(a) = self.map.area
            && !(a.iter().all(|v| v.is_finite()) && a[0] < a[1] && a[2] < a[3])
        {
            return Err(setting(
                "map.area",
                format!("must be finite and non-empty, got {a:?}"),
            ));
        }
        if self.map.max_points == 0 {
            return Err(setting("map.max_points", "must be >= 1"));
        }
        let c = &self.cycle;
        validate::positive("cycle.budget_ms", c.budget_ms)?;
        validate::positive("cycle.max_cloud_age_ms", c.max_cloud_age_ms)?;
        validate::positive("cycle.max_speed", c.max_speed)?;
        validate::non_negative("cycle.timer_period_ms", c.timer_period_ms)?;
        validate::non_negative("cycle.fit_yield_ms", c.fit_yield_ms)?;
        if c.fit_yield_ms > MAX_FIT_YIELD_MS {
            return Err(setting(
                "cycle.fit_yield_ms",
                format!(
                    "must be 0 (off) to {MAX_FIT_YIELD_MS} ms, got {}",
                    c.fit_yield_ms
                ),
            ));
        }
        if c.realtime_priority > 99 {
            return Err(setting(
                "cycle.realtime_priority",
                format!(
                    "must be 0 (normal) or 1..=99 (SCHED_FIFO), got {}",
                    c.realtime_priority
                ),
            ));
        }
        if let Some(us) = c.cpu_latency_us {
            crate::sys::cpu_latency::validate(us)?;
        }
        if c.spin_us > MAX_SPIN_US {
            return Err(setting(
                "cycle.spin_us",
                format!("must be 0 (off) to {MAX_SPIN_US} µs, got {}", c.spin_us),
            ));
        }
        self.sqp.validate()?;
        let v = &self.vehicle;
        let all = [
            v.wheelbase,
            v.steer_latency,
            v.length,
            v.width,
            v.rear_overhang,
            v.accel_min,
            v.accel_max,
            v.steer_min,
            v.steer_max,
        ];
        if !all.iter().all(|x| x.is_finite())
            || v.wheelbase <= 0.0
            || v.steer_latency <= 0.0
            || v.accel_min >= 0.0
            || v.accel_max < 0.0
            || v.steer_min >= v.steer_max
        {
            return Err(setting("vehicle", format!("inconsistent vehicle {v:?}")));
        }
        Ok(())
    }

    fn validate_risk(&self) -> Result<()> {
        let classes = &self.risk.classes;
        if classes.is_empty() {
            return Err(setting("risk.classes", "the table is empty"));
        }
        for (i, c) in classes.iter().enumerate() {
            if !(c.risk.is_finite() && c.risk >= 0.0) {
                return Err(setting(
                    "risk.classes",
                    format!(
                        "class {} ({}) has risk {}, must be finite and >= 0",
                        c.id, c.name, c.risk
                    ),
                ));
            }
            if classes[..i]
                .iter()
                .any(|d| d.id == c.id || d.name == c.name)
            {
                return Err(setting(
                    "risk.classes",
                    format!("class {} ({}) appears twice", c.id, c.name),
                ));
            }
        }
        Ok(())
    }

    /// The configured area as the scenario type.
    pub fn fixed_area(&self) -> Option<Area> {
        self.map.area.map(|a| Area {
            x_min: a[0],
            x_max: a[1],
            y_min: a[2],
            y_max: a[3],
        })
    }

    /// Budget in ns.
    pub fn budget_ns(&self) -> u64 {
        (self.cycle.budget_ms * 1e6) as u64
    }

    /// Oldest cloud accepted (ns).
    pub fn max_cloud_age_ns(&self) -> u64 {
        (self.cycle.max_cloud_age_ms * 1e6) as u64
    }

    /// The fixed-size summary published in the status topic.
    pub fn summary(&self) -> ConfigSummary {
        let mut s = ConfigSummary {
            t_final: self.horizon.t_final,
            intervals: self.horizon.intervals as u32,
            order_x: self.fit.order[0] as u32,
            order_y: self.fit.order[1] as u32,
            num_classes: self.risk.classes.len() as u32,
            spacing: self.fit.knot_spacing,
            lambda: self.fit.lambda,
            epsilon: self.horizon.epsilon.unwrap_or(-1.0),
            cycle_budget_ns: self.budget_ns(),
            max_points: self.map.max_points as u64,
            max_cloud_age_ns: self.max_cloud_age_ns(),
            timer_period_ns: (self.cycle.timer_period_ms * 1e6) as u64,
            sqp_max_iterations: self.sqp.max_iterations as u32,
            wheelbase: self.vehicle.wheelbase as f32,
            ..Default::default()
        };
        for (i, c) in self.risk.classes.iter().take(16).enumerate() {
            s.class_ids[i] = c.id;
            s.class_risks[i] = c.risk as f32;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The indexed table answers as the linear search for every id: the default
    /// classes, a duplicate id (the first row wins), ids past the dense range, unknown
    /// ids.
    #[test]
    fn the_risk_table_answers_as_risk_of() {
        let mut config = RiskConfig::default();
        let row = |id: u32, risk: f64| RiskClass {
            id,
            name: format!("c{id}"),
            risk,
        };
        let first = config.classes[0].id;
        config.classes.extend([
            row(first, 99.0),
            row(255, 1.5),
            row(256, 2.5),
            row(70_000, 3.5),
            row(70_000, 4.5),
            row(u32::MAX, 5.5),
        ]);
        for c in [
            RiskConfig::default(),
            config,
            RiskConfig { classes: vec![] },
        ] {
            let table = c.table();
            let ids = (0..1000).chain([69_999, 70_000, 70_001, u32::MAX - 1, u32::MAX]);
            for id in ids {
                assert_eq!(
                    table.risk_of(id).map(f64::to_bits),
                    c.risk_of(id).map(f64::to_bits),
                    "{id}"
                );
            }
        }
    }

    #[test]
    fn defaults_validate_and_round_trip() {
        let c = PlannerConfig::default();
        c.validate().expect("defaults are valid");
        let back = PlannerConfig::from_toml(&c.to_toml()).expect("round trip");
        assert_eq!(back, c);
        assert_eq!(c.risk.risk_of(2), Some(40.0));
    }

    #[test]
    fn the_default_classes_are_the_traffic_table() {
        // every class an import writes is known to a default service, with its risk
        let c = PlannerConfig::default();
        let traffic = riskplan_types::scenario::traffic_risk_values();
        assert_eq!(c.risk.classes.len(), traffic.len());
        for (name, risk) in traffic {
            let class = c.risk.classes.iter().find(|k| k.name == name);
            assert_eq!(class.map(|k| k.risk), Some(risk), "{name}");
        }
        let ids: std::collections::BTreeSet<u32> = c.risk.classes.iter().map(|k| k.id).collect();
        assert_eq!(ids.len(), c.risk.classes.len(), "ids unique");
    }

    #[test]
    fn partial_files_and_bad_values() {
        let c = PlannerConfig::from_toml("[horizon]\nintervals = 80\n").expect("partial");
        assert_eq!(c.horizon.intervals, 80);
        assert_eq!(c.horizon.t_final, 2.5);
        assert!(PlannerConfig::from_toml("[horizon]\nintervals = 0\n").is_err());
        assert!(PlannerConfig::from_toml("[horizon]\nintervalz = 3\n").is_err());
        assert!(PlannerConfig::from_toml("[cycle]\nbudget_ms = -1\n").is_err());
        let dup = "[[risk.classes]]\nid=1\nname=\"a\"\nrisk=1.0\n[[risk.classes]]\nid=1\nname=\"b\"\nrisk=2.0\n";
        assert!(PlannerConfig::from_toml(dup).is_err());
    }

    #[test]
    fn scheduling_settings_parse_and_validate() {
        let c = PlannerConfig::default();
        assert!(c.cycle.fit_in_background);
        assert_eq!(c.cycle.fit_priority, FitPriority::Low);
        assert_eq!(c.cycle.realtime_priority, 0);
        let c = PlannerConfig::from_toml(
            "[cycle]\nfit_in_background = false\nfit_priority = \"idle\"\nrealtime_priority = 40\n",
        )
        .expect("scheduling settings");
        assert!(!c.cycle.fit_in_background);
        assert_eq!(c.cycle.fit_priority, FitPriority::Idle);
        assert_eq!(c.cycle.realtime_priority, 40);
        let err = PlannerConfig::from_toml("[cycle]\nrealtime_priority = 100\n")
            .expect_err("priority above 99");
        assert!(err.to_string().contains("cycle.realtime_priority"), "{err}");
        assert!(PlannerConfig::from_toml("[cycle]\nfit_priority = \"high\"\n").is_err());
        assert_eq!(c.cycle.cpu_latency_us, None);
        let c = PlannerConfig::from_toml("[cycle]\ncpu_latency_us = 0\n").expect("a bound");
        assert_eq!(c.cycle.cpu_latency_us, Some(0));
        assert_eq!(
            PlannerConfig::from_toml(&c.to_toml()).expect("round trip"),
            c
        );
        let err = PlannerConfig::from_toml("[cycle]\ncpu_latency_us = 1000001\n")
            .expect_err("bound above 1 s");
        assert!(err.to_string().contains("cycle.cpu_latency_us"), "{err}");
        assert_eq!(c.cycle.spin_us, 0);
        assert_eq!(c.cycle.fit_yield_ms, DEFAULT_FIT_YIELD_MS);
        for bad in ["-1", "nan", "10001", "inf"] {
            let err = PlannerConfig::from_toml(&format!("[cycle]\nfit_yield_ms = {bad}\n"))
                .expect_err(bad);
            assert!(
                err.to_string().contains("cycle.fit_yield_ms"),
                "{bad}: {err}"
            );
        }
        let c = PlannerConfig::from_toml("[cycle]\nspin_us = 200\n").expect("a spin");
        assert_eq!(c.cycle.spin_us, 200);
        let err =
            PlannerConfig::from_toml("[cycle]\nspin_us = 1000001\n").expect_err("spin above 1 s");
        assert!(err.to_string().contains("cycle.spin_us"), "{err}");
    }
}
