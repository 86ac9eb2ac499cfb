//! The bad-file suite: a table per file format (scenario JSON, CSV point cloud,
//! risk-map JSON, stream and recording files). Each case asserts the error kind
//! ([`TypesError`] variant) and that the message names the field, line or byte
//! offset; the accepted edge cases (CRLF, BOM, NaN rows, ...) assert what was read.
//! The per-module unit tests cover each validation rule on the typed structs; these
//! tables go through the text and bytes a user's file holds.

use riskplan_types::cloud::{CsvCloud, PointSettings, generate_points, read_csv};
use riskplan_types::error::TypesError;
use riskplan_types::formats::RiskMapFile;
use riskplan_types::scenario::{Area, MAX_INTERVALS_FILE, Scenario, paper_case};
use serde_json::{Value, json};

#[path = "bad_files/binary.rs"]
mod binary;

/// What an error must be: its kind and a piece of its message.
#[derive(Debug, Clone, Copy)]
enum Want {
    /// `TypesError::Json` whose message contains the text (and a line/column).
    Json(&'static str),
    /// `TypesError::Field` with exactly this path, message containing the text.
    Field(&'static str, &'static str),
    /// `TypesError::Csv` at this line (and column, if given), message containing.
    Csv(usize, Option<usize>, &'static str),
    /// `TypesError::Binary` at this offset, message containing the text.
    Binary(u64, &'static str),
}

fn check(case: &str, e: &TypesError, want: Want) {
    let text = e.to_string();
    let ok = match (want, e) {
        (Want::Json(needle), TypesError::Json { .. }) => {
            text.contains(needle) && (text.contains("line ") || text.contains("EOF"))
        }
        (Want::Field(p, needle), TypesError::Field { path, message, .. }) => {
            path == p && message.contains(needle)
        }
        (
            Want::Csv(l, c, needle),
            TypesError::Csv {
                line,
                column,
                message,
                ..
            },
        ) => *line == l && (c.is_none() || *column == c) && message.contains(needle),
        (
            Want::Binary(o, needle),
            TypesError::Binary {
                offset, message, ..
            },
        ) => *offset == o && message.contains(needle),
        _ => false,
    };
    assert!(ok, "case `{case}`: want {want:?}, got {e:?}: {text}");
}

// ---------------------------------------------------------------- scenario JSON

fn case1_json() -> Value {
    let s = paper_case(1).expect("paper case 1");
    serde_json::from_str(&s.to_json_string_pretty().expect("json")).expect("value")
}

/// The JSON pointer's parent and last key of `ptr` (e.g. `/objects/0/shape`).
fn edit(v: &mut Value, ptr: &str, new: Option<Value>) {
    let (parent, key) = ptr.rsplit_once('/').expect("pointer");
    let p = v.pointer_mut(parent).unwrap_or_else(|| panic!("{parent}"));
    match (p, new) {
        (Value::Object(m), Some(n)) => {
            m.insert(key.to_string(), n);
        }
        (Value::Object(m), None) => {
            m.remove(key).unwrap_or_else(|| panic!("{ptr}"));
        }
        (Value::Array(a), Some(n)) => a[key.parse::<usize>().expect("index")] = n,
        (Value::Array(a), None) => {
            a.remove(key.parse::<usize>().expect("index"));
        }
        _ => panic!("{ptr}"),
    }
}

#[test]
fn scenario_json_table() {
    use Want::*;
    // (case, JSON pointer, new value (None = remove), expected error)
    let cases: Vec<(&str, &str, Option<Value>, Want)> = vec![
        // Every required field missing.
        (
            "missing format",
            "/format",
            None,
            Json("missing field `format`"),
        ),
        ("missing name", "/name", None, Json("missing field `name`")),
        (
            "missing risk_values",
            "/risk_values",
            None,
            Json("missing field `risk_values`"),
        ),
        ("missing area", "/area", None, Json("missing field `area`")),
        (
            "missing roads",
            "/roads",
            None,
            Json("missing field `roads`"),
        ),
        ("missing ego", "/ego", None, Json("missing field `ego`")),
        (
            "missing vehicle",
            "/vehicle",
            None,
            Json("missing field `vehicle`"),
        ),
        (
            "missing horizon",
            "/horizon",
            None,
            Json("missing field `horizon`"),
        ),
        (
            "missing area.x_min",
            "/area/x_min",
            None,
            Json("missing field `x_min`"),
        ),
        ("missing ego.v", "/ego/v", None, Json("missing field `v`")),
        (
            "missing vehicle.wheelbase",
            "/vehicle/wheelbase",
            None,
            Json("missing field `wheelbase`"),
        ),
        (
            "missing horizon.intervals",
            "/horizon/intervals",
            None,
            Json("missing field `intervals`"),
        ),
        (
            "missing objects[0].class",
            "/objects/0/class",
            None,
            Json("missing field `class`"),
        ),
        (
            "missing objects[0].shape",
            "/objects/0/shape",
            None,
            Json("missing field `shape`"),
        ),
        (
            "missing shape.radius",
            "/objects/0/shape/radius",
            None,
            Json("missing field `radius`"),
        ),
        (
            "missing shape.type",
            "/objects/0/shape/type",
            None,
            Json("missing field `type`"),
        ),
        // Wrong types.
        (
            "name is a number",
            "/name",
            Some(json!(5)),
            Json("invalid type: integer `5`, expected a string"),
        ),
        (
            "area.x_min is a string",
            "/area/x_min",
            Some(json!("0")),
            Json("invalid type: string \"0\", expected f64"),
        ),
        (
            "ego.v is a bool",
            "/ego/v",
            Some(json!(true)),
            Json("invalid type: boolean `true`"),
        ),
        (
            "intervals is fractional",
            "/horizon/intervals",
            Some(json!(2.5)),
            Json("invalid type: floating point `2.5`"),
        ),
        (
            "intervals is negative",
            "/horizon/intervals",
            Some(json!(-1)),
            Json("invalid value: integer `-1`"),
        ),
        (
            "roads is an object",
            "/roads",
            Some(json!({})),
            Json("invalid type: map, expected a sequence"),
        ),
        (
            "risk value is null",
            "/risk_values/car",
            Some(Value::Null),
            Json("invalid type: null, expected f64"),
        ),
        (
            "center has 1 coordinate",
            "/objects/0/shape/center",
            Some(json!([1.0])),
            Json("invalid length 1"),
        ),
        (
            "center has 3 coordinates",
            "/objects/0/shape/center",
            Some(json!([1.0, 2.0, 3.0])),
            Json("invalid length 3"),
        ),
        (
            "velocity has 3 components",
            "/objects/0/velocity",
            Some(json!([1.0, 2.0, 3.0])),
            Json("invalid length 3"),
        ),
        (
            "polygon point with 3 coordinates",
            "/objects/0/shape",
            Some(json!({"type": "polygon", "points": [[0, 0], [1, 0], [1, 1, 1]]})),
            Json("invalid length 3"),
        ),
        // NaN-like strings (JSON has no NaN or infinity literal).
        (
            "x_min \"NaN\"",
            "/area/x_min",
            Some(json!("NaN")),
            Json("invalid type: string \"NaN\""),
        ),
        (
            "radius \"inf\"",
            "/objects/0/shape/radius",
            Some(json!("inf")),
            Json("invalid type: string \"inf\""),
        ),
        // Bad values (validation names the field path).
        (
            "format tag",
            "/format",
            Some(json!("risk-scenario/2")),
            Field("format", "expected \"risk-scenario/1\""),
        ),
        (
            "empty name",
            "/name",
            Some(json!("")),
            Field("name", "must not be empty"),
        ),
        (
            "negative radius",
            "/objects/0/shape/radius",
            Some(json!(-1.0)),
            Field("objects[0].shape.radius", "-1"),
        ),
        (
            "zero radius",
            "/objects/0/shape/radius",
            Some(json!(0.0)),
            Field("objects[0].shape.radius", "0"),
        ),
        (
            "empty polygon",
            "/objects/0/shape",
            Some(json!({"type": "polygon", "points": []})),
            Field("objects[0].shape.points", ""),
        ),
        (
            "2-point polygon",
            "/objects/3/shape",
            Some(json!({"type": "polygon", "points": [[0, 0], [1, 1]]})),
            Field("objects[3].shape.points", ""),
        ),
        (
            "zero-area polygon",
            "/objects/3/shape",
            Some(json!({"type": "polygon", "points": [[0, 0], [1, 1], [2, 2]]})),
            Field("objects[3].shape.points", ""),
        ),
        (
            "bow-tie polygon",
            "/objects/3/shape",
            Some(json!({"type": "polygon", "points": [[0, 0], [2, 2], [2, 0], [0, 2]]})),
            Field(
                "objects[3].shape.points",
                "edge points[0]-points[1] crosses edge points[2]-points[3]",
            ),
        ),
        (
            "road polygon touching itself",
            "/roads/0",
            Some(json!({"type": "polygon",
                        "points": [[0, 0], [4, 0], [4, 4], [2, 0], [0, 4]]})),
            Field(
                "roads[0].points",
                "edge points[0]-points[1] touches edge points[2]-points[3]",
            ),
        ),
        (
            "polygon folding back",
            "/objects/3/shape",
            Some(json!({"type": "polygon",
                        "points": [[0, 0], [2, 0], [2, 3], [2, 2], [0, 2]]})),
            Field(
                "objects[3].shape.points",
                "turns back on itself at points[2]",
            ),
        ),
        (
            "rect zero width",
            "/roads/1/size",
            Some(json!([14.0, 0.0])),
            Field("roads[1].size[1]", ""),
        ),
        (
            "inverted area x",
            "/area/x_min",
            Some(json!(100.0)),
            Field("area.x_max", "must be > x_min"),
        ),
        (
            "inverted area y",
            "/area/y_max",
            Some(json!(-10.0)),
            Field("area.y_max", "must be > y_min"),
        ),
        (
            "N = 0",
            "/horizon/intervals",
            Some(json!(0)),
            Field("horizon.intervals", "got 0"),
        ),
        (
            "N huge",
            "/horizon/intervals",
            Some(json!(MAX_INTERVALS_FILE + 1)),
            Field("horizon.intervals", "at most"),
        ),
        (
            "t_final 0",
            "/horizon/t_final",
            Some(json!(0.0)),
            Field("horizon.t_final", "must be > 0"),
        ),
        (
            "negative risk",
            "/risk_values/car",
            Some(json!(-5.0)),
            Field("risk_values.car", ">= 0"),
        ),
        (
            "unknown class",
            "/objects/2/class",
            Some(json!("unicorn")),
            Field("objects[2].class", "unicorn"),
        ),
        (
            "ego v < 0",
            "/ego/v",
            Some(json!(-1.0)),
            Field("ego.v", "must be >= 0"),
        ),
        (
            "ego outside the area",
            "/ego/x",
            Some(json!(1000.0)),
            Field("ego", "outside the area"),
        ),
        (
            "accel bounds inverted",
            "/vehicle/accel_min",
            Some(json!(5.0)),
            Field("vehicle.accel_max", "must be > accel_min"),
        ),
        (
            "negative wheelbase",
            "/vehicle/wheelbase",
            Some(json!(-2.7)),
            Field("vehicle.wheelbase", "-2.7"),
        ),
        // Unknown shape / unknown fields.
        (
            "unknown shape",
            "/objects/0/shape/type",
            Some(json!("ellipse")),
            Json("unknown variant `ellipse`"),
        ),
        (
            "unknown top-level field",
            "/colour",
            Some(json!("red")),
            Json("unknown field `colour`"),
        ),
        (
            "unknown ego field",
            "/ego/accel",
            Some(json!(0.0)),
            Json("unknown field `accel`"),
        ),
        (
            "unknown shape field",
            "/objects/0/shape/height",
            Some(json!(2.0)),
            Json("unknown field `height`"),
        ),
        (
            "unknown vehicle field",
            "/vehicle/mass",
            Some(json!(1500)),
            Json("unknown field `mass`"),
        ),
    ];
    for (case, ptr, new, want) in cases {
        let mut v = case1_json();
        edit(&mut v, ptr, new);
        let text = serde_json::to_string_pretty(&v).expect("text");
        let e = Scenario::from_json_str(&text).expect_err(case);
        check(case, &e, want);
    }
    // Optional fields may be missing.
    for ptr in ["/description", "/objects", "/vehicle/rear_overhang"] {
        let mut v = case1_json();
        edit(&mut v, ptr, None);
        Scenario::from_json_str(&v.to_string()).unwrap_or_else(|e| panic!("{ptr}: {e}"));
    }
}

#[test]
fn scenario_json_text_table() {
    use Want::*;
    let good = serde_json::to_string_pretty(&case1_json()).expect("text");
    let deep = "[".repeat(100_000);
    let cases: Vec<(&str, String, Want)> = vec![
        ("empty text", String::new(), Json("EOF while parsing")),
        ("not JSON", "scenario: yes".into(), Json("expected value")),
        (
            "truncated",
            good[..good.len() / 2].to_string(),
            Json("EOF while parsing"),
        ),
        (
            "trailing garbage",
            format!("{good} x"),
            Json("trailing characters"),
        ),
        (
            "a number too large for f64",
            good.replacen("\"radius\": 0.5", "\"radius\": 1e999", 1),
            Json("number out of range"),
        ),
        (
            "duplicate key",
            good.replacen("\"name\"", "\"name\": \"a\", \"name\"", 1),
            Json("duplicate field `name`"),
        ),
        (
            "deep nesting (no stack overflow)",
            deep,
            Json("invalid type: sequence"),
        ),
        (
            "a JSON array",
            "[]".into(),
            Json("expected struct Scenario"),
        ),
    ];
    for (case, text, want) in cases {
        let e = Scenario::from_json_str(&text).expect_err(case);
        check(case, &e, want);
    }
}

// ---------------------------------------------------------------- CSV

fn csv(text: &[u8], area: Option<&Area>) -> Result<CsvCloud, TypesError> {
    read_csv(text, area)
}

#[test]
fn csv_error_table() {
    use Want::*;
    let long = format!("x,y,risk\n1,2,{}\n", "9".repeat(2 << 20));
    let cases: Vec<(&str, Vec<u8>, Want)> = vec![
        ("empty file", b"".to_vec(), Csv(1, None, "empty file")),
        (
            "only blank lines",
            b"\n\r\n  \n".to_vec(),
            Csv(3, None, "empty file"),
        ),
        (
            "bad header",
            b"a,b,c\n1,2,3\n".to_vec(),
            Csv(1, None, "expected the header"),
        ),
        (
            "header missing a column",
            b"x,y\n1,2\n".to_vec(),
            Csv(1, None, "expected the header"),
        ),
        (
            "header with vx but no vy",
            b"x,y,risk,class,vx\n".to_vec(),
            Csv(1, None, "vx and vy come together"),
        ),
        (
            "header naming a column twice",
            b"x,y,risk,Y\n".to_vec(),
            Csv(1, Some(4), "appears twice"),
        ),
        (
            "pandas index column but a row without it",
            b",x,y,risk\n0,1,2,3\n1,2,3\n".to_vec(),
            Csv(3, None, "expected 4 columns"),
        ),
        (
            "row missing a column",
            b"x,y,risk\n1,2,3\n4,5\n".to_vec(),
            Csv(3, None, "expected 3 columns"),
        ),
        (
            "row with an extra column",
            b"x,y,risk\n1,2,3,4\n".to_vec(),
            Csv(2, None, "got 4"),
        ),
        (
            "non-numeric y",
            b"x,y,risk\n1,abc,3\n".to_vec(),
            Csv(2, Some(2), "not a number: \"abc\""),
        ),
        (
            "empty x",
            b"x,y,risk\n,2,3\n".to_vec(),
            Csv(2, Some(1), "not a number"),
        ),
        (
            "quoted text",
            b"x,y,risk\n\"one\",2,3\n".to_vec(),
            Csv(2, Some(1), "not a number: \"one\""),
        ),
        (
            "hex float",
            b"x,y,risk\n0x10,2,3\n".to_vec(),
            Csv(2, Some(1), "not a number"),
        ),
        (
            "NUL byte",
            b"x,y,risk\n1\0,2,3\n".to_vec(),
            Csv(2, Some(1), "not a number"),
        ),
        (
            "negative risk",
            b"x,y,risk\n1,2,-3\n".to_vec(),
            Csv(2, Some(3), "must be >= 0"),
        ),
        (
            "invalid UTF-8",
            b"x,y,risk\n1,2,\xff\n".to_vec(),
            Csv(2, None, "not valid UTF-8"),
        ),
        (
            "line numbers count blank lines",
            b"x,y,risk\n\n\n1,2,z\n".to_vec(),
            Csv(4, Some(3), "not a number"),
        ),
        (
            "BOM on line 2 is not ignored",
            "x,y,risk\n\u{feff}1,2,3\n".as_bytes().to_vec(),
            Csv(2, Some(1), "not a number"),
        ),
        (
            "a line longer than the limit",
            long.into_bytes(),
            Csv(2, None, "longer than"),
        ),
    ];
    for (case, text, want) in cases {
        let e = csv(&text, None).expect_err(case);
        check(case, &e, want);
    }
}

/// (case, text, area?, points read, non-finite skipped, outside skipped)
type CsvCase = (&'static str, &'static [u8], bool, usize, usize, usize);

#[test]
fn csv_accepted_edge_cases() {
    let area = Area {
        x_min: 0.0,
        x_max: 10.0,
        y_min: 0.0,
        y_max: 10.0,
    };
    // (case, text, area?, points read, non-finite skipped, outside skipped)
    let cases: Vec<CsvCase> = vec![
        ("header only", b"x,y,risk\n", false, 0, 0, 0),
        ("CRLF", b"x,y,risk\r\n1,2,3\r\n4,5,6\r\n", false, 2, 0, 0),
        (
            "BOM",
            "\u{feff}x,y,risk\n1,2,3\n".as_bytes(),
            false,
            1,
            0,
            0,
        ),
        (
            "BOM and CRLF, upper-case header",
            "\u{feff}X, Y ,Risk,Class\r\n1,2,3,car\r\n".as_bytes(),
            false,
            1,
            0,
            0,
        ),
        ("no final newline", b"x,y,risk\n1,2,3", false, 1, 0, 0),
        (
            "NaN, inf, -inf, 1e999 rows",
            b"x,y,risk\nNaN,1,1\n1,inf,1\n1,1,-inf\n1e999,1,1\n1,1,1\n",
            false,
            1,
            4,
            0,
        ),
        (
            "outside the area",
            b"x,y,risk\n-1,5,1\n5,11,1\n5,5,1\n10,10,1\n",
            true,
            2,
            0,
            2,
        ),
        ("risk -0 is 0", b"x,y,risk\n1,2,-0\n", false, 1, 0, 0),
        ("quoted number", b"x,y,risk\n\"1\",2,3\n", false, 1, 0, 0),
        (
            "R write.csv: quoted header and row names",
            b"\"\",\"x\",\"y\",\"risk\",\"class\"\n\"1\",1,2,3,\"car\"\n",
            false,
            1,
            0,
            0,
        ),
        (
            "pandas to_csv: index column",
            b",x,y,risk,class,vx,vy\n0,1,2,3,car,0,0\n1,4,5,0,free,0,0\n",
            false,
            2,
            0,
            0,
        ),
        (
            "unknown column ignored",
            b"x,y,risk,class,z\n1,2,3,car,anything\n",
            false,
            1,
            0,
            0,
        ),
        (
            "reordered columns",
            b"class,risk,y,x\ncar,20,2,1\n",
            false,
            1,
            0,
            0,
        ),
        (
            "CRLF with quotes",
            b"\"x\",\"y\",\"risk\"\r\n\"1\",\"2\",\"3\"\r\n",
            false,
            1,
            0,
            0,
        ),
        (
            "empty class is none",
            b"x,y,risk,class\n1,2,3,\n",
            false,
            1,
            0,
            0,
        ),
    ];
    for (case, text, with_area, n, nan, outside) in cases {
        let r = csv(text, with_area.then_some(&area)).unwrap_or_else(|e| panic!("{case}: {e}"));
        assert_eq!(
            (r.cloud.len(), r.skipped_non_finite, r.skipped_outside_area),
            (n, nan, outside),
            "{case}"
        );
        assert!(
            r.cloud
                .points
                .iter()
                .all(|p| p.pos.is_finite() && p.risk.is_finite())
        );
    }
}

// ---------------------------------------------------------------- risk-map JSON

fn map_json() -> Value {
    let m = RiskMapFile::from_flat(
        [2, 2],
        vec![0.0, 0.0, 1.0, 2.0, 2.0],
        vec![0.0, 0.0, 3.0, 3.0],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        1e-3,
        Value::Null,
        None,
    );
    m.validate().expect("valid map");
    serde_json::from_str(&m.to_json_string_pretty().expect("json")).expect("value")
}

#[test]
fn risk_map_json_table() {
    use Want::*;
    let cases: Vec<(&str, &str, Option<Value>, Want)> = vec![
        (
            "wrong format tag",
            "/format",
            Some(json!("risk-map/2")),
            Field("format", "expected \"risk-map/1\""),
        ),
        (
            "missing format",
            "/format",
            None,
            Json("missing field `format`"),
        ),
        (
            "missing knots_y",
            "/knots_y",
            None,
            Json("missing field `knots_y`"),
        ),
        (
            "missing coefficients",
            "/coefficients",
            None,
            Json("missing field `coefficients`"),
        ),
        (
            "unknown field",
            "/colour",
            Some(json!(1)),
            Json("unknown field `colour`"),
        ),
        (
            "knots decreasing",
            "/knots_x",
            Some(json!([0.0, 0.0, 1.5, 1.0, 2.0, 2.0])),
            Field("knots_x", ""),
        ),
        (
            "knots not non-decreasing",
            "/knots_x/2",
            Some(json!(-1.0)),
            Field("knots_x", "non-decreasing"),
        ),
        (
            "knots not clamped",
            "/knots_x/1",
            Some(json!(0.5)),
            Field("knots_x", "clamped"),
        ),
        (
            "knots too short",
            "/knots_y",
            Some(json!([0.0, 0.0, 3.0])),
            Field("knots_y", "length must be"),
        ),
        (
            "knot \"NaN\"",
            "/knots_y/0",
            Some(json!("NaN")),
            Json("invalid type: string \"NaN\""),
        ),
        (
            "coefficient count mismatch (row)",
            "/coefficients/1",
            Some(json!([3.0])),
            Field("coefficients[1]", "n2 = 2"),
        ),
        (
            "coefficient count mismatch (rows)",
            "/coefficients/2",
            None,
            Field("knots_x", "length must be"),
        ),
        (
            "no coefficients",
            "/coefficients",
            Some(json!([])),
            Field("coefficients", "at least"),
        ),
        (
            "NaN coefficient (null)",
            "/coefficients/0/1",
            Some(Value::Null),
            Json("invalid type: null, expected f64"),
        ),
        (
            "NaN coefficient (\"NaN\")",
            "/coefficients/0/1",
            Some(json!("NaN")),
            Json("invalid type: string"),
        ),
        (
            "negative order",
            "/order/0",
            Some(json!(-1)),
            Json("invalid value: integer `-1`"),
        ),
        (
            "order 0",
            "/order/1",
            Some(json!(0)),
            Field("order[1]", "must be >= 1"),
        ),
        (
            "order larger than the data",
            "/order/0",
            Some(json!(u64::MAX)),
            Field("coefficients", "at least"),
        ),
        (
            "order of 3 numbers",
            "/order",
            Some(json!([2, 2, 2])),
            Json("invalid length 3"),
        ),
        (
            "negative lambda",
            "/lambda",
            Some(json!(-1.0)),
            Field("lambda", ">= 0"),
        ),
        (
            "inverted area",
            "/area",
            Some(json!({"x_min": 2.0, "x_max": 0.0, "y_min": 0.0, "y_max": 3.0})),
            Field("area.x_max", "must be > x_min"),
        ),
    ];
    for (case, ptr, new, want) in cases {
        let mut v = map_json();
        edit(&mut v, ptr, new);
        let e = RiskMapFile::from_json_str(&v.to_string()).expect_err(case);
        check(case, &e, want);
    }
    let e = RiskMapFile::from_json_str(r#"{"format": "risk-map/1", "order": [2, 2], "#)
        .expect_err("truncated");
    check("truncated", &e, Json("EOF while parsing"));
    // The free-form `fit` field takes any JSON, but not a nesting deep enough to
    // overflow the stack.
    let mut v = map_json();
    edit(&mut v, "/fit", Some(json!(0)));
    let text = v
        .to_string()
        .replace("\"fit\":0", &format!("\"fit\":{}", "[".repeat(100_000)));
    let e = RiskMapFile::from_json_str(&text).expect_err("deep fit");
    check("deep nesting in fit", &e, Json("recursion limit exceeded"));
}
