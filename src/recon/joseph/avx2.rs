//! The AVX2 kernels: eight rays of a detector row in 256-bit lanes.
//!
//! - Ray setup: four pixels at a time in f64 lanes, then rounding and end checks in
//!   eight f32 lanes, all with the scalar setup's IEEE operations, so the rays are the
//!   scalar rays bit for bit.
//! - Forward: on each plane that all eight rays visit and whose footprints fit a window
//!   of 16 floats per volume row (rows b, b + 1 and, where some rays crossed into the next
//!   row, b + 2), the rows are loaded whole and the samples picked by permutes (one per
//!   sample where the footprints fit 9 floats); other planes use masked gathers.
//! - Back: on such planes, where the rays sit on consecutive voxels, each row's weights
//!   are added as 8 floats and one; else they are spread to their window positions (an
//!   `expand`: from a table of the common shapes, or built from a rank table and
//!   permutes, even and odd lanes apart where neighbours share a voxel) and each row
//!   window is added to memory once; other planes go ray by ray.

use super::{FrameRays, Ray, LANES, OTHER_AXES};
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

/// `-x` (a sign flip, as the scalar negation).
#[target_feature(enable = "avx2")]
#[inline]
fn neg(x: __m256d) -> __m256d {
    _mm256_xor_pd(x, _mm256_set1_pd(-0.0))
}

/// `|x|`.
#[target_feature(enable = "avx2")]
#[inline]
fn abs(x: __m256d) -> __m256d {
    _mm256_andnot_pd(_mm256_set1_pd(-0.0), x)
}

/// As the scalar `clip`, per lane; `None` where a lane's bounds come out NaN (the scalar
/// `max`/`min` treat NaN differently from the instructions).
#[target_feature(enable = "avx2")]
#[inline]
fn clip(lo: &mut __m256d, hi: &mut __m256d, c0: __m256d, dc: __m256d, upper: f64) -> Option<()> {
    let zero = _mm256_setzero_pd();
    let upper = _mm256_set1_pd(upper);
    let flat = _mm256_cmp_pd::<_CMP_EQ_OQ>(dc, zero);
    let inv = _mm256_div_pd(_mm256_set1_pd(1.0), dc);
    let t1 = _mm256_mul_pd(neg(c0), inv);
    let t2 = _mm256_mul_pd(_mm256_sub_pd(upper, c0), inv);
    let nan = _mm256_cmp_pd::<_CMP_UNORD_Q>(t1, t2);
    if _mm256_movemask_pd(_mm256_andnot_pd(flat, nan)) != 0 {
        return None;
    }
    let rising = _mm256_cmp_pd::<_CMP_GT_OQ>(dc, zero);
    let tmin = _mm256_blendv_pd(t2, t1, rising);
    let tmax = _mm256_blendv_pd(t1, t2, rising);
    let new_lo = _mm256_max_pd(*lo, tmin);
    let new_hi = _mm256_min_pd(*hi, tmax);
    // dc == 0: the line keeps c0; empty unless 0 <= c0 <= upper.
    let within = _mm256_and_pd(
        _mm256_cmp_pd::<_CMP_GE_OQ>(c0, zero),
        _mm256_cmp_pd::<_CMP_LE_OQ>(c0, upper),
    );
    let out = _mm256_andnot_pd(within, flat);
    *lo = _mm256_blendv_pd(new_lo, *lo, flat);
    *hi = _mm256_blendv_pd(new_hi, *hi, flat);
    *lo = _mm256_blendv_pd(*lo, _mm256_set1_pd(f64::INFINITY), out);
    *hi = _mm256_blendv_pd(*hi, _mm256_set1_pd(f64::NEG_INFINITY), out);
    Some(())
}

/// The f64 setup of four rays that share a driving axis, before rounding to f32.
struct Half {
    axis: usize,
    /// Clipped plane range (empty where lo > hi or NaN).
    lo: __m256d,
    hi: __m256d,
    /// The line: a0, da, b0, db.
    line: [__m256d; 4],
    weight_mm: __m256d,
}

