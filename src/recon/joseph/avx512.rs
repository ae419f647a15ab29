//! The ray setup of eight adjacent pixels of a detector row in AVX-512 lanes (f64), with
//! exactly the IEEE operations of the scalar `JosephProjector::ray`, so the rays are the
//! same bit for bit. Groups that need the scalar code's special cases (lanes with
//! different driving axes, a ray parallel to a plane of its driving axis, NaNs in the
//! clipping) are left to it.

use super::{FrameRays, Ray, LANES, OTHER_AXES};
use std::arch::x86_64::*;

/// `-x` (a sign flip, as the scalar negation).
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn neg(x: __m512d) -> __m512d {
    _mm512_castsi512_pd(_mm512_xor_si512(
        _mm512_castpd_si512(x),
        _mm512_set1_epi64(i64::MIN),
    ))
}

/// `|x|`.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn abs(x: __m512d) -> __m512d {
    _mm512_castsi512_pd(_mm512_and_si512(
        _mm512_castpd_si512(x),
        _mm512_set1_epi64(i64::MAX),
    ))
}

/// As the scalar `clip`, per lane; `None` where a lane's bounds come out NaN (the
/// scalar `max`/`min` treat NaN differently from the instructions).
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn clip(lo: &mut __m512d, hi: &mut __m512d, c0: __m512d, dc: __m512d, upper: f64) -> Option<()> {
    let zero = _mm512_setzero_pd();
    let upper = _mm512_set1_pd(upper);
    let flat = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(dc, zero);
    let inv = _mm512_div_pd(_mm512_set1_pd(1.0), dc);
    let t1 = _mm512_mul_pd(neg(c0), inv);
    let t2 = _mm512_mul_pd(_mm512_sub_pd(upper, c0), inv);
    let nan = _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(t1, t2);
    if nan & !flat != 0 {
        return None;
    }
    let rising = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(dc, zero);
    let tmin = _mm512_mask_blend_pd(rising, t2, t1);
    let tmax = _mm512_mask_blend_pd(rising, t1, t2);
    let new_lo = _mm512_max_pd(*lo, tmin);
    let new_hi = _mm512_min_pd(*hi, tmax);
    // dc == 0: the line keeps c0; empty unless 0 <= c0 <= upper.
    let within =
        _mm512_cmp_pd_mask::<_CMP_GE_OQ>(c0, zero) & _mm512_cmp_pd_mask::<_CMP_LE_OQ>(c0, upper);
    let out = flat & !within;
    *lo = _mm512_mask_blend_pd(flat, new_lo, *lo);
    *hi = _mm512_mask_blend_pd(flat, new_hi, *hi);
    *lo = _mm512_mask_blend_pd(out, *lo, _mm512_set1_pd(f64::INFINITY));
    *hi = _mm512_mask_blend_pd(out, *hi, _mm512_set1_pd(f64::NEG_INFINITY));
    Some(())
}

/// Lanes whose plane `t` has its footprint inside the padded grid, with the loop's
/// f32 arithmetic (`0 <= a` and `a as i32 <= na` is `a < na + 1` for a >= 0).
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
#[allow(clippy::too_many_arguments)]
fn inside(
    t: __m256i,
    a0: __m256,
    da: __m256,
    b0: __m256,
    db: __m256,
    a_end: __m256,
    b_end: __m256,
) -> __mmask8 {
    let tf = _mm256_cvtepi32_ps(t);
    let a = _mm256_add_ps(a0, _mm256_mul_ps(tf, da));
    let b = _mm256_add_ps(b0, _mm256_mul_ps(tf, db));
    let zero = _mm256_setzero_ps();
    _mm256_cmp_ps_mask::<_CMP_GE_OQ>(a, zero)
        & _mm256_cmp_ps_mask::<_CMP_LT_OQ>(a, a_end)
        & _mm256_cmp_ps_mask::<_CMP_GE_OQ>(b, zero)
        & _mm256_cmp_ps_mask::<_CMP_LT_OQ>(b, b_end)
}

