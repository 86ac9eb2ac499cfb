#![no_main]
//! cargo-fuzz target `risk_map_json`: see `riskplan_fuzz::risk_map_json`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = riskplan_fuzz::risk_map_json(data);
});
