//! The code paths the cargo-fuzz targets drive, one function per target. Each takes
//! the fuzzer's bytes, runs the parser or check, asserts the properties that must
//! hold whatever the input (no panic, round trips, documented statuses, no NaN out)
//! and returns whether the input was accepted.
//!
//! This file only uses `riskplan_types`, `riskplan_service` and `glam`, so the
//! stable-toolchain regression test (`tools/tests/fuzz_regressions.rs`) includes it
//! with `#[path]` and feeds it every file of `fuzz/regressions/<target>/`.

use std::time::Duration;

use glam::DVec2;
use riskplan_service::cycle::{Planner, PlannerConfig};
use riskplan_service::risk_map::{RiskField, RiskMap};
use riskplan_types::cloud::{Labeller, read_csv, write_csv};
use riskplan_types::formats::RiskMapFile;
use riskplan_types::scenario::{Area, Scenario};
use riskplan_types::stream::{
    StreamReader, decode_recording, decode_stream, encode_recording, encode_stream,
};
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, MAX_REFERENCE_POINTS, PlanStatus, ReferenceLine,
    ReferenceLineStatus, Trajectory, VehicleState, WIRE_VERSION, stage,
};

/// How a target ended on one input.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The input was accepted (parsed, validated, planned on).
    Accepted,
    /// The input was refused with this error or status.
    Rejected(String),
}

impl Outcome {
    /// True for [`Outcome::Accepted`].
    pub fn accepted(&self) -> bool {
        matches!(self, Outcome::Accepted)
    }
}

/// The targets, by name (the directory names under `fuzz/regressions/`).
pub const TARGETS: [&str; 5] = [
    "stream_decoder",
    "scenario_json",
    "csv_cloud",
    "risk_map_json",
    "planner_input",
];

/// Runs target `name` on `data`; `None` for an unknown name.
pub fn run_target(name: &str, data: &[u8]) -> Option<Outcome> {
    Some(match name {
        "stream_decoder" => stream_decoder(data),
        "scenario_json" => scenario_json(data),
        "csv_cloud" => csv_cloud(data),
        "risk_map_json" => risk_map_json(data),
        "planner_input" => planner_input(data),
        _ => return None,
    })
}

/// Stream (`.rps`) and recording (`.rpr`) decoders: the whole-file decoders and the
/// incremental reader agree; a decoded file re-encodes to bytes that decode to the
/// same content. Every error names a byte offset.
pub fn stream_decoder(data: &[u8]) -> Outcome {
    let whole = decode_stream(data);
    // The incremental reader must see the same frames and the same first error.
    let mut incremental = Vec::new();
    let step = StreamReader::new(data).and_then(|mut r| {
        while let Some(f) = r.next_frame()? {
            incremental.push(f);
        }
        Ok(r.header().clone())
    });
    match (&whole, &step) {
        (Ok((h, frames)), Ok(h2)) => {
            assert_eq!(h, h2);
            assert_eq!(frames, &incremental);
        }
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
        _ => panic!("decode_stream and StreamReader disagree"),
    }
    let rec = decode_recording(data);
    let mut outcome = Outcome::Rejected(String::new());
    let mut errors = Vec::new();
    match whole {
        Ok((header, frames)) => {
            let bytes = encode_stream(&header, &frames).expect("a decoded stream re-encodes");
            let (h2, f2) = decode_stream(&bytes[..]).expect("a re-encoded stream decodes");
            assert_eq!(header, h2);
            assert_eq!(frames, f2);
            assert_eq!(
                encode_stream(&h2, &f2).expect("encodes again"),
                bytes,
                "encoding is deterministic"
            );
            outcome = Outcome::Accepted;
        }
        Err(e) => errors.push(e.to_string()),
    }
    match rec {
        Ok((header, answers)) => {
            let bytes =
                encode_recording(&header, &answers).expect("a decoded recording re-encodes");
            let (h2, a2) = decode_recording(&bytes[..]).expect("a re-encoded recording decodes");
            assert_eq!(header, h2);
            assert_eq!(answers, a2);
            outcome = Outcome::Accepted;
        }
        Err(e) => errors.push(e.to_string()),
    }
    for e in &errors {
        assert!(e.contains("byte offset"), "error without an offset: {e}");
    }
    match outcome {
        Outcome::Accepted => Outcome::Accepted,
        Outcome::Rejected(_) => Outcome::Rejected(errors.join(" | ")),
    }
}

