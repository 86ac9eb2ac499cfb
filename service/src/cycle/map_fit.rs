//! The cloud side of a cycle: fitting the risk map of a validated cloud, warm from the
//! previous coefficients when the area is unchanged. A [`MapFitter`] knows nothing of
//! the planner's state; the [`super::Planner`] decides what a fit's [`FitOutcome`]
//! changes. The daemon runs it on a background thread ([`super::background`]); the
//! in-process [`super::Planner::on_cloud`] runs it inline.

use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::DVec2;
use riskplan_types::scenario::Area;
use riskplan_types::wire::LabeledPoint;

use super::config::{PlannerConfig, RiskTable};
use crate::risk_map::{
    FitResult, FitSettings, FitStatus, MovingRisk, MovingRiskSettings, RiskMap, RiskMapFitter,
    static_points,
};
use crate::sys::{YieldGate, YieldTo};
use crate::{Error, Result};

/// A fitted map, as it leaves the fitter: a whole [`RiskMap`], its evaluation tables
/// built on the fitter's thread, so installing it is a pointer swap.
#[derive(Debug, Clone)]
pub enum FittedMap {
    /// The refitted map of the same area (written into the caller's spare map when one
    /// was given).
    Refit(Box<RiskMap>),
    /// The first map of a new area (knots and coefficients).
    New(Box<RiskMap>),
}

/// What one fit produced.
#[derive(Debug)]
pub struct FitOutcome {
    /// The area the cloud was validated for.
    pub area: Area,
    /// The map, or why the fit failed (the previous map stays in use).
    pub map: std::result::Result<FittedMap, Error>,
    /// The fit's result (status, iterations, KKT residual, times), if it ran.
    pub fit: Option<FitResult>,
    /// Wall time of the fit, assembly included (ns).
    pub fit_ns: u64,
    /// The cloud's moving objects (`None` when it has none: a static scene).
    pub moving: Option<MovingRisk>,
}

/// A cloud is too sparse for the knots when more than this share of the coefficients
/// has fewer than [`crate::risk_map::SPARSE_SUPPORT_POINTS`] points in its support
/// ([`FitResult::sparse_coefficients`]): the map there is the regularisation's (zero
/// risk), not the cloud's.
pub const SPARSE_WARN_FRACTION: f64 = 0.05;

/// The risk-map fitter of the current area and its warm coefficients.
#[derive(Debug)]
pub struct MapFitter {
    settings: FitSettings,
    moving: MovingRiskSettings,
    /// `class id -> risk` of the configuration.
    risk: RiskTable,
    area: Option<Area>,
    fitter: Option<RiskMapFitter>,
    coeffs: Vec<f64>,
    /// The last fit's cloud was too sparse for the knots (logged on each change only).
    sparse: bool,
    /// The gate a fit steps aside at, and for how long at most per fit.
    yield_gate: Option<(Arc<YieldGate>, Duration)>,
}

impl MapFitter {
    /// A fitter for the configuration's fit settings and risk table (nothing is
    /// allocated before the first fit).
    pub fn new(config: &PlannerConfig) -> Self {
        Self {
            settings: config.fit.clone(),
            moving: config.moving.clone(),
            risk: config.risk.table(),
            area: None,
            fitter: None,
            coeffs: Vec::new(),
            sparse: false,
            yield_gate: None,
        }
    }

    /// Each later fit waits while `gate` is closed (the daemon's planning cycle), at
    /// its checkpoints (every [`POINTS_PER_CHECK`] points read, each solver
    /// iteration), for at most `max_pause` in all per fit, so a fit cannot starve.
    pub fn set_yield_gate(&mut self, gate: Arc<YieldGate>, max_pause: Duration) {
        self.yield_gate = Some((gate, max_pause));
    }

    /// Fits the map of a cloud already validated for `area`. A new area gets a new
    /// fitter, which replaces the old one only if the fit succeeds. `spare` is a map of
    /// the same area the refit is written into (its coefficients and evaluation tables
    /// refilled, no allocation); without one (or with one of another shape) a new map
    /// is built.
    pub fn fit(
        &mut self,
        area: Area,
        points: &[LabeledPoint],
        spare: Option<Box<RiskMap>>,
    ) -> FitOutcome {
        let start = Instant::now();
        let yield_to = self.yield_gate.as_ref().map(|(gate, max)| YieldTo {
            gate: Arc::clone(gate),
            until: start + *max,
        });
        let (map, fit, moving) = self.fit_inner(area, points, spare, yield_to);
        if let Some(fit) = &fit {
            self.note_density(fit);
        }
        FitOutcome {
            area,
            map,
            fit,
            fit_ns: start.elapsed().as_nanos() as u64,
            moving,
        }
    }