/// The f64 setup of the four pixels (c, r) of the lanes, with the scalar setup's IEEE
/// operations, or `None` where the scalar code must do it (mixed driving axes, a ray
/// parallel to a plane of its driving axis, NaNs in the clipping).
#[target_feature(enable = "avx2")]
fn half(
    frame: &FrameRays,
    n: [usize; 3],
    voxel_mm: [f64; 3],
    c: __m256d,
    r: __m256d,
) -> Option<Half> {
    let mut pixel = [_mm256_setzero_pd(); 3];
    for (i, p) in pixel.iter_mut().enumerate() {
        *p = _mm256_add_pd(
            _mm256_add_pd(
                _mm256_set1_pd(frame.origin[i]),
                _mm256_mul_pd(c, _mm256_set1_pd(frame.u[i])),
            ),
            _mm256_mul_pd(r, _mm256_set1_pd(frame.v[i])),
        );
    }
    let mut start = pixel;
    let mut dir = [_mm256_setzero_pd(); 3];
    for i in 0..3 {
        if frame.cone {
            start[i] = _mm256_set1_pd(frame.source[i]);
            dir[i] = _mm256_sub_pd(pixel[i], start[i]);
        } else {
            dir[i] = _mm256_set1_pd(frame.direction[i]);
        }
    }
    let mag = [abs(dir[0]), abs(dir[1]), abs(dir[2])];
    let x_driven = _mm256_movemask_pd(_mm256_and_pd(
        _mm256_cmp_pd::<_CMP_GE_OQ>(mag[0], mag[1]),
        _mm256_cmp_pd::<_CMP_GE_OQ>(mag[0], mag[2]),
    ));
    let y_driven = !x_driven & _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(mag[1], mag[2]));
    let axis = match (x_driven, y_driven & 0xF) {
        (0xF, _) => 0,
        (_, 0xF) => 1,
        (0, 0) => 2,
        _ => return None,
    };
    let (ia, ib) = OTHER_AXES[axis];
    let zero = _mm256_setzero_pd();
    if _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_OQ>(dir[axis], zero)) != 0xF {
        return None;
    }
    let inv = _mm256_div_pd(_mm256_set1_pd(1.0), dir[axis]);
    let da = _mm256_mul_pd(dir[ia], inv);
    let db = _mm256_mul_pd(dir[ib], inv);
    let a0 = _mm256_sub_pd(start[ia], _mm256_mul_pd(start[axis], da));
    let b0 = _mm256_sub_pd(start[ib], _mm256_mul_pd(start[axis], db));
    let mut lo = _mm256_set1_pd(1.0);
    let mut hi = _mm256_set1_pd(n[axis] as f64);
    clip(&mut lo, &mut hi, a0, da, n[ia] as f64 + 1.0)?;
    clip(&mut lo, &mut hi, b0, db, n[ib] as f64 + 1.0)?;
    if frame.cone {
        let t_source = start[axis];
        let t_pixel = _mm256_add_pd(start[axis], dir[axis]);
        if _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_UNORD_Q>(t_source, t_pixel)) != 0 {
            return None;
        }
        lo = _mm256_max_pd(lo, _mm256_min_pd(t_source, t_pixel));
        hi = _mm256_min_pd(hi, _mm256_max_pd(t_source, t_pixel));
    }
    let mut norm2 = zero;
    for (&d, &mm) in dir.iter().zip(&voxel_mm) {
        let d_mm = _mm256_mul_pd(d, _mm256_set1_pd(mm));
        norm2 = _mm256_add_pd(norm2, _mm256_mul_pd(d_mm, d_mm));
    }
    Some(Half {
        axis,
        lo,
        hi,
        line: [a0, da, b0, db],
        weight_mm: _mm256_mul_pd(_mm256_sqrt_pd(norm2), abs(inv)),
    })
}

