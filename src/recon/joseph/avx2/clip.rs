//! Slab clipping of eight rays of one driving axis at once: the planes of each ray whose
//! footprint row along z (axis b of x- and y-driven rays, the planes of z-driven ones)
//! lies in a slab's rows, exactly as [`super::super::rays::clip_to_slab`] finds them ray
//! by ray.

use super::super::{Ray, LANES};
use std::arch::x86_64::*;

/// Steps of the exact search from the estimate before the group is left to the scalar
/// clipping (the estimate is off by at most one plane but where the ray runs nearly
/// along a row).
const SEARCH_STEPS: usize = 4;

/// Narrows eight rays of one driving axis to the planes whose footprint row along z is in
/// `k0..k1`, with the scalar clipping's result in every lane: rays outside the slab
/// become `(1, 0)`, rays inside it or empty are kept. Returns `false`, having changed
/// nothing, where some lane's search from its estimate did not settle within a few
/// planes (the caller then clips ray by ray).
///
/// Where x or y drives, the row of plane t is `(b0 + t · db) as i32` as the kernels
/// compute it; it is monotone in t, so the planes in the slab are one interval, whose
/// ends are the first plane where the row reaches the slab and the first where it
/// leaves it.
#[target_feature(enable = "avx2")]
pub(in crate::recon::joseph) fn clip_lanes(rays: &mut [Ray; LANES], k0: i32, k1: i32) -> bool {
    let lanes_f = |f: fn(&Ray) -> f32| {
        let v: [f32; LANES] = std::array::from_fn(|i| f(&rays[i]));
        // SAFETY: an unaligned load from a local array of eight f32.
        unsafe { _mm256_loadu_ps(v.as_ptr()) }
    };
    let lanes_i = |f: fn(&Ray) -> i32| {
        let v: [i32; LANES] = std::array::from_fn(|i| f(&rays[i]));
        // SAFETY: an unaligned load from a local array of eight i32.
        unsafe { _mm256_loadu_si256(v.as_ptr() as *const __m256i) }
    };
    let (lo, hi) = (lanes_i(|r| r.t_lo), lanes_i(|r| r.t_hi));
    if rays[0].axis == 2 {
        // z drives: the rows are the planes.
        clip_planes(rays, lo, hi, k0, k1);
        return true;
    }
    let (b0, db) = (lanes_f(|r| r.b0), lanes_f(|r| r.db));
    let row = |t: __m256i| {
        _mm256_cvttps_epi32(_mm256_add_ps(b0, _mm256_mul_ps(_mm256_cvtepi32_ps(t), db)))
    };
    let (kv0, kv1) = (_mm256_set1_epi32(k0), _mm256_set1_epi32(k1));
    let ge = |x: __m256i, y: __m256i| _mm256_xor_si256(_mm256_cmpgt_epi32(y, x), ones());
    let nonempty = ge(hi, lo);
    let (r_lo, r_hi) = (row(lo), row(hi));
    let (z_min, z_max) = (_mm256_min_epi32(r_lo, r_hi), _mm256_max_epi32(r_lo, r_hi));
    let outside = _mm256_and_si256(
        nonempty,
        _mm256_or_si256(_mm256_cmpgt_epi32(kv0, z_max), ge(z_min, kv1)),
    );
    let inside = _mm256_and_si256(
        nonempty,
        _mm256_and_si256(ge(z_min, kv0), _mm256_cmpgt_epi32(kv1, z_max)),
    );
    let cut = _mm256_andnot_si256(_mm256_or_si256(outside, inside), nonempty);
    let (mut t_lo, mut t_hi) = (lo, hi);
    if _mm256_movemask_epi8(cut) != 0 {
        // Rising rows enter at k0 and leave at k1, falling ones the other way round; the
        // predicate "past z" of a plane is row >= z for rising rows, row < z for falling.
        let rising = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(db, _mm256_setzero_ps()));
        let enter = _mm256_blendv_epi8(kv1, kv0, rising);
        let leave = _mm256_blendv_epi8(kv0, kv1, rising);
        let end = _mm256_add_epi32(hi, _mm256_set1_epi32(1));
        let past = |t: __m256i, z: __m256i| {
            _mm256_xor_si256(ge(row(t), z), _mm256_xor_si256(rising, ones()))
        };
        // The first plane of lo..=hi past z (hi + 1 if none), or None if a lane in `cut`
        // did not settle.
        let first = |z: __m256i| -> Option<__m256i> {
            let estimate = _mm256_div_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(z), b0), db);
            // Truncation (the search makes it exact); non-finite or huge estimates give
            // i32::MIN, clamped to lo.
            let mut t = _mm256_cvttps_epi32(estimate);
            t = _mm256_min_epi32(_mm256_max_epi32(t, lo), end);
            for _ in 0..SEARCH_STEPS {
                let at_end = _mm256_cmpeq_epi32(t, end);
                let at_lo = _mm256_cmpeq_epi32(t, lo);
                let here = _mm256_or_si256(at_end, past(t, z));
                let one = _mm256_set1_epi32(1);
                let before = _mm256_andnot_si256(at_lo, past(_mm256_sub_epi32(t, one), z));
                let down = _mm256_and_si256(cut, before);
                let up = _mm256_andnot_si256(here, cut);
                if _mm256_movemask_epi8(_mm256_or_si256(down, up)) == 0 {
                    return Some(t);
                }
                // down: t - 1; up: t + 1 (never both: past is monotone).
                t = _mm256_add_epi32(
                    t,
                    _mm256_sub_epi32(_mm256_and_si256(up, one), _mm256_and_si256(down, one)),
                );
            }
            None
        };
        let (Some(a), Some(b)) = (first(enter), first(leave)) else {
            return false;
        };
        let b = _mm256_sub_epi32(b, _mm256_set1_epi32(1));
        t_lo = _mm256_blendv_epi8(t_lo, a, cut);
        t_hi = _mm256_blendv_epi8(t_hi, b, cut);
        // Cut lanes left empty become (1, 0), as outside ones.
        let emptied = _mm256_and_si256(cut, _mm256_cmpgt_epi32(t_lo, t_hi));
        t_lo = _mm256_blendv_epi8(t_lo, _mm256_set1_epi32(1), emptied);
        t_hi = _mm256_blendv_epi8(t_hi, _mm256_setzero_si256(), emptied);
    }
    t_lo = _mm256_blendv_epi8(t_lo, _mm256_set1_epi32(1), outside);
    t_hi = _mm256_blendv_epi8(t_hi, _mm256_setzero_si256(), outside);
    store(rays, t_lo, t_hi);
    true
}