    /// Warns once when clouds become too sparse for the knots (see
    /// [`SPARSE_WARN_FRACTION`]) and says once when they are dense enough again: a
    /// condition change, not every cloud.
    fn note_density(&mut self, fit: &FitResult) {
        let share = fit.sparse_coefficients as f64 / fit.coefficients.max(1) as f64;
        let sparse = share > SPARSE_WARN_FRACTION;
        if sparse == self.sparse {
            return;
        }
        self.sparse = sparse;
        let (coefficients, sparse_coefficients) = (fit.coefficients, fit.sparse_coefficients);
        let knot_spacing = self.settings.knot_spacing;
        if sparse {
            tracing::warn!(
                sparse_coefficients,
                coefficients,
                points = fit.points_used,
                knot_spacing,
                "cloud too sparse for the map's knots: {sparse_coefficients} of {coefficients} \
                 coefficients have fewer than {} points in their support, where the map is \
                 set by the regularisation (zero risk), not by the cloud; send denser clouds \
                 or use coarser knots ([fit] knot_spacing)",
                crate::risk_map::SPARSE_SUPPORT_POINTS
            );
        } else {
            tracing::info!(
                sparse_coefficients,
                coefficients,
                points = fit.points_used,
                "cloud dense enough for the map's knots again"
            );
        }
    }

    fn fit_inner(
        &mut self,
        area: Area,
        points: &[LabeledPoint],
        spare: Option<Box<RiskMap>>,
        yield_to: Option<YieldTo>,
    ) -> (Result<FittedMap>, Option<FitResult>, Option<MovingRisk>) {
        let (risk, settings) = (&self.risk, &self.moving);
        let label = |p: &LabeledPoint| {
            (
                DVec2::new(p.x as f64, p.y as f64),
                risk.risk_of(p.class).unwrap_or(0.0),
                point_velocity(p),
            )
        };
        let labelled = Yielding::new(points.iter(), yield_to.clone()).map(label);
        // Moving objects leave the static map (their points are free road for the fit);
        // without velocities this is the identity and allocates nothing. Only moving
        // points are labelled for them (`from_points` keeps no other).
        let moving_points = Yielding::new(points.iter(), yield_to.clone())
            .filter(|p| settings.is_moving(point_velocity(p)))
            .map(label);
        let moving =
            Some(MovingRisk::from_points(moving_points, settings)).filter(|m| !m.is_empty());
        let iter = static_points(labelled, &self.moving);
        let warm = Warm {
            area: &mut self.area,
            fitter: &mut self.fitter,
            coeffs: &mut self.coeffs,
            yield_to,
        };
        let (map, fit) = fit_static(&self.settings, warm, area, iter, spare);
        (map, fit, moving)
    }
}

/// The fitter's state a fit updates (borrowed apart from the risk table the points'
/// iterator reads).
struct Warm<'a> {
    area: &'a mut Option<Area>,
    fitter: &'a mut Option<RiskMapFitter>,
    coeffs: &'a mut Vec<f64>,
    yield_to: Option<YieldTo>,
}

/// How many points a fit reads between two waits at its yield gate (a few µs of
/// assembly).
pub const POINTS_PER_CHECK: u32 = 1024;

/// A cloud's points that wait at a yield gate every [`POINTS_PER_CHECK`] of them.
#[derive(Clone)]
struct Yielding<I> {
    inner: I,
    yield_to: Option<YieldTo>,
    count: u32,
}

impl<I> Yielding<I> {
    fn new(inner: I, yield_to: Option<YieldTo>) -> Self {
        Self {
            inner,
            yield_to,
            count: 0,
        }
    }
}

impl<I: Iterator> Iterator for Yielding<I> {
    type Item = I::Item;

    fn next(&mut self) -> Option<I::Item> {
        self.count = self.count.wrapping_add(1);
        if self.count.is_multiple_of(POINTS_PER_CHECK)
            && let Some(y) = &self.yield_to
        {
            y.wait();
        }
        self.inner.next()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.inner.size_hint()
    }
}

