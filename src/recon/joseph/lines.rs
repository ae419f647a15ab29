//! Pixel lines: which detector pixels run together in the lanes of one ray group.
//!
//! The vector kernels are fast where the eight footprints of a group lie in one or two
//! volume rows on each plane (along the stride-1 axis a): then each row is read or written
//! as one window. For a circle about z the pixels of a detector row do that. For an
//! arbitrary pose they need not: where the detector row's image on the driving planes runs
//! along b, eight neighbours of a row land on up to eight volume rows, and the kernels fall
//! back to gathers (forward) or ray by ray (back). So each frame's pixels are grouped along
//! a *line* whose image runs along a: lanes step one pixel along the detector axis whose
//! image is closer to a (columns or rows), and the line steps across the other axis by the
//! slope that keeps b constant, rounded to whole pixels. Line k holds pixels i = 0, 1, …
//! along the lane axis at k + shift(i) on the other; every pixel lies on exactly one line.
//! A frame whose rows already run along a (slope under half a pixel over the row) keeps
//! plain rows.

use super::{FrameRays, LANES, OTHER_AXES};

/// The lines of one frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct PixelLines {
    /// Lanes step along a detector column (i = row) instead of along a row (i = column).
    along_columns: bool,
    /// Pixels along the other axis per lane step (|slope| <= 1); 0 for plain rows.
    slope: f64,
    /// Pixels along the lane axis and along the other.
    len: usize,
    other: usize,
    /// Detector columns (the stride of a row in the frame's data).
    cols: usize,
    /// Line number 0 is k = `first`.
    first: i64,
    count: usize,
}

/// Eight (or, on lines shorter than eight pixels, fewer) pixels of one line.
#[derive(Debug, Clone, Copy)]
pub(super) struct Group {
    pub col: [i32; LANES],
    pub row: [i32; LANES],
    /// The frame's columns, for [`Group::index`].
    pub cols: usize,
    /// Lanes in use (0..count).
    pub count: usize,
    /// Lanes not in an earlier group of the line (the last group of a line ends at its last
    /// pixel and may overlap the one before it): back projection adds only these.
    pub fresh: u32,
    /// The pixels are (col[0] + lane, row[0]): a stretch of one detector row.
    pub plain: bool,
}

impl Group {
    /// Lane `lane`'s pixel in the frame's data (row-major). (Computed, not stored: the
    /// groups are moved through the line loops by value, and a smaller one copies less.)
    #[inline]
    pub fn index(&self, lane: usize) -> usize {
        self.row[lane] as usize * self.cols + self.col[lane] as usize
    }
}

impl PixelLines {
    /// Plain detector rows.
    pub fn rows(frame: &FrameRays) -> Self {
        PixelLines {
            along_columns: false,
            slope: 0.0,
            len: frame.cols,
            other: frame.rows,
            cols: frame.cols,
            first: 0,
            count: frame.rows,
        }
    }

    /// The lines of `frame` on a grid of `n` voxels: lanes along the detector axis whose
    /// image on the central ray's driving planes is closer to that axis's a, sheared to
    /// keep b constant (plain rows where that needs under half a pixel over a row, or the
    /// geometry is degenerate).
    pub fn for_frame(frame: &FrameRays, n: [usize; 3]) -> Self {
        let rows = Self::rows(frame);
        let (c, r) = (
            (frame.cols as f64 - 1.0) / 2.0,
            (frame.rows as f64 - 1.0) / 2.0,
        );
        let Some(axis) = driving_axis(&ray_direction(frame, c, r)) else {
            return rows;
        };
        let t = (n[axis] as f64 + 1.0) / 2.0;
        let at = |c: f64, r: f64| plane_point(frame, c, r, axis, t);
        let (Some(p), Some(pu), Some(pv)) = (at(c, r), at(c + 1.0, r), at(c, r + 1.0)) else {
            return rows;
        };
        // b per column and per row step.
        let (ub, vb) = (pu[1] - p[1], pv[1] - p[1]);
        let (along_columns, slope) = if ub.abs() <= vb.abs() {
            (false, if vb == 0.0 { 0.0 } else { -ub / vb })
        } else {
            (true, -vb / ub)
        };
        let (len, other) = if along_columns {
            (frame.rows, frame.cols)
        } else {
            (frame.cols, frame.rows)
        };
        if !slope.is_finite() || (!along_columns && slope.abs() * len as f64 <= 1.0) {
            return rows;
        }
        let mut lines = PixelLines {
            along_columns,
            slope,
            len,
            other,
            cols: frame.cols,
            first: 0,
            count: 0,
        };
        // shift is monotone in i: its extremes are at the ends.
        let (s0, s1) = (lines.shift(0), lines.shift(len - 1));
        lines.first = -s0.max(s1);
        lines.count = (other as i64 + s0.max(s1) - s0.min(s1)) as usize;
        lines
    }