/// All bits set in the lanes whose bit is set in `bits`.
#[target_feature(enable = "avx2")]
#[inline]
fn lanes_of(bits: i32) -> __m256i {
    let each = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(bits), each), each)
}

/// Two f64 halves as eight f32 lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn to_f32(lo: __m256d, hi: __m256d) -> __m256 {
    _mm256_set_m128(_mm256_cvtpd_ps(hi), _mm256_cvtpd_ps(lo))
}

/// Lanes whose plane `t` has its footprint inside the padded grid, with the loop's f32
/// arithmetic (`0 <= a` and `a as i32 <= n_a` is `a < n_a + 1` for a >= 0).
#[target_feature(enable = "avx2")]
#[inline]
fn inside(t: __m256i, line: [__m256; 4], a_end: __m256, b_end: __m256) -> __m256i {
    let [a0, da, b0, db] = line;
    let tf = _mm256_cvtepi32_ps(t);
    let a = _mm256_add_ps(a0, _mm256_mul_ps(tf, da));
    let b = _mm256_add_ps(b0, _mm256_mul_ps(tf, db));
    let zero = _mm256_setzero_ps();
    let ok = _mm256_and_ps(
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(a, zero),
            _mm256_cmp_ps::<_CMP_LT_OQ>(a, a_end),
        ),
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(b, zero),
            _mm256_cmp_ps::<_CMP_LT_OQ>(b, b_end),
        ),
    );
    _mm256_castps_si256(ok)
}

