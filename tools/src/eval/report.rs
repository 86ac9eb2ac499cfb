//! `results.jsonl`, `times.jsonl` and `summary.md` of an eval, and reading them back
//! for `--merge`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::validate::{Contact, Verdict};
use super::{SceneResult, SceneTimes};

pub const RESULTS: &str = "results.jsonl";
pub const TIMES: &str = "times.jsonl";
pub const SUMMARY: &str = "summary.md";

/// One stderr line per finished scene.
pub fn progress_line(r: &SceneResult, t: &SceneTimes) -> String {
    match (&r.error, &r.planner) {
        (Some(e), _) => format!("{}: ERROR {e}", r.scene),
        (None, Some(p)) => format!(
            "{}: {} / {}, valid {}, collision-free {}, {:.1} m, {:.2} m/s ({:.2} s){}",
            r.scene,
            p.status[0],
            p.status[1],
            p.verdict.valid,
            p.verdict.collision_free,
            p.verdict.distance,
            p.verdict.final_speed,
            t.wall,
            if r.flag {
                "  FLAG: a baseline is collision-free"
            } else {
                ""
            }
        ),
        (None, None) => format!("{}: not planned", r.scene),
    }
}

/// Reads `results.jsonl` and `times.jsonl` of each directory.
pub fn read_dirs(dirs: &[PathBuf]) -> Result<(Vec<SceneResult>, Vec<SceneTimes>)> {
    let mut results = Vec::new();
    let mut times = Vec::new();
    for d in dirs {
        results.extend(read_lines::<SceneResult>(&d.join(RESULTS))?);
        let tp = d.join(TIMES);
        if tp.exists() {
            times.extend(read_lines::<SceneTimes>(&tp)?);
        }
    }
    Ok((results, times))
}

fn read_lines<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{} line {}", path.display(), i + 1))
        })
        .collect()
}

/// Writes the three files, results sorted by scene name; two results for one scene
/// (overlapping shards) are an error.
pub fn write_all(
    dir: &Path,
    mut results: Vec<SceneResult>,
    mut times: Vec<SceneTimes>,
) -> Result<()> {
    results.sort_by(|a, b| a.scene.cmp(&b.scene));
    times.sort_by(|a, b| a.scene.cmp(&b.scene));
    if let Some(w) = results.windows(2).find(|w| w[0].scene == w[1].scene) {
        bail!(
            "scene {} appears twice (overlapping shards or equal names)",
            w[0].scene
        );
    }
    let mut text = String::new();
    for r in &results {
        text.push_str(&serde_json::to_string(r)?);
        text.push('\n');
    }
    std::fs::write(dir.join(RESULTS), text)?;
    let mut text = String::new();
    for t in &times {
        text.push_str(&serde_json::to_string(t)?);
        text.push('\n');
    }
    std::fs::write(dir.join(TIMES), text)?;
    let summary = summary(&results);
    std::fs::write(dir.join(SUMMARY), &summary)?;
    print!("{summary}");
    let wall: f64 = times.iter().map(|t| t.wall).sum();
    println!(
        "\n{} scenes; planner wall time {wall:.1} s summed over scenes -> {}",
        results.len(),
        dir.display()
    );
    Ok(())
}

fn contact(c: &Option<Contact>) -> String {
    match c {
        None => "-".into(),
        Some(c) if c.kind == "hit_from_behind" => {
            format!("{}@{:.2}s (hit from behind)", c.class, c.t)
        }
        Some(c) => format!("{}@{:.2}s", c.class, c.t),
    }
}

/// `answered/frames` and the statuses of a closed-loop drive.
fn closed_status(c: &super::closed::ClosedRun) -> String {
    let st: Vec<String> = c.statuses.iter().map(|(k, n)| format!("{k} {n}")).collect();
    format!("{}/{} answered: {}", c.answered, c.frames, st.join(", "))
}

/// `x` with 2 decimals, never `-0.00`.
fn f2(x: f64) -> String {
    if x.abs() < 0.005 {
        "0.00".into()
    } else {
        format!("{x:.2}")
    }
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}

fn clearance(v: &Verdict) -> String {
    let f = |c: Option<f64>| c.map_or("-".to_string(), f2);
    format!("{} / {}", f(v.clearance_frozen), f(v.clearance_moving))
}

/// Counts over the scenes of one kind of run.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Tally {
    pub judged: usize,
    pub valid: usize,
    pub frozen_free: usize,
    pub moving_free: usize,
    pub moving_drove_into: usize,
    pub moving_hit_from_behind: usize,
    pub on_road: usize,
}

pub fn tally<'a>(verdicts: impl Iterator<Item = &'a Verdict>) -> Tally {
    let mut t = Tally::default();
    for v in verdicts {
        t.judged += 1;
        t.valid += usize::from(v.valid);
        t.frozen_free += usize::from(v.collision_frozen.is_none());
        t.on_road += usize::from(v.on_road);
        match &v.collision_moving {
            None => t.moving_free += 1,
            Some(c) if c.kind == "hit_from_behind" => t.moving_hit_from_behind += 1,
            Some(_) => t.moving_drove_into += 1,
        }
    }
    t
}