/// Scenario JSON: parse + validate; a valid scenario prints and parses back to
/// itself, moves in time, and its labeller gives finite, non-negative risk.
pub fn scenario_json(data: &[u8]) -> Outcome {
    let Ok(text) = std::str::from_utf8(data) else {
        return Outcome::Rejected("not UTF-8".into());
    };
    let s = match Scenario::from_json_str(text) {
        Ok(s) => s,
        Err(e) => return Outcome::Rejected(e.to_string()),
    };
    let printed = s.to_json_string_pretty().expect("a valid scenario prints");
    let back = Scenario::from_json_str(&printed).expect("a printed scenario parses");
    assert_eq!(
        back.to_json_string_pretty().expect("prints again"),
        printed,
        "printing is stable"
    );
    let later = s.at_time(0.5);
    assert_eq!(later.objects.len(), s.objects.len());
    let labeller = Labeller::new(&s, 0.5).expect("a valid scenario has a labeller");
    let a = s.area;
    let probes = [
        DVec2::new(a.x_min, a.y_min),
        DVec2::new(a.x_max, a.y_max),
        DVec2::new(0.5 * (a.x_min + a.x_max), 0.5 * (a.y_min + a.y_max)),
        DVec2::new(s.ego.x, s.ego.y),
    ];
    for p in probes {
        let (risk, _class) = labeller.label(p);
        assert!(risk.is_finite() && risk >= 0.0, "risk {risk} at {p}");
    }
    Outcome::Accepted
}

/// CSV point clouds: with and without an area; a cloud read back after writing gives
/// the same points; every value is finite and every risk >= 0.
pub fn csv_cloud(data: &[u8]) -> Outcome {
    let area = Area {
        x_min: -25.0,
        x_max: 35.0,
        y_min: -5.0,
        y_max: 39.0,
    };
    let inside = read_csv(data, Some(&area));
    let c = match read_csv(data, None) {
        Ok(c) => c,
        Err(e) => {
            assert!(
                inside.is_err(),
                "the area only skips rows, never accepts more"
            );
            return Outcome::Rejected(e.to_string());
        }
    };
    let inside = inside.expect("accepted without an area, so with one");
    assert_eq!(
        inside.cloud.len() + inside.skipped_outside_area,
        c.cloud.len()
    );
    for p in &c.cloud.points {
        assert!(p.pos.is_finite() && p.risk.is_finite() && p.risk >= 0.0);
        if p.class != riskplan_types::cloud::CloudPoint::NO_CLASS {
            assert!(c.cloud.class_name(p).is_some(), "class index in range");
        }
    }
    // Everything read_csv accepts, write_csv writes (a bare '\r' inside a class name,
    // found by this target, is now refused by read_csv with its line and column).
    let mut out = Vec::new();
    if let Err(e) = write_csv(&mut out, &c.cloud) {
        panic!("write_csv refused a cloud read_csv accepted: {e}");
    }
    let back = read_csv(&out[..], None).expect("a written cloud reads back");
    assert_eq!(back.cloud.len(), c.cloud.len());
    assert_eq!(back.skipped_non_finite, 0);
    for (a, b) in c.cloud.points.iter().zip(&back.cloud.points) {
        assert_eq!(a.pos, b.pos);
        assert_eq!(a.risk, b.risk);
        assert_eq!(c.cloud.class_name(a), back.cloud.class_name(b));
    }
    Outcome::Accepted
}

/// Risk-map JSON (`risk-map/1`): parse + validate + build the service's map; an
/// accepted map is finite everywhere we look (inside, on the edges, far outside) and
/// round-trips through its file.
pub fn risk_map_json(data: &[u8]) -> Outcome {
    let Ok(text) = std::str::from_utf8(data) else {
        return Outcome::Rejected("not UTF-8".into());
    };
    let file = match RiskMapFile::from_json_str(text) {
        Ok(f) => f,
        Err(e) => return Outcome::Rejected(e.to_string()),
    };
    let map = match RiskMap::from_file(&file) {
        Ok(m) => m,
        Err(e) => return Outcome::Rejected(e.to_string()),
    };
    let a = map.area();
    let (w, h) = (a.x_max - a.x_min, a.y_max - a.y_min);
    for i in 0..=4 {
        for j in 0..=4 {
            let p = DVec2::new(
                a.x_min + w * (i as f64 - 1.0) / 2.0,
                a.y_min + h * (j as f64 - 1.0) / 2.0,
            );
            let r = map.risk(p);
            let e = map.eval(p);
            assert!(r.is_finite(), "risk {r} at {p}");
            assert!(format!("{e:?}").find("NaN").is_none(), "eval at {p}: {e:?}");
        }
    }
    for p in [DVec2::NAN, DVec2::INFINITY, DVec2::NEG_INFINITY] {
        assert!(map.risk(p).is_finite(), "risk at {p}");
    }
    let again = RiskMap::from_file(&map.to_file(1.0, None)).expect("a map's own file loads");
    assert_eq!(again.coefficients(), map.coefficients());
    assert_eq!(again.area(), map.area());
    Outcome::Accepted
}

