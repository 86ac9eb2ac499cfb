//! Stream and recording files: every truncation, bad magic, version and field of the
//! binary formats gives a `TypesError::Binary` naming the byte offset.

use super::*;
use riskplan_types::stream::{
    Answer, Frame, RECORD_MAGIC, RecordingHeader, STREAM_MAGIC, StreamHeader, TrajectorySummary,
    decode_recording, decode_stream, encode_recording, encode_stream,
};

fn stream_bytes() -> Vec<u8> {
    let s = paper_case(1).expect("case");
    let h = StreamHeader::from_scenario(&s, 10.0, false, "bad files").expect("header");
    let cloud = generate_points(&s, &PointSettings::default().spacing(4.0)).expect("points");
    let frames: Vec<Frame> = (0..2)
        .map(|k| Frame::from_cloud(k as f64 * 0.1, Some(s.ego), &cloud, &h).expect("frame"))
        .collect();
    encode_stream(&h, &frames).expect("encode")
}

fn recording_bytes() -> Vec<u8> {
    let h = RecordingHeader {
        scenario_name: "x".into(),
        stream_note: String::new(),
        note: String::new(),
    };
    let t = riskplan_types::wire::Trajectory::default();
    let answers = vec![Answer {
        frame: 0,
        summary: TrajectorySummary::from_wire(&t, 0),
    }];
    encode_recording(&h, &answers).expect("encode")
}

/// `(case, bytes, expected)` for a file whose valid bytes are `good`.
fn binary_cases(good: &[u8], magic: [u8; 8], other: [u8; 8]) -> Vec<(String, Vec<u8>, Want)> {
    use Want::*;
    let n = good.len();
    let with = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.to_vec();
        f(&mut b);
        b
    };
    let header_len = u32::from_le_bytes(good[10..14].try_into().expect("4 bytes")) as usize;
    let first = 14 + header_len;
    assert_eq!(&good[..8], &magic);
    vec![
        ("empty file".into(), vec![], Binary(0, "")),
        ("magic only".into(), good[..8].to_vec(), Binary(8, "")),
        (
            "bad magic".into(),
            with(&|b| b[0] ^= 0x20),
            Binary(0, "wrong magic"),
        ),
        (
            "the other file type's magic".into(),
            with(&|b| b[..8].copy_from_slice(&other)),
            Binary(0, "wrong magic"),
        ),
        (
            "a newer version".into(),
            with(&|b| b[8] = 4),
            Binary(
                8,
                "unknown format version 4, this build reads versions 1 to 3",
            ),
        ),
        (
            "version 0".into(),
            with(&|b| b[8..10].copy_from_slice(&[0, 0])),
            Binary(8, "unknown format version 0"),
        ),
        (
            "huge header length".into(),
            with(&|b| b[10..14].copy_from_slice(&u32::MAX.to_le_bytes())),
            Binary(10, "oversized"),
        ),
        (
            "huge record length".into(),
            with(&|b| b[first..first + 4].copy_from_slice(&u32::MAX.to_le_bytes())),
            Binary(first as u64, "oversized"),
        ),
        (
            "truncated in the header".into(),
            good[..14 + header_len / 2].to_vec(),
            Binary(10, "truncated header"),
        ),
        (
            "truncated in the first record".into(),
            good[..first + 6].to_vec(),
            Binary(first as u64, "truncated"),
        ),
        (
            "truncated end marker".into(),
            good[..n - 3].to_vec(),
            Binary((n - 8) as u64, "truncated end marker"),
        ),
        (
            "no end marker".into(),
            good[..n - 12].to_vec(),
            Binary((n - 12) as u64, ""),
        ),
        (
            "trailing garbage".into(),
            with(&|b| b.extend_from_slice(b"garbage")),
            Binary(n as u64, "trailing bytes"),
        ),
        (
            "wrong item count".into(),
            with(&|b| b[n - 8..].copy_from_slice(&9u64.to_le_bytes())),
            Binary((n - 12) as u64, "counts 9"),
        ),
    ]
}

#[test]
fn stream_file_table() {
    let good = stream_bytes();
    let (_, frames) = decode_stream(good.as_slice()).expect("the good stream decodes");
    assert_eq!(frames.len(), 2);
    for (case, bytes, want) in binary_cases(&good, STREAM_MAGIC, RECORD_MAGIC) {
        let e = decode_stream(bytes.as_slice()).expect_err(&case);
        check(&case, &e, want);
        assert!(e.to_string().starts_with("stream byte offset"), "{e}");
    }
}

#[test]
fn recording_file_table() {
    let good = recording_bytes();
    assert_eq!(
        decode_recording(good.as_slice()).expect("decodes").1.len(),
        1
    );
    for (case, bytes, want) in binary_cases(&good, RECORD_MAGIC, STREAM_MAGIC) {
        let e = decode_recording(bytes.as_slice()).expect_err(&case);
        check(&case, &e, want);
        assert!(e.to_string().starts_with("recording byte offset"), "{e}");
    }
}
