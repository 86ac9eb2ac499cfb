//! Binary scenario streams (`.rps`) and recordings of the planner's answers
//! (`.rpr`): the one module that knows bincode (2.0.1, serde, standard config).
//! bincode is unmaintained (RUSTSEC-2025-0141; 3.0.0 is an empty tombstone), an
//! exception accepted in `deny.toml` because it stays behind this module: another
//! codec of the same layout replaces it here alone.
//!
//! # Layout
//! ```text
//! file   = magic[8] version:u16-LE record(header) record(item)* end
//! record = len:u32-LE payload[len]        1 <= len <= the record's maximum
//! end    = 0:u32-LE count:u64-LE          count = number of items; then EOF
//! ```
//! `magic` is `b"RPSTREAM"` (items are [`Frame`]s) or `b"RPRECORD"` (items
//! are [`Answer`]s); `version` is [`STREAM_VERSION`]. A payload is the bincode
//! encoding (standard configuration: little endian, variable-length integers)
//! of [`StreamHeader`]/[`Frame`] or [`RecordingHeader`]/[`Answer`], and must
//! be consumed exactly. The end marker makes a file cut at a record boundary
//! detectable.
//!
//! Decoding is strict: a wrong magic, an unknown version, a truncated or
//! oversized record, an undecodable payload, bytes left in a payload, invalid
//! values (non-finite numbers, unknown class ids, inconsistent lengths), a
//! wrong item count or bytes after the end marker are a
//! [`TypesError::Binary`] with the byte offset. Allocation is bounded: a
//! record is read as its bytes arrive (a length prefix alone allocates
//! nothing), records are at most [`MAX_HEADER_BYTES`] / [`MAX_FRAME_BYTES`],
//! and bincode decodes under a memory limit of 8x the record's length.
//!
//! Units: seconds, metres, radians; timings in nanoseconds.

use std::io::{Read, Write};

use glam::DVec2;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::cloud::{CloudPoint, PointCloud};
use crate::error::TypesError;
use crate::scenario::{EgoState, Scenario};
use crate::wire::{self, LabeledPoint, PlanStatus, Trajectory, VehicleState};

mod legacy;
mod records;

#[cfg(test)]
use records::config;
use records::{Reader, Writer};

/// Magic bytes of a stream file.
pub const STREAM_MAGIC: [u8; 8] = *b"RPSTREAM";
/// Magic bytes of a recording file.
pub const RECORD_MAGIC: [u8; 8] = *b"RPRECORD";
/// Format version written into every file header. Version 2 added the point
/// velocities ([`StreamPoint::vx`], [`StreamPoint::vy`]); version 3 the stream
/// header's [`StreamHeader::objective`]. Older files still read (version-1 points at
/// rest, no objective); recordings are the same in all three.
pub const STREAM_VERSION: u16 = 3;

/// Oldest format version the readers accept.
pub const OLDEST_STREAM_VERSION: u16 = 1;
/// Largest encoded header (bytes): room for a scenario with many polygons.
pub const MAX_HEADER_BYTES: usize = 16 << 20;
/// Largest encoded frame or answer (bytes): several million points.
pub const MAX_FRAME_BYTES: usize = 64 << 20;

/// One class of the risk table: the id used in frames, its name and risk value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RiskClass {
    /// Class id carried by the points ([`LabeledPoint::class`]).
    pub id: u32,
    /// Class name (a key of the scenario's `risk_values`).
    pub name: String,
    /// Risk value (Table I).
    pub risk: f64,
}

/// The header of a stream file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamHeader {
    /// Name of the scenario.
    pub scenario_name: String,
    /// The scenario itself as `risk-scenario/1` JSON (validated on read).
    pub scenario_json: String,
    /// Frames per second (Hz), > 0.
    pub frame_rate: f64,
    /// Class ids, names and risk values; every point's class is one of the ids.
    pub risk_table: Vec<RiskClass>,
    /// A closed-loop stream carries the ego state only in its first frame; the
    /// replay advances the ego with the planner's answers.
    pub closed_loop: bool,
    /// How the stream was made (command line, settings, seed).
    pub note: String,
    /// OCP2's objective the stream is meant to be planned with (`"drive"` or
    /// `"paper"`, see the service's `[sqp] objective`); `None`: the replaying
    /// service's own. A private replay service is configured with it.
    pub objective: Option<String>,
}

