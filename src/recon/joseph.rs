//! Joseph's ray-driven projector for arbitrary per-frame cone- and parallel-beam geometry,
//! and its exact adjoint (the same interpolation weights, transposed) as back projector.
//!
//! For each detector pixel the ray is parameterised by its *driving axis* d (the voxel axis
//! along which the ray direction, in voxel units, has the largest component). The ray visits
//! every voxel plane t = 0 … n_d − 1 it crosses, interpolates the volume bilinearly in the
//! two other axes (a, b) at the crossing point, and weights the sum by the step length
//! between planes, `voxel_d / |cos(ray, d)|` (mm). With the volume in attenuation per mm,
//! a projection value is the line integral ∫ μ dl (dimensionless). Outside the grid the
//! volume counts as zero.
//!
//! Implementation notes (speed without per-step bounds checks):
//! - the volume is copied into a zero-padded grid (one voxel on every side), so the
//!   bilinear footprint of any crossing point inside the grid is in bounds and edge voxels
//!   are interpolated against zeros, exactly as zero extension prescribes;
//! - each ray's plane range is clipped once, analytically, and then verified with the very
//!   f32 arithmetic that the loop uses (the per-plane coordinate `a0 + t * da` is monotone
//!   in t under IEEE rounding, so checking the two ends proves every step in bounds);
//! - axis a (along which bilinear pairs lie) always has stride 1: rays driven along x
//!   read a copy stored y fastest, the others the grid's own order (x fastest);
//! - adjacent rays of a detector row run in SIMD lanes. With AVX-512 their setup (driving
//!   axis, clipping, step length) is computed eight at a time in f64 lanes with the very
//!   IEEE operations of the scalar setup, so the rays are identical bit for bit; the
//!   kernels then take sixteen rays at a time (eight with AVX2 only, or where sixteen do
//!   not share a driving axis). On each plane the rays visiting it are placed in a window
//!   of 32 floats (16 for eight lanes) per volume row: rows b and b + 1, plus b + 2 where
//!   some rays have crossed into the next row. The forward projection loads the windows
//!   and picks its samples by permutes; the back projection places the rays' weights into
//!   register windows by `expand` (rays sharing a voxel are merged first; with eight lanes
//!   they go as even and odd lanes) and adds each window to memory once. Planes where the
//!   rays spread wider use AVX2/AVX-512 masked gathers (forward) or go ray by ray (back);
//!   the window positions are checked on every plane, so these paths are only a matter of
//!   speed; scalar code elsewhere;
//! - detector rows are processed row-major over the frames (row 0 of every frame, then
//!   row 1, …): in a scan about one axis, one row of all frames crosses the same few slabs
//!   of the volume, which then stay in cache;
//! - back projection writes into one padded partial volume per thread (no atomics), each
//!   thread taking a contiguous block of those detector rows; the partials are summed in
//!   thread order, so the result is reproducible for a given thread count.

use super::LinearOperator;
use crate::error::{Error, Result};
use crate::geometry::{Beam, ProjectionGeometry, VolumeGrid};
use rayon::prelude::*;

/// Joseph forward projector and its adjoint for a list of frames on one volume grid.
///
/// Projection data are f32, frame-major, then detector row, then column (the order of
/// `geometries`); volume data are f32 in the grid's order (x fastest), attenuation per mm.
#[derive(Debug, Clone)]
pub struct JosephProjector {
    grid: VolumeGrid,
    frames: Vec<FrameRays>,
    /// Start of each frame in the projection data, plus the total length at the end.
    offsets: Vec<usize>,
    /// Padded voxel counts (n + 2 per axis).
    padded: [usize; 3],
    /// Which CPU kernels the projections may use.
    simd: Simd,
}

/// The kernels this CPU can run (ordered: each includes the ones before).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Simd {
    /// Plain scalar code.
    None,
    /// Eight rays in AVX2 lanes with masked gathers.
    Avx2,
    /// Ray setup in AVX-512 lanes, and sixteen rays (else eight) per kernel call that
    /// touch each volume row they cross on a plane as one window (see the module notes).
    Avx512,
}

/// Extra zero floats after each padded volume, so that a 16- or 32-float window load that
/// starts at a valid voxel never leaves the allocation.
const WINDOW_SLACK: usize = 32;

/// One frame's geometry in padded voxel coordinates (voxel (i, j, k) of the grid sits at
/// (i + 1, j + 1, k + 1)).
#[derive(Debug, Clone, Copy)]
struct FrameRays {
    /// Cone: the source point; parallel: unused.
    source: [f64; 3],
    /// Parallel: the ray direction; cone: unused.
    direction: [f64; 3],
    cone: bool,
    origin: [f64; 3],
    u: [f64; 3],
    v: [f64; 3],
    cols: usize,
    rows: usize,
}

/// One ray, ready for the inner loop: along driving axis `axis` it visits padded planes
/// `t_lo..=t_hi` (empty when `t_lo > t_hi`); at plane t the two other padded coordinates
/// are `a0 + t * da` and `b0 + t * db`; `weight_mm` is the path length per plane.
#[derive(Debug, Clone, Copy, Default)]
struct Ray {
    axis: usize,
    t_lo: i32,
    t_hi: i32,
    a0: f32,
    da: f32,
    b0: f32,
    db: f32,
    weight_mm: f32,
}

/// Rays per SIMD group (AVX2: eight f32 lanes).
const LANES: usize = 8;

/// The two interpolation axes for each driving axis.
const OTHER_AXES: [(usize, usize); 3] = [(1, 2), (0, 2), (0, 1)];

impl JosephProjector {
    /// A projector for `geometries` (one per frame, in projection-data order) on `grid`.
    ///
    /// Fails when there are no frames, a frame has no pixels or non-finite vectors, or the
    /// padded grid is too large to index with 32-bit offsets (2³¹ voxels).
    pub fn new(geometries: &[ProjectionGeometry], grid: VolumeGrid) -> Result<Self> {
        if geometries.is_empty() {
            return Err(Error::invalid("projector: the frame list is empty"));
        }
        if grid.is_empty() {
            return Err(Error::invalid("projector: the volume grid has no voxels"));
        }
        let padded = [grid.size[0] + 2, grid.size[1] + 2, grid.size[2] + 2];
        let padded_len = padded.iter().map(|&n| n as u128).product::<u128>();
        if padded_len >= i32::MAX as u128 {
            return Err(Error::invalid(format!(
                "projector: volume {:?} is too large (at most 2^31 voxels)",
                grid.size
            )));
        }
        let to_voxel_point = |p: [f64; 3]| {
            [
                (p[0] - grid.origin_mm[0]) / grid.voxel_mm[0] + 1.0,
                (p[1] - grid.origin_mm[1]) / grid.voxel_mm[1] + 1.0,
                (p[2] - grid.origin_mm[2]) / grid.voxel_mm[2] + 1.0,
            ]
        };
        let to_voxel_vector = |v: [f64; 3]| {
            [
                v[0] / grid.voxel_mm[0],
                v[1] / grid.voxel_mm[1],
                v[2] / grid.voxel_mm[2],
            ]
        };
        let mut frames = Vec::with_capacity(geometries.len());
        let mut offsets = Vec::with_capacity(geometries.len() + 1);
        let mut total = 0usize;
        for (index, g) in geometries.iter().enumerate() {
            if g.cols == 0 || g.rows == 0 {
                return Err(Error::invalid(format!(
                    "projector: frame {index} has no pixels ({} × {})",
                    g.cols, g.rows
                )));
            }
            let (source, direction, cone) = match g.beam {
                Beam::Cone { source_mm } => (source_mm.coords, nalgebra::Vector3::zeros(), true),
                Beam::Parallel { direction } => (nalgebra::Vector3::zeros(), direction, false),
            };
            let finite = [
                source,
                direction,
                g.detector_origin_mm.coords,
                g.u_mm,
                g.v_mm,
            ]
            .iter()
            .all(|v| v.iter().all(|c| c.is_finite()));
            if !finite || (!cone && direction.norm() == 0.0) {
                return Err(Error::invalid(format!(
                    "projector: frame {index} has a non-finite or degenerate geometry"
                )));
            }
            frames.push(FrameRays {
                source: to_voxel_point(source.into()),
                direction: to_voxel_vector(direction.into()),
                cone,
                origin: to_voxel_point(g.detector_origin_mm.coords.into()),
                u: to_voxel_vector(g.u_mm.into()),
                v: to_voxel_vector(g.v_mm.into()),
                cols: g.cols,
                rows: g.rows,
            });
            offsets.push(total);
            total += g.cols * g.rows;
        }
        offsets.push(total);
        Ok(JosephProjector {
            grid,
            frames,
            offsets,
            padded,
            simd: simd_available(),
        })
    }

