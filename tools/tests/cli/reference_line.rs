//! The replay's reference line: sent before the first frame, in windows when long, and
//! a refused window that ends the replay with an error naming it.

use super::*;

/// `replay` sends the scenario's `ego.reference_line` to the service before the first
/// frame: the replay says so, and with a line 1 m left of the first plan of the scene
/// without one, the first plan keeps closer to it (measured: 0.71 m against 1.00 m).
#[test]
fn replay_sends_the_scenarios_reference_line_and_the_plans_follow_it() {
    let dir = Scratch::new("replay-line");
    let (_, without, text) = closed_loop_replay(1, "0.2", &dir, "none", &[]);
    assert!(!text.contains("reference line"), "{text}");
    let first = |rpr: &Path| -> Vec<[f64; 5]> {
        let p = &read_recording(rpr)[0].summary;
        (0..p.nodes()).map(|k| p.state(k).expect("node")).collect()
    };
    let plan = first(&without);
    // each node moved 1 m along its heading's left normal
    let line: Vec<[f64; 2]> = plan
        .iter()
        .map(|x| [x[0] - x[2].sin(), x[1] + x[2].cos()])
        .collect();
    let mut s = paper_case(1).expect("case");
    s.reference_line = Some(line.clone());
    let file = dir.path("case1-line.json");
    std::fs::write(&file, s.to_json_string_pretty().expect("json")).expect("scenario file");
    let source = [file.to_string_lossy().into_owned()];
    let (_, with, text) = replay_closed_loop(&source, "line", "0.2", &dir, "a", &[]);
    assert!(
        text.contains(&format!("reference line: {} points", line.len())),
        "{text}"
    );
    let offset = |nodes: &[[f64; 5]]| -> f64 {
        let d = |p: DVec2| {
            line.windows(2)
                .map(|w| {
                    let (a, b) = (DVec2::from(w[0]), DVec2::from(w[1]));
                    let t = ((p - a).dot(b - a) / (b - a).length_squared()).clamp(0.0, 1.0);
                    (p - a - t * (b - a)).length()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let n = nodes.len() - 1;
        nodes[1..]
            .iter()
            .map(|x| d(DVec2::new(x[0], x[1])))
            .sum::<f64>()
            / n as f64
    };
    let (a, b) = (offset(&first(&with)), offset(&plan));
    eprintln!("mean distance from the line: with {a:.3} m, without {b:.3} m");
    assert!(a < b - 0.05, "the plan follows the line: {a} m vs {b} m");
}

/// Distance (m) of `p` from the polyline `line` (this test's own geometry).
fn line_distance(line: &[[f64; 2]], p: DVec2) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (DVec2::from(w[0]), DVec2::from(w[1]));
            let t = ((p - a).dot(b - a) / (b - a).length_squared()).clamp(0.0, 1.0);
            (p - a - t * (b - a)).length()
        })
        .fold(f64::INFINITY, f64::min)
}

/// The largest distance of a plan node (after the state) from `line` over the
/// recording's answers, and the farthest x a plan reached.
fn max_line_distance(rpr: &Path, line: &[[f64; 2]]) -> (f64, f64) {
    let mut far = (0.0f64, f64::NEG_INFINITY);
    for a in read_recording(rpr) {
        let p = &a.summary;
        assert!(
            p.plan_status().is_some_and(PlanStatus::is_planned),
            "frame {}",
            a.frame
        );
        for k in 1..p.nodes() {
            let x = p.state(k).expect("node");
            far.0 = far.0.max(line_distance(line, DVec2::new(x[0], x[1])));
            far.1 = far.1.max(x[0]);
        }
    }
    far
}