/// The objectives a stream header may name.
pub const STREAM_OBJECTIVES: [&str; 2] = ["drive", "paper"];

/// A labelled point of a frame: position (m, f32 as on the wire), class id and
/// velocity (m/s, world frame; 0 for the static scene).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StreamPoint {
    /// Position x (m).
    pub x: f32,
    /// Position y (m).
    pub y: f32,
    /// Class id, one of the header's `risk_table` ids.
    pub class: u32,
    /// Velocity along x (m/s, world frame).
    pub vx: f32,
    /// Velocity along y (m/s, world frame).
    pub vy: f32,
}

/// One frame of a stream: time, ego state, labelled cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Time since the stream's start (s).
    pub time: f64,
    /// The ego's state at `time` (always in open-loop streams; only in the first
    /// frame of a closed-loop stream).
    pub ego: Option<EgoState>,
    /// The labelled cloud at `time`.
    pub points: Vec<StreamPoint>,
}

/// The header of a recording file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    /// Name of the scenario of the replayed stream.
    pub scenario_name: String,
    /// The replayed stream's note.
    pub stream_note: String,
    /// How the recording was made (planner configuration, mode).
    pub note: String,
}

/// The cycle's time breakdown (ns, the planner's clock); see [`wire::CycleTiming`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Receiving and validating the inputs (ns).
    pub receive_ns: u64,
    /// Fitting the risk map in the cycle (ns; 0 when fitted in the background).
    pub fit_ns: u64,
    /// Solving OCP1 (ns).
    pub ocp1_ns: u64,
    /// Solving OCP2 (ns).
    pub ocp2_ns: u64,
    /// The whole cycle (ns).
    pub cycle_ns: u64,
}

/// What the planner answered to one frame, in a recording.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrajectorySummary {
    /// A [`PlanStatus`] code.
    pub status: u32,
    /// A [`wire::stage`] constant.
    pub stage: u32,
    /// The trajectory's and its inputs' sequence numbers.
    pub sequence: u64,
    /// Sequence number of the state it answers.
    pub state_sequence: u64,
    /// Sequence number of the cloud whose map was used (0: none).
    pub cloud_sequence: u64,
    /// J1, J2, J1*, epsilon.
    pub j1: f64,
    /// J2 of the published trajectory.
    pub j2: f64,
    /// J1* (OCP1's optimum).
    pub j1_star: f64,
    /// Risk budget epsilon of OCP2.
    pub epsilon: f64,
    /// SQP iterations of OCP1 and OCP2.
    pub iterations_ocp1: u32,
    /// SQP iterations of OCP2.
    pub iterations_ocp2: u32,
    /// The cycle's time breakdown.
    pub timing: TimingSummary,
    /// From publishing the state to receiving the trajectory (ns, the client's clock).
    pub latency_ns: u64,
    /// Node times (s), N+1 (or 0) values.
    pub t: Vec<f64>,
    /// States `[x, y, phi, v, delta]` at the nodes, flattened: 5 (N+1) values.
    pub states: Vec<f64>,
    /// Controls `[a, delta_s]` on the intervals, flattened: 2 N values.
    pub controls: Vec<f64>,
}

/// One record of a recording: the frame index answered and the answer.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Answer {
    /// Index of the stream frame answered.
    pub frame: u64,
    /// The planner's answer.
    pub summary: TrajectorySummary,
}

/// Types that are the items of a framed file.
trait Framed: Serialize + DeserializeOwned {
    const MAGIC: [u8; 8];
    const WHAT: &'static str;
    type Header: Serialize + DeserializeOwned;
    /// The header as versions 1 and 2 of the format encoded it.
    type V2Header: DeserializeOwned;
    /// The item as version 1 of the format encoded it.
    type V1: DeserializeOwned;
    fn check_header(h: &Self::Header) -> Result<(), String>;
    fn check(&self, h: &Self::Header) -> Result<(), String>;
    fn upgrade_header(old: Self::V2Header) -> Self::Header;
    fn upgrade(old: Self::V1) -> Self;
}

