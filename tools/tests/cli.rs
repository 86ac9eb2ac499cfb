//! Integration tests of the `riskplan` binary's stream, inspect and replay commands.
//!
//! Replays start a private `riskplan-service` (`replay --spawn`): every replay has its
//! own instance name, iceoryx2 file prefix and root directory (never iceoryx2's
//! defaults) and removes its shared-memory files at the end. The service binary is
//! built once per run into the same profile directory as `riskplan` (or taken from
//! `RISKPLAN_SERVICE_BIN`). Replays run one at a time (they share two cores).

mod common;
#[path = "cli/reference_line.rs"]
mod reference_line;
use common::{serial, service_bin};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

use glam::DVec2;
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::stream::{Answer, Frame, StreamHeader, decode_recording, decode_stream};
use riskplan_types::wire::PlanStatus;

fn riskplan() -> Command {
    Command::new(env!("CARGO_BIN_EXE_riskplan"))
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("running riskplan");
    if !out.status.success() {
        panic!(
            "{cmd:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn unique() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A scratch directory (a unique temporary one), removed on drop, also when the test
/// fails.
struct Scratch(tempfile::TempDir);

impl Scratch {
    fn new(name: &str) -> Self {
        let prefix = format!("riskplan-cli-{name}-");
        Self(
            tempfile::Builder::new()
                .prefix(&prefix)
                .tempdir()
                .expect("scratch dir"),
        )
    }
    fn path(&self, f: &str) -> PathBuf {
        self.0.path().join(f)
    }
}

fn read_stream(path: &Path) -> (StreamHeader, Vec<Frame>) {
    let bytes = std::fs::read(path).expect("stream file");
    decode_stream(&bytes[..]).expect("a valid stream")
}

fn read_recording(path: &Path) -> Vec<Answer> {
    let bytes = std::fs::read(path).expect("recording file");
    decode_recording(&bytes[..]).expect("a valid recording").1
}

/// Paper case 1 with a single pedestrian (radius 1 m at (0, 17)) walking at 2 m/s in +x.
fn walking_scenario(dir: &Scratch) -> PathBuf {
    let s = paper_case(1).expect("case 1");
    let mut v: serde_json::Value =
        serde_json::from_str(&s.to_json_string_pretty().expect("json")).expect("json");
    v["name"] = "walker".into();
    v["objects"] = serde_json::json!([{
        "class": "pedestrian",
        "shape": {"type": "circle", "center": [0.0, 17.0], "radius": 1.0},
        "velocity": [2.0, 0.0]
    }]);
    let path = dir.path("walker.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v).expect("json")).expect("write");
    path
}

#[test]
fn stream_inspect_round_trip_with_a_moving_object() {
    let dir = Scratch::new("stream");
    let scenario = walking_scenario(&dir);
    let rps = dir.path("walker.rps");
    run(riskplan()
        .arg("stream")
        .arg(&scenario)
        .arg("--out")
        .arg(&rps)
        .args([
            "--rate",
            "10",
            "--duration",
            "0.5",
            "--point-spacing",
            "0.5",
        ]));
    let o = run(riskplan().arg("inspect").arg(&rps));
    let text = stdout(&o);
    assert!(
        text.contains("scenario: walker (1 objects, 1 moving)"),
        "{text}"
    );
    assert!(text.contains("frames: 6"), "{text}");
    assert!(text.contains("time span: 0.000 .. 0.500 s"), "{text}");
    assert!(text.contains("open loop"), "{text}");
    assert!(text.contains("frames with an ego state: 6"), "{text}");

    let (header, frames) = read_stream(&rps);
    let s = header.scenario().expect("embedded scenario");
    assert_eq!(frames.len(), 6);
    let ped = header.class_id("pedestrian").expect("pedestrian class");
    for (k, f) in frames.iter().enumerate() {
        let t = k as f64 / 10.0;
        assert!((f.time - t).abs() < 1e-12);
        // The ego drives straight at constant speed.
        let e = f.ego.expect("open-loop frames carry the ego");
        let expect = DVec2::new(s.ego.x, s.ego.y) + t * s.ego.v * DVec2::from_angle(s.ego.phi);
        assert!((DVec2::new(e.x, e.y) - expect).length() < 1e-6);
        // The pedestrian's points move with it: their centroid is at (2 t, 17).
        let pts: Vec<DVec2> = f
            .points
            .iter()
            .filter(|p| p.class == ped)
            .map(|p| DVec2::new(f64::from(p.x), f64::from(p.y)))
            .collect();
        assert!(pts.len() > 20, "frame {k}: {} pedestrian points", pts.len());
        let c = pts.iter().copied().sum::<DVec2>() / pts.len() as f64;
        assert!(
            (c - DVec2::new(2.0 * t, 17.0)).length() < 0.25,
            "frame {k}: centroid {c}"
        );
    }
    // Each frame has its own jitter (seed + frame index).
    assert_ne!(frames[0].points, frames[1].points);

    // A closed-loop stream carries the ego only in frame 0.
    let closed = dir.path("closed.rps");
    run(riskplan()
        .args(["stream", "--case", "2", "--closed-loop", "--out"])
        .arg(&closed)
        .args([
            "--duration",
            "0.3",
            "--point-spacing",
            "1",
            "--noise",
            "0.05",
            "--drop",
            "0.2",
        ]));
    let (h, frames) = read_stream(&closed);
    assert!(h.closed_loop);
    assert_eq!(frames.len(), 4);
    assert!(frames[0].ego.is_some());
    assert!(frames[1..].iter().all(|f| f.ego.is_none()));
    let full = (60 * 44) as f64;
    assert!(frames.iter().all(|f| (f.points.len() as f64) < 0.9 * full));
    let text = stdout(&run(riskplan().arg("inspect").arg(&closed)));
    assert!(text.contains("closed loop"), "{text}");
    assert!(text.contains("frames with an ego state: 1"), "{text}");
}

#[test]
fn each_malformed_stream_gives_its_error_with_the_offset() {
    let dir = Scratch::new("malformed");
    let rps = dir.path("good.rps");
    run(riskplan()
        .args(["stream", "--case", "1", "--out"])
        .arg(&rps)
        .args(["--duration", "0.2", "--point-spacing", "2"]));
    let good = std::fs::read(&rps).expect("stream");
    let header_len = u32::from_le_bytes(good[10..14].try_into().expect("4 bytes")) as usize;
    let first_frame = 14 + header_len;

    let mut wrong_magic = good.clone();
    wrong_magic[0] = b'X';
    let mut version = good.clone();
    version[8..10].copy_from_slice(&9u16.to_le_bytes());
    let truncated = good[..good.len() - 20].to_vec();
    let cut_in_frame = good[..first_frame + 10].to_vec();
    let mut oversized = good.clone();
    oversized[first_frame..first_frame + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let mut trailing = good.clone();
    trailing.extend_from_slice(b"junk");
    let cases: [(&str, Vec<u8>, String); 7] = [
        (
            "wrong-magic",
            wrong_magic,
            "byte offset 0: wrong magic".into(),
        ),
        (
            "version",
            version,
            "byte offset 8: unknown format version 9".into(),
        ),
        ("truncated", truncated, "truncated".into()),
        (
            "cut-in-frame",
            cut_in_frame,
            format!("byte offset {first_frame}: truncated frame"),
        ),
        (
            "oversized",
            oversized,
            format!("byte offset {first_frame}: oversized frame"),
        ),
        (
            "trailing",
            trailing,
            "trailing bytes after the end marker".into(),
        ),
        ("empty", Vec::new(), "byte offset 0: truncated magic".into()),
    ];
    for (name, bytes, expect) in cases {
        let path = dir.path(&format!("{name}.rps"));
        std::fs::write(&path, &bytes).expect("write");
        let o = riskplan()
            .arg("inspect")
            .arg(&path)
            .output()
            .expect("running riskplan");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: inspect must fail");
        assert!(err.contains("byte offset"), "{name}: {err}");
        assert!(
            err.contains(&expect),
            "{name}: expected {expect:?} in {err}"
        );
        assert!(!err.contains("panicked"), "{name}: {err}");
        // The replay refuses it the same way, before starting anything.
        let o = riskplan()
            .arg("replay")
            .arg(&path)
            .arg("--spawn")
            .output()
            .expect("running riskplan");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: replay must fail");
        assert!(err.contains("byte offset"), "{name}: replay: {err}");
    }
}

/// Makes a closed-loop stream of a paper case and replays it with a private service.
fn closed_loop_replay(
    case: u8,
    duration: &str,
    dir: &Scratch,
    tag: &str,
    extra: &[&str],
) -> (PathBuf, PathBuf, String) {
    let source = ["--case".to_string(), case.to_string()];
    replay_closed_loop(&source, &format!("case{case}"), duration, dir, tag, extra)
}

/// `stream SOURCE --closed-loop` (once per name) and its replay through a spawned
/// service, recorded.
fn replay_closed_loop(
    source: &[String],
    name: &str,
    duration: &str,
    dir: &Scratch,
    tag: &str,
    extra: &[&str],
) -> (PathBuf, PathBuf, String) {
    let rps = dir.path(&format!("{name}.rps"));
    if !rps.exists() {
        run(riskplan()
            .arg("stream")
            .args(source)
            .arg("--closed-loop")
            .args(["--rate", "10", "--duration", duration, "--out"])
            .arg(&rps));
    }
    let rpr = dir.path(&format!("{name}-{tag}.rpr"));
    let _one = serial();
    let o = run(riskplan()
        .arg("replay")
        .arg(&rps)
        .args(["--spawn", "--as-fast-as-possible", "--quiet"])
        .args(["--instance", &format!("cli-{}", unique())])
        .arg("--service-bin")
        .arg(service_bin())
        .args(["--budget-ms", "5000", "--record"])
        .arg(&rpr)
        .args(extra));
    (rps, rpr, stdout(&o))
}

/// Clearance (m) of the ego's footprint to the scenario's objects (moved to time t).
fn clearance(s: &Scenario, state: [f64; 5], t: f64) -> f64 {
    let fp = s.vehicle.footprint(state[0], state[1], state[2]);
    s.at_time(t)
        .objects
        .iter()
        .map(|o| o.shape.distance_to_convex(&fp))
        .fold(f64::INFINITY, f64::min)
}

/// Checks the driven path of a closed-loop recording: each answer's plan over the
/// frame period it was driven (nodes and 3 points between nodes) misses every object.
fn assert_collision_free(rps: &Path, rpr: &Path) -> Vec<Answer> {
    let (header, frames) = read_stream(rps);
    let s = header.scenario().expect("scenario");
    let answers = read_recording(rpr);
    assert_eq!(answers.len(), frames.len(), "every frame answered");
    let period = 1.0 / header.frame_rate;
    let mut planned = 0;
    for a in &answers {
        let t0 = frames[a.frame as usize].time;
        let p = &a.summary;
        assert!(p.nodes() > 1, "frame {}: empty trajectory", a.frame);
        planned += usize::from(p.plan_status().is_some_and(PlanStatus::is_planned));
        for k in 0..p.nodes() - 1 {
            let (ta, tb) = (p.t[k], p.t[k + 1]);
            if ta > period + 1e-9 {
                break;
            }
            let (xa, xb) = (p.state(k).expect("node"), p.state(k + 1).expect("node"));
            for j in 0..4 {
                let f = j as f64 / 4.0;
                let x: [f64; 5] = std::array::from_fn(|i| xa[i] + f * (xb[i] - xa[i]));
                let d = clearance(&s, x, t0 + ta + f * (tb - ta));
                assert!(
                    d > 0.0,
                    "frame {} t {:.3}: the footprint touches an object",
                    a.frame,
                    ta
                );
            }
        }
    }
    assert!(
        planned * 2 >= answers.len(),
        "most answers are planned trajectories ({planned} of {})",
        answers.len()
    );
    answers
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("png");
    assert!(
        bytes.len() > 1000,
        "{}: {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let h = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    (w, h)
}

#[test]
fn closed_loop_replay_of_case_1_is_collision_free() {
    let dir = Scratch::new("case1");
    let (rps, rpr, text) = closed_loop_replay(1, "1.5", &dir, "a", &[]);
    assert!(text.contains("collision-free"), "{text}");
    assert!(text.contains("answers: 16 of 16"), "{text}");
    assert_collision_free(&rps, &rpr);
    let text = stdout(&run(riskplan().arg("inspect").arg(&rpr)));
    assert!(text.contains("answers: 16"), "{text}");
    assert!(text.contains("latency state -> answer"), "{text}");
}

#[test]
fn closed_loop_replay_of_case_2_is_collision_free() {
    let dir = Scratch::new("case2");
    let (rps, rpr, text) = closed_loop_replay(2, "1.5", &dir, "a", &[]);
    assert!(text.contains("collision-free"), "{text}");
    assert_collision_free(&rps, &rpr);
}

#[test]
fn closed_loop_replay_of_case_3_is_collision_free_and_writes_its_figures() {
    let dir = Scratch::new("case3");
    let figures = dir.path("figures");
    let out = figures.to_str().expect("utf-8 path").to_string();
    let (rps, rpr, text) = closed_loop_replay(3, "1.5", &dir, "a", &["--out", &out]);
    assert!(text.contains("collision-free"), "{text}");
    assert!(text.contains("p50"), "{text}");
    assert_collision_free(&rps, &rpr);
    // Map: 1000 px wide, height from the area's aspect (60 m x 44 m) as plot.rs makes it.
    let map_h = (820.0_f64 * 44.0 / 60.0) as u32 + 110;
    assert_eq!(png_size(&figures.join("driven-map.png")), (1000, map_h));
    assert_eq!(
        png_size(&figures.join("driven-time.png")),
        (900, 60 + 220 * 4)
    );
    assert_eq!(png_size(&figures.join("latency.png")), (900, 60 + 220 * 2));
}

#[test]
fn replaying_a_stream_twice_as_fast_as_possible_gives_identical_trajectories() {
    let dir = Scratch::new("determinism");
    let (_, first, _) = closed_loop_replay(2, "1", &dir, "first", &[]);
    let (_, second, _) = closed_loop_replay(2, "1", &dir, "second", &[]);
    let (a, b) = (read_recording(&first), read_recording(&second));
    assert_eq!(a.len(), 11);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let (p, q) = (&x.summary, &y.summary);
        assert_eq!(x.frame, y.frame);
        assert_eq!(p.status, q.status, "frame {}", x.frame);
        assert_eq!(p.stage, q.stage, "frame {}", x.frame);
        assert_eq!(p.state_sequence, q.state_sequence);
        assert_eq!(
            (p.iterations_ocp1, p.iterations_ocp2),
            (q.iterations_ocp1, q.iterations_ocp2),
            "frame {}",
            x.frame
        );
        // Bit for bit: the planner's results do not depend on wall-clock timing.
        assert_eq!(p.t, q.t, "frame {}", x.frame);
        assert_eq!(p.states, q.states, "frame {}", x.frame);
        assert_eq!(p.controls, q.controls, "frame {}", x.frame);
        assert_eq!(
            (p.j1.to_bits(), p.j2.to_bits()),
            (q.j1.to_bits(), q.j2.to_bits())
        );
    }
}

#[test]
fn open_loop_realtime_replay_with_an_in_process_planner_answers_every_frame() {
    let dir = Scratch::new("inprocess");
    let rps = dir.path("open.rps");
    run(riskplan()
        .args(["stream", "--case", "1", "--out"])
        .arg(&rps)
        .args(["--duration", "0.3", "--point-spacing", "0.5"]));
    let rpr = dir.path("open.rpr");
    let _one = serial();
    let text = stdout(&run(riskplan()
        .arg("replay")
        .arg(&rps)
        .args(["--in-process", "--realtime", "--budget-ms", "5000"])
        .args(["--instance", &format!("cli-{}", unique()), "--record"])
        .arg(&rpr)));
    assert!(text.contains("open loop, real time"), "{text}");
    assert!(text.contains("answers: 4 of 4"), "{text}");
    assert!(text.contains("the stream's ego path"), "{text}");
    // One line per frame (index, time, speed, status, ...), with the stream's speed.
    let lines: Vec<Vec<&str>> = text
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| w.len() >= 10 && w[0].parse::<usize>().is_ok())
        .collect();
    assert_eq!(lines.len(), 4, "{text}");
    assert!(lines.iter().all(|w| w[2] == "20.00"), "{text}");
    let (_, frames) = read_stream(&rps);
    let answers = read_recording(&rpr);
    assert_eq!(answers.len(), 4);
    for (a, f) in answers.iter().zip(&frames) {
        let e = f.ego.expect("open-loop ego");
        let s0 = a.summary.state(0).expect("node 0");
        assert!(
            (s0[0] - e.x).abs() < 1e-9 && (s0[1] - e.y).abs() < 1e-9,
            "frame {}: the plan starts at the stream's state",
            a.frame
        );
    }
}

/// The README's first command, shortened: the demo plans offline, drives a closed loop
/// against an in-process planner over iceoryx2 (private namespace), and writes its
/// figures as PNGs of the expected size.
#[test]
fn the_demo_runs_end_to_end_and_writes_its_figures() {
    let _one = serial();
    let dir = Scratch::new("demo");
    let out = dir.path("riskplan-demo");
    let o = run(riskplan()
        .args(["demo", "--case", "1", "--duration", "1", "--out"])
        .arg(&out));
    let text = stdout(&o);
    assert!(text.contains("answers: 11 of 11"), "{text}");
    assert!(text.contains("(collision-free)"), "{text}");
    let expected = [
        (
            "paper-case-1.map.png",
            (1000, (820.0 * 44.0 / 60.0) as u32 + 110),
        ),
        ("paper-case-1.time.png", (900, 60 + 4 * 220)),
        ("driven-map.png", (1000, (820.0 * 44.0 / 60.0) as u32 + 110)),
        ("driven-time.png", (900, 940)),
        ("latency.png", (900, 500)),
    ];
    for (name, size) in expected {
        assert_eq!(png_size(&out.join(name)), size, "{name}");
    }
    let map_file =
        riskplan_types::formats::RiskMapFile::from_path(out.join("paper-case-1.map.json"))
            .expect("map file");
    let map = riskplan_service::risk_map::RiskMap::from_file(&map_file).expect("map");
    let vehicle = riskplan_types::scenario::paper_case(1)
        .expect("case")
        .vehicle;
    for stage in ["risk", "steering"] {
        let f = riskplan_types::formats::TrajectoryFile::from_path(
            out.join(format!("paper-case-1.{stage}.json")),
        )
        .unwrap();
        f.validate().unwrap();
        let j1 = recomputed_j1(&f, &map, &vehicle);
        assert!(
            (j1 - f.j1).abs() <= 1e-9 * f.j1.abs().max(1e-12),
            "{stage}: J1 recomputed from the file {j1:e}, recorded {:e}",
            f.j1
        );
    }
}

/// J1 recomputed as an outside checker would, from a trajectory file's nodes, controls
/// and `j1_quadrature`, and the map file: each interval re-simulated by RK4 substeps,
/// the trapezoidal rule over the samples, the mean over the body points.
fn recomputed_j1(
    f: &riskplan_types::formats::TrajectoryFile,
    map: &riskplan_service::risk_map::RiskMap,
    vehicle: &riskplan_types::scenario::Vehicle,
) -> f64 {
    use riskplan_service::risk_map::RiskField;
    let q = f
        .j1_quadrature
        .as_ref()
        .expect("the file records its J1 quadrature");
    assert_eq!(q.rule, "trapezoid");
    let model = riskplan_service::model::CarModel {
        wheelbase: vehicle.wheelbase,
        steer_latency: vehicle.steer_latency,
    };
    let cost = |x: &[f64; 5]| {
        let sum: f64 = q
            .body_offsets
            .iter()
            .map(|s| {
                let p = glam::DVec2::new(x[0] + s * x[2].cos(), x[1] + s * x[2].sin());
                (x[3] * map.value_gradient(p).0).powi(2)
            })
            .sum();
        sum / q.body_offsets.len() as f64
    };
    let n = f.a.len();
    let mut samples = Vec::new();
    let mut x = [f.x[0], f.y[0], f.phi[0], f.v[0], f.delta[0]];
    samples.push((0.0, cost(&x)));
    for k in 0..n {
        x = [f.x[k], f.y[k], f.phi[k], f.v[k], f.delta[k]];
        let h = (f.t[k + 1] - f.t[k]) / q.samples_per_interval as f64;
        for j in 1..=q.samples_per_interval {
            x = model.integrate(&x, &[f.a[k], f.delta_s[k]], h, 1);
            samples.push((f.t[k] + j as f64 * h, cost(&x)));
        }
    }
    samples
        .windows(2)
        .map(|w| 0.5 * (w[1].0 - w[0].0) * (w[0].1 + w[1].1))
        .sum()
}

/// `--objective drive|paper` is accepted by `plan` (the two J2 differ on the same
/// plan problem) and a bad value is refused with an error that names the choices;
/// `replay` refuses it for a running service, whose objective is its config's.
#[test]
fn plan_takes_the_objective_and_refuses_a_bad_one() {
    let dir = Scratch::new("objective");
    let mut j2 = Vec::new();
    for objective in ["paper", "drive"] {
        let out = dir.path(objective);
        let o = run(riskplan()
            .args(["plan", "--case", "1", "--objective", objective, "--out"])
            .arg(&out));
        let text = stdout(&o);
        assert!(text.contains("OCP2 Converged"), "{objective}: {text}");
        let line = text
            .lines()
            .find(|l| l.starts_with("steering"))
            .unwrap_or_else(|| panic!("{objective}: no steering line in {text}"));
        j2.push(line.split_whitespace().nth(2).expect("J2").to_owned());
    }
    assert_ne!(j2[0], j2[1], "paper and drive J2 on case 1: {j2:?}");
    let o = riskplan()
        .args(["plan", "--case", "1", "--objective", "fast", "--out"])
        .arg(dir.path("bad"))
        .output()
        .expect("running riskplan");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a bad objective must be refused");
    assert!(
        err.contains("unknown objective `fast`") && err.contains("drive") && err.contains("paper"),
        "{err}"
    );
    assert!(
        !dir.path("bad").exists(),
        "nothing written for a refused command"
    );
    let rps = dir.path("case1.rps");
    run(riskplan()
        .args([
            "stream",
            "--case",
            "1",
            "--closed-loop",
            "--duration",
            "0.2",
            "--out",
        ])
        .arg(&rps));
    let o = riskplan()
        .arg("replay")
        .arg(&rps)
        .args([
            "--objective",
            "paper",
            "--instance",
            &format!("none-{}", unique()),
        ])
        .output()
        .expect("running riskplan");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "--objective without a private service");
    assert!(
        err.contains("--objective") && err.contains("--spawn"),
        "{err}"
    );
}

/// `stream --objective paper` records the objective in the stream's header
/// (`inspect` shows it) and a private replay plans with it: its J2 are those of a
/// replay of the plain stream with `--objective paper`, not the default drive's.
#[test]
fn the_stream_carries_its_objective_to_the_replay() {
    let dir = Scratch::new("stream-objective");
    let paper = dir.path("paper.rps");
    run(riskplan()
        .args([
            "stream",
            "--case",
            "1",
            "--closed-loop",
            "--duration",
            "0.2",
        ])
        .args(["--objective", "paper", "--out"])
        .arg(&paper));
    let (h, _) = read_stream(&paper);
    assert_eq!(h.objective.as_deref(), Some("paper"));
    let text = stdout(&run(riskplan().arg("inspect").arg(&paper)));
    assert!(text.contains("objective: paper"), "{text}");
    let j2 =
        |rpr: &Path| -> Vec<f64> { read_recording(rpr).iter().map(|a| a.summary.j2).collect() };
    let (_, from_stream, _) = replay_closed_loop(
        &[paper.to_string_lossy().into_owned()],
        "paper",
        "0.2",
        &dir,
        "stream",
        &[],
    );
    let (_, flagged, _) = closed_loop_replay(1, "0.2", &dir, "flag", &["--objective", "paper"]);
    let (_, default, _) = closed_loop_replay(1, "0.2", &dir, "default", &[]);
    let (s, f, d) = (j2(&from_stream), j2(&flagged), j2(&default));
    assert_eq!(s.len(), 3);
    for k in 0..3 {
        assert!(
            (s[k] - f[k]).abs() <= 1e-9 * f[k].abs().max(1.0),
            "frame {k}: the stream's objective plans like --objective paper: {s:?} vs {f:?}"
        );
        assert!(
            (s[k] - d[k]).abs() > 1e-3 * d[k].abs(),
            "frame {k}: and not like the default drive: {s:?} vs {d:?}"
        );
    }
}

/// A closed-loop replay with the spawned service on the paper objective (`[sqp]
/// objective = "paper"` in its config) is collision-free like the default's.
#[test]
fn closed_loop_replay_with_the_paper_objective_is_collision_free() {
    let dir = Scratch::new("replay-paper");
    let (rps, rpr, _) = closed_loop_replay(1, "1", &dir, "paper", &["--objective", "paper"]);
    assert_collision_free(&rps, &rpr);
}

/// The paper's intersection with moving road users (scenarios/moving/), driven in
/// closed loop at the defaults (drive objective, moving risk from the clouds'
/// velocities): the driven path misses every object at its true position at each
/// time (this test's own geometry), and with a follower at its speed behind it and
/// the way ahead free the ego keeps going instead of stopping in front of it.
#[test]
fn closed_loop_replays_with_moving_objects_are_collision_free() {
    let dir = Scratch::new("replay-moving");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/moving");
    for name in [
        "moving-follower",
        "moving-pedestrian-crossing",
        "moving-oncoming-turn",
    ] {
        let file = root.join(format!("{name}.json"));
        let source = [file.to_string_lossy().into_owned()];
        let (rps, rpr, _) = replay_closed_loop(&source, name, "2", &dir, "a", &[]);
        let answers = assert_collision_free(&rps, &rpr);
        let (_, frames) = read_stream(&rps);
        assert!(
            frames[0].points.iter().any(|p| p.vx != 0.0 || p.vy != 0.0),
            "{name}: the clouds carry the moving object's velocity"
        );
        if name == "moving-follower" {
            // #22's progress criterion (`riskplan eval`'s `little_progress`): at least
            // 0.6 of a constant speed's distance. An emergency stop from 20 m/s covers
            // 20 m of the 40; the end speed alone (10.4 m/s at main 012b82b) moved by
            // 1.6 m/s with maps that differ within the fit's tolerance (BENCHMARKS.md,
            // session 23).
            let at = |a: &Answer| {
                let s = a.summary.state(0).expect("node");
                (DVec2::new(s[0], s[1]), s[3])
            };
            let driven: f64 = answers
                .windows(2)
                .map(|w| at(&w[0]).0.distance(at(&w[1]).0))
                .sum();
            let t = frames.last().expect("frames").time - frames[0].time;
            let v0 = at(&answers[0]).1;
            assert!(
                driven >= 0.6 * v0 * t,
                "{name}: the ego keeps going ({driven:.1} m in {t:.1} s from {v0:.1} m/s)"
            );
        }
    }
}
