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
//! How it is fast:
//! - the volume is copied into a zero-padded grid (one voxel on every side), so every
//!   bilinear footprint inside the grid is in bounds; each ray's plane range is clipped
//!   once and its ends checked with the loop's own f32 arithmetic ([`rays`]), so the
//!   kernels need no per-step bounds checks;
//! - axis a always has stride 1: x-driven rays use a copy stored y fastest;
//! - adjacent rays of a pixel line run in SIMD lanes ([`avx2`]: eight; [`avx512_wide`]:
//!   sixteen), set up in f64 lanes bit for bit as the scalar setup ([`avx2::rays`],
//!   [`avx512::rays`]). A line is a detector row, or for poses whose rows land across the
//!   volume rows a sheared line of pixels whose image runs along them ([`lines`]). On each
//!   plane the rays' footprints are read or written as one window per volume row; planes
//!   where they spread wider take gathers (forward) or go ray by ray (back). [`scalar`]
//!   runs everywhere else, and is the reference;
//! - forward, pixel lines are processed in the order of where they reach along z (for a
//!   circle about z: row 0 of every frame, then row 1, …), so consecutive lines cross the
//!   same slabs of the volume, which then stay in cache; lines of tilted views, which
//!   reach across much of the volume, go frame by frame (see [`LinePlan`]);
//! - back projection writes into one shared padded volume (two layouts), cut into slabs
//!   along z, the slowest axis of both layouts: each task owns one slab and adds the
//!   planes of every ray whose footprint lies in it, band of rows by band and in a band
//!   frame by frame (see [`LinePlan`]). One thick slab per thread runs first, then the
//!   three-row seams between them (see `slabs`), one of them split in two where a thread
//!   would idle, half written through a halo of its planes (see `Halo`): no two tasks
//!   write the same memory at once, so the memory does not grow with the thread count and
//!   the result depends on it only through the slab boundaries and that split.
//!
//! The kernel path is the best the CPU runs, or the one `ROBCT_SIMD` (`scalar`, `avx2`,
//! `avx512`) forces; [`JosephProjector::kernel_counts`] says which kernels ran.

use super::LinearOperator;
use crate::error::{Error, Result};
use crate::geometry::{Beam, ProjectionGeometry, VolumeGrid};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod avx512_wide;
mod lines;
mod rays;
mod scalar;
mod simd;
#[cfg(test)]
mod tests;

use lines::{Group, PixelLines};
use scalar::{back_ray, forward_ray, scatter_plane};
pub use simd::{cpu_features, KernelCounts, SimdPath};
use simd::{Kernel, Tally};

/// Joseph forward projector and its adjoint for a list of frames on one volume grid.
///
/// Projection data are f32, frame-major, then detector row, then column (the order of
/// `geometries`); volume data are f32 in the grid's order (x fastest), attenuation per mm.
#[derive(Debug, Clone)]
pub struct JosephProjector {
    grid: VolumeGrid,
    frames: Vec<FrameRays>,
    /// How each frame's pixels run together in the lanes of a ray group.
    lines: Vec<PixelLines>,
    /// Start of each frame in the projection data, plus the total length at the end.
    offsets: Vec<usize>,
    /// Padded voxel counts (n + 2 per axis).
    padded: [usize; 3],
    /// Which CPU kernels the projections use.
    simd: SimdPath,
    /// Rays per kernel since construction (shared by clones).
    tally: Arc<Tally>,
    /// The pixel lines in processing order and where they reach along z, made on the
    /// first projection.
    line_plan: OnceLock<LinePlan>,
}

/// How the rays of a projector fall, to see where its time goes.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RayCensus {
    /// Rays driven along x (they use the transposed copy), y and z.
    pub rays_per_axis: [u64; 3],
    /// Rays that cross the grid.
    pub rays_hitting: u64,
    /// Mean planes per ray that crosses the grid.
    pub mean_planes: f64,
    /// Groups of eight adjacent rays of a row.
    pub groups: u64,
    /// Groups whose rays do not share one driving axis (they run scalar).
    pub mixed_groups: u64,
    /// Wall time of one pass of ray setup alone, s.
    pub setup_s: f64,
}

/// Extra zero floats after each padded volume, so that a 16- or 32-float window that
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

/// The volume held by a band of rows of the back order (see [`LinePlan`]): well within
/// the last-level cache of a workstation.
const BACK_BAND_BYTES: usize = 4 << 20;

/// Rows of the seams between the thick slabs of a back projection (see
/// `JosephProjector::slabs`): a slab writes at most one row (and a float) beyond its own
/// on either side, so slabs three rows apart never touch.
const SEAM_ROWS: usize = 3;

