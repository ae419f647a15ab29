//! Sixteen rays of a detector row in AVX-512 lanes: the per-plane bookkeeping
//! (coordinates, window position, address) is shared by twice as many rays as in the
//! eight-lane kernels, and each volume row is touched as one 32-float window.

use super::{Ray, LANES};
use std::arch::x86_64::*;

/// Rays per group.
pub(super) const WIDE: usize = 2 * LANES;

/// Per-lane constants of sixteen rays that share a driving axis (as `lanes::Lanes`).
struct Lanes {
    a0: __m512,
    da: __m512,
    b0: __m512,
    db: __m512,
    t_lo: __m512i,
    t_hi: __m512i,
    first: i32,
    last: i32,
    common_lo: i32,
    common_hi: i32,
}

#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn load(rays: &[Ray; WIDE]) -> Lanes {
    let lanes = |f: fn(&Ray) -> f32| {
        let mut v = [0.0f32; WIDE];
        for (o, r) in v.iter_mut().zip(rays) {
            *o = f(r);
        }
        // SAFETY: unaligned load from a local array of sixteen elements.
        unsafe { _mm512_loadu_ps(v.as_ptr()) }
    };
    let mut ends = [[0i32; WIDE]; 2];
    let (mut first, mut last) = (i32::MAX, i32::MIN);
    let (mut common_lo, mut common_hi) = (i32::MIN, i32::MAX);
    for (lane, r) in rays.iter().enumerate() {
        ends[0][lane] = r.t_lo;
        ends[1][lane] = r.t_hi;
        if r.t_lo <= r.t_hi {
            first = first.min(r.t_lo);
            last = last.max(r.t_hi);
        }
        common_lo = common_lo.max(r.t_lo);
        common_hi = common_hi.min(r.t_hi);
    }
    // SAFETY: unaligned loads from local arrays of sixteen elements.
    let (t_lo, t_hi) = unsafe {
        (
            _mm512_loadu_si512(ends[0].as_ptr() as *const __m512i),
            _mm512_loadu_si512(ends[1].as_ptr() as *const __m512i),
        )
    };
    Lanes {
        a0: lanes(|r| r.a0),
        da: lanes(|r| r.da),
        b0: lanes(|r| r.b0),
        db: lanes(|r| r.db),
        t_lo,
        t_hi,
        first,
        last,
        common_lo,
        common_hi,
    }
}

/// The lanes visiting plane t.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn active_lanes(l: &Lanes, t: i32) -> __mmask16 {
    if t >= l.common_lo && t <= l.common_hi {
        return 0xFFFF;
    }
    let tv = _mm512_set1_epi32(t);
    _mm512_cmple_epi32_mask(l.t_lo, tv) & _mm512_cmple_epi32_mask(tv, l.t_hi)
}

/// (ia, ib, fa, fb) of all lanes at plane t, with the scalar kernel's arithmetic.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn coords(l: &Lanes, t: i32) -> (__m512i, __m512i, __m512, __m512) {
    let tf = _mm512_set1_ps(t as f32);
    let a = _mm512_add_ps(l.a0, _mm512_mul_ps(tf, l.da));
    let b = _mm512_add_ps(l.b0, _mm512_mul_ps(tf, l.db));
    let ia = _mm512_cvttps_epi32(a);
    let ib = _mm512_cvttps_epi32(b);
    let fa = _mm512_sub_ps(a, _mm512_cvtepi32_ps(ia));
    let fb = _mm512_sub_ps(b, _mm512_cvtepi32_ps(ib));
    (ia, ib, fa, fb)
}

/// Lane 15.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn extract_last(v: __m512i) -> i32 {
    _mm_extract_epi32::<3>(_mm512_extracti32x4_epi32::<3>(v))
}

/// Where the active lanes of one plane fall in windows of 32 floats per volume row
/// (as the eight-lane `Window`, with positions `rel` up to 30).
struct Window {
    start: usize,
    rel: __m512i,
    drow: __m512i,
    up: __mmask16,
}

