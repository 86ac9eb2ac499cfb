//! A CPU latency request (Linux PM QoS, `/dev/cpu_dma_latency`): while the daemon holds
//! one, no idle CPU enters an idle state whose exit latency exceeds the requested bound.
//! With 0 µs an idle CPU polls instead of halting, so a wake-up (a state's event, the
//! answer's event at the client) does not pay the exit from a halted CPU: on a virtual
//! machine that exit goes through the host and costs tens of µs.
//!
//! The price: idle CPUs stay busy (power, and on a shared host the host's CPU time) for
//! as long as the request is held. The kernel drops the request when the file is closed,
//! i.e. when [`CpuLatencyRequest`] is dropped or the process ends, however it ends.
//! The request is machine-wide: the kernel applies the smallest one held by any process.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};

use tracing::info;

use crate::{Error, Result};

/// The kernel's CPU latency QoS device.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// Largest bound accepted (µs); the kernel takes any non-negative 32-bit value.
pub const MAX_US: u32 = 1_000_000;

/// A held CPU latency request of `us` µs (released on drop).
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: File,
    us: u32,
}

impl CpuLatencyRequest {
    /// Asks the kernel to keep every CPU's wake-up latency within `us` µs until the
    /// request is dropped. The error names `cycle.cpu_latency_us` and the cause (the
    /// device needs root or write access to it).
    pub fn hold(us: u32) -> Result<Self> {
        let err = |what: &str, e: std::io::Error| Error::InvalidSetting {
            name: "cycle.cpu_latency_us",
            reason: format!(
                "{what} {DEVICE}: {e} (needs write access to it, usually root; leave the \
                 setting out to keep the kernel's idle states)"
            ),
        };
        validate(us)?;
        let mut file = OpenOptions::new()
            .write(true)
            .open(DEVICE)
            .map_err(|e| err("opening", e))?;
        // The device takes the bound as a binary 32-bit integer (µs).
        let value = i32::try_from(us).unwrap_or(i32::MAX);
        file.write_all(&value.to_ne_bytes())
            .map_err(|e| err("writing", e))?;
        info!(us, "holding a CPU latency request ({DEVICE})");
        Ok(Self { _file: file, us })
    }

    /// The bound this request holds (µs).
    pub fn us(&self) -> u32 {
        self.us
    }
}

/// Checks a requested bound (µs): at most [`MAX_US`].
pub fn validate(us: u32) -> Result<()> {
    if us > MAX_US {
        return Err(Error::InvalidSetting {
            name: "cycle.cpu_latency_us",
            reason: format!("must be <= {MAX_US} µs, got {us}"),
        });
    }
    Ok(())
}

/// The bound in force machine-wide (µs): the smallest request any process holds, or the
/// kernel's default (2,000,000,000: none) when nobody holds one. `None` when the device
/// cannot be read (not Linux, no access).
pub fn current_us() -> Option<u32> {
    let mut bytes = [0u8; 4];
    File::open(DEVICE).ok()?.read_exact(&mut bytes).ok()?;
    u32::try_from(i32::from_ne_bytes(bytes)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bound_out_of_range_is_refused_by_name() {
        let e = CpuLatencyRequest::hold(MAX_US + 1).unwrap_err().to_string();
        assert!(
            e.contains("cycle.cpu_latency_us") && e.contains("<= 1000000"),
            "{e}"
        );
    }

    /// With write access the request is in force while held; without it the error says
    /// which device and which setting.
    #[test]
    fn a_held_request_is_in_force_or_the_error_names_the_device() {
        match CpuLatencyRequest::hold(0) {
            Ok(req) => {
                assert_eq!(req.us(), 0);
                assert_eq!(current_us(), Some(0), "the kernel's bound while held");
            }
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains(DEVICE) && e.contains("cycle.cpu_latency_us"),
                    "{e}"
                );
            }
        }
    }
}
