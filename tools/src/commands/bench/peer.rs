//! The service under test and this process as its client and echo client: start-up,
//! the echo peer of the raw-IPC baseline, and one full cycle over IPC.

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use riskplan_client::{CloudInfo, PlannerClient};
use riskplan_service::cycle::PlannerConfig;
use riskplan_types::services::{self, Ipc, config_with_prefix};
use riskplan_types::stream::TrajectorySummary;
use riskplan_types::wire::{LabeledPoint, PlannerStatus, Trajectory, VehicleState};
use serde::Serialize;

use super::args::{BenchOptions, EchoMode};
use super::echo::{self, EchoClient};
use super::ego::Ego;
use super::pinning::{pin, pin_service};
use super::workload::Workload;
use super::{ANSWER_TIMEOUT, FRAME_RATE};
use crate::harness::spawn::{SpawnedService, unique};

/// A running service with this process connected as its client and echo client.
pub(super) struct Peer {
    // Drop order: the echo peer stops first (Drop), then the ports, then the service.
    pub(super) echo_client: EchoClient,
    _echo_node: iceoryx2::node::Node<Ipc>,
    pub(super) client: PlannerClient,
    echo_child: Option<Child>,
    echo_thread: Option<(std::thread::JoinHandle<()>, Arc<AtomicBool>)>,
    pub(super) echo: EchoMode,
    pub(super) spawned: SpawnedService,
    sequence: u64,
    timestamp_ns: u64,
    fit_in_background: bool,
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Some(mut c) = self.echo_child.take() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(2) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Some((h, stop)) = self.echo_thread.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = h.join();
        }
    }
}

impl Peer {
    pub(super) fn start(
        config: PlannerConfig,
        opts: &BenchOptions,
        bin: &std::path::Path,
    ) -> Result<Self> {
        let instance = format!("bench-{}", unique());
        let mut spawned = SpawnedService::prepare(config, Some(&instance))?;
        let iox = config_with_prefix(&spawned.prefix, Some(&spawned.root_str()))?;
        let mut client = PlannerClient::connect_with_config(&spawned.instance, &iox)
            .context("connecting to the spawned service's namespace")?;
        let echo_node = services::create_node("riskplan-bench-echo", Some(&iox))?;
        let mut echo_client = EchoClient::new(&echo_node, &spawned.instance)?;
        spawned.start(bin)?;
        spawned.wait_ready(&mut client)?;
        if opts.pin
            && let Some(pid) = spawned.pid()
        {
            pin_service(pid, opts.fit_cpu).context("pinning the service")?;
        }
        client.set_spin(opts.client_spin);
        echo_client.set_spin(opts.client_spin);
        let mut peer = Peer {
            echo_client,
            _echo_node: echo_node,
            client,
            echo_child: None,
            echo_thread: None,
            echo: EchoMode::Daemon,
            spawned,
            sequence: 0,
            timestamp_ns: 1_000_000_000,
            fit_in_background: opts.fit_in_background,
        };
        if !peer.echo_client.peer_present() {
            peer.start_echo(opts.echo_fallback, &iox, opts.pin)?;
        }
        peer.wait_echo()?;
        Ok(peer)
    }

    fn start_echo(
        &mut self,
        mode: EchoMode,
        iox: &iceoryx2::config::Config,
        pin_it: bool,
    ) -> Result<()> {
        let instance = self.spawned.instance.clone();
        match mode {
            EchoMode::Thread => {
                let stop = Arc::new(AtomicBool::new(false));
                let flag = stop.clone();
                let iox = iox.clone();
                let h = std::thread::spawn(move || {
                    let Ok(node) = services::create_node("riskplan-bench-echo-peer", Some(&iox))
                    else {
                        return;
                    };
                    let _ = echo::run_until(&node, &instance, &|| flag.load(Ordering::Relaxed));
                });
                self.echo_thread = Some((h, stop));
                self.echo = EchoMode::Thread;
            }
            EchoMode::Process | EchoMode::Daemon => {
                let exe = std::env::current_exe().context("locating the riskplan executable")?;
                let child = Command::new(exe)
                    .args(["bench", "--echo-peer", "--peer-instance", &instance])
                    .args(["--peer-prefix", &self.spawned.prefix])
                    .args(["--peer-root", &self.spawned.root_str()])
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .spawn()
                    .context("starting the echo peer")?;
                if pin_it {
                    pin(child.id(), 1).context("pinning the echo peer")?;
                }
                self.echo_child = Some(child);
                self.echo = EchoMode::Process;
            }
        }
        Ok(())
    }

