//! Background removal for sphere detection, in f32 on line-integral images.
//!
//! The spheres project to blobs of about 6 px; the PLA wall and the sample are wider.
//! A grey-level top-hat (image minus its opening by a square) keeps everything narrower
//! than the square and removes the rest; a small Gaussian ([`Image::gaussian_blurred`])
//! then suppresses pixel noise before local maxima are taken. The paper's 5 × 5 median is
//! offered as an option.

use crate::geometry::Image;

/// Row `r` of an image as a slice.
#[inline]
pub(crate) fn row_of(image: &Image, r: usize) -> &[f32] {
    &image.data[r * image.cols..(r + 1) * image.cols]
}

/// Running minimum (`take_min`) or maximum over a window of `2 * half + 1` samples of
/// `src`, written to `dst`, with the window clipped at the ends (van Herk / Gil–Werman:
/// three comparisons per sample whatever the window).
fn running_extreme(
    src: &[f32],
    dst: &mut [f32],
    half: usize,
    take_min: bool,
    scratch: &mut Vec<f32>,
) {
    let n = src.len();
    let width = 2 * half + 1;
    let pick = |a: f32, b: f32| if take_min { a.min(b) } else { a.max(b) };
    // Pad with the neutral element so that clipped windows need no special case.
    let neutral = if take_min {
        f32::INFINITY
    } else {
        f32::NEG_INFINITY
    };
    let padded_len = (n + 2 * half).div_ceil(width) * width;
    scratch.clear();
    scratch.resize(3 * padded_len, neutral);
    let (padded, rest) = scratch.split_at_mut(padded_len);
    let (forward, backward) = rest.split_at_mut(padded_len);
    padded[half..half + n].copy_from_slice(src);
    for block in (0..padded_len).step_by(width) {
        forward[block] = padded[block];
        for i in block + 1..block + width {
            forward[i] = pick(forward[i - 1], padded[i]);
        }
        backward[block + width - 1] = padded[block + width - 1];
        for i in (block..block + width - 1).rev() {
            backward[i] = pick(backward[i + 1], padded[i]);
        }
    }
    for (i, d) in dst.iter_mut().enumerate() {
        // Window over padded indices [i, i + width - 1].
        *d = pick(backward[i], forward[i + width - 1]);
    }
}

/// Separable min (erosion) or max (dilation) filter by a `(2 half + 1)²` square. The
/// vertical pass runs van Herk's recursion on whole rows at a time, so every inner loop
/// walks contiguous memory.
fn square_extreme(image: &Image, half: usize, take_min: bool) -> Image {
    let (cols, rows) = (image.cols, image.rows);
    let pick = |a: f32, b: f32| if take_min { a.min(b) } else { a.max(b) };
    let neutral = if take_min {
        f32::INFINITY
    } else {
        f32::NEG_INFINITY
    };
    let mut horizontal = Image::zeros(cols, rows);
    let mut scratch = Vec::new();
    for r in 0..rows {
        let out = &mut horizontal.data[r * cols..(r + 1) * cols];
        running_extreme(row_of(image, r), out, half, take_min, &mut scratch);
    }
    // Padded row index p holds image row p − half (neutral outside).
    let width = 2 * half + 1;
    let padded_rows = (rows + 2 * half).div_ceil(width) * width;
    let src_row = |p: usize| -> Option<&[f32]> {
        (p >= half && p - half < rows).then(|| row_of(&horizontal, p - half))
    };
    let mut forward = vec![neutral; padded_rows * cols];
    let mut backward = vec![neutral; padded_rows * cols];
    for block in (0..padded_rows).step_by(width) {
        for p in block..block + width {
            let (done, rest) = forward.split_at_mut(p * cols);
            let dst = &mut rest[..cols];
            match (p > block, src_row(p)) {
                (true, Some(src)) => {
                    let prev = &done[(p - 1) * cols..];
                    for ((d, &a), &b) in dst.iter_mut().zip(prev).zip(src) {
                        *d = pick(a, b);
                    }
                }
                (true, None) => dst.copy_from_slice(&done[(p - 1) * cols..p * cols]),
                (false, Some(src)) => dst.copy_from_slice(src),
                (false, None) => {}
            }
        }
        for p in (block..block + width).rev() {
            let (head, tail) = backward.split_at_mut((p + 1) * cols);
            let dst = &mut head[p * cols..];
            match (p + 1 < block + width, src_row(p)) {
                (true, Some(src)) => {
                    for ((d, &a), &b) in dst.iter_mut().zip(&tail[..cols]).zip(src) {
                        *d = pick(a, b);
                    }
                }
                (true, None) => dst.copy_from_slice(&tail[..cols]),
                (false, Some(src)) => dst.copy_from_slice(src),
                (false, None) => {}
            }
        }
    }
    let mut out = Image::zeros(cols, rows);
    for r in 0..rows {
        // Window over padded rows [r, r + width − 1].
        let b = &backward[r * cols..(r + 1) * cols];
        let f = &forward[(r + width - 1) * cols..(r + width) * cols];
        for ((o, &x), &y) in out.data[r * cols..(r + 1) * cols].iter_mut().zip(b).zip(f) {
            *o = pick(x, y);
        }
    }
    out
}

