//! A private planning service for `replay --spawn`, `bench` and `soak` (a
//! `riskplan-service` child process), or for `--in-process` (the same daemon,
//! `riskplan_service::daemon::run`, in a thread of this process, over the same
//! iceoryx2 path): its own instance name, iceoryx2 file prefix and root directory
//! (never iceoryx2's defaults), a configuration made from a stream (risk table,
//! vehicle, horizon), and clean-up of its shared-memory files when it is dropped.
//!
//! The in-process daemon cannot be stopped before the process exits (it ends on
//! SIGINT/SIGTERM only): dropping it removes its files and leaves the idle thread
//! to end with the process. Use it for one run per process.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use riskplan_client::{ClientError, PlannerClient};
use riskplan_service::cycle::PlannerConfig;
use riskplan_service::cycle::{RiskClass, VehicleConfig};
use riskplan_types::scenario::Scenario;
use riskplan_types::stream::StreamHeader;
use riskplan_types::wire::{MAX_INTERVALS, PlannerStatus};

/// Environment variable that names the service binary (overrides the default).
pub const SERVICE_BIN_ENV: &str = "RISKPLAN_SERVICE_BIN";

/// How long a spawned service may take to publish its first status.
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// The `riskplan-service` binary: `explicit`, else `$RISKPLAN_SERVICE_BIN`, else the
/// file next to the running executable.
pub fn service_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        if !p.is_file() {
            bail!("service binary {} does not exist", p.display());
        }
        return Ok(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os(SERVICE_BIN_ENV) {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("{SERVICE_BIN_ENV}={} does not exist", p.display());
        }
        return Ok(p);
    }
    let exe = std::env::current_exe().context("locating the riskplan executable")?;
    let p = exe.with_file_name(format!("riskplan-service{}", std::env::consts::EXE_SUFFIX));
    if !p.is_file() {
        bail!(
            "the planning service binary {} was not found; build it with \
             `cargo build --release -p riskplan-service` (it must sit next to {}), \
             or name it with --service-bin PATH or {SERVICE_BIN_ENV}",
            p.display(),
            exe.display()
        );
    }
    Ok(p)
}

/// A unique suffix for names: process id, a counter and the clock.
pub fn unique() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "{}x{}x{:x}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed),
        nanos & 0x00ff_ffff
    )
}

/// The planner configuration for a stream: defaults, with the stream's risk table
/// (so the class ids of its points are known), the scenario's vehicle and horizon,
/// and the given cycle budget.
pub fn service_config(
    header: &StreamHeader,
    scenario: &Scenario,
    budget_ms: Option<f64>,
) -> Result<PlannerConfig> {
    let mut c = PlannerConfig::default();
    c.risk.classes = header.risk_table.iter().map(RiskClass::from).collect();
    let v = &scenario.vehicle;
    c.vehicle = VehicleConfig {
        wheelbase: v.wheelbase,
        steer_latency: v.steer_latency,
        length: v.length,
        width: v.width,
        rear_overhang: v.rear_overhang(),
        accel_min: v.accel_min,
        accel_max: v.accel_max,
        steer_min: v.steer_min,
        steer_max: v.steer_max,
    };
    c.horizon.t_final = scenario.horizon.t_final;
    c.horizon.intervals = scenario.horizon.intervals.min(MAX_INTERVALS);
    c.horizon.design_speed = c.horizon.design_speed.max(scenario.ego.v);
    if let Some(b) = budget_ms {
        c.cycle.budget_ms = b;
    }
    // A private service is sized to its stream: a larger area than the default
    // coefficient cap allows (e.g. an imported 100 m x 100 m window) would otherwise
    // have every cloud refused as InvalidArea.
    let a = scenario.area;
    let count = |w: f64, k: usize| (w / c.fit.knot_spacing).ceil() as usize + k;
    let needed = count(a.width(), c.fit.order[0]) * count(a.height(), c.fit.order[1]);
    c.map.max_coefficients = c.map.max_coefficients.max(needed);
    c.validate()
        .context("planner configuration for the stream")?;
    Ok(c)
}

/// A running private service; killed and cleaned up on drop.
#[derive(Debug)]
pub struct SpawnedService {
    child: Option<Child>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Its instance name.
    pub instance: String,
    /// Its iceoryx2 file prefix.
    pub prefix: String,
    /// Its iceoryx2 root directory (also holds its config file and log).
    pub root: PathBuf,
    /// The configuration it runs with.
    pub config: PlannerConfig,
    log: PathBuf,
}

