#!/bin/sh
# Runs an already built fuzz binary (cargo +nightly fuzz build) on its corpus for SECONDS,
# with the settings used for the committed figures; log in logs/TARGET.log.
# usage: fuzz/run-target.sh TARGET SECONDS   (from fuzz/)
t=$1; s=$2
mkdir -p artifacts/$t logs corpus/$t
exec target/x86_64-unknown-linux-gnu/release/$t corpus/$t -max_total_time=$s -max_len=16384 -rss_limit_mb=2048 -timeout=20 -artifact_prefix=artifacts/$t/ -print_final_stats=1 > logs/$t.log 2>&1
