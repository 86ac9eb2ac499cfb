//! Replays the committed fuzz inputs on the stable toolchain: every file of
//! `fuzz/regressions/<target>/` goes through the same code path as the cargo-fuzz
//! target (`fuzz/src/lib.rs`, included here), whose own assertions (round trips,
//! documented statuses, no NaN out, errors with byte offsets) must hold. A file named
//! `ok-*` must be accepted and `err-*` rejected; other files (minimised crashes that
//! were fixed, corpus entries) may go either way but must not panic.

#[path = "../../fuzz/src/lib.rs"]
#[allow(dead_code)]
mod fuzz_lib;

use std::path::{Path, PathBuf};

use fuzz_lib::{Outcome, TARGETS, run_target};

fn regressions() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions")
}

fn files(target: &str) -> Vec<PathBuf> {
    let dir = regressions().join(target);
    let mut out: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    out.sort();
    out
}

fn replay(target: &str) {
    let files = files(target);
    assert!(!files.is_empty(), "no regression inputs for {target}");
    let (mut ok, mut err) = (0, 0);
    for path in &files {
        let data = std::fs::read(path).expect("reading a regression input");
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default();
        let outcome = run_target(target, &data).expect("a known target");
        match &outcome {
            Outcome::Accepted => ok += 1,
            Outcome::Rejected(why) => {
                assert!(
                    !why.is_empty(),
                    "{target}/{name}: rejected without a reason"
                );
                err += 1;
            }
        }
        if name.starts_with("ok-") {
            assert!(
                outcome.accepted(),
                "{target}/{name} must be accepted: {outcome:?}"
            );
        }
        if name.starts_with("err-") {
            assert!(!outcome.accepted(), "{target}/{name} must be rejected");
        }
    }
    eprintln!(
        "{target}: {} inputs, {ok} accepted, {err} rejected",
        files.len()
    );
}

#[test]
fn stream_decoder_regressions() {
    replay("stream_decoder");
}

#[test]
fn scenario_json_regressions() {
    replay("scenario_json");
}

#[test]
fn csv_cloud_regressions() {
    replay("csv_cloud");
}

#[test]
fn risk_map_json_regressions() {
    replay("risk_map_json");
}

#[test]
fn planner_input_regressions() {
    replay("planner_input");
}

#[test]
fn every_target_has_a_regression_directory() {
    for t in TARGETS {
        assert!(
            regressions().join(t).is_dir(),
            "fuzz/regressions/{t} missing"
        );
    }
    assert!(run_target("no_such_target", b"").is_none());
}

#[test]
fn empty_and_tiny_inputs_are_handled_by_every_target() {
    for t in TARGETS {
        for data in [&b""[..], b"\0", b"{", b"RPSTREAM\x01\x00"] {
            let o = run_target(t, data).expect("a known target");
            assert!(
                !o.accepted() || t == "planner_input",
                "{t} accepted {data:?}"
            );
        }
    }
}
