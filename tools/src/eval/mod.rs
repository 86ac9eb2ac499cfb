//! `riskplan eval`: plan every scene in-process (the library code `riskplan plan`
//! runs), judge the plan and two baselines with the independent [`validate`] module,
//! write `results.jsonl` (one line per scene, sorted by scene name), `times.jsonl`
//! (wall and solve times, which differ between runs) and `summary.md`.
//!
//! `--shard I/N` (I in 0..N) takes the I-th of N contiguous slices of the scene list
//! sorted by file name; `--merge DIR...` joins shard outputs. Everything but the
//! times is deterministic, so the merged `results.jsonl` and `summary.md` are
//! byte-identical to those of one unsharded run.

pub mod baselines;
pub mod closed;
pub mod criteria;
mod figure;
mod report;
pub mod validate;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use riskplan_types::scenario::Scenario;
use serde::{Deserialize, Serialize};

use crate::commands::import::ImportArgs;
use crate::commands::plan::{PlanOptions, plan};
use crate::commonroad::import_file;
use validate::{Plan, Verdict, judge};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenes: CommonRoad XML or `risk-scenario/1` JSON files, or directories of them.
    #[arg(value_name = "SCENES", required_unless_present = "merge")]
    pub scenes: Vec<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Scenes planned in parallel.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Only the I-th (0-based) of N deterministic slices of the sorted scene list.
    #[arg(long, value_name = "I/N", value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Join the outputs of these eval directories (e.g. shards) into --out.
    #[arg(long, value_name = "DIR", num_args = 1.., conflicts_with_all = ["scenes", "shard"])]
    pub merge: Vec<PathBuf>,
    /// Skip the per-scene figure `NAME.png` (the fitted map, the three paths, and
    /// the moving objects and the ego's footprint every half second).
    #[arg(long)]
    pub no_png: bool,
    /// Also drive each scene in closed loop through a private in-process planning
    /// service (objects moving along their recordings), judged the same way.
    #[arg(long)]
    pub closed_loop: bool,
    /// Duration of the closed-loop drive (s).
    #[arg(long, default_value_t = 3.0, requires = "closed_loop")]
    pub duration: f64,
    #[command(flatten)]
    pub import: ImportArgs,
    #[command(flatten)]
    pub options: PlanOptions,
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("expected I/N with 0 <= I < N, got \"{s}\"");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n) = (
        i.trim().parse::<usize>().map_err(|_| bad())?,
        n.trim().parse::<usize>().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// The planner's part of a scene's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerRun {
    /// Solve status of OCP1 and OCP2.
    pub status: [String; 2],
    pub iterations: [usize; 2],
    pub j1_star: f64,
    pub j1: f64,
    pub j2: f64,
    /// The two-level (OCP2) trajectory, judged.
    pub verdict: Verdict,
}

/// One line of `results.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneResult {
    pub scene: String,
    /// File name of the scene.
    pub source: String,
    pub objects: usize,
    /// Objects with a recorded trajectory.
    pub moving_objects: usize,
    /// Obstacles the import dropped (outside the window, absent at t0, the ego).
    pub dropped: usize,
    /// Why the scene could not be planned (None if it was).
    pub error: Option<String>,
    pub planner: Option<PlannerRun>,
    pub brake: Option<Verdict>,
    pub constant: Option<Verdict>,
    /// A baseline is collision-free in the world in motion and the planner is not.
    pub flag: bool,
    /// The drive-in-traffic criteria the planner fails ([`criteria`]), open loop.
    #[serde(default)]
    pub failures: Vec<criteria::Failure>,
    /// The closed-loop drive (with `--closed-loop`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed: Option<closed::ClosedRun>,
    /// Why the closed-loop drive failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_error: Option<String>,
    /// The criteria the closed-loop drive fails.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_failures: Option<Vec<criteria::Failure>>,
}

/// One line of `times.jsonl` (s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTimes {
    pub scene: String,
    pub wall: f64,
    pub fit: f64,
    pub solve: f64,
}

/// The scene files named by `paths` (directories expanded to their `.xml` and
/// `.json` files), sorted by file name, then path.
pub fn scene_list(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            for e in std::fs::read_dir(p).with_context(|| format!("listing {}", p.display()))? {
                let f = e?.path();
                if f.extension().is_some_and(|x| x == "xml" || x == "json") {
                    out.push(f);
                }
            }
        } else {
            out.push(p.clone());
        }
    }
    out.sort_by(|a, b| a.file_name().cmp(&b.file_name()).then_with(|| a.cmp(b)));
    out.dedup();
    Ok(out)
}

/// The `i`-th of `n` contiguous, balanced slices of `list`.
pub fn shard<T: Clone>(list: &[T], (i, n): (usize, usize)) -> Vec<T> {
    let len = list.len();
    list[i * len / n..(i + 1) * len / n].to_vec()
}