/// The markdown summary: counts, then one row per scene and run.
pub fn summary(results: &[SceneResult]) -> String {
    let mut s = String::new();
    let planned = results.iter().filter(|r| r.planner.is_some()).count();
    let flagged: Vec<&str> = results
        .iter()
        .filter(|r| r.flag)
        .map(|r| r.scene.as_str())
        .collect();
    let mode = if results.iter().any(|r| r.closed.is_some()) {
        "open and closed loop"
    } else {
        "open loop"
    };
    let _ = writeln!(s, "# riskplan eval ({mode})\n");
    let _ = writeln!(
        s,
        "{} scenes, {planned} planned, {} failed; flagged (a baseline collision-free in the world in motion, the planner not): {}\n",
        results.len(),
        results.len() - planned,
        if flagged.is_empty() {
            "none".to_string()
        } else {
            flagged.join(", ")
        }
    );
    let _ = writeln!(
        s,
        "| run | judged | valid | no collision (frozen) | no collision (moving) | drove into (moving) | hit from behind (moving) | on road |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    let closed: Vec<_> = results.iter().filter_map(|r| r.closed.as_ref()).collect();
    let mut runs: Vec<(&str, Tally)> = vec![
        (
            "planner",
            tally(
                results
                    .iter()
                    .filter_map(|r| r.planner.as_ref().map(|p| &p.verdict)),
            ),
        ),
        (
            "brake",
            tally(results.iter().filter_map(|r| r.brake.as_ref())),
        ),
        (
            "constant",
            tally(results.iter().filter_map(|r| r.constant.as_ref())),
        ),
    ];
    if !closed.is_empty() {
        runs.push((
            "closed loop: planner",
            tally(closed.iter().map(|c| &c.verdict)),
        ));
        runs.push(("closed loop: brake", tally(closed.iter().map(|c| &c.brake))));
        runs.push((
            "closed loop: constant",
            tally(closed.iter().map(|c| &c.constant)),
        ));
    }
    for (name, t) in runs {
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} | {} | {} | {} |",
            t.judged,
            t.valid,
            t.frozen_free,
            t.moving_free,
            t.moving_drove_into,
            t.moving_hit_from_behind,
            t.on_road
        );
    }
    drive_criteria(&mut s, results);
    let _ = writeln!(
        s,
        "\n| scene | objects (moving) | run | status | valid | collision frozen | collision moving | on road | clearance frozen / moving (m) | distance (m) | final speed (m/s) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in results {
        let head = format!("{}{}", r.scene, if r.flag { " **FLAG**" } else { "" });
        if let Some(e) = &r.error {
            let _ = writeln!(
                s,
                "| {head} | {} ({}) | planner | error: {} | | | | | | | |",
                r.objects,
                r.moving_objects,
                e.replace('|', "/")
            );
        }
        if let Some(e) = &r.closed_error {
            let _ = writeln!(
                s,
                "| {head} | {} ({}) | closed loop | error: {} | | | | | | | |",
                r.objects,
                r.moving_objects,
                e.replace('|', "/")
            );
        }
        let c = r.closed.as_ref();
        let rows = [
            (
                "planner",
                r.planner
                    .as_ref()
                    .map(|p| (format!("{} / {}", p.status[0], p.status[1]), &p.verdict)),
            ),
            ("brake", r.brake.as_ref().map(|v| ("-".to_string(), v))),
            (
                "constant",
                r.constant.as_ref().map(|v| ("-".to_string(), v)),
            ),
            (
                "closed loop: planner",
                c.map(|c| (closed_status(c), &c.verdict)),
            ),
            ("closed loop: brake", c.map(|c| ("-".to_string(), &c.brake))),
            (
                "closed loop: constant",
                c.map(|c| ("-".to_string(), &c.constant)),
            ),
        ];
        for (name, row) in rows {
            let Some((status, v)) = row else { continue };
            let _ = writeln!(
                s,
                "| {head} | {} ({}) | {name} | {status} | {} | {} | {} | {} | {} | {:.1} | {} |",
                r.objects,
                r.moving_objects,
                yes(v.valid),
                contact(&v.collision_frozen),
                contact(&v.collision_moving),
                yes(v.on_road),
                clearance(v),
                v.distance,
                f2(v.final_speed)
            );
        }
    }
    s
}

/// The drive-in-traffic criteria ([`super::criteria`]): the failing scenes by run.
fn drive_criteria(s: &mut String, results: &[SceneResult]) {
    let open: Vec<String> = results
        .iter()
        .filter(|r| !r.failures.is_empty())
        .map(|r| format!("{} ({})", r.scene, failure_list(&r.failures)))
        .collect();
    let closed: Vec<String> = results
        .iter()
        .filter_map(|r| Some((r, r.closed_failures.as_ref()?)))
        .filter(|(_, f)| !f.is_empty())
        .map(|(r, f)| format!("{} ({})", r.scene, failure_list(f)))
        .collect();
    let _ = writeln!(
        s,
        "\nDrive-in-traffic criteria failed, open loop: {}",
        if open.is_empty() {
            "none".to_string()
        } else {
            open.join("; ")
        }
    );
    if results.iter().any(|r| r.closed.is_some()) {
        let _ = writeln!(
            s,
            "Drive-in-traffic criteria failed, closed loop: {}",
            if closed.is_empty() {
                "none".to_string()
            } else {
                closed.join("; ")
            }
        );
    }
}

fn failure_list(f: &[super::criteria::Failure]) -> String {
    f.iter()
        .map(|x| {
            serde_json::to_value(x)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default()
        })
        .collect::<Vec<_>>()
        .join(", ")
}