    /// Number of lines.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Whether the lines are the detector rows.
    pub fn is_plain(&self) -> bool {
        !self.along_columns && self.slope == 0.0
    }

    /// The other-axis offset of lane-axis pixel i (centred on the line's middle).
    #[inline]
    fn shift(&self, i: usize) -> i64 {
        if self.slope == 0.0 {
            return 0;
        }
        // floor(x + 1/2) in integer arithmetic (monotone in i, steps of at most one for
        // |slope| <= 1; `f64::round` would be a libm call on baseline x86_64).
        let x = (i as f64 - (self.len as f64 - 1.0) / 2.0) * self.slope + 0.5;
        let t = x as i64;
        t - ((t as f64) > x) as i64
    }

    /// The lane-axis pixels `lo..hi` of line `line` that lie on the detector.
    fn span(&self, line: usize) -> (usize, usize) {
        if self.slope == 0.0 {
            return (0, self.len);
        }
        let k = self.first + line as i64;
        let on = |i: usize| (0..self.other as i64).contains(&(k + self.shift(i)));
        // shift is monotone, so the pixels on the detector are one run: find its ends by
        // bisection on either side of one pixel in it.
        let rising = self.slope >= 0.0;
        // Below the run: k + shift < 0 (rising) or >= other (falling); above: the other.
        let below = |i: usize| {
            let o = k + self.shift(i);
            if rising {
                o < 0
            } else {
                o >= self.other as i64
            }
        };
        let lo = partition_point(self.len, below);
        let hi = lo + partition_point(self.len - lo, |j| on(lo + j));
        (lo, hi)
    }

    /// The groups of line `line`, in order along it.
    pub fn groups(&self, line: usize) -> impl Iterator<Item = Group> + '_ {
        let (lo, hi) = self.span(line);
        let k = self.first + line as i64;
        (lo..hi).step_by(LANES).map(move |start| {
            let (start, fresh) = if hi - lo >= LANES && start + LANES > hi {
                // The last group ends at the line's last pixel; lanes before `start` were
                // in the previous group.
                let from = hi - LANES;
                (from, (!0u32 << (start - from)) & 0xFF)
            } else {
                (start, (1u32 << LANES.min(hi - start)) - 1)
            };
            let count = LANES.min(hi - start);
            let mut group = Group {
                col: [0; LANES],
                row: [0; LANES],
                cols: self.cols,
                count,
                fresh,
                plain: self.is_plain(),
            };
            for lane in 0..count {
                let i = start + lane;
                let o = (k + self.shift(i)) as usize;
                let (col, row) = if self.along_columns { (o, i) } else { (i, o) };
                group.col[lane] = col as i32;
                group.row[lane] = row as i32;
            }
            group
        })
    }
}