impl Framed for Frame {
    const MAGIC: [u8; 8] = STREAM_MAGIC;
    const WHAT: &'static str = "stream";
    type Header = StreamHeader;
    type V2Header = legacy::v2::Header;
    type V1 = legacy::v1::Frame;
    fn check_header(h: &StreamHeader) -> Result<(), String> {
        h.validate().map_err(|e| e.to_string())
    }
    fn check(&self, h: &StreamHeader) -> Result<(), String> {
        self.check_against(h)
    }
    fn upgrade_header(old: legacy::v2::Header) -> StreamHeader {
        legacy::upgrade_header(old)
    }
    fn upgrade(old: legacy::v1::Frame) -> Frame {
        legacy::upgrade_frame(old)
    }
}

impl Framed for Answer {
    const MAGIC: [u8; 8] = RECORD_MAGIC;
    const WHAT: &'static str = "recording";
    type Header = RecordingHeader;
    type V2Header = RecordingHeader;
    type V1 = Answer;
    fn check_header(_: &RecordingHeader) -> Result<(), String> {
        Ok(())
    }
    fn check(&self, _: &RecordingHeader) -> Result<(), String> {
        self.summary.check()
    }
    fn upgrade_header(old: RecordingHeader) -> RecordingHeader {
        old
    }
    fn upgrade(old: Answer) -> Answer {
        old
    }
}

fn all_finite(name: &str, xs: &[f64]) -> Result<(), String> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(format!("{name}[{i}] is not finite: {}", xs[i])),
    }
}

impl StreamHeader {
    /// A header for `scenario` with the risk table built from its `risk_values`:
    /// names of [`wire::DEFAULT_CLASSES`] keep their ids, other classes get the
    /// next ids in name order.
    pub fn from_scenario(
        scenario: &Scenario,
        frame_rate: f64,
        closed_loop: bool,
        note: impl Into<String>,
    ) -> Result<StreamHeader, TypesError> {
        let mut next = wire::DEFAULT_CLASSES
            .iter()
            .map(|(id, _)| id + 1)
            .max()
            .unwrap_or(0);
        let risk_table = scenario
            .risk_values
            .iter()
            .map(|(name, &risk)| {
                let id = wire::default_class_id(name).unwrap_or_else(|| {
                    next += 1;
                    next - 1
                });
                RiskClass {
                    id,
                    name: name.clone(),
                    risk,
                }
            })
            .collect();
        let h = StreamHeader {
            scenario_name: scenario.name.clone(),
            scenario_json: scenario.to_json_string_pretty()?,
            frame_rate,
            risk_table,
            closed_loop,
            note: note.into(),
            objective: None,
        };
        h.validate()?;
        Ok(h)
    }

    /// The header asking for OCP2's `objective` (one of [`STREAM_OBJECTIVES`]).
    pub fn with_objective(mut self, objective: impl Into<String>) -> Result<Self, TypesError> {
        self.objective = Some(objective.into());
        self.validate()?;
        Ok(self)
    }

    /// The scenario of the stream (parsed and validated).
    pub fn scenario(&self) -> Result<Scenario, TypesError> {
        Scenario::from_json_str(&self.scenario_json)
    }

    /// The class of `id`, if the table has it.
    pub fn class(&self, id: u32) -> Option<&RiskClass> {
        self.risk_table.iter().find(|c| c.id == id)
    }