/// A cursor over fuzz bytes that yields typed values; past the end it yields zeros.
/// Floats come from a menu (NaN, +/-inf, raw bits, huge, or a plausible value in
/// metres) so that both the edge cases and the "almost valid" inputs are reached.
pub struct Bytes<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Bytes<'a> {
    /// A cursor at the start of `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }

    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        for b in &mut out {
            if let Some(&v) = self.data.get(self.pos) {
                *b = v;
            }
            self.pos += 1;
        }
        out
    }

    pub fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }

    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }

    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    pub fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }

    /// A plausible coordinate: [-128, 128) m in steps of 1/256 m.
    fn plain(&mut self) -> f64 {
        f64::from(self.u16() as i16) / 256.0
    }

    pub fn f64(&mut self) -> f64 {
        match self.u8() % 10 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => f64::from_bits(self.u64()),
            4 => {
                if self.u8() & 1 == 0 {
                    1e300
                } else {
                    -1e300
                }
            }
            5 => 0.0,
            _ => self.plain(),
        }
    }

    /// An f32 coordinate, or with a small chance NaN/inf/raw bits.
    pub fn f32(&mut self) -> f32 {
        match self.u8() % 12 {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::from_bits(self.u32()),
            _ => self.plain() as f32,
        }
    }

    /// A fraction in [0, 1].
    pub fn unit(&mut self) -> f64 {
        f64::from(self.u16()) / f64::from(u16::MAX)
    }
}

/// Most points the planner of [`planner_input`] takes (capacity + 1 is reachable).
pub const FUZZ_MAX_POINTS: usize = 512;

/// The planner of [`planner_input`]: defaults with a short horizon (N = 10), few SQP
/// iterations and small capacities, so a planning cycle takes milliseconds.
pub fn fuzz_config() -> PlannerConfig {
    let mut c = PlannerConfig::default();
    c.horizon.intervals = 10;
    c.horizon.t_final = 1.0;
    c.map.max_points = FUZZ_MAX_POINTS;
    c.map.max_coefficients = 4000;
    c.sqp.max_iterations = 3;
    c.sqp.warm_max_iterations = 2;
    c.sqp.seeds_to_solve = 1;
    c.cycle.budget_ms = 50.0;
    c
}

