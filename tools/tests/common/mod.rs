//! Shared by the CLI's integration tests.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard, OnceLock};

/// The `riskplan-service` binary next to `riskplan`, built once (a no-op when fresh).
pub fn service_bin() -> &'static PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("RISKPLAN_SERVICE_BIN") {
            return PathBuf::from(p);
        }
        let exe = PathBuf::from(env!("CARGO_BIN_EXE_riskplan"));
        let dir = exe.parent().expect("profile directory").to_path_buf();
        let bin = dir.join(format!("riskplan-service{}", std::env::consts::EXE_SUFFIX));
        // `cargo test --workspace` builds it (the service has an integration test), with
        // the workspace's features; building it again with `-p` would rebuild it.
        if bin.is_file() {
            return bin;
        }
        let release = dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace")
            .to_path_buf();
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "-p",
            "riskplan-service",
            "--bin",
            "riskplan-service",
        ]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd
            .current_dir(&workspace)
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building riskplan-service failed");
        assert!(bin.is_file(), "{} missing after the build", bin.display());
        bin
    })
}

/// One planner-running test at a time: each runs a planner on the machine's two cores.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