    /// The id of the class `name`, if the table has it.
    pub fn class_id(&self, name: &str) -> Option<u32> {
        self.risk_table
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.id)
    }

    /// Checks the frame rate (> 0), the risk table (values finite and >= 0,
    /// unique ids and names), the objective (one of [`STREAM_OBJECTIVES`]) and the
    /// embedded scenario (parses, validates, carries `scenario_name`).
    pub fn validate(&self) -> Result<(), TypesError> {
        let err = |path: String, m: String| Err(TypesError::field("stream header", path, m));
        if let Some(o) = &self.objective
            && !STREAM_OBJECTIVES.contains(&o.as_str())
        {
            return err(
                "objective".into(),
                format!("{o:?} is not one of {STREAM_OBJECTIVES:?}"),
            );
        }
        if !(self.frame_rate > 0.0 && self.frame_rate.is_finite()) {
            return err(
                "frame_rate".into(),
                format!("must be > 0 and finite, got {}", self.frame_rate),
            );
        }
        for (i, c) in self.risk_table.iter().enumerate() {
            if !(c.risk.is_finite() && c.risk >= 0.0) {
                return err(
                    format!("risk_table[{i}].risk"),
                    format!(
                        "class {:?}: must be finite and >= 0, got {}",
                        c.name, c.risk
                    ),
                );
            }
            if self.risk_table[..i]
                .iter()
                .any(|d| d.id == c.id || d.name == c.name)
            {
                return err(
                    format!("risk_table[{i}]"),
                    format!(
                        "class {:?} (id {}) repeats an earlier id or name",
                        c.name, c.id
                    ),
                );
            }
        }
        let s = self.scenario().map_err(|e| {
            TypesError::field("stream header", "scenario_json", format!("embedded {e}"))
        })?;
        if s.name != self.scenario_name {
            return err(
                "scenario_name".into(),
                format!(
                    "{:?} differs from the embedded scenario's name {:?}",
                    self.scenario_name, s.name
                ),
            );
        }
        Ok(())
    }
}

impl Frame {
    /// A frame from a cloud of [`crate::cloud::generate_points`]: class names
    /// mapped to the header's ids. Errors on a class the table lacks.
    pub fn from_cloud(
        time: f64,
        ego: Option<EgoState>,
        cloud: &PointCloud,
        header: &StreamHeader,
    ) -> Result<Frame, TypesError> {
        let mut ids = Vec::with_capacity(cloud.classes.len());
        for (i, name) in cloud.classes.iter().enumerate() {
            let id = header.class_id(name).ok_or_else(|| {
                TypesError::field(
                    "point cloud",
                    format!("classes[{i}]"),
                    format!("class {name:?} is not in the stream's risk table"),
                )
            })?;
            ids.push(id);
        }
        let mut points = Vec::with_capacity(cloud.len());
        for (k, p) in cloud.points.iter().enumerate() {
            let class = *ids.get(p.class as usize).ok_or_else(|| {
                TypesError::field(
                    "point cloud",
                    format!("points[{k}].class"),
                    "has no class; a stream needs labelled points",
                )
            })?;
            points.push(StreamPoint {
                x: p.pos.x as f32,
                y: p.pos.y as f32,
                class,
                vx: p.vel.x as f32,
                vy: p.vel.y as f32,
            });
        }
        Ok(Frame { time, ego, points })
    }

    /// The frame's cloud with risk values from the header's table; `classes`
    /// are the table's names in table order. (Decoded frames always have known ids.)
    pub fn to_cloud(&self, header: &StreamHeader) -> PointCloud {
        let classes = header.risk_table.iter().map(|c| c.name.clone()).collect();
        let points = self
            .points
            .iter()
            .map(|p| {
                let k = header.risk_table.iter().position(|c| c.id == p.class);
                CloudPoint {
                    pos: DVec2::new(f64::from(p.x), f64::from(p.y)),
                    risk: k.map_or(0.0, |k| header.risk_table[k].risk),
                    class: k.map_or(CloudPoint::NO_CLASS, |k| k as u32),
                    vel: DVec2::new(f64::from(p.vx), f64::from(p.vy)),
                }
            })
            .collect();
        PointCloud { classes, points }
    }

    /// The points as wire [`LabeledPoint`]s.
    pub fn wire_points(&self) -> Vec<LabeledPoint> {
        self.points
            .iter()
            .map(|p| LabeledPoint::new(p.x, p.y, p.class).with_velocity(p.vx, p.vy))
            .collect()
    }

    /// The ego state as a wire [`VehicleState`] stamped with `sequence` and
    /// `timestamp_ns`, if the frame has one.
    pub fn vehicle_state(&self, sequence: u64, timestamp_ns: u64) -> Option<VehicleState> {
        self.ego.map(|e| {
            let s = VehicleState::new(sequence, timestamp_ns, [e.x, e.y, e.phi, e.v, e.delta]);
            e.v_ref.map_or(s, |v| s.with_v_ref(v))
        })
    }