    /// The volume grid.
    pub fn grid(&self) -> &VolumeGrid {
        &self.grid
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// The range of frame `index` in the projection data.
    pub fn frame_range(&self, index: usize) -> std::ops::Range<usize> {
        self.offsets[index]..self.offsets[index + 1]
    }

    /// Number of projection values (all pixels of all frames).
    pub fn projection_len(&self) -> usize {
        self.offsets[self.frames.len()]
    }

    fn padded_len(&self) -> usize {
        self.padded[0] * self.padded[1] * self.padded[2]
    }

    /// The ray of pixel (col, row) of `frame`, clipped to the grid.
    fn ray(&self, frame: &FrameRays, col: usize, row: usize) -> Ray {
        let (c, r) = (col as f64, row as f64);
        let pixel = [
            frame.origin[0] + c * frame.u[0] + r * frame.v[0],
            frame.origin[1] + c * frame.u[1] + r * frame.v[1],
            frame.origin[2] + c * frame.u[2] + r * frame.v[2],
        ];
        let (start, dir) = if frame.cone {
            let s = frame.source;
            (s, [pixel[0] - s[0], pixel[1] - s[1], pixel[2] - s[2]])
        } else {
            (pixel, frame.direction)
        };
        let mag = [dir[0].abs(), dir[1].abs(), dir[2].abs()];
        let axis = if mag[0] >= mag[1] && mag[0] >= mag[2] {
            0
        } else if mag[1] >= mag[2] {
            1
        } else {
            2
        };
        let empty = Ray {
            axis,
            t_lo: 1,
            t_hi: 0,
            ..Ray::default()
        };
        if dir[axis] == 0.0 {
            return empty;
        }
        let (ia, ib) = OTHER_AXES[axis];
        let inv = 1.0 / dir[axis];
        let (da, db) = (dir[ia] * inv, dir[ib] * inv);
        let a0 = start[ia] - start[axis] * da;
        let b0 = start[ib] - start[axis] * db;
        let n = self.grid.size;
        // Real planes are 1..=n along the driving axis; the footprint [a, a + 1] must stay
        // inside the padded grid, i.e. 0 <= a < n_a + 1.
        let (mut lo, mut hi) = (1.0, n[axis] as f64);
        clip(&mut lo, &mut hi, a0, da, n[ia] as f64 + 1.0);
        clip(&mut lo, &mut hi, b0, db, n[ib] as f64 + 1.0);
        if frame.cone {
            // Only the segment source -> pixel, which spans t from start_d to pixel_d.
            let (t_source, t_pixel) = (start[axis], start[axis] + dir[axis]);
            lo = lo.max(t_source.min(t_pixel));
            hi = hi.min(t_source.max(t_pixel));
        }
        // NaN bounds (a degenerate ray) count as empty too.
        if lo
            .partial_cmp(&hi)
            .is_none_or(|o| o == std::cmp::Ordering::Greater)
        {
            return empty;
        }
        // 1 <= lo <= hi <= n here, so truncation is floor and ceil costs one compare.
        let floor_lo = lo as i32;
        let mut ray = Ray {
            axis,
            t_lo: if (floor_lo as f64) < lo {
                floor_lo + 1
            } else {
                floor_lo
            },
            t_hi: hi as i32,
            a0: a0 as f32,
            da: da as f32,
            b0: b0 as f32,
            db: db as f32,
            weight_mm: 0.0,
        };
        let dir_mm_norm = (0..3)
            .map(|i| (dir[i] * self.grid.voxel_mm[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        ray.weight_mm = (dir_mm_norm * inv.abs()) as f32;
        // Verify the ends with the loop's own f32 arithmetic; monotonicity covers the rest.
        let (na, nb) = (n[ia] as i32, n[ib] as i32);
        let inside = |t: i32| {
            let tf = t as f32;
            let a = ray.a0 + tf * ray.da;
            let b = ray.b0 + tf * ray.db;
            a >= 0.0 && b >= 0.0 && (a as i32) <= na && (b as i32) <= nb
        };
        while ray.t_lo <= ray.t_hi && !inside(ray.t_lo) {
            ray.t_lo += 1;
        }
        while ray.t_lo <= ray.t_hi && !inside(ray.t_hi) {
            ray.t_hi -= 1;
        }
        ray
    }

    /// Where the rays of driving axis `axis` read and write: (in the transposed copy?,
    /// stride of the driving axis, stride of axis b). Axis a always has stride 1, so the
    /// bilinear pairs are adjacent: x-driven rays use a copy stored y fastest (then x, z);
    /// the others use the grid's own order (x fastest).
    fn layout(&self, axis: usize) -> (bool, usize, usize) {
        let [px, py, _] = self.padded;
        match axis {
            0 => (true, py, py * px),
            1 => (false, px, px * py),
            _ => (false, px * py, px),
        }
    }

    /// The volume copied into the zero-padded grid, in the grid's order (x fastest) or,
    /// with `transposed`, y fastest.
    fn padded_copy(&self, x: &[f32], transposed: bool) -> Vec<f32> {
        let [nx, ny, nz] = self.grid.size;
        let [px, py, _] = self.padded;
        let mut padded = vec![0.0f32; self.padded_len() + WINDOW_SLACK];
        padded[..self.padded_len()]
            .par_chunks_mut(px * py)
            .enumerate()
            .filter(|(kp, _)| (1..=nz).contains(kp))
            .for_each(|(kp, slab)| {
                let k = kp - 1;
                for j in 0..ny {
                    let src = &x[(k * ny + j) * nx..(k * ny + j + 1) * nx];
                    if transposed {
                        for (i, &v) in src.iter().enumerate() {
                            slab[(i + 1) * py + j + 1] = v;
                        }
                    } else {
                        slab[(j + 1) * px + 1..(j + 1) * px + 1 + nx].copy_from_slice(src);
                    }
                }
            });
        padded
    }

    /// The rays of pixels `col .. col + count` of `row` (count <= LANES; the rest default):
    /// eight at once in AVX-512 lanes where possible, bit for bit as [`Self::ray`].
    #[inline]
    fn group_rays(&self, frame: &FrameRays, col: usize, row: usize, count: usize) -> [Ray; LANES] {
        #[cfg(target_arch = "x86_64")]
        if self.simd == Simd::Avx512 && count == LANES {
            // SAFETY: AVX-512F/VL and AVX2 were detected at construction.
            if let Some(rays) =
                unsafe { setup::rays(frame, self.grid.size, self.grid.voxel_mm, col, row) }
            {
                return rays;
            }
        }
        let mut rays = [Ray::default(); LANES];
        for (lane, ray) in rays.iter_mut().enumerate().take(count) {
            *ray = self.ray(frame, col + lane, row);
        }
        rays
    }

    /// Forward-projects one detector row from the padded copies (native, transposed).
    fn forward_row(&self, volumes: [&[f32]; 2], frame: &FrameRays, row: usize, out: &mut [f32]) {
        let mut col = 0;
        while col < frame.cols {
            let count = LANES.min(frame.cols - col);
            let rays = self.group_rays(frame, col, row, count);
            #[cfg(target_arch = "x86_64")]
            if self.simd == Simd::Avx512 && col + wide::WIDE <= frame.cols {
                let more = self.group_rays(frame, col + LANES, row, LANES);
                let mut both = [Ray::default(); wide::WIDE];
                both[..LANES].copy_from_slice(&rays);
                both[LANES..].copy_from_slice(&more);
                if both.iter().all(|r| r.axis == both[0].axis) {
                    let (transposed, sd, sb) = self.layout(both[0].axis);
                    // SAFETY: AVX-512 was detected at construction; every ray's plane
                    // range was verified in bounds by `ray`; the copies carry WINDOW_SLACK
                    // (32) floats after the grid.
                    let values =
                        unsafe { wide::forward_rays(volumes[transposed as usize], &both, sd, sb) };
                    out[col..col + wide::WIDE].copy_from_slice(&values);
                    col += wide::WIDE;
                    continue;
                }
            }
            #[cfg(target_arch = "x86_64")]
            if self.simd != Simd::None
                && count == LANES
                && rays.iter().all(|r| r.axis == rays[0].axis)
            {
                let (transposed, sd, sb) = self.layout(rays[0].axis);
                let volume = volumes[transposed as usize];
                // SAFETY: the kernel's CPU features were detected at construction; every
                // ray's plane range was verified in bounds of the padded grid by `ray`, and
                // the copies carry WINDOW_SLACK floats after the grid.
                let values = unsafe {
                    if self.simd == Simd::Avx512 {
                        avx512::forward_rays(volume, &rays, sd, sb)
                    } else {
                        avx2::forward_rays(volume, &rays, sd, sb)
                    }
                };
                out[col..col + LANES].copy_from_slice(&values);
                col += count;
                continue;
            }
            for (lane, ray) in rays.iter().enumerate().take(count) {
                let (transposed, sd, sb) = self.layout(ray.axis);
                out[col + lane] = forward_ray(volumes[transposed as usize], ray, sd, sb);
            }
            col += count;
        }
    }

    /// Back-projects the detector rows `rows` ((frame, row) pairs) of `proj` into the
    /// padded volumes (accumulating); the transposed one is allocated when the first
    /// x-driven ray needs it. Both carry WINDOW_SLACK floats after the grid for the
    /// AVX-512 window stores.
    fn back_rows(
        &self,
        proj: &[f32],
        rows: &[(usize, usize)],
        native: &mut [f32],
        transposed: &mut Vec<f32>,
    ) {
        for &(f, row) in rows {
            let frame = &self.frames[f];
            let data = &proj[self.frame_range(f)];
            let values = &data[row * frame.cols..(row + 1) * frame.cols];
            let mut col = 0;
            while col < frame.cols {
                let count = LANES.min(frame.cols - col);
                let group = &values[col..col + count];
                if group.iter().all(|&v| v == 0.0) {
                    col += count;
                    continue;
                }
                let rays = self.group_rays(frame, col, row, count);
                #[cfg(target_arch = "x86_64")]
                if self.simd == Simd::Avx512 && col + wide::WIDE <= frame.cols {
                    let more = self.group_rays(frame, col + LANES, row, LANES);
                    let mut both = [Ray::default(); wide::WIDE];
                    both[..LANES].copy_from_slice(&rays);
                    both[LANES..].copy_from_slice(&more);
                    if both.iter().all(|r| r.axis == both[0].axis) {
                        let (volume, sd, sb) = self.volume_for(both[0].axis, native, transposed);
                        let mut lane_values = [0.0f32; wide::WIDE];
                        lane_values.copy_from_slice(&values[col..col + wide::WIDE]);
                        let planes = self.grid.size[both[0].axis];
                        wide::increasing(&mut both, &mut lane_values, planes);
                        // SAFETY: AVX-512 was detected at construction; the rays' planes
                        // were verified in bounds by `ray`; the volume has WINDOW_SLACK.
                        unsafe { wide::back_rays(volume, &both, &lane_values, sd, sb) };
                        col += wide::WIDE;
                        continue;
                    }
                }
                #[cfg(target_arch = "x86_64")]
                if self.simd == Simd::Avx512
                    && count == LANES
                    && rays.iter().all(|r| r.axis == rays[0].axis)
                {
                    let (volume, sd, sb) = self.volume_for(rays[0].axis, native, transposed);
                    let mut lane_values = [0.0f32; LANES];
                    lane_values.copy_from_slice(group);
                    // SAFETY: AVX-512 was detected at construction; the rays' planes were
                    // verified in bounds by `ray`; the volume has WINDOW_SLACK.
                    unsafe { avx512::back_rays(volume, &rays, &lane_values, sd, sb) };
                    col += count;
                    continue;
                }
                for (ray, &value) in rays.iter().zip(group) {
                    if value != 0.0 {
                        let (volume, sd, sb) = self.volume_for(ray.axis, native, transposed);
                        back_ray(volume, ray, value, sd, sb);
                    }
                }
                col += count;
            }
        }
    }

    /// The partial volume (native or transposed, allocating the latter on first use) and
    /// the strides for rays of driving axis `axis`.
    fn volume_for<'a>(
        &self,
        axis: usize,
        native: &'a mut [f32],
        transposed: &'a mut Vec<f32>,
    ) -> (&'a mut [f32], usize, usize) {
        let (in_transposed, sd, sb) = self.layout(axis);
        if !in_transposed {
            return (native, sd, sb);
        }
        if transposed.is_empty() {
            *transposed = vec![0.0f32; self.padded_len() + WINDOW_SLACK];
        }
        (&mut transposed[..], sd, sb)
    }

    /// Restricts the SIMD kernels (to compare them with each other).
    #[cfg(test)]
    fn with_simd_at_most(mut self, simd: Simd) -> Self {
        self.simd = simd.min(self.simd);
        self
    }
}

impl LinearOperator for JosephProjector {
    fn domain_len(&self) -> usize {
        self.grid.len()
    }

    fn range_len(&self) -> usize {
        self.projection_len()
    }

    fn forward(&self, x: &[f32], y: &mut [f32]) {
        assert_eq!(x.len(), self.domain_len(), "forward: volume length");
        assert_eq!(y.len(), self.range_len(), "forward: projection length");
        let native = self.padded_copy(x, false);
        let transposed = self.padded_copy(x, true);
        let mut rows: Vec<(usize, usize, &mut [f32])> = Vec::new();
        let mut rest = y;
        for (f, frame) in self.frames.iter().enumerate() {
            let (this, tail) = rest.split_at_mut(frame.cols * frame.rows);
            rest = tail;
            for (row, data) in this.chunks_mut(frame.cols).enumerate() {
                rows.push((f, row, data));
            }
        }
        // Row-major over the frames: in a scan about one axis, row r of every frame
        // crosses nearly the same slabs of the volume, which then stay in cache.
        rows.sort_by_key(|&(f, row, _)| (row, f));
        rows.into_par_iter().for_each(|(f, row, data)| {
            self.forward_row([&native, &transposed], &self.frames[f], row, data);
        });
    }

    fn adjoint(&self, y: &[f32], x: &mut [f32]) {
        assert_eq!(y.len(), self.range_len(), "adjoint: projection length");
        assert_eq!(x.len(), self.domain_len(), "adjoint: volume length");
        // Detector rows of all frames, row-major (as in `forward`, for cache locality).
        let mut rows: Vec<(usize, usize)> = (0..self.frames.len())
            .flat_map(|f| (0..self.frames[f].rows).map(move |row| (f, row)))
            .collect();
        rows.sort_by_key(|&(f, row)| (row, f));
        let parts = rayon::current_num_threads().clamp(1, rows.len());
        let partials: Vec<(Vec<f32>, Vec<f32>)> = (0..parts)
            .into_par_iter()
            .map(|p| {
                let mut native = vec![0.0f32; self.padded_len() + WINDOW_SLACK];
                let mut transposed = Vec::new();
                let mine = &rows[p * rows.len() / parts..(p + 1) * rows.len() / parts];
                self.back_rows(y, mine, &mut native, &mut transposed);
                (native, transposed)
            })
            .collect();
        let [nx, ny, _] = self.grid.size;
        let [px, py, _] = self.padded;
        x.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slab)| {
            for j in 0..ny {
                let start = ((k + 1) * py + j + 1) * px + 1;
                let out = &mut slab[j * nx..(j + 1) * nx];
                out.copy_from_slice(&partials[0].0[start..start + nx]);
                for (native, _) in &partials[1..] {
                    for (o, v) in out.iter_mut().zip(&native[start..start + nx]) {
                        *o += v;
                    }
                }
                // The transposed partials hold voxel (i, j, k) at
                // ((k + 1) * px + i + 1) * py + j + 1.
                for (_, transposed) in partials.iter().filter(|p| !p.1.is_empty()) {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o += transposed[((k + 1) * px + i + 1) * py + j + 1];
                    }
                }
            }
        });
    }
}