/// The clipping of z-driven rays (planes `lo..=hi`, rows along z the planes themselves)
/// to `k0..k1`: the planes in the slab, and `(1, 0)` for rays outside it (empty ones
/// kept), as the scalar clipping.
#[target_feature(enable = "avx2")]
fn clip_planes(rays: &mut [Ray; LANES], lo: __m256i, hi: __m256i, k0: i32, k1: i32) {
    let (kv0, kv1) = (_mm256_set1_epi32(k0), _mm256_set1_epi32(k1));
    let empty = _mm256_cmpgt_epi32(lo, hi);
    let t_lo = _mm256_max_epi32(lo, kv0);
    let t_hi = _mm256_min_epi32(hi, _mm256_sub_epi32(kv1, _mm256_set1_epi32(1)));
    // Non-empty rays clamped to nothing lie outside the slab.
    let outside = _mm256_andnot_si256(empty, _mm256_cmpgt_epi32(t_lo, t_hi));
    let keep = |clamped: __m256i, original: __m256i, emptied: i32| {
        let v = _mm256_blendv_epi8(clamped, original, empty);
        _mm256_blendv_epi8(v, _mm256_set1_epi32(emptied), outside)
    };
    store(rays, keep(t_lo, lo, 1), keep(t_hi, hi, 0));
}

/// Writes the lanes' plane ranges back into the rays.
#[target_feature(enable = "avx2")]
fn store(rays: &mut [Ray; LANES], t_lo: __m256i, t_hi: __m256i) {
    let (mut out_lo, mut out_hi) = ([0i32; LANES], [0i32; LANES]);
    // SAFETY: unaligned stores into local arrays of eight i32.
    unsafe {
        _mm256_storeu_si256(out_lo.as_mut_ptr() as *mut __m256i, t_lo);
        _mm256_storeu_si256(out_hi.as_mut_ptr() as *mut __m256i, t_hi);
    }
    for ((ray, &l), &h) in rays.iter_mut().zip(&out_lo).zip(&out_hi) {
        (ray.t_lo, ray.t_hi) = (l, h);
    }
}

/// All bits set.
#[target_feature(enable = "avx2")]
#[inline]
fn ones() -> __m256i {
    _mm256_set1_epi32(-1)
}