/// The first i in 0..len where `pred` is false (`pred` true then false).
fn partition_point(len: usize, pred: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, len);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if pred(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The direction of the ray through pixel (c, r), in padded voxel units.
fn ray_direction(frame: &FrameRays, c: f64, r: f64) -> [f64; 3] {
    if frame.cone {
        let p = pixel(frame, c, r);
        [0, 1, 2].map(|i| p[i] - frame.source[i])
    } else {
        frame.direction
    }
}

fn pixel(frame: &FrameRays, c: f64, r: f64) -> [f64; 3] {
    [0, 1, 2].map(|i| frame.origin[i] + c * frame.u[i] + r * frame.v[i])
}

/// The axis along which `dir` has the largest component, as the ray setup picks it.
fn driving_axis(dir: &[f64; 3]) -> Option<usize> {
    let mag = dir.map(f64::abs);
    if !mag.iter().all(|m| m.is_finite()) {
        return None;
    }
    let axis = if mag[0] >= mag[1] && mag[0] >= mag[2] {
        0
    } else if mag[1] >= mag[2] {
        1
    } else {
        2
    };
    (mag[axis] > 0.0).then_some(axis)
}

/// Where the ray through pixel (c, r) crosses plane t of `axis`: its (a, b).
fn plane_point(frame: &FrameRays, c: f64, r: f64, axis: usize, t: f64) -> Option<[f64; 2]> {
    let dir = ray_direction(frame, c, r);
    let start = if frame.cone {
        frame.source
    } else {
        pixel(frame, c, r)
    };
    if dir[axis] == 0.0 {
        return None;
    }
    let lambda = (t - start[axis]) / dir[axis];
    let (ia, ib) = OTHER_AXES[axis];
    let point = [start[ia] + lambda * dir[ia], start[ib] + lambda * dir[ib]];
    point.iter().all(|v| v.is_finite()).then_some(point)
}

#[cfg(test)]
mod tests {
    use super::super::tests::{assert_adjoint, assert_kernels_agree, on_each_path, small_setup};
    use super::super::{forward_key, rays, JosephProjector};
    use super::*;
    use crate::geometry::{BeamKind, ProjectionGeometry, VolumeGrid};
    use crate::robot::trajectory::Trajectory;

    /// A full-sphere scan (every view direction, rolls as planned) of a 48 × 40 detector on
    /// a 40³ grid, one voxel per pixel or so.
    fn sphere_geometries(beam: BeamKind) -> Vec<ProjectionGeometry> {
        let setup = small_setup(48, 40, 2.0, [23.5, 19.5]);
        let sphere = Trajectory::from_json_str(
            r#"{"kind": "sphere", "count": 60}"#,
            std::path::Path::new("sphere.json"),
        )
        .unwrap();
        sphere
            .poses()
            .iter()
            .map(|p| ProjectionGeometry::from_pose(&setup, p, beam))
            .collect()
    }

    fn sphere_grid() -> VolumeGrid {
        VolumeGrid::centred([40; 3], 0.5, [0.0; 3]).unwrap()
    }

    fn sphere_projector(beam: BeamKind) -> JosephProjector {
        JosephProjector::new(&sphere_geometries(beam), sphere_grid()).unwrap()
    }

    #[test]
    fn every_pixel_is_on_exactly_one_line() {
        let mut kinds = [0usize; 3];
        for beam in [BeamKind::Cone, BeamKind::Parallel] {
            let projector = sphere_projector(beam);
            for (f, (frame, lines)) in projector.frames.iter().zip(&projector.lines).enumerate() {
                kinds[if lines.is_plain() {
                    0
                } else if lines.along_columns {
                    2
                } else {
                    1
                }] += 1;
                let mut seen = vec![0u32; frame.cols * frame.rows];
                for line in 0..lines.count() {
                    let mut groups = 0;
                    for g in lines.groups(line) {
                        groups += 1;
                        for lane in 0..g.count {
                            let (col, row) = (g.col[lane] as usize, g.row[lane] as usize);
                            assert!(
                                col < frame.cols && row < frame.rows,
                                "frame {f}: ({col}, {row})"
                            );
                            assert_eq!(g.index(lane), row * frame.cols + col);
                            seen[g.index(lane)] += g.fresh >> lane & 1;
                        }
                        assert!(
                            g.fresh >> g.count == 0,
                            "frame {f}: fresh lanes past the group"
                        );
                        let consecutive = (1..g.count)
                            .all(|l| g.col[l] == g.col[0] + l as i32 && g.row[l] == g.row[0]);
                        assert!(
                            !g.plain || consecutive,
                            "frame {f}: plain group not a row stretch"
                        );
                    }
                    assert!(groups > 0, "frame {f}: line {line} has no pixel");
                }
                assert!(
                    seen.iter().all(|&n| n == 1),
                    "frame {f}: a pixel on 0 or 2+ lines"
                );
            }
        }
        // The sphere needs all three kinds: plain rows, rows sheared, columns sheared.
        assert!(
            kinds.iter().all(|&n| n > 0),
            "plain / rows / columns: {kinds:?}"
        );
    }

    /// The fraction of full groups whose eight rays, on the middle of the planes they all
    /// visit, have footprints in one or two volume rows (the vector kernels' window).
    fn two_row_fraction(projector: &JosephProjector, plain: bool) -> f64 {
        let (mut fit, mut total) = (0usize, 0usize);
        let (n, mm) = (projector.grid.size, projector.grid.voxel_mm);
        for (frame, lines) in projector.frames.iter().zip(&projector.lines) {
            let lines = if plain {
                PixelLines::rows(frame)
            } else {
                *lines
            };
            for line in 0..lines.count() {
                for g in lines.groups(line).filter(|g| g.count == LANES) {
                    let rays: Vec<_> = (0..LANES)
                        .map(|l| rays::ray(frame, n, mm, g.col[l], g.row[l]))
                        .collect();
                    let (lo, hi) = rays.iter().fold((i32::MIN, i32::MAX), |(lo, hi), r| {
                        (lo.max(r.t_lo), hi.min(r.t_hi))
                    });
                    if lo > hi || rays.iter().any(|r| r.axis != rays[0].axis) {
                        continue;
                    }
                    let t = (lo + hi) / 2;
                    let b: Vec<i32> = rays
                        .iter()
                        .map(|r| (r.b0 + t as f32 * r.db) as i32)
                        .collect();
                    total += 1;
                    fit += (b.iter().max().unwrap() - b.iter().min().unwrap() <= 1) as usize;
                }
            }
        }
        assert!(total > 1000, "{total} groups");
        fit as f64 / total as f64
    }

    #[test]
    fn sheared_lines_keep_the_projector_exact_on_every_path() {
        // The adjoint identity (each pixel added once, the overlapping last groups
        // included) and every path against the scalar kernels, on 1, 2 and 3 threads.
        for beam in [BeamKind::Cone, BeamKind::Parallel] {
            let projector = sphere_projector(beam);
            for (path, fast) in on_each_path(&projector, "full sphere") {
                assert_adjoint(&fast, &format!("full sphere, {beam:?}, {}", path.name()));
            }
            let what = format!("full sphere, {beam:?}");
            assert_kernels_agree(&sphere_geometries(beam), sphere_grid(), &what);
        }
    }

    #[test]
    fn lines_keep_a_full_sphere_on_two_volume_rows() {
        let projector = sphere_projector(BeamKind::Cone);
        let (lines, rows) = (
            two_row_fraction(&projector, false),
            two_row_fraction(&projector, true),
        );
        assert!(
            lines > 0.95,
            "pixel lines: {lines:.3} of groups within two rows"
        );
        assert!(
            rows < 0.8,
            "plain rows: {rows:.3} (the case the lines are for)"
        );
    }

    #[test]
    fn line_orders_take_every_line_once_and_tilted_views_frame_by_frame() {
        let check = |projector: &JosephProjector, what: &str| {
            let plan = projector.plan();
            let mut all = projector.all_lines();
            let mut back = plan.lines.clone();
            all.sort();
            back.sort();
            assert_eq!(back, all, "{what}: the back order takes every line once");
            let mut forward = plan.forward_order.clone();
            forward.sort();
            assert!(
                forward.iter().enumerate().all(|(i, &j)| i == j),
                "{what}: the forward order is a permutation"
            );
            // The wide lines come last, frame-major; the others by the middle of their reach.
            let narrow = projector.narrow_rows();
            let wide = |i: usize| plan.z_extents[i].1 - plan.z_extents[i].0 > narrow;
            let keys: Vec<_> = plan
                .forward_order
                .iter()
                .map(|&i| forward_key(plan.z_extents[i], plan.lines[i], narrow))
                .collect();
            assert!(
                keys.windows(2).all(|k| k[0] <= k[1]),
                "{what}: forward order"
            );
            plan.forward_order.iter().filter(|&&i| wide(i)).count()
        };
        let sphere = sphere_projector(BeamKind::Cone);
        let wide = check(&sphere, "full sphere");
        let lines = sphere.plan().lines.len();
        assert!(
            wide > lines / 2,
            "full sphere: {wide} of {lines} lines wide"
        );
        // A circle about z, source 360 mm from the axis: every line narrow.
        let setup = small_setup(48, 40, 2.0, [23.5, 19.5]);
        let circle = crate::recon::circular_geometries(&setup, 36, 360.0, BeamKind::Cone);
        let circle = JosephProjector::new(&circle, sphere_grid()).unwrap();
        assert_eq!(check(&circle, "circle"), 0, "circle: no wide line");
    }
}
