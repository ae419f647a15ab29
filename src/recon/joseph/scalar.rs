//! The scalar kernels: one ray at a time, on every CPU (and the reference the vector
//! kernels are tested against).

use super::Ray;

/// Bilinear footprint at plane t of a ray: base index (axis a has stride 1) and the two
/// fractions.
#[inline(always)]
pub(super) fn footprint(ray: &Ray, t: i32, sd: usize, sb: usize) -> (usize, f32, f32) {
    let tf = t as f32;
    let a = ray.a0 + tf * ray.da;
    let b = ray.b0 + tf * ray.db;
    // SAFETY: the ray setup verified 0 <= a < n_a + 1 (same for b) for every
    // plane of the ray, so the conversion cannot overflow.
    let (ia, ib) = unsafe { (a.to_int_unchecked::<i32>(), b.to_int_unchecked::<i32>()) };
    let fa = a - ia as f32;
    let fb = b - ib as f32;
    (t as usize * sd + ia as usize + ib as usize * sb, fa, fb)
}

/// The line integral of one ray through a padded volume.
pub(super) fn forward_ray(padded: &[f32], ray: &Ray, sd: usize, sb: usize) -> f32 {
    let sample = |t: i32| {
        let (base, fa, fb) = footprint(ray, t, sd, sb);
        debug_assert!(base + 1 + sb < padded.len());
        // SAFETY: the ray setup verified that every plane in t_lo..=t_hi has its
        // footprint inside the padded grid, which `padded` spans.
        let (v00, v10, v01, v11) = unsafe {
            (
                *padded.get_unchecked(base),
                *padded.get_unchecked(base + 1),
                *padded.get_unchecked(base + sb),
                *padded.get_unchecked(base + 1 + sb),
            )
        };
        let v0 = v00 + fa * (v10 - v00);
        let v1 = v01 + fa * (v11 - v01);
        v0 + fb * (v1 - v0)
    };
    // Two accumulators halve the dependency chain of the sum.
    let (mut even, mut odd) = (0.0f32, 0.0f32);
    let mut t = ray.t_lo;
    while t < ray.t_hi {
        even += sample(t);
        odd += sample(t + 1);
        t += 2;
    }
    if t == ray.t_hi {
        even += sample(t);
    }
    (even + odd) * ray.weight_mm
}

/// Adds `value` times the ray's weights into the padded volume at `p` (the transpose of
/// [`forward_ray`]).
///
/// # Safety
/// `p` must be a padded volume whose footprints the ray setup verified for this ray; no
/// other thread may write the planes the ray touches.
pub(super) unsafe fn back_ray(p: *mut f32, ray: &Ray, value: f32, sd: usize, sb: usize) {
    let r = value * ray.weight_mm;
    for t in ray.t_lo..=ray.t_hi {
        // SAFETY: as in `forward_ray`, the footprint is in bounds for every plane.
        unsafe { scatter_plane(p, ray, r, t, sd, sb) };
    }
}

/// Adds `r` (value × step length) bilinearly into the ray's footprint on plane `t`.
///
/// # Safety
/// `t` must be one of the ray's planes (`t_lo..=t_hi`) of the padded volume at `p`, whose
/// footprint is then in bounds.
#[inline(always)]
pub(super) unsafe fn scatter_plane(p: *mut f32, ray: &Ray, r: f32, t: i32, sd: usize, sb: usize) {
    let (base, fa, fb) = footprint(ray, t, sd, sb);
    let rb1 = r * fb;
    let rb0 = r - rb1;
    let w10 = rb0 * fa;
    let w11 = rb1 * fa;
    // SAFETY: the caller guarantees the footprint is in bounds. (Wrapping offsets: `p` may
    // be a halo buffer's base shifted back to the volume's origin, see `Halo`.)
    unsafe {
        *p.wrapping_add(base) += rb0 - w10;
        *p.wrapping_add(base + 1) += w10;
        *p.wrapping_add(base + sb) += rb1 - w11;
        *p.wrapping_add(base + 1 + sb) += w11;
    }
}
