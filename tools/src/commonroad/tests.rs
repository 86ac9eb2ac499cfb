//! Import tests: the shared CommonRoad scenes, a synthetic scene with every
//! supported element, the ego conversion, and one malformed file per error kind.

use std::path::PathBuf;

use super::*;
use riskplan_types::geometry::Shape;

/// The public scenes: `$RISKPLAN_COMMONROAD_DIR` if set, else
/// `<workspace>/../shared/commonroad`, where CI keeps them.
pub(crate) fn shared_scenes() -> Option<Vec<PathBuf>> {
    let dir = std::env::var_os("RISKPLAN_COMMONROAD_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/commonroad"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "xml"))
        .collect();
    files.sort();
    if files.is_empty() {
        return None;
    }
    Some(files)
}

fn count(text: &str, needle: &str) -> usize {
    text.matches(needle).count()
}

#[test]
fn every_shared_scene_imports_with_the_files_counts() {
    let Some(files) = shared_scenes() else {
        eprintln!(
            "SKIPPED: no CommonRoad scenes (../shared/commonroad beside the workspace, or $RISKPLAN_COMMONROAD_DIR)"
        );
        return;
    };
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let im = import_file(&f, &ImportOptions::default())
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let c = im.info.counts;
        let name = f.display();
        // where the ego starts on a driving lanelet, its line passes within a lane
        // width of the ego's centre going its way; elsewhere the import says why not
        match im.scenario.reference_line.as_ref() {
            Some(line) => {
                let e = &im.scenario.ego;
                let c = ego_centre(e, &ImportOptions::default().vehicle);
                let (d, dir) = line
                    .windows(2)
                    .map(|w| {
                        let (a, b) = (DVec2::from(w[0]), DVec2::from(w[1]));
                        let t = ((c - a).dot(b - a) / (b - a).length_squared()).clamp(0.0, 1.0);
                        ((c - (a + t * (b - a))).length(), (b - a).normalize())
                    })
                    .min_by(|x, y| x.0.total_cmp(&y.0))
                    .unwrap();
                assert!(d < 3.5, "{name}: the line is {d} m from the ego");
                assert!(dir.dot(DVec2::from_angle(e.phi)) > 0.5, "{name}: {dir}");
            }
            None => assert!(
                im.info
                    .warnings
                    .iter()
                    .any(|w| w.contains("no reference line")),
                "{name}"
            ),
        }
        // Counted independently, on the text.
        assert_eq!(c.lanelets, count(&text, "<lanelet id="), "{name}: lanelets");
        let obstacles = [
            "<dynamicObstacle ",
            "<staticObstacle ",
            "<environmentObstacle ",
            "<obstacle ",
        ]
        .iter()
        .map(|n| count(&text, n))
        .sum::<usize>();
        assert_eq!(c.obstacles, obstacles, "{name}: obstacles");
        assert_eq!(
            c.trajectory_states,
            count(&text, "<state>"),
            "{name}: states"
        );
        assert_eq!(
            c.planning_problems,
            count(&text, "<planningProblem "),
            "{name}"
        );
        assert_eq!(
            c.obstacles_kept + c.obstacles_outside + c.obstacles_absent + c.obstacles_ego,
            c.obstacles,
            "{name}: every obstacle kept or counted as dropped"
        );
        assert_eq!(c.objects, im.scenario.objects.len());
        assert_eq!(c.roads, im.scenario.roads.len());
        assert!(c.roads > 0, "{name}: a road in the window");
        // Every kept moving object's recording starts at t = 0 at its shape's pose.
        for o in &im.scenario.objects {
            if let Some(tr) = &o.trajectory {
                assert_eq!(tr[0].t, 0.0);
                assert_eq!(o.shape_at(0.0).as_ref(), Some(&o.shape));
            }
        }
        let back = Scenario::from_json_str(&im.scenario.to_json_string_pretty().unwrap()).unwrap();
        assert_eq!(back, im.scenario, "{name}: JSON round trip");
    }
}

