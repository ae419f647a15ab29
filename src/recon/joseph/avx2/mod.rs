//! The AVX2 kernels: eight rays of a pixel line in 256-bit lanes.
//!
//! - Ray setup ([`setup`]): four pixels at a time in f64 lanes, then rounding and end checks in
//!   eight f32 lanes, all with the scalar setup's IEEE operations, so the rays are the
//!   scalar rays bit for bit.
//! - Forward: on each plane that all eight rays visit and whose footprints fit a window
//!   of 16 floats per volume row (rows b, b + 1 and, where some rays crossed into the next
//!   row, b + 2), the rows are loaded whole and the samples picked by permutes (one per
//!   sample where the footprints fit 9 floats); other planes use masked gathers.
//! - Back ([`back`]): on such planes, where the rays sit on consecutive voxels, each row's weights
//!   are added as 8 floats and one; else they are spread to their window positions (an
//!   `expand`: from a table of the common shapes, or built from a rank table and
//!   permutes, even and odd lanes apart where neighbours share a voxel) and each row
//!   window is added to memory once; other planes go ray by ray.

mod back;
mod clip;
mod setup;

pub(super) use back::back_rays;
pub(super) use clip::clip_lanes;
pub(super) use setup::rays;

use super::{Ray, LANES};
use std::arch::x86_64::*;

/// Per-lane constants of eight rays that share a driving axis.
pub(super) struct Lanes {
    pub a0: __m256,
    pub da: __m256,
    pub b0: __m256,
    pub db: __m256,
    pub t_lo: __m256i,
    pub t_hi: __m256i,
    /// Planes any lane visits: `first..=last` (empty when first > last).
    pub first: i32,
    pub last: i32,
    /// Planes every lane visits: `common_lo..=common_hi`.
    pub common_lo: i32,
    pub common_hi: i32,
}

#[target_feature(enable = "avx2")]
pub(super) fn load(rays: &[Ray; LANES]) -> Lanes {
    let lanes = |f: fn(&Ray) -> f32| {
        let mut v = [0.0f32; LANES];
        for (o, r) in v.iter_mut().zip(rays) {
            *o = f(r);
        }
        v
    };
    let (a0, da, b0, db) = (
        lanes(|r| r.a0),
        lanes(|r| r.da),
        lanes(|r| r.b0),
        lanes(|r| r.db),
    );
    let mut t_lo = [0i32; LANES];
    let mut t_hi = [0i32; LANES];
    let (mut first, mut last) = (i32::MAX, i32::MIN);
    let (mut common_lo, mut common_hi) = (i32::MIN, i32::MAX);
    for (lane, r) in rays.iter().enumerate() {
        t_lo[lane] = r.t_lo;
        t_hi[lane] = r.t_hi;
        if r.t_lo <= r.t_hi {
            first = first.min(r.t_lo);
            last = last.max(r.t_hi);
        }
        common_lo = common_lo.max(r.t_lo);
        common_hi = common_hi.min(r.t_hi);
    }
    // SAFETY: unaligned loads from local arrays of eight elements.
    unsafe {
        Lanes {
            a0: _mm256_loadu_ps(a0.as_ptr()),
            da: _mm256_loadu_ps(da.as_ptr()),
            b0: _mm256_loadu_ps(b0.as_ptr()),
            db: _mm256_loadu_ps(db.as_ptr()),
            t_lo: _mm256_loadu_si256(t_lo.as_ptr() as *const __m256i),
            t_hi: _mm256_loadu_si256(t_hi.as_ptr() as *const __m256i),
            first,
            last,
            common_lo,
            common_hi,
        }
    }
}

/// The planes before, in and after those every lane visits, in order.
fn plane_ranges(l: &Lanes) -> [std::ops::Range<i32>; 3] {
    let end = l.last + 1;
    let (lo, hi) = (l.common_lo.max(l.first), l.common_hi.min(l.last));
    [l.first..lo.min(end), lo..hi + 1, (hi + 1).max(lo)..end]
}

