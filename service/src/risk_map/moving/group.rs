//! Grouping moving points into objects: neighbours (closer than the link distance)
//! with alike velocities (within the tolerance) are one object, by union-find over a
//! grid of link-distance cells, so the work is linear in the moving points for any
//! density a point generator or a lidar gives.

use glam::DVec2;

use super::{MovingObject, MovingRiskSettings};

/// One moving point: position (m), risk, velocity (m/s).
pub(super) type MovingPoint = (DVec2, f64, DVec2);

/// The objects of `points` (all moving, all finite), in the order of their first point.
pub(super) fn group(points: &[MovingPoint], s: &MovingRiskSettings) -> Vec<MovingObject> {
    if points.is_empty() {
        return Vec::new();
    }
    let link = s.link_distance;
    let cell = |p: DVec2| ((p.x / link).floor() as i64, (p.y / link).floor() as i64);
    // point indices sorted by cell: each cell's points are one run
    let mut order: Vec<(i64, i64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, (p, _, _))| {
            let (cx, cy) = cell(*p);
            (cx, cy, i as u32)
        })
        .collect();
    order.sort_unstable();
    // the runs of equal cells: (cell, start, end) in `order`
    let mut cells: Vec<((i64, i64), usize, usize)> = Vec::new();
    for (k, &(cx, cy, _)) in order.iter().enumerate() {
        match cells.last_mut() {
            Some((c, _, end)) if *c == (cx, cy) => *end = k + 1,
            _ => cells.push(((cx, cy), k, k + 1)),
        }
    }
    let mut parent: Vec<u32> = (0..points.len() as u32).collect();
    let (link2, tol2) = (link * link, s.velocity_tolerance * s.velocity_tolerance);
    // each pair once: the later points of a point's own cell, and the cells after it
    // in the sort order among its 3 x 3 neighbours
    const AFTER: [(i64, i64); 4] = [(0, 1), (1, -1), (1, 0), (1, 1)];
    let mut near: [(usize, usize); 5] = [(0, 0); 5];
    for &((cx, cy), lo, hi) in &cells {
        for (slot, (dx, dy)) in near[1..].iter_mut().zip(AFTER) {
            let key = (cx + dx, cy + dy);
            *slot = match cells.binary_search_by(|c| c.0.cmp(&key)) {
                Ok(c) => (cells[c].1, cells[c].2),
                Err(_) => (0, 0),
            };
        }
        for k in lo..hi {
            let i = order[k].2;
            let (pi, _, vi) = points[i as usize];
            let mut root = find(&mut parent, i);
            near[0] = (k + 1, hi);
            for &(a, b) in &near {
                for &(_, _, j) in &order[a..b] {
                    let (pj, _, vj) = points[j as usize];
                    if pi.distance_squared(pj) <= link2 && vi.distance_squared(vj) <= tol2 {
                        root = union(&mut parent, root, j);
                    }
                }
            }
        }
    }
    objects(points, &mut parent)
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        // path halving: keeps the trees flat without recursion
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

/// Joins the tree of root `ra` with the tree of `b`; returns the joint root.
fn union(parent: &mut [u32], ra: u32, b: u32) -> u32 {
    let rb = find(parent, b);
    // the smaller index is the root, so objects come out in the order of first points
    if ra < rb {
        parent[rb as usize] = ra;
        ra
    } else {
        parent[ra as usize] = rb;
        rb
    }
}

/// The oriented box of each group: along the mean velocity, spanning its points.
fn objects(points: &[MovingPoint], parent: &mut [u32]) -> Vec<MovingObject> {
    let n = points.len();
    // slot of each root in the output
    let mut slot = vec![u32::MAX; n];
    let mut sums: Vec<(DVec2, usize)> = Vec::new();
    let mut member = vec![0u32; n];
    for i in 0..n as u32 {
        let r = find(parent, i) as usize;
        if slot[r] == u32::MAX {
            slot[r] = sums.len() as u32;
            sums.push((DVec2::ZERO, 0));
        }
        let k = slot[r];
        member[i as usize] = k;
        sums[k as usize].0 += points[i as usize].2;
        sums[k as usize].1 += 1;
    }
    // extents in each object's frame, relative to its first point (no cancellation
    // far from the origin)
    let mut frames: Vec<(DVec2, DVec2, [f64; 4], f64)> = sums
        .iter()
        .map(|&(sum, count)| {
            let v = sum / count as f64;
            (
                v,
                v.normalize_or(DVec2::X),
                [
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ],
                0.0,
            )
        })
        .collect();
    let mut origin = vec![None; frames.len()];
    for (i, &(p, risk, _)) in points.iter().enumerate() {
        let k = member[i] as usize;
        let o = *origin[k].get_or_insert(p);
        let (_, e, ext, r) = &mut frames[k];
        let q = p - o;
        let (dx, dy) = (e.dot(q), e.perp().dot(q));
        *ext = [
            ext[0].min(dx),
            ext[1].max(dx),
            ext[2].min(dy),
            ext[3].max(dy),
        ];
        *r = r.max(risk);
    }
    frames
        .iter()
        .zip(&origin)
        .zip(&sums)
        .map(|(((v, e, ext, r), o), &(_, count))| {
            let o = o.unwrap_or(DVec2::ZERO);
            let mid = DVec2::new(0.5 * (ext[0] + ext[1]), 0.5 * (ext[2] + ext[3]));
            MovingObject {
                centre: o + *e * mid.x + e.perp() * mid.y,
                velocity: *v,
                direction: *e,
                half_length: 0.5 * (ext[1] - ext[0]),
                half_width: 0.5 * (ext[3] - ext[2]),
                risk: *r,
                points: count,
            }
        })
        .collect()
}