/// The window of the (non-empty) `active` lanes at plane t, or `None` where they
/// spread over more than 30 voxels along a or two rows along b. Its start derives
/// from an active lane's verified footprint, so it lies inside the padded grid.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn window(
    ia: __m512i,
    ib: __m512i,
    active: __mmask16,
    t: i32,
    sd: usize,
    sb: usize,
) -> Option<Window> {
    // Along a the lanes of a pixel line are in order, so with all lanes active an end lane
    // is the minimum (verified below); along b a sheared line's lanes zigzag by the
    // rounding of its pixels, so b takes the minimum of all active lanes.
    let a_min = if active == 0xFFFF {
        _mm512_cvtsi512_si32(ia).min(extract_last(ia))
    } else {
        _mm512_mask_reduce_min_epi32(active, ia)
    };
    let b_min = _mm512_mask_reduce_min_epi32(active, ib);
    let base = a_min - 1;
    let rel = _mm512_sub_epi32(ia, _mm512_set1_epi32(base));
    let drow = _mm512_sub_epi32(ib, _mm512_set1_epi32(b_min));
    let one = _mm512_set1_epi32(1);
    // Unsigned: a lane below the minimum would wrap to a huge value.
    let misfit = _mm512_mask_cmpgt_epu32_mask(active, rel, _mm512_set1_epi32(30))
        | _mm512_mask_cmpgt_epu32_mask(active, drow, one);
    if misfit != 0 {
        return None;
    }
    // base + 1 is an active lane's voxel of this plane and row b, so the window starts
    // at worst at the last padding voxel of the previous row (t >= 1, sd >= 1).
    Some(Window {
        start: (t as usize * sd + b_min as usize * sb).wrapping_add(base as isize as usize),
        rel,
        drow,
        up: _mm512_mask_cmpeq_epi32_mask(active, drow, one),
    })
}

/// Line integrals of sixteen rays that share a driving axis. On each plane where the
/// visiting lanes fit a [`Window`], rows b, b + 1 (and b + 2 where some lanes sit one
/// row higher) are loaded as 32-float windows and the samples picked by permutes;
/// other planes use masked gathers.
///
/// # Safety
/// The CPU must support AVX-512F/VL; every ray's planes must have their footprint
/// inside `padded`, and `padded` must extend WINDOW_SLACK (>= 32) floats past the grid.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
pub(super) unsafe fn forward_rays(
    padded: &[f32],
    rays: &[Ray; WIDE],
    sd: usize,
    sb: usize,
) -> [f32; WIDE] {
    let p = padded.as_ptr();
    let l = load(rays);
    let one = _mm512_set1_epi32(1);
    let zero = _mm512_setzero_ps();
    let mut acc = zero;
    for t in l.first..=l.last {
        let active = active_lanes(&l, t);
        if active == 0 {
            continue;
        }
        let (ia, ib, fa, fb) = coords(&l, t);
        let Some(w) = window(ia, ib, active, t, sd, sb) else {
            let idx = _mm512_add_epi32(
                _mm512_add_epi32(ia, _mm512_mullo_epi32(ib, _mm512_set1_epi32(sb as i32))),
                _mm512_set1_epi32(t * sd as i32),
            );
            // SAFETY: only active lanes load, at their own verified footprints.
            let s = unsafe {
                let g = |off: usize| _mm512_mask_i32gather_ps::<4>(zero, active, idx, p.add(off));
                bilinear(g(0), g(1), g(sb), g(sb + 1), fa, fb)
            };
            acc = _mm512_mask_add_ps(acc, active, acc, s);
            continue;
        };
        let rel1 = _mm512_add_epi32(w.rel, one);
        // SAFETY: the windows start inside the padded grid; rows b and b + 1 hold an
        // active lane's footprint, row b + 2 is read only when some active lane's
        // footprint lies in rows b + 1 and b + 2; each window ends at most 32 floats
        // past the grid.
        let row = |k: usize| unsafe {
            let at = p.add(w.start + k * sb);
            (_mm512_loadu_ps(at), _mm512_loadu_ps(at.add(16)))
        };
        let pick = |(lo, hi): (__m512, __m512)| {
            (
                _mm512_permutex2var_ps(lo, w.rel, hi),
                _mm512_permutex2var_ps(lo, rel1, hi),
            )
        };
        let (s00, s10) = pick(row(0));
        let (s01, s11) = pick(row(1));
        let (v00, v10, v01, v11) = if w.up == 0 {
            (s00, s10, s01, s11)
        } else {
            let (s02, s12) = pick(row(2));
            (
                _mm512_mask_blend_ps(w.up, s00, s01),
                _mm512_mask_blend_ps(w.up, s10, s11),
                _mm512_mask_blend_ps(w.up, s01, s02),
                _mm512_mask_blend_ps(w.up, s11, s12),
            )
        };
        // Inactive lanes may hold garbage (even NaN): masked off.
        acc = _mm512_mask_add_ps(acc, active, acc, bilinear(v00, v10, v01, v11, fa, fb));
    }
    let mut out = [0.0f32; WIDE];
    // SAFETY: unaligned store into a local array of sixteen elements.
    unsafe { _mm512_storeu_ps(out.as_mut_ptr(), acc) };
    for (o, r) in out.iter_mut().zip(rays) {
        *o *= r.weight_mm;
    }
    out
}