/// The paper's fit of the static points, warm from `warm` when the area is unchanged.
fn fit_static(
    settings: &FitSettings,
    warm: Warm<'_>,
    area: Area,
    iter: impl Iterator<Item = (DVec2, f64)>,
    spare: Option<Box<RiskMap>>,
) -> (Result<FittedMap>, Option<FitResult>) {
    if *warm.area == Some(area)
        && let Some(fitter) = warm.fitter.as_mut()
    {
        fitter.set_yield(warm.yield_to);
        let result = fitter.fit(iter, warm.coeffs);
        let map = check_fit(&result, warm.coeffs)
            .and_then(|()| refill(spare, fitter, warm.coeffs))
            .map(FittedMap::Refit);
        return (map, Some(result));
    }
    let mut fitter = match RiskMapFitter::for_area(area, settings.clone()) {
        Ok(f) => f,
        Err(e) => return (Err(e), None),
    };
    let mut coeffs = vec![0.0; fitter.num_coefficients()];
    fitter.set_yield(warm.yield_to);
    let result = fitter.fit(iter, &mut coeffs);
    let map = check_fit(&result, &mut coeffs)
        .and_then(|()| fitter.to_map(&coeffs))
        .map(|m| {
            *warm.coeffs = coeffs;
            *warm.fitter = Some(fitter);
            *warm.area = Some(area);
            FittedMap::New(Box::new(m))
        });
    (map, Some(result))
}

/// The velocity of a wire point (m/s, world frame; validated finite and bounded when
/// the cloud was received). Points at rest give the paper's static map.
fn point_velocity(p: &LabeledPoint) -> DVec2 {
    DVec2::new(f64::from(p.vx), f64::from(p.vy))
}

/// The refitted map: `spare` with the new coefficients (and its evaluation tables
/// refilled), or a new map if there is no spare of this shape.
fn refill(
    spare: Option<Box<RiskMap>>,
    fitter: &RiskMapFitter,
    coeffs: &[f64],
) -> Result<Box<RiskMap>> {
    let (kx, ky) = fitter.knots();
    if let Some(mut map) = spare
        && map.knots_x() == kx
        && map.knots_y() == ky
        && map.set_coefficients(coeffs).is_ok()
    {
        return Ok(map);
    }
    fitter.to_map(coeffs).map(Box::new)
}

/// Ok if a fit's result can be used; else zeroes the coefficients (the next fit is cold).
fn check_fit(result: &FitResult, coeffs: &mut [f64]) -> Result<()> {
    let usable = matches!(
        result.status,
        FitStatus::Converged | FitStatus::MaxIterations | FitStatus::TimeLimit | FitStatus::NoData
    );
    if usable && coeffs.iter().all(|c| c.is_finite()) {
        return Ok(());
    }
    coeffs.fill(0.0);
    Err(Error::InvalidInput(format!(
        "fit ended with {:?}",
        result.status
    )))
}

#[cfg(test)]
mod tests {
    use std::io::Write;
    use std::sync::{Arc, Mutex};

    use super::*;
    use crate::sys::YieldGate;

