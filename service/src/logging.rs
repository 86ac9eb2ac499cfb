//! Log set-up shared by the command-line programs (`riskplan`, `riskplan-service`,
//! `riskplan-bridge`): one rule for where the filter comes from.

use crate::{Error, Result};

/// Logs to stderr through `flag` (a `--log` option), else `RUST_LOG` (if not blank),
/// else `default`; a filter that does not parse is an error naming where it came from
/// (never a silent default). iceoryx2, which logs through `tracing`, is kept at
/// warnings so that its start-up chatter stays out of the log.
pub fn init(flag: Option<&str>, default: &'static str) -> Result<()> {
    use tracing_subscriber::EnvFilter;
    let env = std::env::var("RUST_LOG")
        .ok()
        .filter(|v| !v.trim().is_empty());
    let (source, filter) = match (flag, env.as_deref()) {
        (Some(f), _) => ("--log", f),
        (None, Some(f)) => ("RUST_LOG", f),
        (None, None) => ("the default log filter", default),
    };
    let filter = EnvFilter::try_new(filter).map_err(|e| Error::InvalidSetting {
        name: source,
        reason: format!("{filter:?} is not a log filter: {e}"),
    })?;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    Ok(())
}