    fn check_against(&self, h: &StreamHeader) -> Result<(), String> {
        if !(self.time.is_finite() && self.time >= 0.0) {
            return Err(format!("time must be finite and >= 0, got {}", self.time));
        }
        if let Some(e) = &self.ego {
            all_finite("ego", &[e.x, e.y, e.phi, e.v, e.delta])?;
        }
        for (k, p) in self.points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(format!("points[{k}] is not finite: ({}, {})", p.x, p.y));
            }
            if !(p.vx.is_finite() && p.vy.is_finite()) {
                return Err(format!(
                    "points[{k}] velocity is not finite: ({}, {})",
                    p.vx, p.vy
                ));
            }
            if h.class(p.class).is_none() {
                return Err(format!(
                    "points[{k}] has class id {} not in the risk table",
                    p.class
                ));
            }
        }
        Ok(())
    }
}

impl TrajectorySummary {
    /// The summary of a wire trajectory, with the latency the client measured.
    pub fn from_wire(t: &Trajectory, latency_ns: u64) -> TrajectorySummary {
        TrajectorySummary {
            status: t.status,
            stage: t.stage,
            sequence: t.sequence,
            state_sequence: t.state_sequence,
            cloud_sequence: t.cloud_sequence,
            j1: t.j1,
            j2: t.j2,
            j1_star: t.j1_star,
            epsilon: t.epsilon,
            iterations_ocp1: t.sqp_iterations_ocp1,
            iterations_ocp2: t.sqp_iterations_ocp2,
            timing: TimingSummary {
                receive_ns: t.timing.receive_ns,
                fit_ns: t.timing.fit_ns,
                ocp1_ns: t.timing.ocp1_ns,
                ocp2_ns: t.timing.ocp2_ns,
                cycle_ns: t.timing.cycle_ns,
            },
            latency_ns,
            t: t.times().to_vec(),
            states: t.node_states().iter().flatten().copied().collect(),
            controls: t.node_controls().iter().flatten().copied().collect(),
        }
    }

    /// The decoded status; `None` for an unknown code.
    pub fn plan_status(&self) -> Option<PlanStatus> {
        PlanStatus::from_u32(self.status)
    }

    /// Number of nodes N+1 (0 for an empty trajectory).
    pub fn nodes(&self) -> usize {
        self.t.len()
    }

    /// State `[x, y, phi, v, delta]` at node `k`.
    pub fn state(&self, k: usize) -> Option<[f64; 5]> {
        let s = self.states.get(5 * k..5 * k + 5)?;
        Some([s[0], s[1], s[2], s[3], s[4]])
    }

    /// Control `[a, delta_s]` on interval `k`.
    pub fn control(&self, k: usize) -> Option<[f64; 2]> {
        let c = self.controls.get(2 * k..2 * k + 2)?;
        Some([c[0], c[1]])
    }

    fn check(&self) -> Result<(), String> {
        let n = self.t.len();
        if self.states.len() != 5 * n {
            return Err(format!(
                "states has {} values, expected 5 x {n} nodes",
                self.states.len()
            ));
        }
        let nc = 2 * n.saturating_sub(1);
        if self.controls.len() != nc {
            return Err(format!(
                "controls has {} values, expected {nc}",
                self.controls.len()
            ));
        }
        all_finite("t", &self.t)?;
        all_finite("states", &self.states)?;
        all_finite("controls", &self.controls)?;
        all_finite("costs", &[self.j1, self.j2, self.j1_star, self.epsilon])
    }
}

/// Writes a stream file: `new` writes the header, `write_frame` each frame,
/// `finish` the end marker (required).
#[derive(Debug)]
pub struct StreamWriter<W: Write> {
    inner: Writer<W, Frame>,
    header: StreamHeader,
}

impl<W: Write> StreamWriter<W> {
    /// Starts a stream with `header` (checked: frame rate, risk table, scenario).
    pub fn new(w: W, header: StreamHeader) -> Result<Self, TypesError> {
        Ok(StreamWriter {
            inner: Writer::new(w, &header)?,
            header,
        })
    }

    /// Appends a frame (checked: finite values, class ids in the table).
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), TypesError> {
        self.inner.write(frame, &self.header)
    }

    /// Bytes written so far.
    pub fn bytes_written(&self) -> u64 {
        self.inner.offset
    }

    /// Writes the end marker, flushes and returns the writer.
    pub fn finish(self) -> Result<W, TypesError> {
        self.inner.finish()
    }
}