#[test]
fn ego_conversion_round_trips_and_puts_the_rear_axle_behind_the_centre() {
    let v = ImportOptions::default().vehicle;
    for (phi, yaw_rate) in [(0.0, 0.0), (1.0, 0.05), (-2.5, -0.2), (3.1, 0.0)] {
        let s = InitialState {
            x: 12.5,
            y: -3.0,
            phi,
            v: 8.0,
            yaw_rate,
            step: 0,
        };
        let (e, w) = ego_state(&s, &v);
        assert!(w.is_none());
        let c = ego_centre(&e, &v);
        assert!((c - DVec2::new(s.x, s.y)).length() < 1e-12);
        // 4.5 m car with a 0.9 m rear overhang: the centre is 1.35 m ahead of the axle.
        assert!((DVec2::new(e.x, e.y).distance(c) - 1.35).abs() < 1e-12);
        assert!((e.v * e.delta.tan() / v.wheelbase - yaw_rate).abs() < 1e-12);
    }
}

/// A 2020a scene with one of each supported element. `extra` goes into the root.
fn synthetic(header_step: &str, step_scale: f64, extra: &str) -> String {
    let mut states = String::new();
    for k in 1..=10 {
        // 10 m/s along x: position increments 10 * step_scale * 0.04 m per step.
        let x = 5.0 + 10.0 * 0.04 * step_scale * k as f64;
        states.push_str(&format!(
            "<state><position><point><x>{x}</x><y>0</y></point></position><orientation><exact>0</exact></orientation><time><exact>{k}</exact></time><velocity><exact>10</exact></velocity></state>"
        ));
    }
    format!(
        r#"<?xml version="1.0"?>
<commonRoad timeStepSize="{header_step}" commonRoadVersion="2020a" benchmarkID="TEST-1">
  <lanelet id="1">
    <leftBound><point><x>-50</x><y>4</y></point><point><x>50</x><y>4</y></point></leftBound>
    <rightBound><point><x>-50</x><y>-4</y></point><point><x>50</x><y>-4</y></point></rightBound>
    <laneletType>urban</laneletType>
  </lanelet>
  <lanelet id="2">
    <leftBound><point><x>-50</x><y>6</y></point><point><x>50</x><y>6</y></point></leftBound>
    <rightBound><point><x>-50</x><y>4</y></point><point><x>50</x><y>4</y></point></rightBound>
    <laneletType>sidewalk</laneletType>
  </lanelet>
  <staticObstacle id="10">
    <type>building</type>
    <shape><polygon><point><x>0</x><y>0</y></point><point><x>2</x><y>0</y></point><point><x>2</x><y>2</y></point></polygon></shape>
    <initialState><position><point><x>20</x><y>8</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time></initialState>
  </staticObstacle>
  <dynamicObstacle id="11">
    <type>bicycle</type>
    <shape><shapeGroup><circle><radius>0.5</radius></circle><rectangle><length>1.8</length><width>0.6</width></rectangle></shapeGroup></shape>
    <initialState><position><point><x>5</x><y>0</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time><velocity><exact>10</exact></velocity></initialState>
    <trajectory>{states}</trajectory>
  </dynamicObstacle>
  <dynamicObstacle id="12">
    <type>bus</type>
    <shape><rectangle><length>12</length><width>2.5</width></rectangle></shape>
    <initialState><position><point><x>900</x><y>0</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time><velocity><exact>0</exact></velocity></initialState>
  </dynamicObstacle>
  {extra}
  <planningProblem id="100">
    <initialState><position><point><x>-10</x><y>0</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time><velocity><exact>5</exact></velocity><yawRate><exact>0</exact></yawRate></initialState>
    <goalState><position><rectangle><length>4</length><width>2</width><orientation>0</orientation><center><x>30</x><y>0</y></center></rectangle></position><time><intervalStart>0</intervalStart><intervalEnd>50</intervalEnd></time></goalState>
  </planningProblem>
</commonRoad>"#
    )
}

fn import(text: &str, opts: &ImportOptions) -> Result<Imported, ImportError> {
    import_str(text, "test", "test.xml", opts)
}

