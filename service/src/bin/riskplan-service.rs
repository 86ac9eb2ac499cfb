//! `riskplan-service`: the risk-map path planner as a long-running process over
//! iceoryx2 shared memory. See `riskplan_service::daemon`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use riskplan_service::cycle::PlannerConfig;
use riskplan_service::daemon::{self, alloc::CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// The riskplan planning service: reads vehicle states and labelled point clouds from
/// iceoryx2 topics `riskplan/<instance>/{state,points}`, writes trajectories to
/// `riskplan/<instance>/trajectory` and its health to `riskplan/<instance>/status`.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// TOML configuration file (every key optional; see --print-config).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Print the configuration in force (file + flags) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Instance name (`[service] instance`).
    #[arg(long)]
    instance: Option<String>,
    /// iceoryx2 file prefix (`[service] iceoryx_prefix`).
    #[arg(long)]
    iceoryx_prefix: Option<String>,
    /// iceoryx2 root directory (`[service] iceoryx_root`).
    #[arg(long)]
    iceoryx_root: Option<String>,
    /// Cycle budget in ms (`[cycle] budget_ms`).
    #[arg(long)]
    budget_ms: Option<f64>,
    /// Oldest cloud accepted, relative to the state, in ms (`[cycle] max_cloud_age_ms`).
    #[arg(long)]
    max_cloud_age_ms: Option<f64>,
    /// Fixed-rate re-planning period in ms, 0 = off (`[cycle] timer_period_ms`).
    #[arg(long)]
    timer_period_ms: Option<f64>,
    /// Fit the risk map on the cycle's thread, before the next state, instead of on the
    /// background fit thread (`[cycle] fit_in_background = false`).
    #[arg(long)]
    fit_inline: bool,
    /// Real-time priority of the cycle thread, 1..=99 = SCHED_FIFO, 0 = normal
    /// (`[cycle] realtime_priority`).
    #[arg(long)]
    realtime_priority: Option<u8>,
    /// Hold a CPU latency bound of US µs while running (Linux PM QoS; 0 = idle CPUs poll
    /// instead of halting, for the lowest wake-up latency; needs root)
    /// (`[cycle] cpu_latency_us`).
    #[arg(long, value_name = "US")]
    cpu_latency_us: Option<u32>,
    /// Busy-poll the inputs for up to US µs before each sleep, so an input that comes
    /// meanwhile needs no wake-up (the CPU stays busy meanwhile; 0 = off)
    /// (`[cycle] spin_us`).
    #[arg(long, value_name = "US")]
    spin_us: Option<u32>,
    /// Largest cloud accepted (`[map] max_points`).
    #[arg(long)]
    max_points: Option<usize>,
    /// Horizon t_final in s (`[horizon] t_final`).
    #[arg(long)]
    t_final: Option<f64>,
    /// Shooting intervals N (`[horizon] intervals`).
    #[arg(long)]
    intervals: Option<usize>,
    /// eps of the risk constraint (`[horizon] epsilon`).
    #[arg(long)]
    epsilon: Option<f64>,
    /// Knot spacing of the risk map in m (`[fit] knot_spacing`).
    #[arg(long)]
    knot_spacing: Option<f64>,
    /// Regularisation lambda of the fit (`[fit] lambda`).
    #[arg(long)]
    lambda: Option<f64>,
    /// Log filter (tracing's EnvFilter syntax); default from RUST_LOG, else `info`.
    #[arg(long)]
    log: Option<String>,
}

fn load(args: &Args) -> anyhow::Result<PlannerConfig> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            PlannerConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => PlannerConfig::default(),
    };
    let set = |dst: &mut String, v: &Option<String>| {
        if let Some(v) = v {
            dst.clone_from(v);
        }
    };
    set(&mut config.service.instance, &args.instance);
    set(&mut config.service.iceoryx_prefix, &args.iceoryx_prefix);
    set(&mut config.service.iceoryx_root, &args.iceoryx_root);
    let setf = |dst: &mut f64, v: Option<f64>| {
        if let Some(v) = v {
            *dst = v;
        }
    };
    setf(&mut config.cycle.budget_ms, args.budget_ms);
    setf(&mut config.cycle.max_cloud_age_ms, args.max_cloud_age_ms);
    setf(&mut config.cycle.timer_period_ms, args.timer_period_ms);
    setf(&mut config.horizon.t_final, args.t_final);
    setf(&mut config.fit.knot_spacing, args.knot_spacing);
    setf(&mut config.fit.lambda, args.lambda);
    if let Some(v) = args.max_points {
        config.map.max_points = v;
    }
    if let Some(p) = args.realtime_priority {
        config.cycle.realtime_priority = p;
    }
    if args.cpu_latency_us.is_some() {
        config.cycle.cpu_latency_us = args.cpu_latency_us;
    }
    if let Some(us) = args.spin_us {
        config.cycle.spin_us = us;
    }
    if args.fit_inline {
        config.cycle.fit_in_background = false;
    }
    if let Some(v) = args.intervals {
        config.horizon.intervals = v;
    }
    if args.epsilon.is_some() {
        config.horizon.epsilon = args.epsilon;
    }
    config.validate().context("configuration")?;
    Ok(config)
}

/// Logs to stderr through `--log`, else `RUST_LOG`, else `info`
/// ([`riskplan_service::logging::init`]).
fn init_logging(flag: Option<&str>) -> anyhow::Result<()> {
    Ok(riskplan_service::logging::init(flag, "info")?)
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let config = load(&args)?;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    init_logging(args.log.as_deref())?;
    let iox = daemon::iceoryx_config(&config)?;
    daemon::run(config, iox.as_ref())?;
    Ok(())
}