/// Adds `values` times the weights of sixteen rays that share a driving axis into the
/// padded volume at `p` (the transpose of [`forward_rays`]). On each plane where the visiting
/// lanes fit a 32-float window (as in the forward kernel) and lie at non-decreasing
/// positions in lane order (see `super::increasing`) with no three at one voxel, each row's weights are
/// placed into two registers by `expand` (lanes at one voxel merged first) and added
/// to memory once; other planes go lane by lane.
///
/// # Safety
/// As [`forward_rays`] for the volume at `p`, and the CPU must support POPCNT; the volume
/// is written (the windows are stored back whole), and no other thread may write the
/// planes the rays touch (nor one plane on either side).
#[target_feature(enable = "avx2,avx512f,avx512vl,popcnt")]
pub(super) unsafe fn back_rays(
    p: *mut f32,
    rays: &[Ray; WIDE],
    values: &[f32; WIDE],
    sd: usize,
    sb: usize,
) {
    let l = load(rays);
    let mut r = [0.0f32; WIDE];
    for ((r, ray), &v) in r.iter_mut().zip(rays).zip(values) {
        *r = v * ray.weight_mm;
    }

    let lane_by_lane = |t: i32| {
        for (ray, &r) in rays.iter().zip(&r) {
            if t < ray.t_lo || t > ray.t_hi || r == 0.0 {
                continue;
            }
            // SAFETY: the ray's footprint at its own planes is in bounds.
            unsafe { super::scatter_plane(p, ray, r, t, sd, sb) };
        }
    };
    // SAFETY: unaligned load from a local array of sixteen elements.
    let r_v = unsafe { _mm512_loadu_ps(r.as_ptr()) };
    let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let shift1 = _mm512_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 15);
    let shift2 = _mm512_setr_epi32(2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 15, 15);
    let one = _mm512_set1_epi32(1);
    for t in l.first..=l.last {
        let active = active_lanes(&l, t);
        if active == 0 {
            continue;
        }
        let (ia, ib, fa, fb) = coords(&l, t);
        let Some(win) = window(ia, ib, active, t, sd, sb) else {
            lane_by_lane(t);
            continue;
        };
        let mut w = corner_weights(active, r_v, fa, fb);
        // The active lanes packed to the front: n of them.
        let (mut rel, mut drow) = (win.rel, win.drow);
        // (The caller ordered the lanes by increasing position, checked below.)
        let n = active.count_ones() as i32;
        if active != 0xFFFF {
            rel = _mm512_maskz_compress_epi32(active, rel);
            drow = _mm512_maskz_compress_epi32(active, drow);
            w = w.map(|x| _mm512_maskz_compress_ps(active, x));
        }
        let valid: u32 = (1u32 << n) - 1;
        let up = if active == 0xFFFF {
            win.up
        } else {
            _mm512_mask_cmpeq_epi32_mask(valid as u16, drow, one)
        };
        let Some(shared) = shared_lanes(rel, valid, shift1, shift2) else {
            lane_by_lane(t);
            continue;
        };
        let leaders = valid as u16 & !(shared << 1);
        let bits = _mm512_maskz_sllv_epi32(valid as u16, one, rel);
        let m = _mm512_reduce_or_epi32(bits) as u32;
        let m1 = m << 1;
        let (m_lo, m_hi) = (m as u16, (m >> 16) as u16);
        let (m1_lo, m1_hi) = (m1 as u16, (m1 >> 16) as u16);
        let to_hi = _mm512_add_epi32(iota, _mm512_set1_epi32(m_lo.count_ones() as i32));
        let to_hi1 = _mm512_add_epi32(iota, _mm512_set1_epi32(m1_lo.count_ones() as i32));
        // One row's weights `wa` at the lanes' positions plus `wb` one voxel on, as the
        // two 16-float halves of the window.
        let place = |wa: __m512, wb: __m512| -> (__m512, __m512) {
            let (wa, wb) = if shared == 0 {
                (wa, wb)
            } else {
                let merge = |x: __m512| {
                    let x = _mm512_mask_add_ps(x, shared, x, _mm512_permutexvar_ps(shift1, x));
                    _mm512_maskz_compress_ps(leaders, x)
                };
                (merge(wa), merge(wb))
            };
            (
                _mm512_add_ps(
                    _mm512_maskz_expand_ps(m_lo, wa),
                    _mm512_maskz_expand_ps(m1_lo, wb),
                ),
                _mm512_add_ps(
                    _mm512_maskz_expand_ps(m_hi, _mm512_permutexvar_ps(to_hi, wa)),
                    _mm512_maskz_expand_ps(m1_hi, _mm512_permutexvar_ps(to_hi1, wb)),
                ),
            )
        };
        // SAFETY: as in `forward_rays`, the windows start inside the padded grid and
        // end at most 32 floats past it; row b + 2 is touched only where some active
        // lane's footprint lies in it; this thread owns the volume.
        let add_row = |k: usize, (lo, hi): (__m512, __m512)| unsafe {
            let at = p.wrapping_add(win.start + k * sb);
            _mm512_storeu_ps(at, _mm512_add_ps(_mm512_loadu_ps(at), lo));
            let at = at.wrapping_add(16);
            _mm512_storeu_ps(at, _mm512_add_ps(_mm512_loadu_ps(at), hi));
        };
        let [w00, w10, w01, w11] = w;
        if up == 0 {
            add_row(0, place(w00, w10));
            add_row(1, place(w01, w11));
        } else {
            let down = valid as u16 & !up;
            add_row(
                0,
                place(
                    _mm512_maskz_mov_ps(down, w00),
                    _mm512_maskz_mov_ps(down, w10),
                ),
            );
            add_row(
                1,
                place(
                    _mm512_mask_blend_ps(up, w01, w00),
                    _mm512_mask_blend_ps(up, w11, w10),
                ),
            );
            add_row(
                2,
                place(_mm512_maskz_mov_ps(up, w01), _mm512_maskz_mov_ps(up, w11)),
            );
        }
    }
}