/// A scene and what its import dropped.
fn load(path: &Path, args: &Args) -> Result<(Scenario, usize)> {
    if path.extension().is_some_and(|x| x == "xml") {
        let im = import_file(path, &args.import.options())?;
        let c = im.info.counts;
        Ok((
            im.scenario,
            c.obstacles_outside + c.obstacles_absent + c.obstacles_ego,
        ))
    } else {
        Ok((Scenario::from_path(path)?, 0))
    }
}

/// Plans and judges one scene; errors become the result's `error`.
fn evaluate(path: &Path, args: &Args) -> (SceneResult, SceneTimes) {
    let start = Instant::now();
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let source = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut r = SceneResult {
        scene: stem.clone(),
        source,
        objects: 0,
        moving_objects: 0,
        dropped: 0,
        error: None,
        planner: None,
        brake: None,
        constant: None,
        flag: false,
        failures: Vec::new(),
        closed: None,
        closed_error: None,
        closed_failures: None,
    };
    let mut times = SceneTimes {
        scene: stem,
        wall: 0.0,
        fit: 0.0,
        solve: 0.0,
    };
    match load(path, args) {
        Ok((s, dropped)) => {
            r.scene = s.name.clone();
            times.scene = s.name.clone();
            r.objects = s.objects.len();
            r.moving_objects = s.objects.iter().filter(|o| o.trajectory.is_some()).count();
            r.dropped = dropped;
            r.brake = Some(judge(&s, &baselines::braking(&s)));
            r.constant = Some(judge(&s, &baselines::constant(&s)));
            match plan_scene(&s, args, &mut times) {
                Ok(p) => r.planner = Some(p),
                Err(e) => r.error = Some(format!("{e:#}")),
            }
            if args.closed_loop {
                let work = args.out.join("streams");
                match closed::run_scene(
                    &s,
                    args.duration,
                    &args.options.cloud,
                    args.options.objective,
                    &work,
                ) {
                    Ok(c) => r.closed = Some(c),
                    Err(e) => r.closed_error = Some(format!("{e:#}")),
                }
            }
        }
        Err(e) => r.error = Some(format!("{e:#}")),
    }
    // judged in the world in motion (objects along their recordings, the others
    // standing): where things move, the frozen snapshot is not what the ego meets
    let safe = |v: &Verdict| v.collision_moving.is_none();
    let planner_free = r.planner.as_ref().is_some_and(|p| safe(&p.verdict));
    let baseline_free = [&r.brake, &r.constant]
        .iter()
        .any(|v| v.as_ref().is_some_and(safe));
    r.flag = baseline_free && !planner_free;
    if let (Some(p), Some(b), Some(c)) = (&r.planner, &r.brake, &r.constant) {
        r.failures = criteria::failures(&p.verdict, b, c);
    }
    r.closed_failures = r
        .closed
        .as_ref()
        .map(|c| criteria::failures(&c.verdict, &c.brake, &c.constant));
    times.wall = start.elapsed().as_secs_f64();
    (r, times)
}

fn plan_scene(s: &Scenario, args: &Args, times: &mut SceneTimes) -> Result<PlannerRun> {
    let out = plan(s.clone(), &args.options, None, None)?;
    times.fit = out
        .fit_result
        .as_ref()
        .map_or(0.0, |f| f.assembly_time + f.solve_time);
    let r = &out.result.result;
    times.solve = r.total_time;
    let t = &out.result.steering;
    let p = Plan {
        t: t.t.clone(),
        states: t.states.clone(),
        controls: t.controls.clone(),
    };
    let verdict = judge(&out.scenario, &p);
    if !args.no_png {
        figure::write_png(&out.map, s, &p, &args.out)?;
    }
    Ok(PlannerRun {
        status: r.status.map(|st| format!("{st:?}")),
        iterations: r.iterations,
        j1_star: r.j1_star,
        j1: r.j1,
        j2: r.j2,
        verdict,
    })
}

/// Runs `evaluate` on every scene with `jobs` threads; results in list order.
fn run_all(list: &[PathBuf], args: &Args) -> Vec<(SceneResult, SceneTimes)> {
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<(SceneResult, SceneTimes)>>> = Mutex::new(vec![None; list.len()]);
    std::thread::scope(|sc| {
        for _ in 0..args.jobs.clamp(1, list.len().max(1)) {
            sc.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(path) = list.get(i) else { break };
                    let res = evaluate(path, args);
                    eprintln!("{}", report::progress_line(&res.0, &res.1));
                    if let Ok(mut s) = slots.lock() {
                        s[i] = Some(res);
                    }
                }
            });
        }
    });
    slots
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .flatten()
        .collect()
}

pub fn run(args: Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let (results, times) = if args.merge.is_empty() {
        let mut list = scene_list(&args.scenes)?;
        if list.is_empty() {
            bail!("no scenes (give .xml / .json files or directories holding them)");
        }
        if let Some(sh) = args.shard {
            list = shard(&list, sh);
        }
        let all = run_all(&list, &args);
        all.into_iter().unzip()
    } else {
        report::read_dirs(&args.merge)?
    };
    report::write_all(&args.out, results, times)
}

#[cfg(test)]
mod tests;
