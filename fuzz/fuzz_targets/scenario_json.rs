#![no_main]
//! cargo-fuzz target `scenario_json`: see `riskplan_fuzz::scenario_json`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = riskplan_fuzz::scenario_json(data);
});