/// Reads a stream file frame by frame.
#[derive(Debug)]
pub struct StreamReader<R: Read> {
    inner: Reader<R, Frame>,
}

impl<R: Read> StreamReader<R> {
    /// Reads and checks the preamble and the header.
    pub fn new(r: R) -> Result<Self, TypesError> {
        Ok(StreamReader {
            inner: Reader::open(r)?,
        })
    }

    /// The stream's header.
    pub fn header(&self) -> &StreamHeader {
        &self.inner.header
    }

    /// The next frame; `Ok(None)` after the end marker (checked, with the frame
    /// count and that nothing follows).
    pub fn next_frame(&mut self) -> Result<Option<Frame>, TypesError> {
        self.inner.next()
    }

    /// Byte offset of the next record.
    pub fn offset(&self) -> u64 {
        self.inner.offset
    }

    /// Frames read so far.
    pub fn frames_read(&self) -> u64 {
        self.inner.count
    }
}

/// Writes a recording file: header, answers, end marker on `finish`.
#[derive(Debug)]
pub struct RecordingWriter<W: Write> {
    inner: Writer<W, Answer>,
    header: RecordingHeader,
}

impl<W: Write> RecordingWriter<W> {
    /// Starts a recording with `header`.
    pub fn new(w: W, header: RecordingHeader) -> Result<Self, TypesError> {
        Ok(RecordingWriter {
            inner: Writer::new(w, &header)?,
            header,
        })
    }

    /// Appends an answer (checked: consistent lengths, finite values).
    pub fn write_answer(&mut self, answer: &Answer) -> Result<(), TypesError> {
        self.inner.write(answer, &self.header)
    }

    /// Writes the end marker, flushes and returns the writer.
    pub fn finish(self) -> Result<W, TypesError> {
        self.inner.finish()
    }
}

/// Reads a recording file answer by answer.
#[derive(Debug)]
pub struct RecordingReader<R: Read> {
    inner: Reader<R, Answer>,
}

impl<R: Read> RecordingReader<R> {
    /// Reads and checks the preamble and the header.
    pub fn new(r: R) -> Result<Self, TypesError> {
        Ok(RecordingReader {
            inner: Reader::open(r)?,
        })
    }

    /// The recording's header.
    pub fn header(&self) -> &RecordingHeader {
        &self.inner.header
    }

    /// The next answer; `Ok(None)` after the end marker.
    pub fn next_answer(&mut self) -> Result<Option<Answer>, TypesError> {
        self.inner.next()
    }

    /// Byte offset of the next record.
    pub fn offset(&self) -> u64 {
        self.inner.offset
    }
}

/// Encodes a whole stream into bytes.
pub fn encode_stream(header: &StreamHeader, frames: &[Frame]) -> Result<Vec<u8>, TypesError> {
    let mut w = StreamWriter::new(Vec::new(), header.clone())?;
    for f in frames {
        w.write_frame(f)?;
    }
    w.finish()
}

/// Decodes a whole stream (e.g. a file read into memory).
pub fn decode_stream<R: Read>(r: R) -> Result<(StreamHeader, Vec<Frame>), TypesError> {
    let mut rd = StreamReader::new(r)?;
    let mut frames = Vec::new();
    while let Some(f) = rd.next_frame()? {
        frames.push(f);
    }
    Ok((rd.inner.header, frames))
}

/// Encodes a whole recording into bytes.
pub fn encode_recording(
    header: &RecordingHeader,
    answers: &[Answer],
) -> Result<Vec<u8>, TypesError> {
    let mut w = RecordingWriter::new(Vec::new(), header.clone())?;
    for a in answers {
        w.write_answer(a)?;
    }
    w.finish()
}

/// Decodes a whole recording.
pub fn decode_recording<R: Read>(r: R) -> Result<(RecordingHeader, Vec<Answer>), TypesError> {
    let mut rd = RecordingReader::new(r)?;
    let mut answers = Vec::new();
    while let Some(a) = rd.next_answer()? {
        answers.push(a);
    }
    Ok((rd.inner.header, answers))
}

#[cfg(test)]
mod tests;