/// The rays of pixels (cols[lane], rows[lane]), lane 0..8, bit for bit as the scalar setup
/// (rounding and end checks in f32 lanes with the scalar code's operations), or `None`
/// where the scalar code must do it.
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn rays(
    frame: &FrameRays,
    n: [usize; 3],
    voxel_mm: [f64; 3],
    cols: &[i32; LANES],
    rows: &[i32; LANES],
) -> Option<[Ray; LANES]> {
    // SAFETY: unaligned loads of four i32 from arrays of eight.
    let quad = |v: &[i32; LANES], at: usize| unsafe {
        _mm256_cvtepi32_pd(_mm_loadu_si128(v.as_ptr().add(at) as *const __m128i))
    };
    let low = half(frame, n, voxel_mm, quad(cols, 0), quad(rows, 0))?;
    let high = half(frame, n, voxel_mm, quad(cols, 4), quad(rows, 4))?;
    if low.axis != high.axis {
        return None;
    }
    let axis = low.axis;
    let (ia, ib) = OTHER_AXES[axis];
    // The scalar emptiness test (a NaN bound counts as empty too).
    let bits = |h: &Half| _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(h.lo, h.hi));
    let nonempty = lanes_of(bits(&low) | bits(&high) << 4);
    let ints = |f: fn(&Half) -> __m128i| _mm256_set_m128i(f(&high), f(&low));
    // 1 <= lo <= hi <= n in non-empty lanes, so truncation is floor, and ceil adds one
    // where the floor is below lo.
    let floor_lo = ints(|h| _mm256_cvttpd_epi32(h.lo));
    let below = |h: &Half| {
        _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(
            _mm256_cvtepi32_pd(_mm256_cvttpd_epi32(h.lo)),
            h.lo,
        ))
    };
    let one = _mm256_set1_epi32(1);
    let mut t_lo = _mm256_sub_epi32(floor_lo, lanes_of(below(&low) | below(&high) << 4));
    let mut t_hi = ints(|h| _mm256_cvttpd_epi32(h.hi));
    // Empty lanes: the scalar code's empty ray (planes 1..=0, all else zero).
    t_lo = _mm256_blendv_epi8(one, t_lo, nonempty);
    t_hi = _mm256_and_si256(t_hi, nonempty);
    let keep = _mm256_castsi256_ps(nonempty);
    let line: [__m256; 4] =
        [0, 1, 2, 3].map(|k| _mm256_and_ps(to_f32(low.line[k], high.line[k]), keep));
    let weight = _mm256_and_ps(to_f32(low.weight_mm, high.weight_mm), keep);
    // Verify the ends with the loop's own f32 arithmetic, as the scalar code.
    let a_end = _mm256_set1_ps((n[ia] + 1) as f32);
    let b_end = _mm256_set1_ps((n[ib] + 1) as f32);
    let open = |t_lo: __m256i, t_hi: __m256i| {
        _mm256_xor_si256(_mm256_cmpgt_epi32(t_lo, t_hi), _mm256_set1_epi32(-1))
    };
    loop {
        let bad = _mm256_andnot_si256(inside(t_lo, line, a_end, b_end), open(t_lo, t_hi));
        if _mm256_testz_si256(bad, bad) != 0 {
            break;
        }
        t_lo = _mm256_sub_epi32(t_lo, bad);
    }
    loop {
        let bad = _mm256_andnot_si256(inside(t_hi, line, a_end, b_end), open(t_lo, t_hi));
        if _mm256_testz_si256(bad, bad) != 0 {
            break;
        }
        t_hi = _mm256_add_epi32(t_hi, bad);
    }
    let mut floats = [[0.0f32; LANES]; 5];
    let mut ends = [[0i32; LANES]; 2];
    // SAFETY: unaligned stores into local arrays of eight elements.
    unsafe {
        for (out, v) in floats
            .iter_mut()
            .zip([line[0], line[1], line[2], line[3], weight])
        {
            _mm256_storeu_ps(out.as_mut_ptr(), v);
        }
        _mm256_storeu_si256(ends[0].as_mut_ptr() as *mut __m256i, t_lo);
        _mm256_storeu_si256(ends[1].as_mut_ptr() as *mut __m256i, t_hi);
    }
    let mut rays = [Ray::default(); LANES];
    for (lane, ray) in rays.iter_mut().enumerate() {
        *ray = Ray {
            axis,
            t_lo: ends[0][lane],
            t_hi: ends[1][lane],
            a0: floats[0][lane],
            da: floats[1][lane],
            b0: floats[2][lane],
            db: floats[3][lane],
            weight_mm: floats[4][lane],
        };
    }
    Some(rays)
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
/// the last padding voxel of the previous row). `ORDERED`: the lanes are in increasing
/// order along a (the back kernel's), so lane 0 is the minimum along a; a lane below it
/// fails the bounds check. `ROW`: the lanes are a stretch of one detector row, whose image
/// is straight, so an end lane is the minimum along b too; a sheared pixel line zigzags
/// along b by the rounding of its pixels and takes the minimum of all lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn window<const ORDERED: bool, const ROW: bool>(
    ia: __m256i,
    ib: __m256i,
    t: i32,
    sd: usize,
    sb: usize,
) -> Option<Window> {
    // Along a the lanes are in order (a pixel line's image runs along a), so an end lane
    // is the minimum (verified below). Both minima stay in vector registers, broadcast
    // (no round trip through scalars).
    let end_min = |v: __m256i| {
        let m = _mm256_min_epi32(v, _mm256_permutevar8x32_epi32(v, _mm256_set1_epi32(7)));
        _mm256_broadcastd_epi32(_mm256_castsi256_si128(m))
    };
    let all_min = |v: __m256i| {
        let m = _mm256_min_epi32(v, _mm256_shuffle_epi32::<0x4E>(v));
        let m = _mm256_min_epi32(m, _mm256_shuffle_epi32::<0xB1>(m));
        _mm256_min_epi32(m, _mm256_permute2x128_si256::<0x01>(m, m))
    };
    let a_min = if ORDERED {
        _mm256_broadcastd_epi32(_mm256_castsi256_si128(ia))
    } else {
        end_min(ia)
    };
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
/// per row, as for pixels about a voxel apart); other planes use masked gathers.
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
        let sample = match window::<false, ROW>(ia, ib, t, sd, sb) {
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

/// For each byte m and bit position p: the number of set bits of m below p, i.e. the
/// source lane of position p when lanes are spread to the set bits of m (an `expand`),
/// and whether bit p is set (all bits of the lane), as whole vectors to load.
#[repr(C, align(32))]
struct SpreadTable {
    ranks: [[i32; 8]; 256],
    keep: [[i32; 8]; 256],
}

static SPREAD_TABLE: SpreadTable = spread_table();

const fn spread_table() -> SpreadTable {
    let mut table = SpreadTable {
        ranks: [[0; 8]; 256],
        keep: [[0; 8]; 256],
    };
    let mut m = 0;
    while m < 256 {
        let (mut p, mut rank) = (0, 0);
        while p < 8 {
            table.ranks[m][p] = rank;
            let set = (m >> p & 1) as i32;
            table.keep[m][p] = -set;
            rank += set;
            p += 1;
        }
        m += 1;
    }
    table
}

/// How to spread packed lanes to the set bits of a 16-bit position mask, as the two
/// 8-float halves of a window: per half the source lanes and the positions kept.
#[derive(Clone, Copy)]
struct Spread {
    from: [__m256i; 2],
    keep: [__m256; 2],
}

#[target_feature(enable = "avx2,popcnt")]
#[inline]
fn spread(mask: u32) -> Spread {
    let half = |byte: u32, offset: i32| {
        let byte = byte as usize;
        // SAFETY: aligned loads of table rows of eight i32.
        let (ranks, keep) = unsafe {
            (
                _mm256_load_si256(SPREAD_TABLE.ranks[byte].as_ptr() as *const __m256i),
                _mm256_load_si256(SPREAD_TABLE.keep[byte].as_ptr() as *const __m256i),
            )
        };
        let from = _mm256_add_epi32(ranks, _mm256_set1_epi32(offset));
        (from, _mm256_castsi256_ps(keep))
    };
    let (lo, hi) = (mask & 0xFF, (mask >> 8) & 0xFF);
    let (from_lo, keep_lo) = half(lo, 0);
    let (from_hi, keep_hi) = half(hi, lo.count_ones() as i32);
    Spread {
        from: [from_lo, from_hi],
        keep: [keep_lo, keep_hi],
    }
}

/// Packed lanes `w` spread by `s`: the two window halves.
#[target_feature(enable = "avx2")]
#[inline]
fn apply(s: &Spread, w: __m256) -> [__m256; 2] {
    [0, 1].map(|h| _mm256_and_ps(_mm256_permutevar8x32_ps(w, s.from[h]), s.keep[h]))
}

/// A spread of eight lanes to the 16 positions of a window as table rows, per window half
/// (low, high): the source lanes and the positions kept, for `wa` at the lanes' positions
/// (rows 0, 1) and `wb` one voxel on (rows 2, 3).
#[repr(C, align(32))]
#[derive(Clone, Copy)]
struct Shape {
    from: [[i32; 8]; 4],
    keep: [[i32; 8]; 4],
}

/// The spreads of the distinct positions within 10 floats (lane 0 at 1, spans of up to 9
/// voxels: most planes whose lanes are not on consecutive voxels), read from a table rather
/// than built: lane i at `i + 1 + [i >= 8 - c1] + [i >= 8 - c2]`, at index `c1 * 8 + c2`
/// (0 <= c2 <= c1 <= 7: the lanes one voxel on, and those two on).
static SHAPES: [Shape; 64] = shapes();

const fn shapes() -> [Shape; 64] {
    let mut table = [Shape {
        from: [[0; 8]; 4],
        keep: [[0; 8]; 4],
    }; 64];
    let mut c1 = 0;
    while c1 < 8 {
        let mut c2 = 0;
        while c2 <= c1 {
            let mut mask = 0u32;
            let mut lane = 0;
            while lane < 8 {
                let rel = lane + 1 + (lane >= 8 - c1) as usize + (lane >= 8 - c2) as usize;
                mask |= 1 << rel;
                lane += 1;
            }
            table[c1 * 8 + c2] = shape(mask);
            c2 += 1;
        }
        c1 += 1;
    }
    table
}

/// The rows of position mask `mask` (for `wa`) and `mask << 1` (for `wb`), as [`spread`]
/// builds them: the source of a position is the number of set bits below it.
const fn shape(mask: u32) -> Shape {
    let mut rows = Shape {
        from: [[0; 8]; 4],
        keep: [[0; 8]; 4],
    };
    let mut k = 0;
    while k < 2 {
        let m = mask << k;
        let (mut p, mut rank) = (0, 0);
        while p < 16 {
            rows.from[2 * k + p / 8][p % 8] = rank;
            let set = (m >> p & 1) as i32;
            rows.keep[2 * k + p / 8][p % 8] = -set;
            rank += set;
            p += 1;
        }
        k += 1;
    }
    rows
}

/// The spreads of a table shape.
#[target_feature(enable = "avx2")]
#[inline]
fn shape_spreads(shape: &Shape) -> [Spread; 2] {
    // SAFETY: aligned loads of table rows of eight i32.
    let row = |rows: &[[i32; 8]; 4], k: usize| unsafe {
        _mm256_load_si256(rows[k].as_ptr() as *const __m256i)
    };
    [0, 1].map(|s| Spread {
        from: [row(&shape.from, 2 * s), row(&shape.from, 2 * s + 1)],
        keep: [
            _mm256_castsi256_ps(row(&shape.keep, 2 * s)),
            _mm256_castsi256_ps(row(&shape.keep, 2 * s + 1)),
        ],
    })
}

/// OR of `1 << rel[i]` over the lanes selected by `lanes` (all bits set in a lane).
#[target_feature(enable = "avx2")]
#[inline]
fn position_mask(rel: __m256i, lanes: __m256i) -> u32 {
    let bits = _mm256_and_si256(_mm256_sllv_epi32(_mm256_set1_epi32(1), rel), lanes);
    let x = _mm256_or_si256(bits, _mm256_shuffle_epi32::<0x4E>(bits));
    let x = _mm256_or_si256(x, _mm256_shuffle_epi32::<0xB1>(x));
    (_mm256_cvtsi256_si32(x) | _mm256_extract_epi32::<4>(x)) as u32
}

/// How a plane's lane weights go into the window: lanes in increasing order along a,
/// either all at distinct positions (one spread of all lanes, and one of the same lanes
/// one voxel on: a table [`Shape`] where there is one, else built), or with neighbours
/// sharing a position but no three (the even lanes and the odd lanes each spread apart).
#[allow(clippy::large_enum_variant)] // lives in registers for one plane; boxing would cost
#[derive(Clone, Copy)]
enum Placement {
    Shape(&'static Shape),
    Distinct([Spread; 2]),
    Split([Spread; 2], [Spread; 2]),
}

/// The placement of window positions `rel` (lanes in increasing order along a), or `None`
/// where three lanes share a position or the order does not hold.
#[target_feature(enable = "avx2,popcnt")]
#[inline]
fn placement(rel: __m256i) -> Option<Placement> {
    let next = _mm256_permutevar8x32_epi32(rel, _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 7));
    let rising = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(next, rel)));
    let pair = |m: u32| [spread(m), spread(m << 1)];
    if rising & 0x7F == 0x7F {
        // Rising: lane i sits `rel[i] - i - 1` voxels past consecutive, a count that does
        // not fall; lanes past by more than k are the last ones.
        let past = _mm256_sub_epi32(rel, _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8));
        let beyond = |k: i32| {
            let over = _mm256_cmpgt_epi32(past, _mm256_set1_epi32(k));
            _mm256_movemask_ps(_mm256_castsi256_ps(over)) as u32
        };
        if beyond(2) == 0 && beyond(0) & 1 == 0 {
            let (c1, c2) = (beyond(0).count_ones(), beyond(1).count_ones());
            return Some(Placement::Shape(&SHAPES[(c1 * 8 + c2) as usize & 63]));
        }
        return Some(Placement::Distinct(pair(position_mask(
            rel,
            _mm256_set1_epi32(-1),
        ))));
    }
    let falling = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(rel, next)));
    let next2 = _mm256_permutevar8x32_epi32(rel, _mm256_setr_epi32(2, 3, 4, 5, 6, 7, 7, 7));
    let rising2 = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(next2, rel)));
    if falling & 0x7F != 0 || rising2 & 0x3F != 0x3F {
        return None;
    }
    let even = _mm256_setr_epi32(-1, 0, -1, 0, -1, 0, -1, 0);
    let odd = _mm256_setr_epi32(0, -1, 0, -1, 0, -1, 0, -1);
    Some(Placement::Split(
        pair(position_mask(rel, even)),
        pair(position_mask(rel, odd)),
    ))
}