/// Narrows `lo..=hi` (in t) to where `0 <= c0 + t * dc <= upper`.
#[inline(always)]
fn clip(lo: &mut f64, hi: &mut f64, c0: f64, dc: f64, upper: f64) {
    if dc == 0.0 {
        if !(c0 >= 0.0 && c0 <= upper) {
            *lo = f64::INFINITY;
            *hi = f64::NEG_INFINITY;
        }
        return;
    }
    let inv = 1.0 / dc;
    let t1 = -c0 * inv;
    let t2 = (upper - c0) * inv;
    let (tmin, tmax) = if dc > 0.0 { (t1, t2) } else { (t2, t1) };
    *lo = lo.max(tmin);
    *hi = hi.min(tmax);
}

/// The best forward kernel this CPU runs.
fn simd_available() -> Simd {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            Simd::Avx512
        } else if std::arch::is_x86_feature_detected!("avx2") {
            Simd::Avx2
        } else {
            Simd::None
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Simd::None
    }
}

/// Bilinear footprint at plane t of a ray: base index (axis a has stride 1) and the two
/// fractions.
#[inline(always)]
fn footprint(ray: &Ray, t: i32, sd: usize, sb: usize) -> (usize, f32, f32) {
    let tf = t as f32;
    let a = ray.a0 + tf * ray.da;
    let b = ray.b0 + tf * ray.db;
    // SAFETY: `JosephProjector::ray` verified 0 <= a < n_a + 1 (same for b) for every
    // plane of the ray, so the conversion cannot overflow.
    let (ia, ib) = unsafe { (a.to_int_unchecked::<i32>(), b.to_int_unchecked::<i32>()) };
    let fa = a - ia as f32;
    let fb = b - ib as f32;
    (t as usize * sd + ia as usize + ib as usize * sb, fa, fb)
}