/// Padded planes of a seam's halo (see `Halo`): the seam's rows, the one above that its
/// footprints reach, and one on either side for the window stores' last and first floats.
const HALO_PLANES: usize = SEAM_ROWS + 3;

/// Rays per group of the setup and of the AVX2 kernels.
const LANES: usize = 8;

/// The two interpolation axes for each driving axis.
const OTHER_AXES: [(usize, usize); 3] = [(1, 2), (0, 2), (0, 1)];

/// Where the rays of one driving axis read and write: in the transposed copy (y
/// fastest) or the native one, the stride of the driving axis and that of axis b (axis a
/// has stride 1).
#[derive(Debug, Clone, Copy)]
struct Layout {
    transposed: bool,
    sd: usize,
    sb: usize,
}

/// The pixel lines (frame, line; see [`lines`]) of all frames in the back order, with the
/// footprint rows along z that each reaches (`(1, 0)` when none), and the forward order.
///
/// - Forward: the lines that reach at most an eighth of the rows along z (on a circle
///   about z, all of them) by the middle of their reach, then frame (on a circle: row 0 of
///   every frame, then row 1, …), so that lines crossing the same rows of the volume run
///   together and those rows stay in cache across frames. Then the wider lines (tilted
///   views) frame by frame: frames whose lines cross the same rows steeply look different
///   ways and share little, but neighbouring lines of one frame share half of what they
///   read. On the full sphere (B1S) that halves the simulated misses of a 512 kB cache in
///   the forward kernel (51 M to 30 M per pass) and was measured 10–20 % faster.
/// - Back: by bands of rows along z that hold about [`BACK_BAND_BYTES`] of the volume(s),
///   then frame, so that each frame's lines sweep a band once and neighbouring lines share
///   what they write. On a full sphere the frames that reach the same rows look different
///   ways and share little, and the forward order evicted what neighbouring lines of one
///   frame share: measured 3–8 % faster on B1S at 2 threads, and the same on a circle. (One
///   band for the whole volume, frame-major, was 60 % slower on a circle at one thread: a
///   frame then sweeps more than the caches hold.)
#[derive(Debug, Clone)]
struct LinePlan {
    lines: Vec<(usize, usize)>,
    z_extents: Vec<(i32, i32)>,
    /// Indices into `lines` in the forward order.
    forward_order: Vec<usize>,
    /// Whether some ray is x-driven (and needs the transposed volume).
    x_driven: bool,
}

/// The projection data that the forward tasks write, each its own lines' pixels.
struct SharedProjections(*mut f32);

// SAFETY: every pixel lies on exactly one line (see `lines`), and each line is written by
// one task only; the buffer outlives them.
unsafe impl Sync for SharedProjections {}

/// The padded volumes (native, transposed) that the slab tasks of a back projection write.
struct SharedVolumes {
    native: *mut f32,
    transposed: *mut f32,
}

// SAFETY: the tasks that share these pointers write disjoint slabs (see
// `JosephProjector::adjoint`), and the buffers outlive them.
unsafe impl Sync for SharedVolumes {}

/// A copy of the planes that half of a split seam writes (see `JosephProjector::adjoint`),
/// of each padded volume the plan uses: for seam (k0, k1), the [`HALO_PLANES`] padded
/// planes k0 − 1 ..= k1 + 1, and the slack after them. Its size does not depend on the
/// thread count: one seam at most is split.
struct Halo {
    /// Floats before the first plane in a padded volume.
    offset: usize,
    native: Vec<f32>,
    transposed: Vec<f32>,
}

impl Halo {
    /// The halo of seam `(k0, k1)` (k0 >= 1: seams lie between thick slabs).
    fn new((k0, k1): (i32, i32), padded: [usize; 3], x_driven: bool) -> Self {
        debug_assert_eq!((k1 - k0) as usize, SEAM_ROWS, "a seam's rows");
        let plane = padded[0] * padded[1];
        let len = HALO_PLANES * plane + WINDOW_SLACK;
        Halo {
            offset: (k0 as usize - 1) * plane,
            native: vec![0.0; len],
            transposed: if x_driven { vec![0.0; len] } else { Vec::new() },
        }
    }

    /// Pointers at which the halo's floats sit where the padded volumes' do: the base
    /// shifted back by `offset`, by wrapping arithmetic (the back kernels offset it the
    /// same way, and write only the halo's planes).
    fn volumes(&mut self) -> SharedVolumes {
        SharedVolumes {
            native: self.native.as_mut_ptr().wrapping_sub(self.offset),
            transposed: self.transposed.as_mut_ptr().wrapping_sub(self.offset),
        }
    }

