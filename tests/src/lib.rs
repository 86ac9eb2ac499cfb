//! Shared harness of the end-to-end tests in `tests/tests/` (the real daemon binary over
//! real iceoryx2 shared memory), and the fault-injection client in `src/bin/`.

pub mod harness;

use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};

use riskplan_client::CloudInfo;
use riskplan_types::scenario::Scenario;

/// The daemon binary: `RISKPLAN_SERVICE_BIN`, else the one `cargo test --workspace
/// --release` built next to the calling test (`target/<profile>/deps/<test>` ->
/// `target/<profile>/riskplan-service`; the service's own integration test makes cargo
/// build it), else built once here with
/// `$CARGO build --release -p riskplan-service --bin riskplan-service`.
pub fn service_bin() -> &'static PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Ok(p) = std::env::var("RISKPLAN_SERVICE_BIN") {
            return PathBuf::from(p);
        }
        let exe = std::env::current_exe().expect("test executable path");
        if let Some(bin) = exe
            .parent()
            .and_then(|deps| deps.parent())
            .map(|dir| dir.join("riskplan-service"))
            .filter(|bin| bin.is_file())
        {
            return bin;
        }
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let workspace = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace dir")
            .to_path_buf();
        let status = Command::new(cargo)
            .args(["build", "--release", "-p", "riskplan-service"])
            .args(["--bin", "riskplan-service"])
            .current_dir(&workspace)
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building riskplan-service failed");
        std::env::var("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|_| workspace.join("target"))
            .join("release")
            .join("riskplan-service")
    })
}

/// A name unique to this process and call (`<pid>x<n>`), for a test's private iceoryx2
/// prefix, root path and instance.
pub fn unique() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The cloud's area and timestamp for the client, from a scenario's area.
pub fn info(s: &Scenario, timestamp_ns: u64) -> CloudInfo {
    CloudInfo {
        timestamp_ns,
        x_min: s.area.x_min,
        x_max: s.area.x_max,
        y_min: s.area.y_min,
        y_max: s.area.y_max,
    }
}

/// The scenario's initial ego state `[x, y, phi, v, delta]`.
pub fn ego(s: &Scenario) -> [f64; 5] {
    [s.ego.x, s.ego.y, s.ego.phi, s.ego.v, s.ego.delta]
}

/// Waits (up to 30 s) until the planner has received `sent` clouds and finished with
/// every one (fitted, rejected or superseded), so the next state is planned on the
/// newest good one: the daemon fits in the background and never holds a state for a
/// fit while it has a usable map. Panics on a timeout (a test harness).
pub fn wait_clouds_finished(
    client: &mut riskplan_client::PlannerClient,
    sent: u64,
) -> riskplan_types::wire::PlannerStatus {
    client
        .wait_status(std::time::Duration::from_secs(30), |s| {
            s.clouds_received >= sent && s.clouds_finished == s.clouds_received
        })
        .unwrap_or_else(|e| panic!("the planner did not finish {sent} clouds: {e}"))
}