    /// Pings until the echo peer answers (it may still be starting).
    fn wait_echo(&mut self) -> Result<()> {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(30) {
            if let Some(c) = self.echo_child.as_mut()
                && let Ok(Some(s)) = c.try_wait()
            {
                bail!("the echo peer exited: {s}");
            }
            if self.echo_client.peer_present()
                && self
                    .echo_client
                    .ping(1, Duration::from_millis(200))?
                    .is_some()
            {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        bail!("the echo peer did not answer within 30 s")
    }

    pub(super) fn status(&mut self) -> Option<PlannerStatus> {
        self.client.status().ok().flatten()
    }

    /// One cycle: cloud, then `ego`'s state at `frame` of the episode; waits for the
    /// answer, which `ego` then follows.
    pub(super) fn full_cycle(
        &mut self,
        w: &Workload,
        points: &[LabeledPoint],
        ego: &mut Ego,
        frame: usize,
    ) -> Result<(FullSample, TrajectorySummary)> {
        let (x, gap) = ego.state_at(frame);
        self.sequence += 1;
        self.timestamp_ns += (1e9 / FRAME_RATE) as u64;
        let (seq, ts) = (self.sequence, self.timestamp_ns);
        let a = &w.area;
        let info = CloudInfo {
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
        };
        let c0 = Instant::now();
        let cloud_seq = self
            .client
            .publish_points(points, info)
            .context("publishing a cloud")?;
        let cloud_publish_ns = c0.elapsed().as_nanos() as u64;
        let state = VehicleState::new(seq, ts, x);
        let t0 = Instant::now();
        self.client
            .publish_state(&state)
            .context("publishing a state")?;
        let state_publish_ns = t0.elapsed().as_nanos() as u64;
        let answer = self.client.wait_answer(seq, ANSWER_TIMEOUT);
        let latency_ns = t0.elapsed().as_nanos() as u64;
        let t = answer.with_context(|| {
            format!(
                "waiting for the answer to state {seq}\n{}",
                self.spawned.log_tail()
            )
        })?;
        ego.follow(x, &t);
        let mut s = full_sample(&t, seq, frame == 0, x, latency_ns, cloud_publish_ns);
        s.state_publish_ns = state_publish_ns;
        s.start_gap_m = gap;
        s.map_lag = cloud_seq.saturating_sub(t.cloud_sequence);
        s.timestamp_ns = ts;
        s.cloud_sent = cloud_seq;
        if self.fit_in_background {
            // The cloud's fit ran beside this cycle: wait for its map before the next
            // cycle, so every cloud is fitted (the map is refitted every cycle).
            self.client
                .wait_cloud_taken(cloud_seq, ANSWER_TIMEOUT)
                .with_context(|| format!("waiting for the map of cloud {cloud_seq}"))?;
            s.map_ns = c0.elapsed().as_nanos() as u64;
            s.fit_in_cycle = false;
            s.fit_in_background = true;
            s.service_ns = s.cycle_ns;
            s.ipc_wait_ns = s.latency_ns as i64 - s.service_ns as i64;
        }
        Ok((s, TrajectorySummary::from_wire(&t, latency_ns)))
    }
}

fn full_sample(
    t: &Trajectory,
    seq: u64,
    episode_start: bool,
    ego: [f64; 5],
    latency_ns: u64,
    cloud_publish_ns: u64,
) -> FullSample {
    let tm = t.timing;
    let inside = tm.fit_ns + tm.ocp1_ns + tm.ocp2_ns;
    let fit_in_cycle = tm.cycle_ns >= inside;
    let service_ns = if fit_in_cycle {
        tm.cycle_ns
    } else {
        tm.cycle_ns + tm.fit_ns
    };
    FullSample {
        sequence: seq,
        timestamp_ns: 0,
        cloud_sent: 0,
        clearance: f64::INFINITY,
        answered_sequence: t.state_sequence,
        episode_start,
        ego,
        start_gap_m: f64::NAN,
        latency_ns,
        cloud_publish_ns,
        state_publish_ns: 0,
        block_start: false,
        receive_ns: tm.receive_ns,
        fit_ns: tm.fit_ns,
        ocp1_ns: tm.ocp1_ns,
        ocp2_ns: tm.ocp2_ns,
        cycle_ns: tm.cycle_ns,
        service_ns,
        ipc_wait_ns: latency_ns as i64 - service_ns as i64,
        fit_in_cycle,
        fit_in_background: false,
        map_ns: 0,
        map_lag: 0,
        status: t.status,
        iterations: [t.sqp_iterations_ocp1, t.sqp_iterations_ocp2],
        warm: t.warm_start != 0,
    }
}

/// One full cycle over IPC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FullSample {
    /// State sequence sent, and the one the answer says it answers.
    pub sequence: u64,
    /// The state's (and its cloud's) timestamp (ns).
    pub timestamp_ns: u64,
    /// The sequence number of the cloud published before the state.
    pub cloud_sent: u64,
    /// Smallest clearance (m) of the answer's plan from the scenario's true objects
    /// (exact geometry, see [`super::reference`]; infinite for an unplanned answer).
    pub clearance: f64,
    pub answered_sequence: u64,
    pub episode_start: bool,
    /// The ego state sent `[x, y, phi, v, delta]`.
    pub ego: [f64; 5],
    /// Warm-start gap of the state sent (m, see [`Ego::state_at`]; NaN: none).
    pub start_gap_m: f64,
    /// State published -> trajectory received (ns).
    pub latency_ns: u64,
    /// Publishing the cloud (copy into shared memory + send + notify), before the state (ns).
    pub cloud_publish_ns: u64,
    /// Publishing the state (send + notify), the first part of the latency (ns).
    pub state_publish_ns: u64,
    /// The first full cycle of its block (after the block before's pings and
    /// in-process cycles: the service has been idle for a while).
    pub block_start: bool,
    /// The service's own timing fields (ns).
    pub receive_ns: u64,
    pub fit_ns: u64,
    pub ocp1_ns: u64,
    pub ocp2_ns: u64,
    pub cycle_ns: u64,
    /// The service's time inside the latency: `cycle_ns`, plus `fit_ns` when the fit ran
    /// in an earlier wake-up (on the cloud event) than the cycle (on the state event).
    pub service_ns: u64,
    /// `latency - service` (ns, may be slightly negative, see the notes).
    pub ipc_wait_ns: i64,
    /// True when the fit ran in the same wake-up as the cycle (inline fit only).
    pub fit_in_cycle: bool,
    /// The service fitted on its background thread (the fit is not in `service_ns`).
    pub fit_in_background: bool,
    /// Cloud published -> the service reports its map in use (background fit; the
    /// fit overlapped the cycle; ns). 0 with the inline fit.
    pub map_ns: u64,
    /// Cycles the map planned on lags this cycle's cloud: 0 = planned on it (inline
    /// fit), 1 = on the previous cloud's map (its fit ran beside the previous cycle).
    pub map_lag: u64,
    pub status: u32,
    pub iterations: [u32; 2],
    pub warm: bool,
}