#[test]
fn synthetic_scene_maps_every_element() {
    let im = import(
        &synthetic("0.04", 1.0, "<phantomThing/>"),
        &ImportOptions::default(),
    )
    .unwrap();
    let s = &im.scenario;
    let c = im.info.counts;
    assert_eq!(
        (c.lanelets, c.roads, c.lanelets_not_road),
        (2, 1, 1),
        "sidewalk is not road"
    );
    assert_eq!(
        (c.obstacles, c.obstacles_kept, c.obstacles_outside),
        (3, 2, 1)
    );
    // the ego starts in lanelet 1 (the sidewalk is not for driving): its centre line
    assert_eq!(s.reference_line, Some(vec![[-50.0, 0.0], [50.0, 0.0]]));
    assert!(s.description.contains("reference line along lanelets 1"));
    assert_eq!(s.objects.len(), 3, "building + the cyclist's two shapes");
    assert_eq!(s.objects[0].class, "static_obstacle");
    assert!(s.objects[0].trajectory.is_none());
    assert_eq!(
        s.objects[0].shape,
        Shape::Polygon {
            points: vec![[20.0, 8.0], [22.0, 8.0], [22.0, 10.0]]
        }
    );
    assert_eq!(s.objects[1].class, "cyclist");
    assert_eq!(s.objects[1].trajectory.as_ref().unwrap().len(), 11);
    assert_eq!(s.objects[1].velocity, Some([10.0, 0.0]));
    assert!(s.risk_values["cyclist"] < s.risk_values["pedestrian"]);
    assert!(s.risk_values["cyclist"] > s.risk_values["truck"]);
    assert!(
        im.info
            .warnings
            .iter()
            .any(|w| w.contains("<phantomThing>"))
    );
    assert_eq!(im.info.goals.len(), 1);
    assert_eq!(im.info.goals[0].time_step, Some([0.0, 50.0]));
    assert_eq!(im.info.time_step.used, 0.04);
    // The rear axle 1.35 m behind the centre at (-10, 0).
    assert!((s.ego.x + 11.35).abs() < 1e-12 && s.ego.y == 0.0);
    assert!(s.area.contains(DVec2::new(s.ego.x, s.ego.y)));
    assert!((s.area.width() - 100.0).abs() < 1e-9);
}

#[test]
fn a_recording_five_times_coarser_than_its_header_uses_the_data_step() {
    let text = synthetic("0.04", 5.0, "");
    let im = import(&text, &ImportOptions::default()).unwrap();
    assert!((im.info.time_step.data.unwrap() - 0.2).abs() < 1e-9);
    assert!((im.info.time_step.used - 0.2).abs() < 1e-12);
    assert!(im.info.warnings.iter().any(|w| w.contains("disagrees")));
    let tr = im.scenario.objects[1].trajectory.clone().unwrap();
    assert!((tr[10].t - 2.0).abs() < 1e-12, "10 steps of 0.2 s");
    for (choice, want) in [
        (TimeStepChoice::Header, 0.04),
        (TimeStepChoice::Data, 0.2),
        (TimeStepChoice::Seconds(0.1), 0.1),
    ] {
        let opts = ImportOptions {
            time_step: choice,
            ..ImportOptions::default()
        };
        assert_eq!(import(&text, &opts).unwrap().info.time_step.used, want);
    }
    assert_eq!("header".parse(), Ok(TimeStepChoice::Header));
    assert!("-1".parse::<TimeStepChoice>().is_err());
}