/// The rays of pixels (col + lane, row), lane 0..8, or `None` where the scalar code
/// must do it.
///
/// # Safety
/// The CPU must support AVX2, AVX-512F and AVX-512VL.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
pub(super) unsafe fn rays(
    frame: &FrameRays,
    n: [usize; 3],
    voxel_mm: [f64; 3],
    col: usize,
    row: usize,
) -> Option<[Ray; LANES]> {
    let c = _mm512_add_pd(
        _mm512_set1_pd(col as f64),
        _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
    );
    let r = row as f64;
    let mut pixel = [_mm512_setzero_pd(); 3];
    for (i, p) in pixel.iter_mut().enumerate() {
        *p = _mm512_add_pd(
            _mm512_add_pd(
                _mm512_set1_pd(frame.origin[i]),
                _mm512_mul_pd(c, _mm512_set1_pd(frame.u[i])),
            ),
            _mm512_set1_pd(r * frame.v[i]),
        );
    }
    let mut start = pixel;
    let mut dir = [_mm512_setzero_pd(); 3];
    for i in 0..3 {
        if frame.cone {
            start[i] = _mm512_set1_pd(frame.source[i]);
            dir[i] = _mm512_sub_pd(pixel[i], start[i]);
        } else {
            dir[i] = _mm512_set1_pd(frame.direction[i]);
        }
    }
    let mag = [abs(dir[0]), abs(dir[1]), abs(dir[2])];
    let x_driven = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(mag[0], mag[1])
        & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(mag[0], mag[2]);
    let y_driven = !x_driven & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(mag[1], mag[2]);
    let axis = match (x_driven, y_driven) {
        (0xFF, _) => 0,
        (_, 0xFF) => 1,
        (0, 0) => 2,
        _ => return None,
    };
    let (ia, ib) = OTHER_AXES[axis];
    let zero = _mm512_setzero_pd();
    if _mm512_cmp_pd_mask::<_CMP_NEQ_OQ>(dir[axis], zero) != 0xFF {
        return None;
    }
    let inv = _mm512_div_pd(_mm512_set1_pd(1.0), dir[axis]);
    let da = _mm512_mul_pd(dir[ia], inv);
    let db = _mm512_mul_pd(dir[ib], inv);
    let a0 = _mm512_sub_pd(start[ia], _mm512_mul_pd(start[axis], da));
    let b0 = _mm512_sub_pd(start[ib], _mm512_mul_pd(start[axis], db));
    let mut lo = _mm512_set1_pd(1.0);
    let mut hi = _mm512_set1_pd(n[axis] as f64);
    clip(&mut lo, &mut hi, a0, da, n[ia] as f64 + 1.0)?;
    clip(&mut lo, &mut hi, b0, db, n[ib] as f64 + 1.0)?;
    if frame.cone {
        let t_source = start[axis];
        let t_pixel = _mm512_add_pd(start[axis], dir[axis]);
        if _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(t_source, t_pixel) != 0 {
            return None;
        }
        lo = _mm512_max_pd(lo, _mm512_min_pd(t_source, t_pixel));
        hi = _mm512_min_pd(hi, _mm512_max_pd(t_source, t_pixel));
    }
    let nonempty = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(lo, hi);
    let floor_lo = _mm512_cvttpd_epi32(lo);
    let below = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(_mm512_cvtepi32_pd(floor_lo), lo);
    let one = _mm256_set1_epi32(1);
    let mut t_lo = _mm256_mask_add_epi32(floor_lo, below, floor_lo, one);
    let mut t_hi = _mm512_cvttpd_epi32(hi);
    // Empty lanes: the scalar code's `empty` ray (planes 1..=0, all else zero).
    t_lo = _mm256_mask_blend_epi32(nonempty, one, t_lo);
    t_hi = _mm256_mask_blend_epi32(nonempty, _mm256_setzero_si256(), t_hi);
    let a0 = _mm256_maskz_mov_ps(nonempty, _mm512_cvtpd_ps(a0));
    let da = _mm256_maskz_mov_ps(nonempty, _mm512_cvtpd_ps(da));
    let b0 = _mm256_maskz_mov_ps(nonempty, _mm512_cvtpd_ps(b0));
    let db = _mm256_maskz_mov_ps(nonempty, _mm512_cvtpd_ps(db));
    let mut norm2 = zero;
    for (&d, &mm) in dir.iter().zip(&voxel_mm) {
        let d_mm = _mm512_mul_pd(d, _mm512_set1_pd(mm));
        norm2 = _mm512_add_pd(norm2, _mm512_mul_pd(d_mm, d_mm));
    }
    let weight = _mm512_cvtpd_ps(_mm512_mul_pd(_mm512_sqrt_pd(norm2), abs(inv)));
    let weight = _mm256_maskz_mov_ps(nonempty, weight);
    // Verify the ends with the loop's own f32 arithmetic, as the scalar code.
    let a_end = _mm256_set1_ps((n[ia] + 1) as f32);
    let b_end = _mm256_set1_ps((n[ib] + 1) as f32);
    loop {
        let bad = _mm256_cmp_epi32_mask::<_MM_CMPINT_LE>(t_lo, t_hi)
            & !inside(t_lo, a0, da, b0, db, a_end, b_end);
        if bad == 0 {
            break;
        }
        t_lo = _mm256_mask_add_epi32(t_lo, bad, t_lo, one);
    }
    loop {
        let bad = _mm256_cmp_epi32_mask::<_MM_CMPINT_LE>(t_lo, t_hi)
            & !inside(t_hi, a0, da, b0, db, a_end, b_end);
        if bad == 0 {
            break;
        }
        t_hi = _mm256_mask_sub_epi32(t_hi, bad, t_hi, one);
    }
    let mut lanes = [[0.0f32; LANES]; 5];
    let mut ends = [[0i32; LANES]; 2];
    // SAFETY: unaligned stores into local arrays of eight elements.
    unsafe {
        for (out, v) in lanes.iter_mut().zip([a0, da, b0, db, weight]) {
            _mm256_storeu_ps(out.as_mut_ptr(), v);
        }
        _mm256_storeu_si256(ends[0].as_mut_ptr() as *mut __m256i, t_lo);
        _mm256_storeu_si256(ends[1].as_mut_ptr() as *mut __m256i, t_hi);
    }
    Some(super::rays::from_lanes(axis, &ends, &lanes))
}