/// A free road 10 m wide along x (-5..75 m) with no objects, the ego at the origin at
/// 8 m/s heading `phi` (its `v_ref` too), and `line` as its `ego.reference_line`;
/// written as `NAME.json` in `dir`, returned as `stream`'s source argument.
fn free_road_scenario(dir: &Scratch, name: &str, phi: f64, line: &[[f64; 2]]) -> String {
    use riskplan_types::geometry::Shape;
    use riskplan_types::scenario::Area;
    let mut s = paper_case(1).expect("case");
    s.name = name.into();
    s.area = Area {
        x_min: -5.0,
        x_max: 75.0,
        y_min: -8.0,
        y_max: 8.0,
    };
    s.roads = vec![Shape::Rect {
        center: [35.0, 0.0],
        size: [80.0, 10.0],
        heading: 0.0,
    }];
    s.objects.clear();
    (s.ego.x, s.ego.y, s.ego.v, s.ego.delta, s.ego.phi) = (0.0, 0.0, 8.0, 0.0, phi);
    s.ego.v_ref = Some(8.0);
    s.reference_line = Some(line.to_vec());
    let file = dir.path(&format!("{name}.json"));
    std::fs::write(&file, s.to_json_string_pretty().expect("json")).expect("scenario file");
    file.to_string_lossy().into_owned()
}

/// A reference line longer than the wire carries (741 points 0.1 m apart: a sine
/// 1.5 m high and 40 m long along a free road 10 m wide) goes as windows as the ego
/// drives (4 s at 8 m/s, past the first window's end at x = 25 m): more than one
/// window is sent and taken (the service's counters), and every plan's nodes stay
/// near the line (measured: at most 0.78 m, 3 windows). With only the first window
/// (as `--resend-line-at 1` leaves it until the ego is past its end) the plans' tails
/// run on along its last direction, off the line (4.35 m).
#[test]
fn replay_sends_a_long_reference_line_in_windows_and_the_plans_stay_near_it() {
    let dir = Scratch::new("replay-windows");
    let (amp, wave) = (1.5, 40.0);
    let y = |x: f64| amp * (std::f64::consts::TAU * x / wave).sin();
    let line: Vec<[f64; 2]> = (0..741)
        .map(|i| -2.0 + 0.1 * f64::from(i))
        .map(|x| [x, y(x)])
        .collect();
    let phi = (amp * std::f64::consts::TAU / wave).atan();
    let source = [free_road_scenario(&dir, "long-line", phi, &line)];
    let (_, rpr, text) = replay_closed_loop(&source, "long-line", "4", &dir, "a", &[]);
    // "... N windows sent (the service counted N received, 0 refused)"
    let count = |after: &str| -> u64 {
        let at = text
            .find(after)
            .unwrap_or_else(|| panic!("{after:?} in {text}"));
        let head = text[..at].trim_end();
        head[head.rfind(' ').map_or(0, |i| i + 1)..]
            .parse()
            .unwrap_or_else(|_| panic!("a count before {after:?}: {text}"))
    };
    let sent = count(" windows sent");
    assert!(sent >= 2, "more than one window: {text}");
    assert_eq!(count(" received"), sent, "the service took each: {text}");
    assert_eq!(count(" refused"), 0, "{text}");
    let (worst, reach) = max_line_distance(&rpr, &line);
    eprintln!(
        "windows {sent}: plan nodes at most {worst:.3} m from the line, reaching x = {reach:.1} m"
    );
    assert!(
        reach > 30.0,
        "the plans reach beyond the first window: {reach}"
    );
    assert!(worst < 1.0, "the plans stay near the line: {worst} m");
    let (_, once, text) = replay_closed_loop(
        &source,
        "long-line",
        "4",
        &dir,
        "end",
        &["--resend-line-at", "1"],
    );
    let (off, _) = max_line_distance(&once, &line);
    eprintln!("resent at the window's end: at most {off:.3} m from the line; {text}");
    assert!(
        off > 2.0 * worst.max(0.5),
        "a late window leaves the line: {off} m vs {worst} m"
    );
}

