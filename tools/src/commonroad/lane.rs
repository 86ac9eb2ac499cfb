//! The ego's reference line from the lanelets: the centre line of the driving lanelet
//! the ego starts in (the one best aligned with its heading where lanelets overlap),
//! extended along successors until it reaches far enough ahead.

use std::collections::HashSet;

use glam::DVec2;

use super::road::Lanelet;

/// Successor lanelets followed at most (a guard against cycles of short lanelets).
const MAX_LANELETS: usize = 64;

/// The reference line for an ego at `pos` heading `phi`, reaching at least `ahead`
/// metres beyond the ego along the line (or as far as the successors go): the start
/// lanelet's and its successors' centre lines, with the ids of the lanelets used.
/// `None` if no driving lanelet contains `pos` going the ego's way.
pub fn reference_line(
    lanelets: &[Lanelet],
    pos: DVec2,
    phi: f64,
    ahead: f64,
) -> Option<(Vec<[f64; 2]>, Vec<String>)> {
    let heading = DVec2::from_angle(phi);
    // among the driving lanelets containing the ego, the best aligned (cos > 0)
    let start = lanelets
        .iter()
        .filter(|l| l.road && l.centre.len() >= 2)
        .filter(|l| l.polygon.as_ref().is_some_and(|p| p.contains(pos)))
        .map(|l| (l, direction_near(&l.centre, pos).dot(heading)))
        .filter(|&(_, c)| c > 0.0)
        .max_by(|a, b| a.1.total_cmp(&b.1))?
        .0;
    let mut line = start.centre.clone();
    let mut used = vec![start.id.clone()];
    let mut seen: HashSet<&str> = HashSet::from([start.id.as_str()]);
    let behind = arc_to_nearest(&line, pos);
    let mut current = start;
    while length(&line) - behind < ahead && used.len() < MAX_LANELETS {
        let end_dir = end_direction(&line);
        // the driving successor that continues straightest
        let next = current
            .successors
            .iter()
            .filter_map(|id| lanelets.iter().find(|l| &l.id == id))
            .filter(|l| l.road && l.centre.len() >= 2 && !seen.contains(l.id.as_str()))
            .max_by(|a, b| {
                let ca = start_direction(&a.centre).dot(end_dir);
                let cb = start_direction(&b.centre).dot(end_dir);
                ca.total_cmp(&cb)
            });
        let Some(next) = next else { break };
        seen.insert(next.id.as_str());
        used.push(next.id.clone());
        // the successor starts where this lanelet ends: skip a repeated point
        let skip = usize::from(line.last().is_some_and(|&e| dist(e, next.centre[0]) < 1e-6));
        line.extend_from_slice(&next.centre[skip..]);
        current = next;
    }
    Some((line, used))
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn length(line: &[[f64; 2]]) -> f64 {
    line.windows(2).map(|w| dist(w[0], w[1])).sum()
}

fn unit(a: [f64; 2], b: [f64; 2]) -> DVec2 {
    (DVec2::from(b) - DVec2::from(a)).normalize_or_zero()
}

fn start_direction(line: &[[f64; 2]]) -> DVec2 {
    unit(line[0], line[1])
}

fn end_direction(line: &[[f64; 2]]) -> DVec2 {
    let n = line.len();
    unit(line[n - 2], line[n - 1])
}

/// The index of the segment nearest to `p`.
fn nearest_segment(line: &[[f64; 2]], p: DVec2) -> usize {
    let d = |i: usize| {
        let (a, b) = (DVec2::from(line[i]), DVec2::from(line[i + 1]));
        let ab = b - a;
        let t = if ab.length_squared() > 0.0 {
            ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p - (a + t * ab)).length()
    };
    (0..line.len() - 1)
        .min_by(|&i, &j| d(i).total_cmp(&d(j)))
        .unwrap_or(0)
}

/// The centre line's direction at its segment nearest to `p`.
fn direction_near(line: &[[f64; 2]], p: DVec2) -> DVec2 {
    let i = nearest_segment(line, p);
    unit(line[i], line[i + 1])
}

/// Arc length from the line's start to the start of the segment nearest to `p`.
fn arc_to_nearest(line: &[[f64; 2]], p: DVec2) -> f64 {
    length(&line[..=nearest_segment(line, p)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use riskplan_types::geometry::Shape;

    /// A lanelet between two bounds given as centre points and a half width (m)
    /// (straight offsets: enough for the tests' straight and gently bent lanes).
    fn lanelet(id: &str, centre: &[[f64; 2]], successors: &[&str]) -> Lanelet {
        let n = |i: usize| {
            let j = i.min(centre.len() - 2);
            unit(centre[j], centre[j + 1]).perp() * 2.0
        };
        let left: Vec<[f64; 2]> = (0..centre.len())
            .map(|i| (DVec2::from(centre[i]) + n(i)).into())
            .collect();
        let right: Vec<[f64; 2]> = (0..centre.len())
            .map(|i| (DVec2::from(centre[i]) - n(i)).into())
            .collect();
        let mut points = left.clone();
        points.extend(right.iter().rev());
        Lanelet {
            polygon: Some(Shape::Polygon { points }),
            road: true,
            id: id.into(),
            centre: super::super::road::centre_line(&left, &right),
            successors: successors.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn the_line_follows_the_successors_far_enough_ahead() {
        let ls = vec![
            lanelet("1", &[[0.0, 0.0], [20.0, 0.0]], &["2", "3"]),
            // a fork: 2 bends left sharply, 3 continues straight
            lanelet("2", &[[20.0, 0.0], [30.0, 10.0]], &[]),
            lanelet("3", &[[20.0, 0.0], [40.0, 0.5]], &["4"]),
            lanelet("4", &[[40.0, 0.5], [60.0, 1.0]], &["1"]),
            // the opposite lane over the same ground
            lanelet("9", &[[20.0, 0.5], [0.0, 0.5]], &[]),
        ];
        let (line, used) = reference_line(&ls, DVec2::new(5.0, 0.3), 0.0, 30.0).unwrap();
        assert_eq!(used, ["1", "3"]);
        assert_eq!(line, [[0.0, 0.0], [20.0, 0.0], [40.0, 0.5]]);
        // further ahead: the next successor; the cycle back to 1 is not followed
        let (_, used) = reference_line(&ls, DVec2::new(5.0, 0.3), 0.0, 500.0).unwrap();
        assert_eq!(used, ["1", "3", "4"]);
        // heading the other way: the opposite lane's line
        let (line, used) =
            reference_line(&ls, DVec2::new(5.0, 0.3), std::f64::consts::PI, 5.0).unwrap();
        assert_eq!(
            (used, line),
            (vec!["9".to_string()], vec![[20.0, 0.5], [0.0, 0.5]])
        );
        // off every lanelet: none
        assert!(reference_line(&ls, DVec2::new(5.0, 30.0), 0.0, 30.0).is_none());
    }

    #[test]
    fn centre_lines_of_bounds_with_different_point_counts_are_resampled() {
        let left = [[0.0, 2.0], [10.0, 2.0]];
        let right = [[0.0, -2.0], [5.0, -2.0], [10.0, -2.0]];
        let c = super::super::road::centre_line(&left, &right);
        assert_eq!(c, [[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]);
    }
}
