#![no_main]
//! cargo-fuzz target `csv_cloud`: see `riskplan_fuzz::csv_cloud`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = riskplan_fuzz::csv_cloud(data);
});