impl SpawnedService {
    /// A private namespace for `config` under a unique instance name (or `instance`),
    /// iceoryx2 prefix and root, with its configuration file written; the process is
    /// started by [`SpawnedService::start`] (after the client created the services, so
    /// that the two processes never race to create them).
    pub fn prepare(mut config: PlannerConfig, instance: Option<&str>) -> Result<Self> {
        let id = unique();
        let instance = instance.map_or_else(|| format!("replay-{id}"), str::to_string);
        let prefix = format!("rprp{id}_");
        let root = std::env::temp_dir().join(format!("riskplan-replay-{id}"));
        std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
        config.service.instance = instance.clone();
        config.service.iceoryx_prefix = prefix.clone();
        config.service.iceoryx_root = format!("{}/", root.display());
        let me = Self {
            child: None,
            thread: None,
            instance,
            prefix,
            log: root.join("service.log"),
            root,
            config,
        };
        me.config.validate().context("planner configuration")?;
        let config_path = me.root.join("config.toml");
        std::fs::write(&config_path, me.config.to_toml())
            .with_context(|| format!("writing {}", config_path.display()))?;
        Ok(me)
    }

    /// Starts `bin` in the prepared namespace; call [`SpawnedService::wait_ready`] next.
    pub fn start(&mut self, bin: &Path) -> Result<()> {
        let log_file = std::fs::File::create(&self.log)
            .with_context(|| format!("creating {}", self.log.display()))?;
        let mut command = Command::new(bin);
        // The service must not outlive this process, also when it is killed or
        // interrupted (Ctrl-C) before `Drop` runs: the kernel sends the child SIGTERM
        // (a clean daemon shutdown) when its parent dies.
        // SAFETY: the closure runs between fork and exec and only calls
        // async-signal-safe functions (prctl, getppid, raise).
        unsafe {
            command.pre_exec(|| {
                let parent = libc::getppid();
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent died between fork and prctl: go now.
                if libc::getppid() != parent {
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
        // the service's log file follows RUST_LOG when it is set (it inherits it)
        if std::env::var_os("RUST_LOG").is_none() {
            command.args(["--log", "warn"]);
        }
        let child = command
            .arg("--config")
            .arg(self.root.join("config.toml"))
            .args(["--instance", &self.instance])
            .args(["--iceoryx-prefix", &self.prefix])
            .args(["--iceoryx-root", &self.root_str()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        self.child = Some(child);
        Ok(())
    }

    /// Starts the daemon in a thread of this process instead of a child process.
    pub fn start_in_process(&mut self) -> Result<()> {
        let config = self.config.clone();
        let (prefix, root) = (self.prefix.clone(), self.root_str());
        let log = self.log.clone();
        let thread = std::thread::Builder::new()
            .name("riskplan-service".into())
            .spawn(move || {
                let result = riskplan_types::services::config_with_prefix(&prefix, Some(&root))
                    .map_err(riskplan_service::Error::from)
                    .and_then(|iox| riskplan_service::daemon::run(config, Some(&iox)));
                if let Err(e) = result {
                    let _ = std::fs::write(&log, format!("riskplan-service thread: {e}\n"));
                }
            })
            .context("starting the planner thread")?;
        self.thread = Some(thread);
        Ok(())
    }

    /// Its iceoryx2 root directory as the service's flag takes it (ends with `/`).
    pub fn root_str(&self) -> String {
        format!("{}/", self.root.display())
    }

    /// The planner's process id (this process for an in-process planner).
    pub fn pid(&self) -> Option<u32> {
        match (&self.child, &self.thread) {
            (Some(c), _) => Some(c.id()),
            (None, Some(_)) => Some(std::process::id()),
            (None, None) => None,
        }
    }

    /// The last lines of its log.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(15)..].join("\n")
    }

    /// An error unless the process still runs.
    pub fn check_alive(&mut self) -> Result<()> {
        if let Some(t) = &self.thread {
            if t.is_finished() {
                bail!("the planner thread ended: {}", self.log_tail());
            }
            return Ok(());
        }
        let Some(child) = self.child.as_mut() else {
            bail!("the service was stopped");
        };
        if let Ok(Some(status)) = child.try_wait() {
            bail!(
                "riskplan-service exited ({status}); its log:\n{}",
                self.log_tail()
            );
        }
        Ok(())
    }

    /// Waits until the service publishes a status from its own process.
    pub fn wait_ready(&mut self, client: &mut PlannerClient) -> Result<PlannerStatus> {
        let pid = u64::from(self.pid().unwrap_or(0));
        let start = Instant::now();
        loop {
            self.check_alive()?;
            match client.wait_status(Duration::from_millis(200), |s| s.pid == pid) {
                Ok(s) => return Ok(s),
                Err(ClientError::Timeout { .. } | ClientError::ServiceNotRunning { .. }) => {}
                Err(e) => return Err(e).context("waiting for the service"),
            }
            if start.elapsed() > START_TIMEOUT {
                bail!(
                    "riskplan-service did not come up within {START_TIMEOUT:?}; its log:\n{}",
                    self.log_tail()
                );
            }
        }
    }

    /// Kills the process and removes its files (also done on drop).
    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

impl Drop for SpawnedService {
    fn drop(&mut self) {
        self.stop();
    }
}
