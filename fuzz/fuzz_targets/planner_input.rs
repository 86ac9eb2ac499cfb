#![no_main]
//! cargo-fuzz target `planner_input`: see `riskplan_fuzz::planner_input`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = riskplan_fuzz::planner_input(data);
});