/// White top-hat: `image - opening(image)` with a `(2 half + 1)²` square. Bright structures
/// narrower than the square survive; wider ones and smooth backgrounds go to ~0.
pub fn top_hat(image: &Image, half: usize) -> Image {
    let opened = square_extreme(&square_extreme(image, half, true), half, false);
    let mut out = opened;
    for (o, &v) in out.data.iter_mut().zip(&image.data) {
        *o = v - *o;
    }
    out
}

/// The paper's 5 × 5 median filter, in f32 (edges use the clipped window).
pub fn median5(image: &Image) -> Image {
    let (cols, rows) = (image.cols, image.rows);
    let mut out = Image::zeros(cols, rows);
    let mut window = Vec::with_capacity(25);
    for r in 0..rows {
        for c in 0..cols {
            window.clear();
            for rr in r.saturating_sub(2)..(r + 3).min(rows) {
                for cc in c.saturating_sub(2)..(c + 3).min(cols) {
                    window.push(image.at(cc, rr));
                }
            }
            let mid = window.len() / 2;
            let (_, m, _) = window.select_nth_unstable_by(mid, f32::total_cmp);
            out.data[r * cols + c] = *m;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_extreme(src: &[f32], half: usize, take_min: bool) -> Vec<f32> {
        (0..src.len())
            .map(|i| {
                let lo = i.saturating_sub(half);
                let hi = (i + half + 1).min(src.len());
                let w = &src[lo..hi];
                if take_min {
                    w.iter().cloned().fold(f32::INFINITY, f32::min)
                } else {
                    w.iter().cloned().fold(f32::NEG_INFINITY, f32::max)
                }
            })
            .collect()
    }

    #[test]
    fn running_extreme_matches_brute_force() {
        let src: Vec<f32> = (0..37).map(|i| ((i * 7919) % 23) as f32 - 11.0).collect();
        let mut scratch = Vec::new();
        for half in [1, 2, 4, 7] {
            for take_min in [true, false] {
                let mut dst = vec![0.0; src.len()];
                running_extreme(&src, &mut dst, half, take_min, &mut scratch);
                assert_eq!(dst, brute_extreme(&src, half, take_min), "half {half}");
            }
        }
    }

    #[test]
    fn square_filter_matches_brute_force() {
        let (cols, rows) = (23, 19);
        let data: Vec<f32> = (0..cols * rows).map(|i| ((i * 7919) % 31) as f32).collect();
        let img = Image { cols, rows, data };
        for take_min in [true, false] {
            let fast = square_extreme(&img, 2, take_min);
            for r in 0..rows {
                for c in 0..cols {
                    let mut e = if take_min {
                        f32::INFINITY
                    } else {
                        f32::NEG_INFINITY
                    };
                    for rr in r.saturating_sub(2)..(r + 3).min(rows) {
                        for cc in c.saturating_sub(2)..(c + 3).min(cols) {
                            let v = img.at(cc, rr);
                            e = if take_min { e.min(v) } else { e.max(v) };
                        }
                    }
                    assert_eq!(fast.at(c, r), e, "({c},{r})");
                }
            }
        }
    }

    #[test]
    fn top_hat_keeps_small_blob_and_removes_ramp() {
        let (cols, rows) = (40, 30);
        let mut img = Image::zeros(cols, rows);
        for r in 0..rows {
            for c in 0..cols {
                let blob = if (c as i32 - 20).abs() <= 2 && (r as i32 - 15).abs() <= 2 {
                    1.0
                } else {
                    0.0
                };
                img.data[r * cols + c] = 0.05 * c as f32 + blob;
            }
        }
        // Opening by the 9 × 9 square removes the 5 × 5 blob and keeps the ramp, except
        // within `half` of the right edge, where the clipped window lowers the opening to
        // the ramp's value at column cols − 1 − half: the top-hat is exactly the blob
        // there plus 0.05 (c − (cols − 1 − half)).
        let half = 4;
        let th = top_hat(&img, half);
        for r in 0..rows {
            for c in 0..cols {
                let blob = if (c as i32 - 20).abs() <= 2 && (r as i32 - 15).abs() <= 2 {
                    1.0
                } else {
                    0.0
                };
                let edge = 0.05 * c.saturating_sub(cols - 1 - half) as f32;
                let expected = blob + edge;
                assert!(
                    (th.at(c, r) - expected).abs() < 1e-5,
                    "({c}, {r}): {} vs {expected}",
                    th.at(c, r)
                );
            }
        }
    }

    #[test]
    fn median_removes_a_spike_and_keeps_an_edge() {
        let mut img = Image::filled(20, 20, 2.0);
        img.data[10 * 20 + 10] = 100.0;
        let m = median5(&img);
        assert!(m.data.iter().all(|&v| v == 2.0));
        // A step edge survives the median unmoved.
        let step = Image {
            cols: 20,
            rows: 20,
            data: (0..400)
                .map(|i| if i % 20 < 8 { 0.0 } else { 1.0 })
                .collect(),
        };
        assert_eq!(median5(&step), step);
    }
}