/// Whether two lane vectors are equal in every lane.
#[target_feature(enable = "avx2")]
#[inline]
fn same_lanes(x: __m256i, y: __m256i) -> bool {
    _mm256_movemask_epi8(_mm256_cmpeq_epi32(x, y)) == -1
}

/// One row window's weights: `wa` at the lanes' positions plus `wb` one voxel on.
#[target_feature(enable = "avx2")]
#[inline]
fn place(placement: &Placement, wa: __m256, wb: __m256) -> [__m256; 2] {
    let add = |x: [__m256; 2], y: [__m256; 2]| [0, 1].map(|h| _mm256_add_ps(x[h], y[h]));
    let both = |s: &[Spread; 2], wa: __m256, wb: __m256| add(apply(&s[0], wa), apply(&s[1], wb));
    match placement {
        Placement::Shape(shape) => both(&shape_spreads(shape), wa, wb),
        Placement::Distinct(s) => both(s, wa, wb),
        Placement::Split(even, odd) => {
            let evens = _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0);
            let odds = _mm256_setr_epi32(1, 3, 5, 7, 0, 0, 0, 0);
            let packed = |w: __m256, idx: __m256i| _mm256_permutevar8x32_ps(w, idx);
            add(
                both(even, packed(wa, evens), packed(wb, evens)),
                both(odd, packed(wa, odds), packed(wb, odds)),
            )
        }
    }
}

