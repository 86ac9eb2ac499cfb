#![no_main]
//! cargo-fuzz target `stream_decoder`: see `riskplan_fuzz::stream_decoder`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = riskplan_fuzz::stream_decoder(data);
});