/// (ia, ib, fa, fb) of all lanes at plane `tf` (t as f32 in every lane), with the scalar
/// kernel's arithmetic.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn coords(l: &Lanes, tf: __m256) -> (__m256i, __m256i, __m256, __m256) {
    let a = _mm256_add_ps(l.a0, _mm256_mul_ps(tf, l.da));
    let b = _mm256_add_ps(l.b0, _mm256_mul_ps(tf, l.db));
    let ia = _mm256_cvttps_epi32(a);
    let ib = _mm256_cvttps_epi32(b);
    let fa = _mm256_sub_ps(a, _mm256_cvtepi32_ps(ia));
    let fb = _mm256_sub_ps(b, _mm256_cvtepi32_ps(ib));
    (ia, ib, fa, fb)
}

/// Bilinear interpolation of the four corner samples.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn bilinear(
    v00: __m256,
    v10: __m256,
    v01: __m256,
    v11: __m256,
    fa: __m256,
    fb: __m256,
) -> __m256 {
    let v0 = _mm256_add_ps(v00, _mm256_mul_ps(fa, _mm256_sub_ps(v10, v00)));
    let v1 = _mm256_add_ps(v01, _mm256_mul_ps(fa, _mm256_sub_ps(v11, v01)));
    _mm256_add_ps(v0, _mm256_mul_ps(fb, _mm256_sub_ps(v1, v0)))
}

/// The samples of all lanes at plane t; lanes outside their own plane range are
/// masked off (no load) and give 0.
///
/// # Safety
/// Every lane's footprint at its own planes must lie inside the volume at `p`.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) unsafe fn gather_sample(
    p: *const f32,
    l: &Lanes,
    t: i32,
    sd: usize,
    sb: usize,
) -> __m256 {
    let tv = _mm256_set1_epi32(t);
    let outside = _mm256_or_si256(
        _mm256_cmpgt_epi32(l.t_lo, tv),
        _mm256_cmpgt_epi32(tv, l.t_hi),
    );
    let mask = _mm256_castsi256_ps(_mm256_xor_si256(outside, _mm256_set1_epi32(-1)));
    let (ia, ib, fa, fb) = coords(l, _mm256_set1_ps(t as f32));
    let idx = _mm256_add_epi32(
        _mm256_add_epi32(ia, _mm256_mullo_epi32(ib, _mm256_set1_epi32(sb as i32))),
        _mm256_set1_epi32(t * sd as i32),
    );
    let zero = _mm256_setzero_ps();
    // SAFETY: only lanes inside their verified plane range load.
    unsafe {
        let v00 = _mm256_mask_i32gather_ps::<4>(zero, p, idx, mask);
        let v10 = _mm256_mask_i32gather_ps::<4>(zero, p.add(1), idx, mask);
        let v01 = _mm256_mask_i32gather_ps::<4>(zero, p.add(sb), idx, mask);
        let v11 = _mm256_mask_i32gather_ps::<4>(zero, p.add(sb + 1), idx, mask);
        bilinear(v00, v10, v01, v11, fa, fb)
    }
}

/// The lane sums times each ray's step length.
#[target_feature(enable = "avx2")]
pub(super) fn finish(acc: __m256, rays: &[Ray; LANES]) -> [f32; LANES] {
    let mut out = [0.0f32; LANES];
    // SAFETY: unaligned store into a local array of eight elements.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), acc) };
    for (o, r) in out.iter_mut().zip(rays) {
        *o *= r.weight_mm;
    }
    out
}

/// Where the eight lanes of one plane fall in a window of 16 floats per volume row: the
/// window of rows b and b + 1 (b + 2 where some lanes sit one row higher) starts at float
/// `start`; lane i's pair is at `rel[i]`, `rel[i] + 1` of rows `drow[i]`, `drow[i] + 1`
/// (counted from b); `up` has all bits set in the lanes with `drow` = 1, `any_up` says
/// whether there is one.
struct Window {
    start: usize,
    rel: __m256i,
    up: __m256,
    any_up: bool,
}