/// The corner weights of one plane, added row by row: `put(k, wa, wb)` adds `wa` at the
/// lanes' positions and `wb` one voxel on into row b + k (rows b and b + 1, and b + 2
/// where some lanes sit one row higher).
#[target_feature(enable = "avx2")]
#[inline]
fn add_rows(win: &Window, w: [__m256; 4], mut put: impl FnMut(usize, __m256, __m256)) {
    let [w00, w10, w01, w11] = w;
    if !win.any_up {
        put(0, w00, w10);
        put(1, w01, w11);
        return;
    }
    let up = win.up;
    put(0, _mm256_andnot_ps(up, w00), _mm256_andnot_ps(up, w10));
    put(
        1,
        _mm256_blendv_ps(w01, w00, up),
        _mm256_blendv_ps(w11, w10, up),
    );
    put(2, _mm256_and_ps(up, w01), _mm256_and_ps(up, w11));
}

/// Adds `values` times the weights of eight rays that share a driving axis, in increasing
/// order along a (see `super::increasing`), into the padded volume at `p` (the transpose
/// of [`forward_rays`]). On each plane that every ray visits and whose footprints fit a
/// [`Window`]: where the lanes sit on consecutive voxels (pixels about a voxel apart),
/// each row's weights are added as 8 floats and one; else, at a [`Placement`], each row's
/// weights are spread into a 16-float window and added to memory once; other planes go
/// ray by ray. Each voxel receives its lane sums with the same operations either way.
///
/// # Safety
/// As [`forward_rays`], for the volume at `p`, which is written (the windows are stored
/// back whole); no other thread may write the planes the rays touch (nor one plane on
/// either side, which the window stores may reach). The CPU must support POPCNT too.
#[target_feature(enable = "avx2,popcnt")]
pub(super) unsafe fn back_rays<const ROW: bool>(
    p: *mut f32,
    rays: &[Ray; LANES],
    values: &[f32; LANES],
    sd: usize,
    sb: usize,
) {
    let l = load(rays);
    let mut r = [0.0f32; LANES];
    for ((r, ray), &v) in r.iter_mut().zip(rays).zip(values) {
        *r = v * ray.weight_mm;
    }
    let ray_by_ray = |t: i32| {
        for (ray, &r) in rays.iter().zip(&r) {
            if t >= ray.t_lo && t <= ray.t_hi && r != 0.0 {
                // SAFETY: the ray's footprint at its own planes is in bounds.
                unsafe { super::scatter_plane(p, ray, r, t, sd, sb) };
            }
        }
    };
    // SAFETY: unaligned load from a local array of eight elements.
    let r_v = unsafe { _mm256_loadu_ps(r.as_ptr()) };
    let consecutive = _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8);
    // Lane i - 1 into lane i (lane 7 into lane 0), and lane 0 cleared.
    let back_one = _mm256_setr_epi32(7, 0, 1, 2, 3, 4, 5, 6);
    let not_first = _mm256_castsi256_ps(_mm256_setr_epi32(0, -1, -1, -1, -1, -1, -1, -1));
    // The placement depends on the window positions alone, which neighbouring planes
    // mostly share: it is rebuilt only where they change.
    // (Lanes never sit at position -1, so the first plane always builds one.)
    let mut cached_rel = _mm256_set1_epi32(-1);
    let mut cached: Option<Placement> = None;
    let [before, common, after] = plane_ranges(&l);
    before.for_each(ray_by_ray);
    // As in `forward_rays`: plane numbers counted in f32 lanes.
    let mut tf = _mm256_set1_ps(common.start as f32);
    for t in common {
        let (ia, ib, fa, fb) = coords(&l, tf);
        tf = _mm256_add_ps(tf, _mm256_set1_ps(1.0));
        let Some(win) = window::<true, ROW>(ia, ib, t, sd, sb) else {
            ray_by_ray(t);
            continue;
        };
        let rb1 = _mm256_mul_ps(r_v, fb);
        let rb0 = _mm256_sub_ps(r_v, rb1);
        let w10 = _mm256_mul_ps(rb0, fa);
        let w11 = _mm256_mul_ps(rb1, fa);
        let (w00, w01) = (_mm256_sub_ps(rb0, w10), _mm256_sub_ps(rb1, w11));
        let weights = [w00, w10, w01, w11];
        // SAFETY (both writers): as in `forward_rays`, the window starts inside the padded
        // grid and ends at most WINDOW_SLACK floats past it; row b + 2 is touched only
        // where some lane's footprint lies in it; the caller guarantees no other thread
        // writes here.
        if same_lanes(win.rel, consecutive) {
            // Position i + 1 gets wa[i] + wb[i - 1] (wa[0] + 0 at position 1), position 9
            // gets 0 + wb[7]: the sums the spread windows hold there.
            add_rows(&win, weights, |k, wa, wb| unsafe {
                let at = p.add(win.start + 1 + k * sb);
                let wb_on = _mm256_permutevar8x32_ps(wb, back_one);
                let v = _mm256_add_ps(wa, _mm256_and_ps(wb_on, not_first));
                _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v));
                let last = _mm_add_ss(_mm_setzero_ps(), _mm256_castps256_ps128(wb_on));
                *at.add(8) += _mm_cvtss_f32(last);
            });
            continue;
        }
        if !same_lanes(cached_rel, win.rel) {
            cached_rel = win.rel;
            cached = placement(win.rel);
        }
        let Some(placement) = cached.as_ref() else {
            ray_by_ray(t);
            continue;
        };
        add_rows(&win, weights, |k, wa, wb| unsafe {
            let v = place(placement, wa, wb);
            let at = p.add(win.start + k * sb);
            _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v[0]));
            let at = at.add(8);
            _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v[1]));
        });
    }
    after.for_each(ray_by_ray);
}
