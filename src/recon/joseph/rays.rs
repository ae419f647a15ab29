//! Ray setup: each detector pixel's ray in padded voxel coordinates, clipped to the grid
//! (and, for back projection, to a slab of it), with every plane it visits proven in
//! bounds.

use super::{FrameRays, Ray, LANES, OTHER_AXES};

/// The ray that visits no plane (`t_lo > t_hi`), all else zero.
pub(super) fn empty_ray(axis: usize) -> Ray {
    Ray {
        axis,
        t_lo: 1,
        t_hi: 0,
        ..Ray::default()
    }
}

/// The ray of pixel (col, row) of `frame`, clipped to a grid of `n` voxels of `voxel_mm`.
pub(super) fn ray(frame: &FrameRays, n: [usize; 3], voxel_mm: [f64; 3], col: i32, row: i32) -> Ray {
    let (c, r) = (col as f64, row as f64);
    let pixel = [
        frame.origin[0] + c * frame.u[0] + r * frame.v[0],
        frame.origin[1] + c * frame.u[1] + r * frame.v[1],
        frame.origin[2] + c * frame.u[2] + r * frame.v[2],
    ];
    let (start, dir) = if frame.cone {
        let s = frame.source;
        (s, [pixel[0] - s[0], pixel[1] - s[1], pixel[2] - s[2]])
    } else {
        (pixel, frame.direction)
    };
    let mag = [dir[0].abs(), dir[1].abs(), dir[2].abs()];
    let axis = if mag[0] >= mag[1] && mag[0] >= mag[2] {
        0
    } else if mag[1] >= mag[2] {
        1
    } else {
        2
    };
    if dir[axis] == 0.0 {
        return empty_ray(axis);
    }
    let (ia, ib) = OTHER_AXES[axis];
    let inv = 1.0 / dir[axis];
    let (da, db) = (dir[ia] * inv, dir[ib] * inv);
    let a0 = start[ia] - start[axis] * da;
    let b0 = start[ib] - start[axis] * db;
    // Real planes are 1..=n along the driving axis; the footprint [a, a + 1] must stay
    // inside the padded grid, i.e. 0 <= a < n_a + 1.
    let (mut lo, mut hi) = (1.0, n[axis] as f64);
    clip(&mut lo, &mut hi, a0, da, n[ia] as f64 + 1.0);
    clip(&mut lo, &mut hi, b0, db, n[ib] as f64 + 1.0);
    if frame.cone {
        // Only the segment source -> pixel, which spans t from start_d to pixel_d.
        let (t_source, t_pixel) = (start[axis], start[axis] + dir[axis]);
        lo = lo.max(t_source.min(t_pixel));
        hi = hi.min(t_source.max(t_pixel));
    }
    // NaN bounds (a degenerate ray) count as empty too.
    if lo
        .partial_cmp(&hi)
        .is_none_or(|o| o == std::cmp::Ordering::Greater)
    {
        return empty_ray(axis);
    }
    let dir_mm_norm = (0..3)
        .map(|i| (dir[i] * voxel_mm[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    finish(axis, lo, hi, [a0, da, b0, db], dir_mm_norm * inv.abs(), n)
}

/// The ray from its clipped plane range `lo..=hi` (1 <= lo <= hi <= n along `axis`), its
/// line `[a0, da, b0, db]` and its step length, all f64: the range rounded inwards, the
/// rest rounded to f32, and the ends checked with the loop's own f32 arithmetic.
pub(super) fn finish(
    axis: usize,
    lo: f64,
    hi: f64,
    line: [f64; 4],
    weight_mm: f64,
    n: [usize; 3],
) -> Ray {
    let [a0, da, b0, db] = line;
    // 1 <= lo <= hi <= n here, so truncation is floor and ceil costs one compare.
    let floor_lo = lo as i32;
    let mut ray = Ray {
        axis,
        t_lo: if (floor_lo as f64) < lo {
            floor_lo + 1
        } else {
            floor_lo
        },
        t_hi: hi as i32,
        a0: a0 as f32,
        da: da as f32,
        b0: b0 as f32,
        db: db as f32,
        weight_mm: weight_mm as f32,
    };
    // Verify the ends with the loop's own f32 arithmetic; monotonicity covers the rest
    // (`a0 + t * da` is monotone in t under IEEE rounding).
    let (ia, ib) = OTHER_AXES[axis];
    let (na, nb) = (n[ia] as i32, n[ib] as i32);
    let inside = |t: i32| {
        let tf = t as f32;
        let a = ray.a0 + tf * ray.da;
        let b = ray.b0 + tf * ray.db;
        a >= 0.0 && b >= 0.0 && (a as i32) <= na && (b as i32) <= nb
    };
    while ray.t_lo <= ray.t_hi && !inside(ray.t_lo) {
        ray.t_lo += 1;
    }
    while ray.t_lo <= ray.t_hi && !inside(ray.t_hi) {
        ray.t_hi -= 1;
    }
    ray
}

/// The rays of a vector setup's lanes: per lane the plane range `ends` (t_lo, t_hi) and
/// the line and step length `lanes` (a0, da, b0, db, weight_mm), all along `axis`.
#[cfg(target_arch = "x86_64")]
pub(super) fn from_lanes(
    axis: usize,
    ends: &[[i32; LANES]; 2],
    lanes: &[[f32; LANES]; 5],
) -> [Ray; LANES] {
    std::array::from_fn(|lane| Ray {
        axis,
        t_lo: ends[0][lane],
        t_hi: ends[1][lane],
        a0: lanes[0][lane],
        da: lanes[1][lane],
        b0: lanes[2][lane],
        db: lanes[3][lane],
        weight_mm: lanes[4][lane],
    })
}

/// Narrows `lo..=hi` (in t) to where `0 <= c0 + t * dc <= upper`.
#[inline(always)]
fn clip(lo: &mut f64, hi: &mut f64, c0: f64, dc: f64, upper: f64) {
    if dc == 0.0 {
        if !(c0 >= 0.0 && c0 <= upper) {
            *lo = f64::INFINITY;
            *hi = f64::NEG_INFINITY;
        }
        return;
    }
    let inv = 1.0 / dc;
    let t1 = -c0 * inv;
    let t2 = (upper - c0) * inv;
    let (tmin, tmax) = if dc > 0.0 { (t1, t2) } else { (t2, t1) };
    *lo = lo.max(tmin);
    *hi = hi.min(tmax);
}

/// The padded z index of the footprint's first row on plane t: z is the slowest axis of
/// both layouts, the b axis of x- and y-driven rays and the driving axis of z-driven ones.
/// Computed as the kernels compute it.
#[inline]
fn slab_row(ray: &Ray, t: i32) -> i32 {
    if ray.axis == 2 {
        t
    } else {
        // The ray's planes have 0 <= b < n_b + 1 (verified by `finish`): a truncation.
        (ray.b0 + t as f32 * ray.db) as i32
    }
}

/// The range of footprint rows along z (see [`slab_row`]) of a non-empty ray's planes.
pub(super) fn z_extent(ray: &Ray) -> Option<(i32, i32)> {
    if ray.t_lo > ray.t_hi {
        return None;
    }
    let (first, last) = (slab_row(ray, ray.t_lo), slab_row(ray, ray.t_hi));
    Some((first.min(last), first.max(last)))
}

/// Narrows the ray to the planes whose footprint row along z is in `k0..k1`. The row is
/// monotone in t and moves by at most one per plane (|db| <= 1 for the driving axis), so
/// these planes are one interval, found from an estimate with a few exact steps; every
/// plane of the ray belongs to exactly one slab of a partition.
pub(super) fn clip_to_slab(ray: &mut Ray, k0: i32, k1: i32) {
    let Some((z_min, z_max)) = z_extent(ray) else {
        return;
    };
    // Emptied rays keep their line: the back kernels order lanes by it.
    if z_max < k0 || z_min >= k1 {
        (ray.t_lo, ray.t_hi) = (1, 0);
        return;
    }
    if z_min >= k0 && z_max < k1 {
        return;
    }
    if ray.axis == 2 {
        ray.t_lo = ray.t_lo.max(k0);
        ray.t_hi = ray.t_hi.min(k1 - 1);
        return;
    }
    let (lo, hi) = (ray.t_lo, ray.t_hi);
    // The first plane in lo..=hi where `past(t)` holds (hi + 1 if none), for a predicate
    // that holds from some plane on, starting the search at the planes where b = `z`.
    let first = |z: i32, past: &dyn Fn(i32) -> bool| {
        // The ceiling of the estimate, in integer arithmetic (`f32::ceil` is a libm call on
        // baseline x86_64); the steps below make it exact.
        let estimate = (z as f32 - ray.b0) / ray.db;
        let mut t = if estimate.is_finite() {
            let trunc = estimate as i64;
            let ceil = trunc + ((trunc as f32) < estimate) as i64;
            ceil.clamp(lo as i64, hi as i64 + 1) as i32
        } else {
            lo
        };
        if t <= hi && past(t) {
            while t > lo && past(t - 1) {
                t -= 1;
            }
        } else {
            while t <= hi && !past(t) {
                t += 1;
            }
        }
        t
    };
    let row = |t: i32| slab_row(ray, t);
    let (t_lo, t_hi) = if ray.db > 0.0 {
        (
            first(k0, &|t| row(t) >= k0),
            first(k1, &|t| row(t) >= k1) - 1,
        )
    } else {
        (first(k1, &|t| row(t) < k1), first(k0, &|t| row(t) < k0) - 1)
    };
    (ray.t_lo, ray.t_hi) = if t_lo <= t_hi { (t_lo, t_hi) } else { (1, 0) };
}
