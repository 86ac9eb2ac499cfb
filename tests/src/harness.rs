//! The daemon-test harness: one test's private iceoryx2 namespace (prefix and root,
//! never iceoryx2's defaults), the real `riskplan-service` process in it, its log, and
//! the checks every end-to-end test makes (the status's accounting).

use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;
use riskplan_client::PlannerClient;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::Scenario;
use riskplan_types::services::{Ipc, config_with_prefix};
use riskplan_types::wire::{
    LabeledPoint, PlannerStatus, Trajectory, VehicleState, WIRE_VERSION, default_class_id,
};

use crate::{ego, info, service_bin, unique};

pub const WAIT: Duration = Duration::from_secs(60);
pub const MS: u64 = 1_000_000;

/// Lines a child writes, read by a thread (so a full pipe never blocks the child).
pub fn lines_of(pipe: impl Read + Send + 'static, echo: &'static str) -> Receiver<String> {
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            let line = strip_ansi(&line);
            eprintln!("[{echo}] {line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// `tracing`'s terminal colours removed.
pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Waits for a line matching `pred` (lines before it are kept in `seen`).
pub fn wait_line(
    rx: &Receiver<String>,
    seen: &mut Vec<String>,
    mut pred: impl FnMut(&str) -> bool,
) -> Option<String> {
    let start = Instant::now();
    while start.elapsed() < WAIT {
        match rx.recv_timeout(WAIT - start.elapsed()) {
            Ok(line) => {
                seen.push(line.clone());
                if pred(&line) {
                    return Some(line);
                }
            }
            Err(_) => return None,
        }
    }
    None
}

/// One test's private iceoryx2 namespace, its daemon and other children.
pub struct Harness {
    pub instance: String,
    pub prefix: String,
    pub root: String,
    pub child: Option<Child>,
    pub log: Option<Receiver<String>>,
    pub others: Vec<Child>,
    /// The root's directory, removed on drop (after `Drop::drop` has ended the children),
    /// also when the test fails.
    _root_dir: tempfile::TempDir,
}

impl Harness {
    pub fn new() -> Self {
        let id = unique();
        let root_dir = tempfile::Builder::new()
            .prefix("riskplan-faults-")
            .tempdir()
            .expect("root dir");
        Self {
            instance: format!("f{id}"),
            prefix: format!("rpf{id}_"),
            root: format!("{}/", root_dir.path().display()),
            _root_dir: root_dir,
            child: None,
            log: None,
            others: Vec::new(),
        }
    }

    pub fn config(&self) -> iceoryx2::config::Config {
        config_with_prefix(&self.prefix, Some(&self.root)).expect("iceoryx2 config")
    }

    pub fn client(&self) -> PlannerClient {
        PlannerClient::connect_with_config(&self.instance, &self.config()).expect("client")
    }

    pub fn service_command(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(service_bin());
        cmd.args(["--instance", &self.instance])
            .args(["--iceoryx-prefix", &self.prefix])
            .args(["--iceoryx-root", &self.root])
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        cmd
    }

    /// Starts the daemon (its stderr log is collected) without waiting for it.
    pub fn spawn(&mut self, args: &[&str]) -> u32 {
        let mut child = self
            .service_command(args)
            .spawn()
            .expect("spawning service");
        self.log = Some(lines_of(child.stderr.take().expect("stderr"), "service"));
        let pid = child.id();
        self.child = Some(child);
        pid
    }

    /// Starts the daemon and waits for its first status message.
    pub fn start(&mut self, client: &mut PlannerClient, args: &[&str]) -> (u32, PlannerStatus) {
        let pid = self.spawn(args);
        let status = client
            .wait_status(WAIT, |s| s.pid == pid as u64)
            .expect("the service comes up");
        (pid, status)
    }

    /// SIGKILL.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn alive(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    /// SIGKILLs `others[i]`; returns what it printed until then.
    pub fn kill_other(&mut self, i: usize, out: &Receiver<String>, seen: &mut Vec<String>) {
        let child = &mut self.others[i];
        child.kill().expect("SIGKILL");
        let _ = child.wait();
        // The pipe is closed now: collect the rest.
        while let Ok(line) = out.recv_timeout(Duration::from_secs(5)) {
            seen.push(line);
        }
    }

    /// iceoryx2's nodes of this namespace: (alive node names, number of dead nodes).
    pub fn nodes(&self) -> (Vec<String>, usize) {
        let mut alive = Vec::new();
        let mut dead = 0;
        Node::<Ipc>::list(&self.config(), |state| {
            match state {
                NodeState::Alive(view) => alive.push(
                    view.details()
                        .as_ref()
                        .map(|d| d.name().to_string())
                        .unwrap_or_default(),
                ),
                NodeState::Dead(_) => dead += 1,
                _ => {}
            }
            CallbackProgression::Continue
        })
        .expect("listing nodes");
        (alive, dead)
    }
}

impl Default for Harness {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.kill();
        for c in &mut self.others {
            let _ = c.kill();
            let _ = c.wait();
        }
        for path in shm_files(&self.prefix) {
            let _ = std::fs::remove_file(path);
        }
    }
}

pub fn shm_files(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// Paper case 1's objects on a 1 m grid (a valid map, quickly fitted).
pub fn small_cloud(s: &Scenario) -> Vec<LabeledPoint> {
    wire_cloud(s, &PointSettings::default().spacing(1.0).inflate(0.9))
}

/// A scenario's labelled points as wire points (class ids from the default table).
pub fn wire_cloud(s: &Scenario, settings: &PointSettings) -> Vec<LabeledPoint> {
    let cloud = generate_points(s, settings).expect("points");
    cloud
        .points
        .iter()
        .map(|p| LabeledPoint {
            x: p.pos.x as f32,
            y: p.pos.y as f32,
            class: cloud.class_name(p).and_then(default_class_id).unwrap_or(0),
            vx: 0.0,
            vy: 0.0,
        })
        .collect()
}

/// A cloud and state `seq` (timestamp `seq * 10 ms`, as the fault client's), answered.
pub fn served(c: &mut PlannerClient, s: &Scenario, seq: u64) -> Trajectory {
    let ts = seq * 10 * MS;
    c.publish_points(&small_cloud(s), info(s, ts))
        .expect("cloud");
    c.publish_state(&VehicleState::new(seq, ts, ego(s)))
        .expect("state");
    let t = c.wait_answer(seq, WAIT).expect("an answer");
    assert_eq!(t.version, WIRE_VERSION);
    assert!(t.is_finite(), "finite trajectory");
    assert!(
        t.plan_status().is_some_and(|st| st.is_planned()),
        "state {seq}: {:?}",
        t.plan_status()
    );
    t
}

/// Every state that reached the planner was answered or counted.
pub fn assert_accounted(st: &PlannerStatus) {
    assert_eq!(st.failed_cycles, 0, "{st:?}");
    assert_eq!(
        st.states_received,
        st.cycles_served - st.timer_cycles + st.superseded_states + st.failed_cycles,
        "received {} = answered {} + superseded {} + failed {}",
        st.states_received,
        st.cycles_served - st.timer_cycles,
        st.superseded_states,
        st.failed_cycles
    );
}

/// The numbers after `tag` in lines `"<tag> <n> ..."`.
pub fn numbers(lines: &[String], tag: &str) -> Vec<u64> {
    lines
        .iter()
        .filter_map(|l| l.strip_prefix(tag))
        .filter_map(|rest| rest.split_whitespace().next()?.parse().ok())
        .collect()
}
