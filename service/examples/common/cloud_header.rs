//! The cloud header of cycle `k` of a 10 Hz stream over `area` (shared by the examples).
use riskplan_types::scenario::Area;
use riskplan_types::wire::{CloudHeader, WIRE_VERSION};

/// Sequence `1 + k`, stamped 1 s + k / 10 s, with `n` points over `area`.
pub fn cloud_header(area: &Area, k: usize, n: usize) -> CloudHeader {
    CloudHeader {
        version: WIRE_VERSION,
        reserved: 0,
        sequence: 1 + k as u64,
        timestamp_ns: 1_000_000_000 + k as u64 * 100_000_000,
        x_min: area.x_min,
        x_max: area.x_max,
        y_min: area.y_min,
        y_max: area.y_max,
        num_points: n as u64,
    }
}