/// The window of eight lanes (all visiting plane t) with footprints (ia, ib), or `None`
/// where they do not fit one (spread over more than 14 voxels along a or 2 rows along b,
/// or lanes not in order along a). Its start derives from a lane's footprint, which the
/// ray setup verified in bounds, so the window starts inside the padded grid (at worst on
/// the last padding voxel of the previous row). Both kernels put their lanes in
/// increasing order along a (see `super::increasing`), so lane 0 is the minimum along a;
/// a lane below it fails the bounds check. `ROW`: the lanes are a stretch of one detector
/// row, whose image is straight, so an end lane is the minimum along b too; a sheared
/// pixel line zigzags along b by the rounding of its pixels and takes the minimum of all
/// lanes.
///
/// (Windows of four rows, for lanes on three rows, were built and measured: on the full
/// sphere (B1S) 2–3 % of planes need them, and they took 1.8 % of the back kernel's
/// instructions there but added 1.2 % on a circle (B1), and 3–7 % to the forward kernel's
/// from register pressure, with no gain in time; not kept.)
#[target_feature(enable = "avx2")]
#[inline]
fn window<const ROW: bool>(
    ia: __m256i,
    ib: __m256i,
    t: i32,
    sd: usize,
    sb: usize,
) -> Option<Window> {
    // Along b an end lane of a detector row is the minimum (verified below). The minima
    // stay in vector registers, broadcast (no round trip through scalars).
    let end_min = |v: __m256i| {
        let m = _mm256_min_epi32(v, _mm256_permutevar8x32_epi32(v, _mm256_set1_epi32(7)));
        _mm256_broadcastd_epi32(_mm256_castsi256_si128(m))
    };
    let all_min = |v: __m256i| {
        let m = _mm256_min_epi32(v, _mm256_shuffle_epi32::<0x4E>(v));
        let m = _mm256_min_epi32(m, _mm256_shuffle_epi32::<0xB1>(m));
        _mm256_min_epi32(m, _mm256_permute2x128_si256::<0x01>(m, m))
    };
    let a_min = _mm256_broadcastd_epi32(_mm256_castsi256_si128(ia));
    let b_min = if ROW { end_min(ib) } else { all_min(ib) };
    let rel = _mm256_sub_epi32(_mm256_sub_epi32(ia, a_min), _mm256_set1_epi32(-1));
    let drow = _mm256_sub_epi32(ib, b_min);
    // Unsigned bounds (a lane below the minimum wraps to a huge value): rel <= 14 and
    // drow <= 1 in every lane.
    let rel_ok = _mm256_cmpeq_epi32(
        _mm256_max_epu32(rel, _mm256_set1_epi32(14)),
        _mm256_set1_epi32(14),
    );
    let one = _mm256_set1_epi32(1);
    let drow_ok = _mm256_cmpeq_epi32(_mm256_max_epu32(drow, one), one);
    if _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_and_si256(rel_ok, drow_ok))) != 0xFF {
        return None;
    }
    let up = _mm256_castsi256_ps(_mm256_cmpeq_epi32(drow, one));
    Some(Window {
        start: (t as usize * sd + _mm256_cvtsi256_si32(b_min) as usize * sb)
            .wrapping_add((_mm256_cvtsi256_si32(a_min) - 1) as isize as usize),
        rel,
        up,
        any_up: _mm256_movemask_ps(up) != 0,
    })
}

/// The samples at window positions `rel` of a 16-float window (lo, hi): a permute of each
/// half and a blend by `high` (the lanes with rel >= 8).
#[target_feature(enable = "avx2")]
#[inline]
fn pick(lo: __m256, hi: __m256, rel: __m256i, high: __m256) -> __m256 {
    _mm256_blendv_ps(
        _mm256_permutevar8x32_ps(lo, rel),
        _mm256_permutevar8x32_ps(hi, rel),
        high,
    )
}

/// The bilinear sample of eight lanes from their window rows: `row(k)` gives the samples
/// at each lane's positions `rel` and `rel + 1` of row b + k.
#[target_feature(enable = "avx2")]
#[inline]
fn window_sample(
    w: &Window,
    fa: __m256,
    fb: __m256,
    row: impl Fn(usize) -> (__m256, __m256),
) -> __m256 {
    let (s00, s10) = row(0);
    let (s01, s11) = row(1);
    let (v00, v10, v01, v11) = if w.any_up {
        let (s02, s12) = row(2);
        (
            _mm256_blendv_ps(s00, s01, w.up),
            _mm256_blendv_ps(s10, s11, w.up),
            _mm256_blendv_ps(s01, s02, w.up),
            _mm256_blendv_ps(s11, s12, w.up),
        )
    } else {
        (s00, s10, s01, s11)
    };
    bilinear(v00, v10, v01, v11, fa, fb)
}