/// `stream` and `replay --spawn --record` of a 3 s closed loop on
/// `free_road_scenario(line)` when the replay fails: its stderr and the recording's
/// answers (the test fails if the replay succeeds or panics, or if the recording is
/// not a whole one).
fn failing_line_replay(dir: &Scratch, name: &str, line: &[[f64; 2]]) -> (String, Vec<Answer>) {
    let source = [free_road_scenario(dir, name, 0.0, line)];
    let rps = dir.path(&format!("{name}.rps"));
    run(riskplan()
        .arg("stream")
        .args(&source)
        .arg("--closed-loop")
        .args(["--rate", "10", "--duration", "3", "--out"])
        .arg(&rps));
    let _one = serial();
    let o = riskplan()
        .arg("replay")
        .arg(&rps)
        .args(["--spawn", "--as-fast-as-possible", "--quiet"])
        .args(["--instance", &format!("cli-{}", unique())])
        .arg("--service-bin")
        .arg(service_bin())
        .args(["--budget-ms", "5000", "--timeout", "20", "--record"])
        .arg(dir.path(&format!("{name}.rpr")))
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("running riskplan");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    eprintln!("{name}: {}\n{err}", o.status);
    assert!(!o.status.success(), "{name}: the replay must fail: {err}");
    assert!(!err.contains("panicked"), "{name}: {err}");
    (err, read_recording(&dir.path(&format!("{name}.rpr"))))
}

/// `err` contains every one of `wants`.
fn assert_says(err: &str, wants: &[&str]) {
    for want in wants {
        assert!(err.contains(want), "{want:?} in {err}");
    }
}

/// The replay stopped mid-way ("before frame K", K > 0) and its recording holds the
/// answers to frames 0..K, as the replay says.
fn assert_stopped_mid_way_recorded(err: &str, answers: &[Answer]) {
    let at = err.find("before frame ").expect("a frame") + "before frame ".len();
    let digits: String = err[at..].chars().take_while(char::is_ascii_digit).collect();
    let frame: u64 = digits.parse().expect("a frame number");
    assert!(frame > 0, "refused mid-way, not at the start: {err}");
    let frames: Vec<u64> = answers.iter().map(|a| a.frame).collect();
    assert_eq!(frames, (0..frame).collect::<Vec<_>>(), "{err}");
    let note = format!("holds the {frame} answers before the error");
    assert!(err.contains(&note), "{note:?} in {err}");
}

/// A long line the scenario file allows (finite points, at least two distinct) whose
/// second window the planner refuses: the replay sends the first window (points
/// 16..272, to x = 25 m) before frame 0; the second, due once the ego has driven half
/// of it, holds (a) a vertex where the line turns straight back (a hairpin with no
/// radius at x = 28 m: the service refuses it, `Degenerate`) or (b) a point left in
/// another frame's coordinates (UTM, 4.6e6 m: the client refuses it before sending,
/// `NonFinite`). Either way the replay stops at that window, mid-way, with an error
/// that names the window, its points of `ego.reference_line`, the frame, the reason
/// and the point to fix; no panic, no hang; its recording ends with the answers to
/// the frames before (a whole file, as `inspect` and `export` read it).
#[test]
fn a_refused_reference_line_window_ends_the_replay_with_an_error_naming_it() {
    let dir = Scratch::new("replay-refused-window");
    let x = |i: i32| f64::from(i - 20) / 10.0;
    // (a) along +x to point 300 (x = 28 m), straight back to x = 20 m, then to the left
    let mut hairpin: Vec<[f64; 2]> = (0..=300).map(|i| [x(i), 0.0]).collect();
    hairpin.extend((1..=80).map(|i| [x(300 - i), 0.0]));
    hairpin.extend((1..=120).map(|i| [20.0, f64::from(i) / 10.0]));
    let (err, answers) = failing_line_replay(&dir, "hairpin", &hairpin);
    assert_says(
        &err,
        &[
            "the service refused window 2 of the scenario's reference line",
            "of 501) before frame",
            "Degenerate (the line turns straight back",
            "at ego.reference_line[300] = [28, 0]",
            "fix the scenario's ego.reference_line",
        ],
    );
    assert_stopped_mid_way_recorded(&err, &answers);
    // (b) a straight line with point 350 (x = 33 m) in UTM coordinates
    let mut utm: Vec<[f64; 2]> = (0..741).map(|i| [x(i), 0.0]).collect();
    utm[350] = [4.6e6, 5.3e6];
    let (err, answers) = failing_line_replay(&dir, "utm", &utm);
    assert_says(
        &err,
        &[
            "the client (before sending) refused window 2 of the scenario's reference line",
            "of 741) before frame",
            "NonFinite (a point is not finite or farther than 1000000 m",
            "at ego.reference_line[350] = [4600000, 5300000]",
        ],
    );
    assert_stopped_mid_way_recorded(&err, &answers);
}
