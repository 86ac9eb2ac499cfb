//! `riskplan-bridge`: one riskplan planner instance on Zenoh. See the crate docs.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use riskplan_bridge::BridgeConfig;

/// Republishes a riskplan planner's trajectories, status and risk maps on Zenoh under
/// `riskplan/<vehicle>/<instance>/{trajectory,status,map}` (JSON, docs/FORMAT.md) and,
/// with --remote-input, passes states and clouds from `.../in/{state,points}` to it.
/// The planner never waits for the bridge or the network.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// TOML configuration file (every key optional; see --print-config).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Print the configuration in force (file + flags) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Planner instance (`[bridge] instance`).
    #[arg(long)]
    instance: Option<String>,
    /// Vehicle name in the Zenoh keys (`[bridge] vehicle`).
    #[arg(long)]
    vehicle: Option<String>,
    /// iceoryx2 file prefix, as given to the planner (`[bridge] iceoryx_prefix`).
    #[arg(long)]
    iceoryx_prefix: Option<String>,
    /// iceoryx2 root directory, as given to the planner (`[bridge] iceoryx_root`).
    #[arg(long)]
    iceoryx_root: Option<String>,
    /// Zenoh JSON5 configuration file (`[zenoh] config_file`).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<String>,
    /// Connect to this Zenoh endpoint, e.g. tcp/10.0.0.2:7447 (repeatable;
    /// `[zenoh] connect`).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Listen on this Zenoh endpoint, e.g. tcp/0.0.0.0:7447 (repeatable;
    /// `[zenoh] listen`).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Accept states and clouds from Zenoh (`[input] enabled = true`).
    #[arg(long)]
    remote_input: bool,
    /// At most one risk map per MS milliseconds, 0 = no maps (`[out] map_period_ms`).
    #[arg(long, value_name = "MS")]
    map_period_ms: Option<u64>,
    /// The planner's TOML config, for fitting maps as it does (`[out] planner_config`).
    #[arg(long, value_name = "FILE")]
    planner_config: Option<String>,
    /// Log filter (tracing's EnvFilter syntax); default from RUST_LOG, else `info`.
    #[arg(long)]
    log: Option<String>,
}

fn load(args: &Args) -> anyhow::Result<BridgeConfig> {
    let mut c = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            BridgeConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => BridgeConfig::default(),
    };
    let set = |dst: &mut String, v: &Option<String>| {
        if let Some(v) = v {
            dst.clone_from(v);
        }
    };
    set(&mut c.bridge.instance, &args.instance);
    set(&mut c.bridge.vehicle, &args.vehicle);
    set(&mut c.bridge.iceoryx_prefix, &args.iceoryx_prefix);
    set(&mut c.bridge.iceoryx_root, &args.iceoryx_root);
    set(&mut c.zenoh.config_file, &args.zenoh_config);
    set(&mut c.out.planner_config, &args.planner_config);
    if !args.connect.is_empty() {
        c.zenoh.connect.clone_from(&args.connect);
    }
    if !args.listen.is_empty() {
        c.zenoh.listen.clone_from(&args.listen);
    }
    c.input.enabled |= args.remote_input;
    if let Some(ms) = args.map_period_ms {
        c.out.map_period_ms = ms;
    }
    c.validate()?;
    Ok(c)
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
    riskplan_bridge::run(&config)?;
    Ok(())
}
