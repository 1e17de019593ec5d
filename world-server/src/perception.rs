//! Perception synthesis: what one robot's sensors report at the start of a tick.
//!
//! Everything is written straight into the caller's [`Perception`]; nothing is allocated. The
//! robots and goals in view are kept sorted by insertion into the fixed arrays.

use crate::body::Fate;
use crate::geometry::{atan2, ray_circle, segments_cross, sin_cos, wrap_angle};
use crate::world::World;
use proto::math::atan2_many;
use proto::{
    GoalSighting, LandmarkSighting, Perception, RobotSighting, MAX_GOAL_TYPES, MAX_LANDMARKS,
    MAX_RAYS, MAX_VISIBLE_ROBOTS,
};

/// An azimuth in [-pi, pi) (atan2 may give exactly pi, which becomes -pi).
#[inline]
fn azimuth(dy: f64, dx: f64) -> f64 {
    wrap_angle(atan2(dy, dx))
}

/// [`azimuth`] of every pair, several at a time (`atan2_many`: the same bits as `atan2`).
fn azimuths_many(dys: &[f64], dxs: &[f64], out: &mut [f64]) {
    atan2_many(dys, dxs, out);
    for az in out.iter_mut() {
        *az = wrap_angle(*az);
    }
}

pub(crate) fn perceive(world: &World, id: u32, out: &mut Perception) {
    out.tick = world.tick;
    out.robot_id = id;
    out.goal_types = world.goal_types;
    out.landmark_count = 0;
    out.ray_count = 0;
    out.robot_count = 0;
    out.goal_count = 0;
    out.satisfied_mask = 0;
    out.essential = [0.0; MAX_GOAL_TYPES];
    let Some(body) = world.bodies.get(id as usize) else {
        out.alive = 0;
        out.compass = 0.0;
        out.odometry = [0.0; 3];
        return;
    };
    out.compass = body.heading;
    out.odometry = [body.x, body.y, body.heading];
    for (slot, &e) in out.essential.iter_mut().zip(&body.essential) {
        *slot = e;
    }
    if body.fate != Fate::Alive {
        out.alive = 0;
        return;
    }
    out.alive = 1;
    out.satisfied_mask = body.satisfied_mask;

    let p = body.pos();
    let heading = body.heading;
    let params = &world.perception;
    let in_view = |az: f64| match world.half_fov {
        None => true,
        Some(half) => wrap_angle(az - heading).abs() <= half,
    };

    // Landmarks, in id order.
    let range2 = params.landmark_range * params.landmark_range;
    let inner = world.arena.inner_walls();
    // Whether an inner wall stands between the robot and a point (the outer box never does:
    // everything lies inside it).
    let hidden = |at: [f64; 2], q: [f64; 2]| inner.iter().any(|w| segments_cross(at, q, w.a, w.b));
    // The azimuths of the landmarks in range, all at once (the same bits as one by one).
    let mut near = [0u8; MAX_LANDMARKS];
    let mut dys = [0.0; MAX_LANDMARKS];
    let mut dxs = [0.0; MAX_LANDMARKS];
    let mut in_range = 0;
    for (j, l) in world.arena.landmarks.iter().enumerate().take(MAX_LANDMARKS) {
        let (dx, dy) = (l[0] - p[0], l[1] - p[1]);
        if params.landmark_range > 0.0 && dx * dx + dy * dy > range2 {
            continue;
        }
        near[in_range] = j as u8;
        dys[in_range] = dy;
        dxs[in_range] = dx;
        in_range += 1;
    }
    let mut azimuths = [0.0; MAX_LANDMARKS];
    azimuths_many(
        &dys[..in_range],
        &dxs[..in_range],
        &mut azimuths[..in_range],
    );
    let mut n = 0;
    for (&j, &az) in near.iter().zip(&azimuths).take(in_range) {
        let (j, l) = (j as usize, &world.arena.landmarks[j as usize]);
        if !in_view(az) {
            continue;
        }
        if params.landmark_occlusion && hidden(p, *l) {
            continue;
        }
        out.landmarks[n] = LandmarkSighting {
            id: j as u32,
            _pad: 0,
            azimuth: az,
        };
        n += 1;
    }
    out.landmark_count = n as u32;

    // Proximity rays: distance from the body's surface to the nearest wall or obstacle body.
    let r = world.body.radius;
    let ray_range = params.proximity_range;
    let n_rays = world.ray_offsets.len().min(MAX_RAYS);
    let (sh, ch) = sin_cos(heading);
    let mut dirs = [[0.0f64; 2]; MAX_RAYS];
    for (d, o) in dirs.iter_mut().zip(&world.ray_offsets).take(n_rays) {
        *d = [ch * o[0] - sh * o[1], sh * o[0] + ch * o[1]];
    }
    let dirs = &dirs[..n_rays];
    // Hits are kept as distances from the centre; a hit beyond r + range reads as the range.
    let far = r + ray_range;
    let mut hit = [far; MAX_RAYS];
    let far2 = far * far;
    for w in &world.arena.walls {
        if w.dist2_to_point(p) > far2 {
            continue;
        }
        for (h, d) in hit.iter_mut().zip(dirs) {
            if let Some(t) = w.ray_hit(p, *d) {
                if t < *h {
                    *h = t;
                }
            }
        }
    }

    // Other bodies: obstacles for the rays, live ones for sight, in one pass.
    let sight = params.robot_sight_range;
    let sight2 = sight * sight;
    let body_reach = far + r;
    let body_reach2 = body_reach * body_reach;
    let dead = world.body.dead_bodies;
    let mut seen = 0usize;
    // Only the bodies binned near p (the grid's cells come in no particular id order: a ray keeps
    // the minimum, which does not depend on the order, and sightings are sorted by distance with
    // ties broken by id, which is the order a scan of every body in id order gave).
    let me = id as usize;
    let all_in_view = world.half_fov.is_none();
    world.grid.for_each_near(p, sight.max(body_reach), |j, q| {
        // Body j has id j; q is its position.
        if j == me {
            return;
        }
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        let d2 = dx * dx + dy * dy;
        if d2 > body_reach2 && d2 > sight2 {
            return;
        }
        let o = &world.bodies[j];
        if d2 <= body_reach2 && o.is_obstacle(dead) {
            for (h, d) in hit.iter_mut().zip(dirs) {
                if let Some(t) = ray_circle(p, *d, q, r) {
                    if t < *h {
                        *h = t;
                    }
                }
            }
        }
        if d2 > sight2 || o.fate != Fate::Alive {
            return;
        }
        // Without a field of view the azimuth decides nothing: it is taken below, at once for
        // the robots kept.
        let az = if all_in_view { 0.0 } else { azimuth(dy, dx) };
        if !all_in_view && !in_view(az) {
            return;
        }
        if params.occlusion && hidden(p, q) {
            return;
        }
        let sighting = RobotSighting {
            id: o.id,
            _pad: 0,
            azimuth: az,
            distance: d2.sqrt(),
        };
        insert_sorted_by(&mut out.robots, &mut seen, sighting, |a, b| {
            a.distance > b.distance || (a.distance == b.distance && a.id > b.id)
        });
    });
    out.robot_count = seen as u32;
    if all_in_view {
        let (mut dys, mut dxs) = ([0.0; MAX_VISIBLE_ROBOTS], [0.0; MAX_VISIBLE_ROBOTS]);
        for ((sighting, dy), dx) in out.robots[..seen].iter().zip(&mut dys).zip(&mut dxs) {
            // The grid's copy of a position is the body's own (`Grid::rebuild`).
            let q = world.bodies[sighting.id as usize].pos();
            (*dy, *dx) = (q[1] - p[1], q[0] - p[0]);
        }
        let mut azimuths = [0.0; MAX_VISIBLE_ROBOTS];
        azimuths_many(&dys[..seen], &dxs[..seen], &mut azimuths[..seen]);
        for (sighting, &az) in out.robots[..seen].iter_mut().zip(&azimuths) {
            sighting.azimuth = az;
        }
    }
    for (slot, h) in out.rays.iter_mut().zip(&hit).take(n_rays) {
        *slot = (h - r).max(0.0).min(ray_range);
    }
    out.ray_count = n_rays as u32;

    // Goals whose centre is within the sensing range, nearest first.
    let sense2 = params.goal_sense_range * params.goal_sense_range;
    let mut sensed = 0usize;
    for g in &world.arena.goals {
        let (dx, dy) = (g.x - p[0], g.y - p[1]);
        let d2 = dx * dx + dy * dy;
        if d2 > sense2 {
            continue;
        }
        if params.occlusion && hidden(p, [g.x, g.y]) {
            continue;
        }
        let sighting = GoalSighting {
            goal_type: g.goal_type,
            _pad: 0,
            azimuth: azimuth(dy, dx),
            distance: d2.sqrt(),
        };
        insert_sorted(&mut out.goals, &mut sensed, sighting, |s| s.distance);
    }
    out.goal_count = sensed as u32;
}