/// The service's input validation and planning cycle, structure-aware: the bytes make
/// a [`CloudHeader`], up to [`FUZZ_MAX_POINTS`] + 1 points (with velocities) and two
/// [`VehicleState`]s (with `v_ref`), and up to two [`ReferenceLine`] messages (one
/// before the cloud, one between the two states).
/// Checks `Planner::validate_cloud` against its documentation (an accepted cloud is
/// finite, non-empty, within capacity and inside its area; a rejection is never a
/// planned status), then (if the first byte says so) feeds the cloud and the states
/// to a fresh planner: every answer is finite with a known status, answers the
/// state's sequence, bad states get their documented status, and a state planned on
/// and then repeated is `StateOutOfOrder`.
pub fn planner_input(data: &[u8]) -> Outcome {
    let mut b = Bytes::new(data);
    let mode = b.u8();
    let header = CloudHeader {
        version: if b.u8() < 250 { WIRE_VERSION } else { b.u32() },
        reserved: 0,
        sequence: b.u64(),
        timestamp_ns: u64::from(b.u32()),
        x_min: b.f64(),
        x_max: b.f64(),
        y_min: b.f64(),
        y_max: b.f64(),
        num_points: 0,
    };
    let n = usize::from(b.u16()) % (FUZZ_MAX_POINTS + 2);
    let inside = b.u8() < 200;
    let points: Vec<LabeledPoint> = (0..n)
        .map(|_| {
            let class = u32::from(b.u8() % 8);
            if inside && header.x_min.is_finite() && header.y_max.is_finite() {
                let (fx, fy) = (b.unit(), b.unit());
                LabeledPoint {
                    x: (header.x_min + fx * (header.x_max - header.x_min)) as f32,
                    y: (header.y_min + fy * (header.y_max - header.y_min)) as f32,
                    class,
                    vx: 0.0,
                    vy: 0.0,
                }
            } else {
                LabeledPoint {
                    x: b.f32(),
                    y: b.f32(),
                    class,
                    vx: 0.0,
                    vy: 0.0,
                }
            }
        })
        .collect();
    let header = CloudHeader {
        num_points: if b.u8() < 240 {
            points.len() as u64
        } else {
            b.u64()
        },
        ..header
    };
    let state = |b: &mut Bytes| {
        let mut s = VehicleState::new(
            b.u64(),
            b.u64(),
            [b.f64(), b.f64(), b.f64(), b.f64(), b.f64()],
        );
        if b.u8() >= 250 {
            s.version = b.u32();
        }
        s
    };
    let mut s1 = state(&mut b);
    let mut s2 = state(&mut b);
    // Wire 3's fields and messages, read after the older ones so that inputs written
    // before them keep their meaning (past the end every byte is 0: no velocity, no
    // v_ref, no line): the points' velocities, the states' v_ref, two reference lines.
    let mut points = points;
    for p in &mut points {
        (p.vx, p.vy) = velocity(&mut b);
    }
    s1.v_ref = v_ref(&mut b);
    s2.v_ref = v_ref(&mut b);
    let lines = [reference_line(&mut b, 1), reference_line(&mut b, 2)];

    let config = fuzz_config();
    let mut planner = Planner::new(config.clone()).expect("the fuzz configuration is valid");
    if let Some(line) = &lines[0] {
        apply_line_checked(&mut planner, line);
    }
    let verdict = planner.validate_cloud(&header, &points);
    check_validation(&config, &header, &points, &verdict);
    if mode & 1 == 0 {
        return match verdict {
            Ok(_) => Outcome::Accepted,
            Err(s) => Outcome::Rejected(format!("{s:?}")),
        };
    }
    let report = planner.on_cloud(&header, &points);
    match verdict {
        // A valid cloud is fitted; the fit itself may still fail (FitFailed).
        Ok(_) => assert!(
            matches!(report.rejected, None | Some(PlanStatus::FitFailed)),
            "a valid cloud rejected with {:?}",
            report.rejected
        ),
        Err(s) => assert_eq!(report.rejected, Some(s)),
    }
    let mut out = Box::<Trajectory>::default();
    let budget = Duration::from_millis(u64::from(mode >> 4) * 4);
    let first = plan_checked(&mut planner, &s1, budget, &mut out, &config);
    if let Some(line) = &lines[1] {
        // a line change on a built solver (the next solve is cold)
        apply_line_checked(&mut planner, line);
    }
    let second = plan_checked(&mut planner, &s2, budget, &mut out, &config);
    if first.is_planned() {
        // s1 became the reference state (only a planned-on state does): s1 again is
        // never newer than the reference (s1 itself, or a newer s2).
        let again = plan_checked(&mut planner, &s1, budget, &mut out, &config);
        assert_eq!(again, PlanStatus::StateOutOfOrder);
    }
    match (verdict, first) {
        (Ok(_), s) if s.is_planned() => Outcome::Accepted,
        (v, _) => Outcome::Rejected(format!(
            "cloud {v:?} (on_cloud {:?}), states {first:?} {second:?}",
            report.rejected
        )),
    }
}

fn state_usable(s: &VehicleState) -> bool {
    s.version == WIRE_VERSION && s.as_array().iter().all(|v| v.is_finite()) && s.v_ref.is_finite()
}

/// A point's velocity (m/s): mostly none (a static point), else a plausible one, else
/// anything (NaN, infinite, too fast: the cloud is refused).
fn velocity(b: &mut Bytes) -> (f32, f32) {
    match b.u8() {
        0..=127 => (0.0, 0.0),
        128..=239 => ((b.plain() / 4.0) as f32, (b.plain() / 4.0) as f32),
        _ => (b.f32(), b.f32()),
    }
}

/// A state's `v_ref`: mostly unset, else plausible, else anything.
fn v_ref(b: &mut Bytes) -> f64 {
    match b.u8() {
        0..=99 => riskplan_types::wire::V_REF_UNSET,
        100..=199 => 40.0 * b.unit(),
        _ => b.f64(),
    }
}