/// Line integrals of eight rays that share a driving axis. On each plane that every ray
/// visits and whose footprints fit a [`Window`], the rows are read as 16-float windows
/// and the samples picked by permutes (one per sample where the footprints fit 8 floats
/// per row, as for pixels about a voxel apart); other planes use masked gathers. The rays
/// should be in increasing order along a (see `super::increasing`): a window takes lane 0
/// as the lanes' minimum, and planes where it is not fall back to gathers.
///
/// # Safety
/// The CPU must support AVX2; every ray's planes must have their footprint inside
/// `padded` (as the ray setup guarantees), and `padded` must extend WINDOW_SLACK (>= 16)
/// floats past the grid.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn forward_rays<const ROW: bool>(
    padded: &[f32],
    rays: &[Ray; LANES],
    sd: usize,
    sb: usize,
) -> [f32; LANES] {
    let p = padded.as_ptr();
    let l = load(rays);
    let mut acc = _mm256_setzero_ps();
    let one = _mm256_set1_epi32(1);
    let seven = _mm256_set1_epi32(7);
    // SAFETY: the caller's guarantee; lanes outside their planes do not load.
    let gathered = |t: i32| unsafe { gather_sample(p, &l, t, sd, sb) };
    // SAFETY (both readers): the window starts inside the padded grid (see `window`);
    // rows b and b + 1 hold a lane's footprint, row b + 2 is read only when some lane's
    // footprint lies in rows b + 1 and b + 2; a row's reads end within 16 floats of the
    // window start, so at most WINDOW_SLACK floats past the grid.
    let windowed = |w: &Window, fa: __m256, fb: __m256| {
        let from_one = _mm256_sub_epi32(w.rel, one);
        if same_lanes(_mm256_min_epu32(from_one, seven), from_one) {
            // Positions 1..=8 (a lane below the end lanes may sit at 0): the 8 floats
            // from position 1 hold every lane's first sample, the 8 from position 2 its
            // second.
            window_sample(w, fa, fb, |k| unsafe {
                let at = p.add(w.start + 1 + k * sb);
                (
                    _mm256_permutevar8x32_ps(_mm256_loadu_ps(at), from_one),
                    _mm256_permutevar8x32_ps(_mm256_loadu_ps(at.add(1)), from_one),
                )
            })
        } else {
            let rel1 = _mm256_add_epi32(w.rel, one);
            let high = _mm256_castsi256_ps(_mm256_cmpgt_epi32(w.rel, seven));
            let high1 = _mm256_castsi256_ps(_mm256_cmpgt_epi32(rel1, seven));
            window_sample(w, fa, fb, |k| unsafe {
                let at = p.add(w.start + k * sb);
                let (lo, hi) = (_mm256_loadu_ps(at), _mm256_loadu_ps(at.add(8)));
                (pick(lo, hi, w.rel, high), pick(lo, hi, rel1, high1))
            })
        }
    };
    let [before, common, after] = plane_ranges(&l);
    for t in before {
        acc = _mm256_add_ps(acc, gathered(t));
    }
    // Plane numbers are small integers, exact in f32: counting in f32 lanes gives
    // `t as f32`.
    let mut tf = _mm256_set1_ps(common.start as f32);
    for t in common {
        let (ia, ib, fa, fb) = coords(&l, tf);
        tf = _mm256_add_ps(tf, _mm256_set1_ps(1.0));
        let sample = match window::<ROW>(ia, ib, t, sd, sb) {
            Some(w) => windowed(&w, fa, fb),
            None => gathered(t),
        };
        acc = _mm256_add_ps(acc, sample);
    }
    for t in after {
        acc = _mm256_add_ps(acc, gathered(t));
    }
    finish(acc, rays)
}

/// Whether two lane vectors are equal in every lane.
#[target_feature(enable = "avx2")]
#[inline]
fn same_lanes(x: __m256i, y: __m256i) -> bool {
    _mm256_movemask_epi8(_mm256_cmpeq_epi32(x, y)) == -1
}
