//! The AVX2 back kernel: the weights of eight rays spread to their window positions and
//! added to the volume a row window at a time.

use super::super::{Ray, LANES};
use super::{coords, load, plane_ranges, same_lanes, window, Window};
use std::arch::x86_64::*;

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
pub(in crate::recon::joseph) unsafe fn back_rays<const ROW: bool>(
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
                unsafe { super::super::scatter_plane(p, ray, r, t, sd, sb) };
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
        let Some(win) = window::<ROW>(ia, ib, t, sd, sb) else {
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
                let at = p.wrapping_add(win.start + 1 + k * sb);
                let wb_on = _mm256_permutevar8x32_ps(wb, back_one);
                let v = _mm256_add_ps(wa, _mm256_and_ps(wb_on, not_first));
                _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v));
                let last = _mm_add_ss(_mm_setzero_ps(), _mm256_castps256_ps128(wb_on));
                *at.wrapping_add(8) += _mm_cvtss_f32(last);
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
            let at = p.wrapping_add(win.start + k * sb);
            _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v[0]));
            let at = at.wrapping_add(8);
            _mm256_storeu_ps(at, _mm256_add_ps(_mm256_loadu_ps(at), v[1]));
        });
    }
    after.for_each(ray_by_ray);
}