/// None (byte 0), or a [`ReferenceLine`] message as a client might send it: mostly a
/// plausible line (a count within capacity, coordinates within 128 m), else a foreign
/// version, a corrupt count, or raw coordinates (NaN, infinite, far away).
fn reference_line(b: &mut Bytes, sequence: u64) -> Option<ReferenceLine> {
    let kind = b.u8();
    if kind == 0 {
        return None;
    }
    let mut msg = ReferenceLine::clear(sequence);
    if kind >= 250 {
        msg.version = b.u32();
    }
    msg.count = match kind % 8 {
        0 => b.u32(),
        1 => 0,
        _ => u32::from(b.u16()) % (MAX_REFERENCE_POINTS as u32 + 2),
    };
    let raw = kind.is_multiple_of(5);
    for p in msg.points.iter_mut().take(msg.count as usize) {
        *p = match raw {
            true => [b.f64(), b.f64()],
            false => [b.plain(), b.plain()],
        };
    }
    Some(msg)
}

/// Gives `msg` to the planner and checks the answer against
/// [`ReferenceLine::check`]'s documentation: the status is the check's (a line that
/// passes may still turn straight back: `Degenerate`); an applied line is in use with
/// its points (none when cleared); a refused one leaves the line in use.
fn apply_line_checked(planner: &mut Planner, msg: &ReferenceLine) {
    let before = planner.reference_line_points();
    let status = planner.set_reference_line(msg);
    let checked = msg.check();
    match checked {
        ReferenceLineStatus::Accepted => assert!(
            matches!(
                status,
                ReferenceLineStatus::Accepted | ReferenceLineStatus::Degenerate
            ),
            "{status:?}"
        ),
        c => assert_eq!(status, c),
    }
    if msg.version != WIRE_VERSION {
        assert_eq!(status, ReferenceLineStatus::VersionMismatch);
    }
    let after = planner.reference_line_points();
    match status {
        ReferenceLineStatus::Accepted => assert_eq!(after, msg.count as usize),
        ReferenceLineStatus::Cleared => assert_eq!(after, 0),
        refused => assert_eq!(after, before, "{refused:?} changed the line in use"),
    }
}

fn check_validation(
    config: &PlannerConfig,
    header: &CloudHeader,
    points: &[LabeledPoint],
    verdict: &Result<Area, PlanStatus>,
) {
    match verdict {
        Ok(area) => {
            assert_eq!(header.version, WIRE_VERSION);
            let a = [area.x_min, area.x_max, area.y_min, area.y_max];
            assert_eq!(a, [header.x_min, header.x_max, header.y_min, header.y_max]);
            assert!(a.iter().all(|v| v.is_finite()));
            assert!(area.x_min < area.x_max && area.y_min < area.y_max);
            assert!(!points.is_empty() && points.len() <= config.map.max_points);
            assert_eq!(header.num_points, points.len() as u64);
            for p in points {
                assert!(p.x.is_finite() && p.y.is_finite());
                assert!(p.velocity_is_valid(), "{p:?}");
                assert!(config.risk.risk_of(p.class).is_some());
            }
        }
        Err(status) => {
            assert!(!status.is_planned(), "a rejection with {status:?}");
            if header.version != WIRE_VERSION {
                assert_eq!(*status, PlanStatus::VersionMismatch);
            }
            if points.len() > config.map.max_points && *status != PlanStatus::VersionMismatch {
                assert!(
                    matches!(
                        status,
                        PlanStatus::CloudOverCapacity
                            | PlanStatus::NonFinite
                            | PlanStatus::InvalidArea
                    ),
                    "{} points gave {status:?}",
                    points.len()
                );
            }
        }
    }
}

fn plan_checked(
    planner: &mut Planner,
    state: &VehicleState,
    budget: Duration,
    out: &mut Trajectory,
    config: &PlannerConfig,
) -> PlanStatus {
    planner.plan(state, budget, out);
    let status = out.plan_status().expect("a known status code");
    assert!(out.is_finite(), "non-finite answer with {status:?}");
    assert_eq!(out.version, WIRE_VERSION);
    assert_eq!(out.state_sequence, state.sequence);
    assert_eq!(out.nodes(), config.horizon.intervals + 1, "{status:?}");
    if state.version != WIRE_VERSION {
        assert_eq!(status, PlanStatus::VersionMismatch);
    } else if !state_usable(state) {
        assert_eq!(status, PlanStatus::NonFinite);
    }
    if status.is_planned() {
        assert_ne!(out.stage, stage::FALLBACK);
    } else {
        assert_eq!(out.stage, stage::FALLBACK);
        // The fallback brakes: the speed never rises.
        let v: Vec<f64> = out.node_states().iter().map(|x| x[3]).collect();
        assert!(
            v.windows(2).all(|w| w[1] <= w[0] + 1e-9),
            "{status:?}: {v:?}"
        );
        assert!(v.iter().all(|&s| s >= 0.0));
    }
    status
}