/// The bilinear corner weights (w00, w10, w01, w11) of each lane's value `r_v` at
/// fractions (fa, fb); inactive lanes may hold garbage (even NaN), so theirs are zeroed.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn corner_weights(active: u16, r_v: __m512, fa: __m512, fb: __m512) -> [__m512; 4] {
    let rb1 = _mm512_maskz_mul_ps(active, r_v, fb);
    let rb0 = _mm512_sub_ps(_mm512_maskz_mov_ps(active, r_v), rb1);
    let w10 = _mm512_mul_ps(rb0, fa);
    let w11 = _mm512_mul_ps(rb1, fa);
    [_mm512_sub_ps(rb0, w10), w10, _mm512_sub_ps(rb1, w11), w11]
}

/// Of the `valid` packed lanes at window positions `rel` (non-decreasing in lane order):
/// the lanes l whose position equals lane l + 1's (to be merged into lane l), or `None`
/// where the order does not hold or three lanes share a position. `shift1`, `shift2` move
/// each lane's neighbour one and two lanes on into its place.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn shared_lanes(rel: __m512i, valid: u32, shift1: __m512i, shift2: __m512i) -> Option<u16> {
    let next = _mm512_permutexvar_epi32(shift1, rel);
    let pairs = (valid >> 1) as u16;
    if _mm512_mask_cmpgt_epi32_mask(pairs, next, rel) == pairs {
        return Some(0);
    }
    let triples = (valid >> 2) as u16;
    let next2 = _mm512_permutexvar_epi32(shift2, rel);
    if _mm512_mask_cmpge_epi32_mask(pairs, next, rel) != pairs
        || _mm512_mask_cmpgt_epi32_mask(triples, next2, rel) != triples
    {
        return None;
    }
    Some(_mm512_mask_cmpeq_epi32_mask(pairs, next, rel))
}

/// Bilinear interpolation of the four corner samples, as the scalar kernel.
#[target_feature(enable = "avx2,avx512f,avx512vl")]
#[inline]
fn bilinear(v00: __m512, v10: __m512, v01: __m512, v11: __m512, fa: __m512, fb: __m512) -> __m512 {
    let v0 = _mm512_add_ps(v00, _mm512_mul_ps(fa, _mm512_sub_ps(v10, v00)));
    let v1 = _mm512_add_ps(v01, _mm512_mul_ps(fa, _mm512_sub_ps(v11, v01)));
    _mm512_add_ps(v0, _mm512_mul_ps(fb, _mm512_sub_ps(v1, v0)))
}