/// The line integral of one ray through a padded volume.
fn forward_ray(padded: &[f32], ray: &Ray, sd: usize, sb: usize) -> f32 {
    let sample = |t: i32| {
        let (base, fa, fb) = footprint(ray, t, sd, sb);
        debug_assert!(base + 1 + sb < padded.len());
        // SAFETY: `JosephProjector::ray` verified that every plane in t_lo..=t_hi has its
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

/// Adds `value` times the ray's weights into a padded volume (the transpose of
/// [`forward_ray`]).
fn back_ray(padded: &mut [f32], ray: &Ray, value: f32, sd: usize, sb: usize) {
    let r = value * ray.weight_mm;
    let p = padded.as_mut_ptr();
    for t in ray.t_lo..=ray.t_hi {
        debug_assert!(footprint(ray, t, sd, sb).0 + 1 + sb < padded.len());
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
unsafe fn scatter_plane(p: *mut f32, ray: &Ray, r: f32, t: i32, sd: usize, sb: usize) {
    let (base, fa, fb) = footprint(ray, t, sd, sb);
    let rb1 = r * fb;
    let rb0 = r - rb1;
    let w10 = rb0 * fa;
    let w11 = rb1 * fa;
    // SAFETY: the caller guarantees the footprint is in bounds.
    unsafe {
        *p.add(base) += rb0 - w10;
        *p.add(base + 1) += w10;
        *p.add(base + sb) += rb1 - w11;
        *p.add(base + 1 + sb) += w11;
    }
}

/// The ray setup of eight adjacent pixels of a detector row in AVX-512 lanes (f64), with
/// exactly the IEEE operations of the scalar `JosephProjector::ray`, so the rays are the
/// same bit for bit. Groups that need the scalar code's special cases (lanes with
/// different driving axes, a ray parallel to a plane of its driving axis, NaNs in the
/// clipping) are left to it.
#[cfg(target_arch = "x86_64")]
mod setup {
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
    fn clip(
        lo: &mut __m512d,
        hi: &mut __m512d,
        c0: __m512d,
        dc: __m512d,
        upper: f64,
    ) -> Option<()> {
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
        let within = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(c0, zero)
            & _mm512_cmp_pd_mask::<_CMP_LE_OQ>(c0, upper);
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
        let mut rays = [Ray::default(); LANES];
        for (lane, ray) in rays.iter_mut().enumerate() {
            *ray = Ray {
                axis,
                t_lo: ends[0][lane],
                t_hi: ends[1][lane],
                a0: lanes[0][lane],
                da: lanes[1][lane],
                b0: lanes[2][lane],
                db: lanes[3][lane],
                weight_mm: lanes[4][lane],
            };
        }
        Some(rays)
    }
}

/// Eight rays in AVX2 lanes: their constants, and one masked-gather sample step.
#[cfg(target_arch = "x86_64")]
mod lanes {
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

    /// (ia, ib, fa, fb) of all lanes at plane t, with the scalar kernel's arithmetic.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) fn coords(l: &Lanes, t: i32) -> (__m256i, __m256i, __m256, __m256) {
        let tf = _mm256_set1_ps(t as f32);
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
        let (ia, ib, fa, fb) = coords(l, t);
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
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::lanes::{finish, gather_sample, load};
    use super::{Ray, LANES};
    use std::arch::x86_64::*;

    /// Line integrals of eight rays that share a driving axis, by masked gathers.
    ///
    /// # Safety
    /// The CPU must support AVX2 and every ray's planes must have their footprint inside
    /// `padded` (as `JosephProjector::ray` guarantees).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn forward_rays(
        padded: &[f32],
        rays: &[Ray; LANES],
        sd: usize,
        sb: usize,
    ) -> [f32; LANES] {
        let l = load(rays);
        let mut acc = _mm256_setzero_ps();
        for t in l.first..=l.last {
            // SAFETY: the caller's guarantee.
            acc = _mm256_add_ps(acc, unsafe {
                gather_sample(padded.as_ptr(), &l, t, sd, sb)
            });
        }
        finish(acc, rays)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::lanes::{bilinear, coords, finish, gather_sample, load, Lanes};
    use super::{Ray, LANES};
    use std::arch::x86_64::*;

    /// Where the active lanes of one plane fall in a window of 16 floats per volume row:
    /// the window of rows b and b + 1 (b + 2 where some lanes sit one row higher) starts at
    /// float `start`; lane i's pair is at `rel[i]`, `rel[i] + 1` of rows `drow[i]`,
    /// `drow[i] + 1` (counted from b); `up` marks the lanes with `drow` = 1.
    struct Window {
        start: usize,
        rel: __m256i,
        drow: __m256i,
        up: __mmask8,
    }

    /// The lanes visiting plane t (a mask of the eight).
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn active_lanes(l: &Lanes, t: i32) -> __mmask8 {
        if t >= l.common_lo && t <= l.common_hi {
            return 0xFF;
        }
        let tv = _mm256_set1_epi32(t);
        _mm256_cmp_epi32_mask::<_MM_CMPINT_LE>(l.t_lo, tv)
            & _mm256_cmp_epi32_mask::<_MM_CMPINT_LE>(tv, l.t_hi)
    }

    /// The window of the active lanes at plane t with footprints (ia, ib), or `None` where
    /// they do not fit one (spread over more than 14 voxels along a or 2 rows along b).
    ///
    /// The window's start is derived from an active lane's footprint, which the ray setup
    /// verified in bounds, so the window starts inside the padded grid.
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    ///
    /// `active` must not be empty.
    fn window(
        ia: __m256i,
        ib: __m256i,
        active: __mmask8,
        t: i32,
        sd: usize,
        sb: usize,
    ) -> Option<Window> {
        let (a_min, b_min) = if active == 0xFF {
            // Adjacent pixels: the end lanes are the extremes (verified below).
            (
                _mm256_cvtsi256_si32(ia).min(_mm256_extract_epi32::<7>(ia)),
                _mm256_cvtsi256_si32(ib).min(_mm256_extract_epi32::<7>(ib)),
            )
        } else {
            let m = active as __mmask16;
            (
                _mm512_mask_reduce_min_epi32(m, _mm512_castsi256_si512(ia)),
                _mm512_mask_reduce_min_epi32(m, _mm512_castsi256_si512(ib)),
            )
        };
        let base = a_min - 1;
        let rel = _mm256_sub_epi32(ia, _mm256_set1_epi32(base));
        let drow = _mm256_sub_epi32(ib, _mm256_set1_epi32(b_min));
        // Unsigned: a lane below the minimum would wrap to a huge value.
        let misfit = _mm256_mask_cmpgt_epu32_mask(active, rel, _mm256_set1_epi32(14))
            | _mm256_mask_cmpgt_epu32_mask(active, drow, _mm256_set1_epi32(1));
        if misfit != 0 {
            return None;
        }
        let up = _mm256_mask_cmpeq_epi32_mask(active, drow, _mm256_set1_epi32(1));
        // base + 1 is an active lane's voxel of this plane and row b, so the start is at
        // worst the last padding voxel of the previous row (t >= 1, sd >= 1).
        let start = (t as usize * sd + b_min as usize * sb).wrapping_add(base as isize as usize);
        Some(Window {
            start,
            rel,
            drow,
            up,
        })
    }

    /// Line integrals of eight rays that share a driving axis. On each plane where the
    /// visiting lanes fit a [`Window`], the rows are loaded as 16-float windows and the
    /// samples picked by permutes; other planes use masked gathers.
    ///
    /// # Safety
    /// The CPU must support AVX2, AVX-512F and AVX-512VL; every ray's planes must have
    /// their footprint inside `padded`, and `padded` must extend WINDOW_SLACK floats past
    /// the grid.
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    pub(super) unsafe fn forward_rays(
        padded: &[f32],
        rays: &[Ray; LANES],
        sd: usize,
        sb: usize,
    ) -> [f32; LANES] {
        let p = padded.as_ptr();
        let l = load(rays);
        let mut acc = _mm256_setzero_ps();
        let one = _mm256_set1_epi32(1);
        for t in l.first..=l.last {
            let active = active_lanes(&l, t);
            if active == 0 {
                continue;
            }
            let (ia, ib, fa, fb) = coords(&l, t);
            let Some(w) = window(ia, ib, active, t, sd, sb) else {
                // SAFETY: the caller's guarantee.
                acc = _mm256_add_ps(acc, unsafe { gather_sample(p, &l, t, sd, sb) });
                continue;
            };
            let rel1 = _mm256_add_epi32(w.rel, one);
            // SAFETY: the windows start inside the padded grid (see `window`); rows b and
            // b + 1 hold an active lane's footprint, row b + 2 is read only when some
            // active lane's footprint lies in rows b + 1 and b + 2; each window ends at most
            // WINDOW_SLACK floats past the grid.
            let row = |k: usize| unsafe {
                let at = p.add(w.start + k * sb);
                (_mm256_loadu_ps(at), _mm256_loadu_ps(at.add(8)))
            };
            let pick = |(lo, hi): (__m256, __m256)| {
                (
                    _mm256_permutex2var_ps(lo, w.rel, hi),
                    _mm256_permutex2var_ps(lo, rel1, hi),
                )
            };
            let (s00, s10) = pick(row(0));
            let (s01, s11) = pick(row(1));
            let (v00, v10, v01, v11) = if w.up == 0 {
                (s00, s10, s01, s11)
            } else {
                let (s02, s12) = pick(row(2));
                (
                    _mm256_mask_blend_ps(w.up, s00, s01),
                    _mm256_mask_blend_ps(w.up, s10, s11),
                    _mm256_mask_blend_ps(w.up, s01, s02),
                    _mm256_mask_blend_ps(w.up, s11, s12),
                )
            };
            // Inactive lanes may hold garbage (even NaN): masked off.
            acc = _mm256_mask_add_ps(acc, active, acc, bilinear(v00, v10, v01, v11, fa, fb));
        }
        finish(acc, rays)
    }

    /// The four bilinear weights (w00, w10, w01, w11) of `r` at fractions (fa, fb).
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn weights(r: __m256, fa: __m256, fb: __m256) -> [__m256; 4] {
        let rb1 = _mm256_mul_ps(r, fb);
        let rb0 = _mm256_sub_ps(r, rb1);
        let w10 = _mm256_mul_ps(rb0, fa);
        let w11 = _mm256_mul_ps(rb1, fa);
        [_mm256_sub_ps(rb0, w10), w10, _mm256_sub_ps(rb1, w11), w11]
    }

    /// OR of `1 << rel[i]` over the lanes in `lanes`.
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn position_mask(rel: __m256i, lanes: __mmask8) -> u16 {
        let bits = _mm256_maskz_sllv_epi32(lanes, _mm256_set1_epi32(1), rel);
        let x = _mm256_or_si256(bits, _mm256_shuffle_epi32::<0x4E>(bits));
        let x = _mm256_or_si256(x, _mm256_shuffle_epi32::<0xB1>(x));
        (_mm256_cvtsi256_si32(x) | _mm256_extract_epi32::<4>(x)) as u16
    }

    /// How the lanes' weights are placed into a window by `expand`.
    #[derive(Clone, Copy)]
    enum Placement {
        /// All positions distinct: one expand at the position mask.
        Distinct(u16),
        /// Neighbouring lanes may share a position but no three do: the even lanes, then
        /// the odd lanes, each at distinct positions (their masks).
        Split(u16, u16),
    }

    /// The window rows (b, b + 1 and, where some lanes sit one row higher, b + 2) of the
    /// weights `w` = (w00, w10, w01, w11) of lanes at increasing positions `rel`, or
    /// `None` where the positions need [`sum_lanes`].
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn expand_rows(rel: __m256i, up: __mmask8, w: [__m256; 4]) -> Option<[__m512; 3]> {
        let next = _mm256_permutevar8x32_epi32(rel, _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 7));
        let placement = if _mm256_cmpgt_epi32_mask(next, rel) & 0x7F == 0x7F {
            Placement::Distinct(position_mask(rel, 0xFF))
        } else {
            let next2 = _mm256_permutevar8x32_epi32(rel, _mm256_setr_epi32(2, 3, 4, 5, 6, 7, 7, 7));
            let rising = _mm256_cmpge_epi32_mask(next, rel) & 0x7F == 0x7F;
            if !(rising && _mm256_cmpgt_epi32_mask(next2, rel) & 0x3F == 0x3F) {
                return None;
            }
            Placement::Split(position_mask(rel, 0x55), position_mask(rel, 0xAA))
        };
        // Row window of weights `wa` at the lanes' positions plus `wb` one voxel on.
        let place = |wa: __m256, wb: __m256| -> __m512 {
            let (wa, wb) = (_mm512_castps256_ps512(wa), _mm512_castps256_ps512(wb));
            match placement {
                Placement::Distinct(m) => _mm512_add_ps(
                    _mm512_maskz_expand_ps(m, wa),
                    _mm512_maskz_expand_ps(m << 1, wb),
                ),
                Placement::Split(even, odd) => {
                    let ev = _mm512_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
                    let od = _mm512_setr_epi32(1, 3, 5, 7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
                    let e = _mm512_add_ps(
                        _mm512_maskz_expand_ps(even, _mm512_permutexvar_ps(ev, wa)),
                        _mm512_maskz_expand_ps(even << 1, _mm512_permutexvar_ps(ev, wb)),
                    );
                    let o = _mm512_add_ps(
                        _mm512_maskz_expand_ps(odd, _mm512_permutexvar_ps(od, wa)),
                        _mm512_maskz_expand_ps(odd << 1, _mm512_permutexvar_ps(od, wb)),
                    );
                    _mm512_add_ps(e, o)
                }
            }
        };
        let [w00, w10, w01, w11] = w;
        if up == 0 {
            return Some([place(w00, w10), place(w01, w11), _mm512_setzero_ps()]);
        }
        let down = !up;
        Some([
            place(
                _mm256_maskz_mov_ps(down, w00),
                _mm256_maskz_mov_ps(down, w10),
            ),
            place(
                _mm256_mask_blend_ps(up, w01, w00),
                _mm256_mask_blend_ps(up, w11, w10),
            ),
            place(_mm256_maskz_mov_ps(up, w01), _mm256_maskz_mov_ps(up, w11)),
        ])
    }

    /// The window rows of the weights of the `active` lanes at any positions (lanes at
    /// the same voxel add up), by masked adds, lane by lane.
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn sum_lanes(win: &Window, active: __mmask8, w: [__m256; 4]) -> [__m512; 3] {
        let mut rel = [0i32; LANES];
        let mut drow = [0i32; LANES];
        let mut ws = [[0.0f32; LANES]; 4];
        // SAFETY: unaligned stores into local arrays of eight elements.
        unsafe {
            _mm256_storeu_si256(rel.as_mut_ptr() as *mut __m256i, win.rel);
            _mm256_storeu_si256(drow.as_mut_ptr() as *mut __m256i, win.drow);
            for (o, v) in ws.iter_mut().zip(w) {
                _mm256_storeu_ps(o.as_mut_ptr(), v);
            }
        }
        let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let mut rows = [_mm512_setzero_ps(); 3];
        for lane in 0..LANES {
            if active & (1 << lane) == 0 {
                continue;
            }
            let at = _mm512_set1_epi32(rel[lane]);
            let here = _mm512_cmpeq_epi32_mask(iota, at);
            let next = here << 1;
            let k = drow[lane] as usize & 1;
            let add = |row: __m512, m: __mmask16, v: f32| {
                _mm512_mask_add_ps(row, m, row, _mm512_set1_ps(v))
            };
            rows[k] = add(add(rows[k], here, ws[0][lane]), next, ws[1][lane]);
            rows[k + 1] = add(add(rows[k + 1], here, ws[2][lane]), next, ws[3][lane]);
        }
        rows
    }

    /// Adds `values` times the weights of eight rays that share a driving axis into
    /// `padded` (the transpose of [`forward_rays`]). On each plane where the visiting
    /// lanes fit a [`Window`], their weights are placed into 16-float register windows of
    /// the rows (by `expand` where the positions allow, else by masked adds, so lanes at
    /// the same voxel add up) and each window is added to memory once; other planes go
    /// lane by lane.
    ///
    /// # Safety
    /// As [`forward_rays`]; `padded` is written, and must extend WINDOW_SLACK floats past
    /// the grid (the windows are stored back whole).
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    pub(super) unsafe fn back_rays(
        padded: &mut [f32],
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
        let p = padded.as_mut_ptr();
        let lane_by_lane = |t: i32| {
            for (ray, &r) in rays.iter().zip(&r) {
                if t < ray.t_lo || t > ray.t_hi || r == 0.0 {
                    continue;
                }
                // SAFETY: the ray's footprint at its own planes is in bounds.
                unsafe { super::scatter_plane(p, ray, r, t, sd, sb) };
            }
        };
        // SAFETY: unaligned load from a local array of eight elements.
        let r_v = unsafe { _mm256_loadu_ps(r.as_ptr()) };
        let reverse = _mm256_setr_epi32(7, 6, 5, 4, 3, 2, 1, 0);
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
            // Inactive lanes may hold garbage (even NaN): their weights are zeroed.
            let w = weights(r_v, fa, fb).map(|x| _mm256_maskz_mov_ps(active, x));
            let rows = if active != 0xFF {
                sum_lanes(&win, active, w)
            } else {
                // Lanes in increasing position order: as they are, or reversed.
                let first = _mm256_cvtsi256_si32(win.rel);
                let last = _mm256_extract_epi32::<7>(win.rel);
                let placed = if first <= last {
                    expand_rows(win.rel, win.up, w)
                } else {
                    let up = win.up.reverse_bits();
                    let rel = _mm256_permutevar8x32_epi32(win.rel, reverse);
                    expand_rows(rel, up, w.map(|x| _mm256_permutevar8x32_ps(x, reverse)))
                };
                match placed {
                    Some(rows) => rows,
                    None => sum_lanes(&win, active, w),
                }
            };
            // SAFETY: as in `forward_rays`, the windows start inside the padded grid and
            // end at most WINDOW_SLACK floats past it; row b + 2 is touched only where some
            // active lane's footprint lies in it; this thread owns the volume.
            unsafe {
                let add_row = |k: usize, v: __m512| {
                    let at = p.add(win.start + k * sb);
                    _mm512_storeu_ps(at, _mm512_add_ps(_mm512_loadu_ps(at), v));
                };
                add_row(0, rows[0]);
                add_row(1, rows[1]);
                if win.up != 0 {
                    add_row(2, rows[2]);
                }
            }
        }
    }
}

/// Sixteen rays of a detector row in AVX-512 lanes: the per-plane bookkeeping
/// (coordinates, window position, address) is shared by twice as many rays as in the
/// eight-lane kernels, and each volume row is touched as one 32-float window.
#[cfg(target_arch = "x86_64")]
mod wide {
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
        let (a_min, b_min) = if active == 0xFFFF {
            // Adjacent pixels: the end lanes are the extremes (verified below).
            (
                _mm512_cvtsi512_si32(ia).min(extract_last(ia)),
                _mm512_cvtsi512_si32(ib).min(extract_last(ib)),
            )
        } else {
            (
                _mm512_mask_reduce_min_epi32(active, ia),
                _mm512_mask_reduce_min_epi32(active, ib),
            )
        };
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
                    let g =
                        |off: usize| _mm512_mask_i32gather_ps::<4>(zero, active, idx, p.add(off));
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

    /// Adds `values` times the weights of sixteen rays that share a driving axis into
    /// `padded` (the transpose of [`forward_rays`]). On each plane where the visiting
    /// lanes fit a 32-float window (as in the forward kernel) and lie at non-decreasing
    /// positions in lane order (see [`increasing`]) with no three at one voxel, each row's weights are
    /// placed into two registers by `expand` (lanes at one voxel merged first) and added
    /// to memory once; other planes go lane by lane.
    ///
    /// # Safety
    /// As [`forward_rays`], and the CPU must support POPCNT; `padded` is written (the
    /// windows are stored back whole).
    #[target_feature(enable = "avx2,avx512f,avx512vl,popcnt")]
    pub(super) unsafe fn back_rays(
        padded: &mut [f32],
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
        let p = padded.as_mut_ptr();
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
            // Inactive lanes may hold garbage (even NaN): their weights are zeroed.
            let rb1 = _mm512_maskz_mul_ps(active, r_v, fb);
            let rb0 = _mm512_sub_ps(_mm512_maskz_mov_ps(active, r_v), rb1);
            let w10 = _mm512_mul_ps(rb0, fa);
            let w11 = _mm512_mul_ps(rb1, fa);
            let mut w = [_mm512_sub_ps(rb0, w10), w10, _mm512_sub_ps(rb1, w11), w11];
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
            let next = _mm512_permutexvar_epi32(shift1, rel);
            let pairs = (valid >> 1) as u16;
            // Lanes l whose position equals lane l + 1's (to be merged into lane l).
            let mut shared: u16 = 0;
            if _mm512_mask_cmpgt_epi32_mask(pairs, next, rel) != pairs {
                let triples = (valid >> 2) as u16;
                let next2 = _mm512_permutexvar_epi32(shift2, rel);
                if _mm512_mask_cmpge_epi32_mask(pairs, next, rel) != pairs
                    || _mm512_mask_cmpgt_epi32_mask(triples, next2, rel) != triples
                {
                    lane_by_lane(t);
                    continue;
                }
                shared = _mm512_mask_cmpeq_epi32_mask(pairs, next, rel);
            }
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
                let at = p.add(win.start + k * sb);
                _mm512_storeu_ps(at, _mm512_add_ps(_mm512_loadu_ps(at), lo));
                let at = at.add(16);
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

    /// Puts the rays (and their values) in order of increasing position along a at the
    /// middle plane, the order [`back_rays`] can place by `expand` (rays of a detector row
    /// keep their order along a on all planes); the sum does not depend on the order.
    pub(super) fn increasing(rays: &mut [Ray; WIDE], values: &mut [f32; WIDE], planes: usize) {
        let t = planes.div_ceil(2) as f32;
        let at = |r: &Ray| r.a0 + t * r.da;
        if at(&rays[WIDE - 1]) < at(&rays[0]) {
            rays.reverse();
            values.reverse();
        }
    }

    /// Bilinear interpolation of the four corner samples, as the scalar kernel.
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    #[inline]
    fn bilinear(
        v00: __m512,
        v10: __m512,
        v01: __m512,
        v11: __m512,
        fa: __m512,
        fb: __m512,
    ) -> __m512 {
        let v0 = _mm512_add_ps(v00, _mm512_mul_ps(fa, _mm512_sub_ps(v10, v00)));
        let v1 = _mm512_add_ps(v01, _mm512_mul_ps(fa, _mm512_sub_ps(v11, v01)));
        _mm512_add_ps(v0, _mm512_mul_ps(fb, _mm512_sub_ps(v1, v0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{BeamKind, Detector, Pose, Setup};
    use crate::recon::circular_pose;
    use nalgebra::{Point3, Vector3};
    use rand::{RngExt, SeedableRng};

    fn small_setup(cols: usize, rows: usize, pixel_mm: f64, principal_px: [f64; 2]) -> Setup {
        Setup {
            sdd_mm: 2160.0,
            detector: Detector {
                cols,
                rows,
                pixel_mm: [pixel_mm, pixel_mm * 1.1],
                principal_px,
            },
            robot: None,
            obstacles: Vec::new(),
        }
    }

    /// Rotated, translated poses (not a circle) seen by an off-centre detector.
    fn odd_poses() -> Vec<Pose> {
        [
            ([0.0, 0.0, 90.0], [0.0, 0.0, 400.0]),
            ([20.0, -35.0, 70.0], [3.0, -4.0, 380.0]),
            ([-110.0, 80.0, 15.0], [-2.5, 1.5, 420.0]),
            ([45.0, 44.0, 46.0], [1.0, 6.0, 395.0]),
            ([170.0, -5.0, -120.0], [0.0, -3.0, 405.0]),
        ]
        .iter()
        .map(|&(a, t)| {
            Pose::from_json(&crate::geometry::PoseJson {
                rz_ry_rx_deg: a,
                t_mm: t,
            })
        })
        .collect()
    }

    fn random_vec(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n).map(|_| rng.random::<f32>()).collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
    }

    fn assert_adjoint(projector: &JosephProjector, what: &str) {
        let x = random_vec(projector.domain_len(), 1);
        let y = random_vec(projector.range_len(), 2);
        let mut ax = vec![0.0; projector.range_len()];
        let mut aty = vec![0.0; projector.domain_len()];
        projector.forward(&x, &mut ax);
        projector.adjoint(&y, &mut aty);
        let (lhs, rhs) = (dot(&ax, &y), dot(&x, &aty));
        assert!(lhs > 0.0, "{what}: no ray hit the volume");
        let rel = (lhs - rhs).abs() / lhs.abs();
        assert!(
            rel < 1e-5,
            "{what}: <Ax,y> = {lhs}, <x,A'y> = {rhs}, rel {rel:e}"
        );
    }

    fn anisotropic_grid() -> VolumeGrid {
        VolumeGrid {
            size: [21, 17, 26],
            voxel_mm: [0.5, 0.6, 0.45],
            origin_mm: [-4.0, -6.5, -5.0],
        }
    }

    #[test]
    fn adjoint_identity_cone_rotated_translated_off_centre() {
        let setup = small_setup(37, 29, 2.5, [15.3, 11.8]);
        let geometries: Vec<_> = odd_poses()
            .iter()
            .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
            .collect();
        let projector = JosephProjector::new(&geometries, anisotropic_grid()).unwrap();
        assert_adjoint(&projector, "cone");
        assert_adjoint(
            &projector.clone().with_simd_at_most(Simd::Avx2),
            "cone, AVX2",
        );
        assert_adjoint(&projector.with_simd_at_most(Simd::None), "cone, scalar");
    }

    #[test]
    fn adjoint_identity_parallel() {
        let setup = small_setup(33, 31, 2.0, [17.2, 14.6]);
        let geometries: Vec<_> = odd_poses()
            .iter()
            .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Parallel))
            .collect();
        let grid = VolumeGrid::centred([24, 24, 24], 0.5, [0.7, -0.4, 1.1]).unwrap();
        let projector = JosephProjector::new(&geometries, grid).unwrap();
        assert_adjoint(&projector, "parallel");
        let projector = JosephProjector::new(&geometries, anisotropic_grid()).unwrap();
        assert_adjoint(&projector, "parallel, anisotropic");
    }

    #[test]
    fn simd_and_scalar_kernels_agree() {
        let setup = small_setup(64, 24, 2.0, [30.5, 11.5]);
        let geometries: Vec<_> = odd_poses()
            .iter()
            .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
            .collect();
        // Plus a circular scan whose rays are one voxel apart (the permute path's case).
        let circle = small_setup(40, 40, 2.7, [19.5, 19.5]);
        let geometries: Vec<_> = geometries
            .into_iter()
            .chain((0..12).map(|i| {
                let pose = circular_pose(i as f64 * 0.5, 400.0);
                ProjectionGeometry::from_pose(&circle, &pose, BeamKind::Cone)
            }))
            .collect();
        let grid = VolumeGrid::centred([30, 30, 30], 0.5, [0.0; 3]).unwrap();
        for grid in [anisotropic_grid(), grid] {
            let projector = JosephProjector::new(&geometries, grid).unwrap();
            let x = random_vec(projector.domain_len(), 3);
            let mut fast = vec![0.0; projector.range_len()];
            let mut plain = vec![0.0; projector.range_len()];
            projector
                .clone()
                .with_simd_at_most(Simd::None)
                .forward(&x, &mut plain);
            let y = random_vec(projector.range_len(), 4);
            let mut back_plain = vec![0.0; projector.domain_len()];
            let mut back_fast = vec![0.0; projector.domain_len()];
            projector
                .clone()
                .with_simd_at_most(Simd::None)
                .adjoint(&y, &mut back_plain);
            projector.adjoint(&y, &mut back_fast);
            for (i, (f, p)) in back_fast.iter().zip(&back_plain).enumerate() {
                assert!(
                    (f - p).abs() <= 1e-5 * p.abs().max(1.0),
                    "back projection, voxel {i}: {f} vs {p}"
                );
            }
            for level in [Simd::Avx2, Simd::Avx512] {
                projector
                    .clone()
                    .with_simd_at_most(level)
                    .forward(&x, &mut fast);
                for (i, (f, p)) in fast.iter().zip(&plain).enumerate() {
                    assert!(
                        (f - p).abs() <= 1e-5 * p.abs().max(1.0),
                        "{level:?} ray {i}: {f} vs {p}"
                    );
                }
            }
        }
    }

    /// Random cone and parallel frames, some with the source or the detector inside the
    /// volume, the detector tilted and its principal point far off-centre.
    fn random_geometries(seed: u64, count: usize) -> Vec<ProjectionGeometry> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut v = |scale: f64| {
            Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            ) * scale
        };
        (0..count)
            .map(|i| {
                let source = Point3::from(v(if i % 3 == 0 { 8.0 } else { 80.0 }));
                let beam = if i % 4 == 3 {
                    Beam::Parallel { direction: v(2.0) }
                } else {
                    Beam::Cone { source_mm: source }
                };
                ProjectionGeometry {
                    beam,
                    detector_origin_mm: Point3::from(v(if i % 5 == 0 { 6.0 } else { 90.0 })),
                    u_mm: v(1.5),
                    v_mm: v(1.5),
                    cols: 29 + i % 7,
                    rows: 9,
                }
            })
            .collect()
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_ray_setup_is_bitwise_scalar() {
        if simd_available() < Simd::Avx512 {
            return;
        }
        let bits = |r: &Ray| {
            (
                r.axis,
                r.t_lo,
                r.t_hi,
                [r.a0, r.da, r.b0, r.db, r.weight_mm].map(f32::to_bits),
            )
        };
        let circle = small_setup(40, 6, 2.7, [19.5, 2.5]);
        let mut geometries = random_geometries(7, 60);
        geometries.extend((0..16).map(|i| {
            let pose = circular_pose(i as f64 * 0.4, 400.0);
            ProjectionGeometry::from_pose(&circle, &pose, BeamKind::Cone)
        }));
        geometries.extend(odd_poses().iter().map(|p| {
            ProjectionGeometry::from_pose(
                &small_setup(37, 29, 2.5, [15.3, 11.8]),
                p,
                BeamKind::Parallel,
            )
        }));
        let grids = [
            anisotropic_grid(),
            VolumeGrid::centred([30, 30, 30], 0.5, [0.0; 3]).unwrap(),
        ];
        let (mut vector, mut total, mut hits) = (0, 0, 0);
        for grid in grids {
            let projector = JosephProjector::new(&geometries, grid).unwrap();
            for frame in &projector.frames {
                for row in 0..frame.rows {
                    for col in 0..frame.cols - LANES + 1 {
                        total += 1;
                        // SAFETY: AVX-512 was detected above.
                        let Some(rays) =
                            (unsafe { setup::rays(frame, grid.size, grid.voxel_mm, col, row) })
                        else {
                            continue;
                        };
                        vector += 1;
                        for (lane, ray) in rays.iter().enumerate() {
                            let scalar = projector.ray(frame, col + lane, row);
                            assert_eq!(bits(ray), bits(&scalar), "col {col} + {lane}, row {row}");
                            hits += (scalar.t_lo <= scalar.t_hi) as usize;
                        }
                    }
                }
            }
        }
        // Nearly all groups take the vector path, and many of their rays hit the grid.
        assert!(
            vector * 10 > total * 8,
            "{vector} of {total} groups vectorised"
        );
        assert!(hits > 1000, "{hits} rays hit");
    }

    /// Forward and back projection of every SIMD level against the scalar kernels.
    fn assert_kernels_agree(geometries: &[ProjectionGeometry], grid: VolumeGrid, what: &str) {
        let projector = JosephProjector::new(geometries, grid).unwrap();
        let scalar = projector.clone().with_simd_at_most(Simd::None);
        let x = random_vec(projector.domain_len(), 11);
        let y = random_vec(projector.range_len(), 12);
        let mut plain = vec![0.0; projector.range_len()];
        scalar.forward(&x, &mut plain);
        let mut back_plain = vec![0.0; projector.domain_len()];
        scalar.adjoint(&y, &mut back_plain);
        assert!(plain.iter().filter(|&&v| v > 0.0).count() > plain.len() / 10);
        for level in [Simd::Avx2, Simd::Avx512] {
            let fast = projector.clone().with_simd_at_most(level);
            let mut out = vec![0.0; projector.range_len()];
            fast.forward(&x, &mut out);
            for (i, (f, p)) in out.iter().zip(&plain).enumerate() {
                assert!(
                    (f - p).abs() <= 1e-5 * p.abs().max(1.0),
                    "{what}, {level:?} ray {i}: {f} vs {p}"
                );
            }
            let mut back = vec![0.0; projector.domain_len()];
            fast.adjoint(&y, &mut back);
            for (i, (f, p)) in back.iter().zip(&back_plain).enumerate() {
                assert!(
                    (f - p).abs() <= 1e-5 * p.abs().max(1.0),
                    "{what}, {level:?} back projection, voxel {i}: {f} vs {p}"
                );
            }
        }
    }

    #[test]
    fn simd_kernels_agree_on_random_and_dense_geometry() {
        // Random frames: any driving axis, rays entering and leaving through any face,
        // sources and detectors inside the volume (partial rays), tilted detectors.
        let random = random_geometries(21, 40);
        assert_kernels_agree(&random, anisotropic_grid(), "random, anisotropic");
        let grid = VolumeGrid::centred([26, 26, 26], 0.5, [0.3, -0.2, 0.1]).unwrap();
        assert_kernels_agree(&random, grid, "random");
        // Circular scans whose neighbouring rays are about 1.1, 0.7 and 0.3 voxels apart
        // (distinct, pairwise-shared and many-shared window positions), with the
        // principal point off-centre so that rows straddle voxel rows at varying places.
        for pitch in [3.0, 1.9, 0.8] {
            let setup = small_setup(48, 30, pitch, [21.7, 9.3]);
            let geometries: Vec<_> = (0..24)
                .map(|i| {
                    let pose = circular_pose(i as f64 * 0.27, 400.0);
                    ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone)
                })
                .collect();
            assert_kernels_agree(&geometries, grid, &format!("circle, pitch {pitch}"));
            assert_kernels_agree(
                &geometries,
                anisotropic_grid(),
                &format!("circle, pitch {pitch}, anisotropic"),
            );
        }
        let parallel: Vec<_> = odd_poses()
            .iter()
            .map(|p| {
                ProjectionGeometry::from_pose(
                    &small_setup(40, 30, 0.6, [20.5, 14.0]),
                    p,
                    BeamKind::Parallel,
                )
            })
            .collect();
        assert_kernels_agree(&parallel, anisotropic_grid(), "parallel");
    }

    /// A ball of radius `radius_mm` at `centre_mm`, voxelised with 5³ sub-samples per voxel.
    fn ball(grid: &VolumeGrid, centre_mm: Point3<f64>, radius_mm: f64) -> Vec<f32> {
        let sub = 5;
        let mut data = vec![0.0f32; grid.len()];
        for k in 0..grid.size[2] {
            for j in 0..grid.size[1] {
                for i in 0..grid.size[0] {
                    let c = grid.voxel_centre_mm(i, j, k);
                    let mut inside = 0;
                    for (si, sj, sk) in
                        (0..sub * sub * sub).map(|s| (s % sub, s / sub % sub, s / sub / sub))
                    {
                        let off = |n: usize, a: usize| {
                            ((n as f64 + 0.5) / sub as f64 - 0.5) * grid.voxel_mm[a]
                        };
                        let p = c + Vector3::new(off(si, 0), off(sj, 1), off(sk, 2));
                        if (p - centre_mm).norm() <= radius_mm {
                            inside += 1;
                        }
                    }
                    data[grid.index(i, j, k)] = inside as f32 / (sub * sub * sub) as f32;
                }
            }
        }
        data
    }

    #[test]
    fn ball_projection_matches_analytic_chords() {
        let grid = VolumeGrid::centred([48, 48, 48], 0.5, [0.0, 0.0, 0.0]).unwrap();
        let centre = Point3::new(0.4, -0.3, 0.2);
        let radius = 9.0;
        let x = ball(&grid, centre, radius);
        let setup = small_setup(33, 33, 1.5, [16.0, 16.0]);
        for kind in [BeamKind::Cone, BeamKind::Parallel] {
            for angle_deg in [0.0f64, 30.0, 45.0, 100.0] {
                let pose = circular_pose(angle_deg.to_radians(), 400.0);
                let g = ProjectionGeometry::from_pose(&setup, &pose, kind);
                let projector = JosephProjector::new(&[g], grid).unwrap();
                let mut y = vec![0.0; projector.range_len()];
                projector.forward(&x, &mut y);
                let mut checked = 0;
                for row in 0..g.rows {
                    for col in 0..g.cols {
                        let (start, dir) = g.ray(col as f64, row as f64);
                        let to_centre = centre - start;
                        let miss = (to_centre - dir * to_centre.dot(&dir)).norm();
                        // Central rays: within half the radius of the centre.
                        if miss > radius / 2.0 {
                            continue;
                        }
                        let chord = 2.0 * (radius * radius - miss * miss).sqrt();
                        let value = y[row * g.cols + col] as f64;
                        let rel = (value - chord).abs() / chord;
                        assert!(
                            rel < 0.01,
                            "{kind:?} {angle_deg}° pixel ({col}, {row}): {value} vs {chord} mm"
                        );
                        checked += 1;
                    }
                }
                assert!(
                    checked > 20,
                    "{kind:?} {angle_deg}°: only {checked} central rays"
                );
            }
        }
    }
}