/// Inserts `item` into the first `*len` slots of `slots`, kept sorted by `key` (ties keep arrival
/// order); when the array is full the farthest item falls off.
#[inline]
fn insert_sorted<T: Copy, const N: usize>(
    slots: &mut [T; N],
    len: &mut usize,
    item: T,
    key: impl Fn(&T) -> f64,
) {
    insert_sorted_by(slots, len, item, |a, b| key(a) > key(b));
}

/// Inserts `item` into the first `*len` slots of `slots`, kept sorted: `after(a, b)` says `a` goes
/// after `b` (items neither after the other keep arrival order); when the array is full the last
/// item falls off.
#[inline]
fn insert_sorted_by<T: Copy, const N: usize>(
    slots: &mut [T; N],
    len: &mut usize,
    item: T,
    after: impl Fn(&T, &T) -> bool,
) {
    let mut pos = *len;
    while pos > 0 && after(&slots[pos - 1], &item) {
        pos -= 1;
    }
    if pos >= N {
        return;
    }
    let end = if *len < N { *len } else { N - 1 };
    let mut i = end;
    while i > pos {
        slots[i] = slots[i - 1];
        i -= 1;
    }
    slots[pos] = item;
    if *len < N {
        *len += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::insert_sorted;

    #[test]
    fn insertion_keeps_the_nearest_in_order() {
        let mut slots = [(0u32, 0.0f64); 3];
        let mut len = 0;
        for (id, d) in [(0, 5.0), (1, 1.0), (2, 3.0), (3, 1.0), (4, 0.5), (5, 9.0)] {
            insert_sorted(&mut slots, &mut len, (id, d), |s| s.1);
        }
        assert_eq!(len, 3);
        assert_eq!(slots, [(4, 0.5), (1, 1.0), (3, 1.0)]);
    }
}