    /// Adds the halo into the padded volumes.
    fn add_into(self, native: &mut [f32], transposed: &mut [f32]) {
        for (volume, halo) in [(native, &self.native), (transposed, &self.transposed)] {
            if halo.is_empty() {
                continue;
            }
            for (v, &h) in volume[self.offset..].iter_mut().zip(halo) {
                *v += h;
            }
        }
    }
}

impl JosephProjector {
    /// A projector for `geometries` (one per frame, in projection-data order) on `grid`.
    ///
    /// Fails when there are no frames, a frame has no pixels or non-finite vectors, or the
    /// padded grid is too large to index with 32-bit offsets (2³¹ voxels), or when
    /// `ROBCT_SIMD` names a kernel path this CPU cannot run (see [`SimdPath::from_env`]).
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
        let mut frames: Vec<FrameRays> = Vec::with_capacity(geometries.len());
        let mut offsets = Vec::with_capacity(geometries.len() + 1);
        let mut total = 0usize;
        for (index, g) in geometries.iter().enumerate() {
            if g.cols == 0 || g.rows == 0 || g.cols.max(g.rows) > i32::MAX as usize / 2 {
                return Err(Error::invalid(format!(
                    "projector: frame {index} has no pixels or too many along one side ({} × {})",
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
        let lines = frames
            .iter()
            .map(|f| PixelLines::for_frame(f, grid.size))
            .collect();
        Ok(JosephProjector {
            grid,
            frames,
            lines,
            offsets,
            padded,
            simd: SimdPath::from_env()?,
            tally: Arc::default(),
            line_plan: OnceLock::new(),
        })
    }

    /// The same projector on kernel path `simd` (to compare or measure the paths on one
    /// machine); fails when this CPU cannot run it.
    pub fn with_simd(mut self, simd: SimdPath) -> Result<Self> {
        simd.check()?;
        self.simd = simd;
        self.tally = Arc::default();
        Ok(self)
    }

    /// The kernel path the projections use.
    pub fn simd(&self) -> SimdPath {
        self.simd
    }

    /// Rays per kernel (setup, forward, back) since construction or [`Self::with_simd`].
    pub fn kernel_counts(&self) -> KernelCounts {
        self.tally.counts()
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

    /// Bytes of scratch memory a projection holds besides its input and output: two
    /// padded volumes (the two layouts) and the halo of a split seam ([`HALO_PLANES`]
    /// padded planes of each), whatever the thread count, plus the plan of its
    /// `plan_lines` pixel lines (at most a frame's rows plus columns per frame).
    pub fn scratch_bytes(grid: &VolumeGrid, plan_lines: usize) -> u128 {
        let plane = (grid.size[0] as u128 + 2) * (grid.size[1] as u128 + 2);
        let padded = plane * (grid.size[2] as u128 + 2);
        let halo = HALO_PLANES as u128 * plane;
        let plan_line = std::mem::size_of::<(usize, usize)>()
            + std::mem::size_of::<(i32, i32)>()
            + std::mem::size_of::<usize>();
        2 * (padded + halo + 2 * WINDOW_SLACK as u128) * 4 + plan_lines as u128 * plan_line as u128
    }

    /// The most pixel lines `frames` frames of `cols` × `rows` pixels can have (a frame has
    /// at most rows plus columns; see [`lines`]), for sizing the plan before there is one.
    pub fn plan_lines_bound(cols: usize, rows: usize, frames: usize) -> usize {
        (rows + cols) * frames
    }

    /// Every (frame, line) of the projector, frame-major.
    fn all_lines(&self) -> Vec<(usize, usize)> {
        (0..self.frames.len())
            .flat_map(|f| (0..self.lines[f].count()).map(move |line| (f, line)))
            .collect()
    }

    /// Counts the rays by driving axis and group, and times one pass of their setup.
    pub fn ray_census(&self) -> RayCensus {
        let start = std::time::Instant::now();
        let mut census = self
            .all_lines()
            .par_iter()
            .map(|&(f, line)| {
                let frame = &self.frames[f];
                let mut scratch = [0u64; Kernel::COUNT];
                let mut c = RayCensus::default();
                for group in self.lines[f].groups(line) {
                    let rays = self.group_rays(frame, &group, &mut scratch);
                    c.groups += 1;
                    c.mixed_groups += !same_axis(&rays[..group.count]) as u64;
                    for (lane, ray) in rays[..group.count].iter().enumerate() {
                        if group.fresh >> lane & 1 == 0 {
                            continue;
                        }
                        c.rays_per_axis[ray.axis] += 1;
                        if ray.t_lo <= ray.t_hi {
                            c.rays_hitting += 1;
                            c.mean_planes += (ray.t_hi - ray.t_lo + 1) as f64;
                        }
                    }
                }
                c
            })
            .reduce(RayCensus::default, |a, b| RayCensus {
                rays_per_axis: [0, 1, 2].map(|i| a.rays_per_axis[i] + b.rays_per_axis[i]),
                rays_hitting: a.rays_hitting + b.rays_hitting,
                mean_planes: a.mean_planes + b.mean_planes,
                groups: a.groups + b.groups,
                mixed_groups: a.mixed_groups + b.mixed_groups,
                setup_s: 0.0,
            });
        census.mean_planes /= census.rays_hitting.max(1) as f64;
        census.setup_s = start.elapsed().as_secs_f64();
        census
    }

    fn padded_len(&self) -> usize {
        self.padded[0] * self.padded[1] * self.padded[2]
    }

    /// Where rays of driving axis `axis` read and write: x-driven rays use a copy stored
    /// y fastest (then x, z); the others the grid's own order (x fastest).
    fn layout(&self, axis: usize) -> Layout {
        let [px, py, _] = self.padded;
        let (transposed, sd, sb) = match axis {
            0 => (true, py, py * px),
            1 => (false, px, px * py),
            _ => (false, px * py, px),
        };
        Layout { transposed, sd, sb }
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
                let plane = &x[k * ny * nx..(k + 1) * ny * nx];
                if transposed {
                    transpose_into(plane, [nx, ny], py, &mut slab[py..]);
                } else {
                    for (j, src) in plane.chunks_exact(nx).enumerate() {
                        slab[(j + 1) * px + 1..(j + 1) * px + 1 + nx].copy_from_slice(src);
                    }
                }
            });
        padded
    }

    /// The rays of the pixels of `group` (lanes 0..count; the rest default), eight at once
    /// in vector lanes where the path allows, bit for bit as the scalar setup.
    #[inline]
    fn group_rays(&self, frame: &FrameRays, group: &Group, tally: &mut [u64]) -> [Ray; LANES] {
        let count = group.count;
        #[cfg(target_arch = "x86_64")]
        if count == LANES && self.simd != SimdPath::Scalar {
            let (n, mm) = (self.grid.size, self.grid.voxel_mm);
            // SAFETY: the path's CPU features were checked when it was chosen (the AVX-512
            // path's include AVX2).
            let vector = unsafe {
                if self.simd == SimdPath::Avx512 && group.plain {
                    let (col, row) = (group.col[0] as usize, group.row[0] as usize);
                    avx512::rays(frame, n, mm, col, row)
                } else {
                    avx2::rays(frame, n, mm, &group.col, &group.row)
                }
            };
            if let Some(rays) = vector {
                tally[Kernel::setup(self.simd) as usize] += LANES as u64;
                return rays;
            }
        }
        tally[Kernel::SetupScalar as usize] += count as u64;
        let mut rays = [Ray::default(); LANES];
        for (lane, ray) in rays.iter_mut().enumerate().take(count) {
            let (col, row) = (group.col[lane], group.row[lane]);
            *ray = rays::ray(frame, self.grid.size, self.grid.voxel_mm, col, row);
        }
        rays
    }

    /// Forward-projects one pixel line of frame `f` from the padded copies (native,
    /// transposed) into `out` (all frames' data).
    fn forward_line(
        &self,
        volumes: [&[f32]; 2],
        (f, line): (usize, usize),
        out: &SharedProjections,
        tally: &mut [u64],
    ) {
        let frame = &self.frames[f];
        let base = self.offsets[f];
        let write = |group: &Group, values: &[f32]| {
            for (lane, &value) in values.iter().enumerate().take(group.count) {
                let index = group.index(lane);
                // SAFETY: the pixel lies on this line only, which no other task writes (see
                // `SharedProjections`); `index` is inside the frame.
                unsafe { *out.0.add(base + index) = value };
            }
        };
        let mut groups = self.lines[f].groups(line).peekable();
        while let Some(group) = groups.next() {
            let rays = self.group_rays(frame, &group, tally);
            #[cfg(target_arch = "x86_64")]
            if self.simd == SimdPath::Avx512 && group.count == LANES {
                if let Some(next) = groups.peek().filter(|g| g.count == LANES).copied() {
                    let more = self.group_rays(frame, &next, tally);
                    if let Some(both) = same_axis_pair(&rays, &more) {
                        let l = self.layout(both[0].axis);
                        // SAFETY: AVX-512 was checked when the path was chosen; every
                        // ray's planes were verified in bounds by the setup; the copies
                        // carry WINDOW_SLACK (32) floats after the grid.
                        let values = unsafe {
                            avx512_wide::forward_rays(
                                volumes[l.transposed as usize],
                                &both,
                                l.sd,
                                l.sb,
                            )
                        };
                        write(&group, &values[..LANES]);
                        write(&next, &values[LANES..]);
                        tally[Kernel::ForwardAvx512 as usize] += avx512_wide::WIDE as u64;
                        groups.next();
                        continue;
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            if self.simd != SimdPath::Scalar && group.count == LANES && same_axis(&rays) {
                let l = self.layout(rays[0].axis);
                // In increasing order along a, as the kernel's windows expect.
                let mut rays = rays;
                let planes = self.grid.size[rays[0].axis];
                let reversed = reversed_if_decreasing(&mut rays, planes);
                // SAFETY: AVX2 was checked when the path was chosen; every ray's planes
                // were verified in bounds by the setup; the copies carry WINDOW_SLACK
                // floats after the grid.
                let volume = volumes[l.transposed as usize];
                let mut values = unsafe {
                    if group.plain {
                        avx2::forward_rays::<true>(volume, &rays, l.sd, l.sb)
                    } else {
                        avx2::forward_rays::<false>(volume, &rays, l.sd, l.sb)
                    }
                };
                if reversed {
                    values.reverse();
                }
                write(&group, &values);
                tally[Kernel::ForwardAvx2 as usize] += LANES as u64;
                continue;
            }
            let mut values = [0.0f32; LANES];
            for (value, ray) in values.iter_mut().zip(&rays).take(group.count) {
                let l = self.layout(ray.axis);
                *value = forward_ray(volumes[l.transposed as usize], ray, l.sd, l.sb);
            }
            write(&group, &values);
            tally[Kernel::ForwardScalar as usize] += group.count as u64;
        }
    }

    /// The line plan, made on first use.
    fn plan(&self) -> &LinePlan {
        self.line_plan.get_or_init(|| self.make_line_plan())
    }

    /// The line plan (see [`LinePlan`]), from the rays' own setup.
    fn make_line_plan(&self) -> LinePlan {
        let lines = self.all_lines();
        // Per line its reach along z and whether it has x-driven rays.
        let reach: Vec<((i32, i32), bool)> = lines
            .par_iter()
            .map(|&(f, line)| {
                let frame = &self.frames[f];
                let mut scratch = [0u64; Kernel::COUNT];
                let (mut lo, mut hi, mut x_driven) = (i32::MAX, i32::MIN, false);
                for group in self.lines[f].groups(line) {
                    for ray in &self.group_rays(frame, &group, &mut scratch)[..group.count] {
                        if let Some((z0, z1)) = rays::z_extent(ray) {
                            (lo, hi) = (lo.min(z0), hi.max(z1));
                            x_driven |= ray.axis == 0;
                        }
                    }
                }
                (if lo <= hi { (lo, hi) } else { (1, 0) }, x_driven)
            })
            .collect();
        // The back order (that of `lines`): by band of `band` rows, then frame (see
        // `LinePlan`).
        let x_driven = reach.iter().any(|r| r.1);
        let row_bytes = self.padded[0] * self.padded[1] * 4 * (1 + x_driven as usize);
        let band = (BACK_BAND_BYTES / row_bytes).max(1) as i32;
        let mut by_band: Vec<((usize, usize), (i32, i32))> =
            lines.into_iter().zip(reach.iter().map(|r| r.0)).collect();
        by_band.sort_by_key(|&(line, (z0, z1))| ((z0 + z1) / (2 * band), line));
        let (lines, z_extents): (Vec<_>, Vec<_>) = by_band.into_iter().unzip();
        let narrow = self.narrow_rows();
        let mut forward_order: Vec<usize> = (0..lines.len()).collect();
        forward_order.sort_by_key(|&i| forward_key(z_extents[i], lines[i], narrow));
        LinePlan {
            lines,
            z_extents,
            forward_order,
            x_driven,
        }
    }

    /// The most rows along z a line may reach and still take the forward z order (see
    /// [`LinePlan`]): an eighth of the grid, and at least 8.
    fn narrow_rows(&self) -> i32 {
        (self.grid.size[2] as i32 / 8).max(8)
    }

    /// The slabs of a back projection on `threads` threads: a partition of the footprint
    /// rows along z (0 ..= n_z), in order, of one thick slab per thread with a seam of
    /// [`SEAM_ROWS`] rows between each two. The thick slabs run first, side by side
    /// (seams keep their writes apart), then the seams: a ray crossing the whole volume is
    /// set up once per slab, 2T − 1 times on T threads, and most rays of a circle stay in
    /// one thick slab. Fewer thick slabs where they would be thinner than a seam; one slab
    /// where the planes are too small for the window stores' reach (under 64 floats) or
    /// there is one thread.
    ///
    /// (Two slabs of equal thickness per thread, which a ray crossing them all is set up in
    /// 2T times, took 4 % more instructions on the z-driven views of B1S at two threads;
    /// in time the seams gained under 1 %, the idle thread of the seam phase taking back
    /// part of it. Slabs cut to hold equal numbers of ray planes were 2 % faster on a
    /// full sphere, whose outer slabs hold fewer, but 3 % slower on a circle, whose outer
    /// slabs cost more per plane.)
    fn slabs(&self, threads: usize) -> Vec<(i32, i32)> {
        let total = self.grid.size[2] + 1;
        let thick = if threads <= 1 || self.padded[0] * self.padded[1] < 64 {
            1
        } else {
            // t thick slabs of at least SEAM_ROWS rows and t - 1 seams.
            threads.min((total + SEAM_ROWS) / (2 * SEAM_ROWS)).max(1)
        };
        let rows = total - SEAM_ROWS * (thick - 1);
        let mut slabs = Vec::with_capacity(2 * thick - 1);
        for s in 0..thick {
            let start = s * SEAM_ROWS + s * rows / thick;
            let end = s * SEAM_ROWS + (s + 1) * rows / thick;
            slabs.push((start as i32, end as i32));
            if s + 1 < thick {
                slabs.push((end as i32, (end + SEAM_ROWS) as i32));
            }
        }
        slabs
    }

    /// Adds the planes of the rays of `proj` whose footprint rows along z lie in
    /// `k0..k1` into the shared volumes.
    ///
    /// # Safety
    /// The volumes must be padded volumes (with WINDOW_SLACK) of this projector, the
    /// transposed one allocated when the plan has x-driven rays, and no other task may
    /// write within one plane of rows `k0..=k1` meanwhile.
    unsafe fn back_slab(
        &self,
        proj: &[f32],
        plan: &LinePlan,
        (k0, k1): (i32, i32),
        (part, parts): (usize, usize),
        volumes: &SharedVolumes,
        tally: &mut [u64],
    ) {
        let target = |axis: usize| {
            let l = self.layout(axis);
            let p = if l.transposed {
                volumes.transposed
            } else {
                volumes.native
            };
            (p, l.sd, l.sb)
        };
        let mine = plan
            .lines
            .iter()
            .zip(&plan.z_extents)
            .skip(part)
            .step_by(parts);
        for (&(f, line), &(z0, z1)) in mine {
            if z1 < k0 || z0 >= k1 {
                continue;
            }
            let frame = &self.frames[f];
            let data = &proj[self.frame_range(f)];
            // The lane values; lanes already added by an earlier group of the line add 0.
            let values_of = |group: &Group| {
                let mut values = [0.0f32; LANES];
                for (lane, value) in values.iter_mut().enumerate().take(group.count) {
                    if group.fresh >> lane & 1 == 1 {
                        *value = data[group.index(lane)];
                    }
                }
                values
            };
            let clipped = |group: &Group, tally: &mut [u64]| {
                let mut rays = self.group_rays(frame, group, tally);
                #[cfg(target_arch = "x86_64")]
                if self.simd != SimdPath::Scalar && group.count == LANES && same_axis(&rays) {
                    // SAFETY: AVX2 was checked when the path was chosen (the AVX-512 path's
                    // features include it).
                    if unsafe { avx2::clip_lanes(&mut rays, k0, k1) } {
                        return rays;
                    }
                }
                for ray in rays.iter_mut().take(group.count) {
                    rays::clip_to_slab(ray, k0, k1);
                }
                rays
            };
            let mut groups = self.lines[f].groups(line).peekable();
            while let Some(group) = groups.next() {
                let mut values = values_of(&group);
                if values.iter().all(|&v| v == 0.0) {
                    continue;
                }
                let mut rays = clipped(&group, tally);
                #[cfg(target_arch = "x86_64")]
                if self.simd == SimdPath::Avx512 && group.count == LANES {
                    if let Some(next) = groups.peek().filter(|g| g.count == LANES).copied() {
                        let more = clipped(&next, tally);
                        if let Some(mut both) = same_axis_pair(&rays, &more) {
                            let (p, sd, sb) = target(both[0].axis);
                            let mut lane_values = [0.0f32; avx512_wide::WIDE];
                            lane_values[..LANES].copy_from_slice(&values);
                            lane_values[LANES..].copy_from_slice(&values_of(&next));
                            let planes = self.grid.size[both[0].axis];
                            increasing(&mut both, &mut lane_values, planes);
                            // SAFETY: AVX-512 was checked when the path was chosen; the
                            // rays' planes were verified in bounds by the setup and clipped
                            // to this slab, which the caller guarantees no other task writes.
                            unsafe { avx512_wide::back_rays(p, &both, &lane_values, sd, sb) };
                            tally[Kernel::BackAvx512 as usize] += avx512_wide::WIDE as u64;
                            groups.next();
                            continue;
                        }
                    }
                }
                #[cfg(target_arch = "x86_64")]
                if self.simd != SimdPath::Scalar && group.count == LANES && same_axis(&rays) {
                    let (p, sd, sb) = target(rays[0].axis);
                    let planes = self.grid.size[rays[0].axis];
                    increasing(&mut rays, &mut values, planes);
                    // SAFETY: AVX2 was checked when the path was chosen; the rest as above.
                    unsafe {
                        if group.plain {
                            avx2::back_rays::<true>(p, &rays, &values, sd, sb);
                        } else {
                            avx2::back_rays::<false>(p, &rays, &values, sd, sb);
                        }
                    }
                    tally[Kernel::BackAvx2 as usize] += LANES as u64;
                    continue;
                }
                for (ray, &value) in rays.iter().zip(&values).take(group.count) {
                    if value != 0.0 && ray.t_lo <= ray.t_hi {
                        let (p, sd, sb) = target(ray.axis);
                        // SAFETY: as above.
                        unsafe { back_ray(p, ray, value, sd, sb) };
                    }
                }
                tally[Kernel::BackScalar as usize] += group.count as u64;
            }
        }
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
        let plan = self.plan();
        let native = self.padded_copy(x, false);
        let transposed = if plan.x_driven {
            self.padded_copy(x, true)
        } else {
            Vec::new()
        };
        let out = SharedProjections(y.as_mut_ptr());
        // In the forward order (lines that cross the same slab together, for the caches).
        plan.forward_order.par_iter().for_each(|&i| {
            let mut tally = [0u64; Kernel::COUNT];
            self.forward_line([&native, &transposed], plan.lines[i], &out, &mut tally);
            self.tally.add(&tally);
        });
    }

    fn adjoint(&self, y: &[f32], x: &mut [f32]) {
        assert_eq!(y.len(), self.range_len(), "adjoint: projection length");
        assert_eq!(x.len(), self.domain_len(), "adjoint: volume length");
        let plan = self.plan();
        let mut native = vec![0.0f32; self.padded_len() + WINDOW_SLACK];
        let mut transposed = if plan.x_driven {
            vec![0.0f32; self.padded_len() + WINDOW_SLACK]
        } else {
            Vec::new()
        };
        let volumes = SharedVolumes {
            native: native.as_mut_ptr(),
            transposed: transposed.as_mut_ptr(),
        };
        let threads = rayon::current_num_threads();
        let slabs = self.slabs(threads);
        // Slab s writes rows k0 - 1 (its last float) to k1 + 1 at most; slabs of one
        // phase are two apart, with a slab of at least three rows between them. The thick
        // slabs run first, then the seams, one fewer than the threads: so that no thread
        // idles, the first seam is split by lines in two tasks, the second writing into a
        // halo copy of the planes it reaches, which is added in after them.
        let seams: Vec<(i32, i32)> = slabs.iter().skip(1).step_by(2).copied().collect();
        let mut halo = seams
            .first()
            .map(|&seam| Halo::new(seam, self.padded, plan.x_driven));
        let halo_volumes = halo.as_mut().map(|h| h.volumes());
        let run = |(slab, part, volumes): ((i32, i32), (usize, usize), &SharedVolumes)| {
            let mut tally = [0u64; Kernel::COUNT];
            // SAFETY: the volumes are this projector's padded volumes (the transposed one
            // allocated where the plan needs it), or a halo holding every plane the seam
            // writes; tasks of one phase write rows at least one apart, or different
            // buffers (see above).
            unsafe { self.back_slab(y, plan, slab, part, volumes, &mut tally) };
            self.tally.add(&tally);
        };
        slabs
            .par_iter()
            .step_by(2)
            .for_each(|&slab| run((slab, (0, 1), &volumes)));
        let mut seam_tasks: Vec<_> = seams.iter().map(|&s| (s, (0, 1), &volumes)).collect();
        if let Some(halo_volumes) = &halo_volumes {
            seam_tasks[0].1 = (0, 2);
            seam_tasks.push((seams[0], (1, 2), halo_volumes));
        }
        seam_tasks.into_par_iter().for_each(run);
        if let Some(halo) = halo {
            halo.add_into(&mut native, &mut transposed);
        }
        let [nx, ny, _] = self.grid.size;
        let [px, py, _] = self.padded;
        x.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slab)| {
            for (j, out) in slab.chunks_exact_mut(nx).enumerate() {
                let start = ((k + 1) * py + j + 1) * px + 1;
                out.copy_from_slice(&native[start..start + nx]);
            }
            // The transposed volume holds voxel (i, j, k) at
            // ((k + 1) * px + i + 1) * py + j + 1.
            if !transposed.is_empty() {
                let rows = &transposed[((k + 1) * px + 1) * py..((k + 1) * px + 1 + nx) * py];
                transpose_from(rows, [nx, ny], py, slab);
            }
        });
    }
}

/// Voxels along j per tile of the transpositions: a tile's rows along j are one cache
/// line of floats, and the other side's 16 rows stream along i.
const TILE: usize = 16;

/// Writes plane `plane` (n_i × n_j floats, i fastest) transposed into `rows`, whose row i
/// (of stride `stride`) takes the plane's column i from float 1 on. By tiles of [`TILE`]
/// values of j, so that both sides run along cache lines (element by element, one side
/// steps a row per value).
fn transpose_into(plane: &[f32], [ni, nj]: [usize; 2], stride: usize, rows: &mut [f32]) {
    for j0 in (0..nj).step_by(TILE) {
        let j1 = (j0 + TILE).min(nj);
        for i in 0..ni {
            let row = &mut rows[i * stride + 1 + j0..i * stride + 1 + j1];
            for (j, o) in (j0..j1).zip(row) {
                *o = plane[j * ni + i];
            }
        }
    }
}

/// Adds the transpose of `rows` (row i, of stride `stride`, holds column i of the plane
/// from float 1 on) into `plane` (n_i × n_j floats, i fastest), by tiles as
/// [`transpose_into`].
fn transpose_from(rows: &[f32], [ni, nj]: [usize; 2], stride: usize, plane: &mut [f32]) {
    for j0 in (0..nj).step_by(TILE) {
        let j1 = (j0 + TILE).min(nj);
        for i in 0..ni {
            let row = &rows[i * stride + 1 + j0..i * stride + 1 + j1];
            for (j, &v) in (j0..j1).zip(row) {
                plane[j * ni + i] += v;
            }
        }
    }
}

/// Where a line with footprint rows `(z0, z1)` goes in the forward order (see
/// [`LinePlan`]): the lines reaching at most `narrow` rows by the middle of their reach,
/// then the wide ones; frame and line after that.
fn forward_key(
    (z0, z1): (i32, i32),
    line: (usize, usize),
    narrow: i32,
) -> (bool, i32, (usize, usize)) {
    let wide = z1 - z0 > narrow;
    (wide, if wide { 0 } else { z0 + z1 }, line)
}

/// Whether all rays of a group share the driving axis.
fn same_axis(rays: &[Ray]) -> bool {
    rays.iter().all(|r| r.axis == rays[0].axis)
}

/// Two groups of eight as one of sixteen, where they all share the driving axis.
#[cfg(target_arch = "x86_64")]
fn same_axis_pair(first: &[Ray; LANES], second: &[Ray; LANES]) -> Option<[Ray; 2 * LANES]> {
    let mut both = [Ray::default(); 2 * LANES];
    both[..LANES].copy_from_slice(first);
    both[LANES..].copy_from_slice(second);
    same_axis(&both).then_some(both)
}

/// Puts the rays (and their values) in order of increasing position along a at the
/// middle plane, the order the AVX2 windows take (lane 0 the minimum) and the vector back
/// kernels place by `expand` (the rays of a pixel line keep their order along a on all
/// planes); the sum does not depend on it.
fn increasing<const N: usize>(rays: &mut [Ray; N], values: &mut [f32; N], planes: usize) {
    if reversed_if_decreasing(rays, planes) {
        values.reverse();
    }
}

/// Reverses rays that lie in decreasing order along a at the middle plane (a pixel line
/// runs one way or the other), and says whether it did.
fn reversed_if_decreasing<const N: usize>(rays: &mut [Ray; N], planes: usize) -> bool {
    let t = planes.div_ceil(2) as f32;
    let at = |r: &Ray| r.a0 + t * r.da;
    let decreasing = at(&rays[N - 1]) < at(&rays[0]);
    if decreasing {
        rays.reverse();
    }
    decreasing
}
