//! The AVX2 ray setup: four pixels at a time in f64 lanes, then rounding and end checks in
//! eight f32 lanes, with the scalar setup's IEEE operations.

use super::super::{FrameRays, Ray, LANES, OTHER_AXES};
use std::arch::x86_64::*;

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
pub(in crate::recon::joseph) unsafe fn rays(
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
    Some(super::super::rays::from_lanes(axis, &ends, &floats))
}