#[test]
fn each_malformed_file_gets_an_error_naming_element_id_and_line() {
    let good = synthetic("0.1", 1.0, "");
    let cases: Vec<(String, &str)> = vec![
        (good.replacen("</lanelet>", "", 1), "not well-formed XML"),
        (
            "<scenario/>".to_string(),
            "line 1: <scenario>: the root element must be <commonRoad>",
        ),
        (
            good.replacen("timeStepSize=\"0.1\"", "", 1),
            "missing attribute timeStepSize",
        ),
        (
            good.replacen("timeStepSize=\"0.1\"", "timeStepSize=\"-1\"", 1),
            "timeStepSize must be",
        ),
        (
            good.replacen("<x>50</x><y>4</y>", "<x>5O</x><y>4</y>", 1),
            "line 4: <x> in <lanelet id=\"1\">: not a finite number: \"5O\"",
        ),
        (
            good.replacen(
                "<leftBound><point><x>-50</x><y>4</y></point>",
                "<leftBound>",
                1,
            ),
            "<leftBound> in <lanelet id=\"1\">: a bound needs >= 2 points",
        ),
        (
            good.replacen("<radius>0.5</radius>", "", 1),
            "<circle> in <dynamicObstacle id=\"11\">: missing <radius>",
        ),
        (
            good.replacen("<circle><radius>0.5</radius></circle>", "<ellipse/>", 1),
            "<ellipse> in <dynamicObstacle id=\"11\">: unsupported shape <ellipse>",
        ),
        (
            good.replacen("<radius>0.5</radius>", "<radius>-0.5</radius>", 1),
            "radius",
        ),
        (
            good.replacen(
                "<time><exact>3</exact></time>",
                "<time><exact>1</exact></time>",
                1,
            ),
            "<dynamicObstacle id=\"11\">: time steps must increase",
        ),
        (
            good.replacen(
                "<time><exact>3</exact></time>",
                "<time><exact>2.5</exact></time>",
                1,
            ),
            "time step must be an integer",
        ),
        (
            good.replacen("<type>bus</type>", "", 1),
            "<dynamicObstacle id=\"12\">: missing <type>",
        ),
        (
            good.replacen("<velocity><exact>5</exact></velocity>", "", 1),
            "<initialState> in <planningProblem id=\"100\">: missing <velocity>",
        ),
        (
            {
                let a = good.find("<planningProblem").unwrap();
                let b = good.find("</planningProblem>").unwrap() + "</planningProblem>".len();
                format!("{}{}", &good[..a], &good[b..])
            },
            "no <planningProblem>",
        ),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let e = import(text, &ImportOptions::default())
            .expect_err(&format!("case {i} must fail"))
            .to_string();
        assert!(e.contains(needle), "case {i}: expected `{needle}` in: {e}");
    }
    let opts = ImportOptions {
        planning_problem: Some("7".into()),
        ..ImportOptions::default()
    };
    let e = import(&good, &opts).unwrap_err().to_string();
    assert!(
        e.contains("no planning problem with id 7") && e.contains("100"),
        "{e}"
    );
    let opts = ImportOptions {
        window: [10.0, 100.0],
        ..ImportOptions::default()
    };
    assert!(
        import(&good, &opts)
            .unwrap_err()
            .to_string()
            .contains("--window")
    );
}

/// A lanelet whose bounds cross (a bow-tie polygon) is skipped with a warning that
/// names the crossing edges; an obstacle polygon that crosses itself fails the import
/// with its line.
#[test]
fn self_intersecting_polygons_are_skipped_or_refused() {
    let crossing = r#"<lanelet id="3">
    <leftBound><point><x>-50</x><y>10</y></point><point><x>50</x><y>12</y></point></leftBound>
    <rightBound><point><x>-50</x><y>12</y></point><point><x>50</x><y>10</y></point></rightBound>
  </lanelet>"#;
    let im = import(&synthetic("0.04", 1.0, crossing), &ImportOptions::default()).unwrap();
    assert_eq!((im.info.counts.lanelets, im.info.counts.roads), (3, 1));
    assert!(
        im.info
            .warnings
            .iter()
            .any(|w| w.contains("lanelet 3: skipped")
                && w.contains("edge points[0]-points[1] crosses edge points[2]-points[3]")),
        "{:?}",
        im.info.warnings
    );
    let bow_tie = r#"<staticObstacle id="20">
    <type>building</type>
    <shape><polygon><point><x>0</x><y>0</y></point><point><x>2</x><y>2</y></point><point><x>2</x><y>0</y></point><point><x>0</x><y>2</y></point></polygon></shape>
    <initialState><position><point><x>20</x><y>8</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time></initialState>
  </staticObstacle>"#;
    let e = import(&synthetic("0.04", 1.0, bow_tie), &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("<polygon> in <staticObstacle id=\"20\">") && e.contains("crosses edge"),
        "{e}"
    );
    assert!(e.starts_with("line "), "{e}");
}