    /// The log lines written while `f` runs.
    fn logged(f: impl FnOnce()) -> String {
        #[derive(Clone, Default)]
        struct Buffer(Arc<Mutex<Vec<u8>>>);
        impl Write for Buffer {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().expect("log buffer").extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buffer = Buffer::default();
        let writer = buffer.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_writer(move || writer.clone())
            .with_ansi(false)
            .with_max_level(tracing::Level::INFO)
            .finish();
        tracing::subscriber::with_default(subscriber, f);
        let bytes = buffer.0.lock().expect("log buffer").clone();
        String::from_utf8(bytes).expect("utf-8 log")
    }

    /// The tests' 12 m x 8 m area.
    fn area() -> Area {
        Area {
            x_min: 0.0,
            x_max: 12.0,
            y_min: 0.0,
            y_max: 8.0,
        }
    }

    /// A grid of `spacing` (m) over x in [0, x_max) of the 12 m x 8 m area, road class.
    fn grid(spacing: f32, x_max: f32) -> Vec<LabeledPoint> {
        let mut pts = Vec::new();
        let mut x = 0.5 * spacing;
        while x < x_max {
            let mut y = 0.5 * spacing;
            while y < 8.0 {
                pts.push(LabeledPoint::new(x, y, 0));
                y += spacing;
            }
            x += spacing;
        }
        pts
    }

    /// A fit waits at its yield gate while it is closed, for at most its `max_pause`
    /// (a closed gate that never opens delays it, does not stop it), resumes when it
    /// opens, and fits the same coefficients bit for bit as a fit with no gate.
    #[test]
    fn a_fit_waits_while_the_gate_is_closed_and_fits_the_same_map() {
        let (config, area) = (PlannerConfig::default(), area());
        let mut cloud = grid(0.1, 12.0);
        for (i, p) in cloud.iter_mut().enumerate() {
            // an obstacle class in a strip, so the map is not all zero
            if (4.0..6.0).contains(&p.x) && i % 3 != 0 {
                p.class = 2;
            }
        }
        let fit_coeffs = |fitter: &mut MapFitter| {
            // a cold fit, then a warm refit (the daemon's usual path)
            for _ in 0..2 {
                assert!(fitter.fit(area, &cloud, None).map.is_ok());
            }
            fitter.coeffs.clone()
        };
        // the same sequence of fits with no gate: cold + warm, then twice warm + warm
        let mut reference = MapFitter::new(&config);
        let plain: Vec<Vec<f64>> = (0..3).map(|_| fit_coeffs(&mut reference)).collect();
        assert!(plain[0].iter().any(|&c| c > 0.0));

        // a gate that stays closed: each checkpoint waits, the fit ends by its pause limit
        let gate = Arc::new(YieldGate::new());
        let closed = gate.close();
        let mut fitter = MapFitter::new(&config);
        fitter.set_yield_gate(Arc::clone(&gate), Duration::from_millis(20));
        assert_eq!(fit_coeffs(&mut fitter), plain[0]);
        assert!(gate.waits() > 0);

        // a gate opened by another thread while the fit waits: it resumes
        let opener = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(5));
            drop(closed);
        });
        fitter.set_yield_gate(Arc::clone(&gate), Duration::from_secs(60));
        assert_eq!(fit_coeffs(&mut fitter), plain[1]);
        opener.join().expect("the opener");
        assert!(!gate.is_closed());

        // an open gate is never waited at
        let waits = gate.waits();
        assert_eq!(fit_coeffs(&mut fitter), plain[2]);
        assert_eq!(gate.waits(), waits);
    }

    /// Dense clouds are fitted silently; the first of a run of clouds that cover only a
    /// third of the area (or are far coarser than the knots) gives one warning with
    /// the counts, the next dense cloud one notice; the counts are in every fit's result.
    #[test]
    fn a_sparse_cloud_is_warned_about_once_and_a_dense_one_not() {
        let (config, area) = (PlannerConfig::default(), area());
        let mut fitter = MapFitter::new(&config);
        let dense = grid(0.25, 12.0);
        let (third, coarse) = (grid(0.25, 4.0), grid(2.0, 12.0));
        let clouds = [&dense, &dense, &third, &third, &coarse, &dense, &dense];
        let mut results = Vec::new();
        let log = logged(|| {
            for cloud in clouds {
                let out = fitter.fit(area, cloud, None);
                assert!(out.map.is_ok());
                results.push(out.fit.expect("a fit"));
            }
        });
        let n = results[0].coefficients;
        assert_eq!(n, 27 * 19, "0.5 m cubic knots over 12 m x 8 m");
        for (k, r) in results.iter().enumerate() {
            let share = r.sparse_coefficients as f64 / n as f64;
            let sparse_cloud = (2..5).contains(&k);
            assert_eq!(
                share > SPARSE_WARN_FRACTION,
                sparse_cloud,
                "cloud {k}: {share}"
            );
        }
        assert_eq!(results[0].sparse_coefficients, 0);
        let warnings: Vec<&str> = log.lines().filter(|l| l.contains("WARN")).collect();
        assert_eq!(warnings.len(), 1, "{log}");
        let third_sparse = results[2].sparse_coefficients;
        assert!(
            warnings[0].contains(&format!("{third_sparse} of {n} coefficients")),
            "{log}"
        );
        assert_eq!(
            log.matches("dense enough for the map's knots again")
                .count(),
            1
        );
        // Nothing is logged before the first sparse cloud.
        assert!(
            log.lines().next().is_some_and(|l| l.contains("WARN")),
            "{log}"
        );
    }
}
