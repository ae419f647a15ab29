//! The projector benchmark cases: B1 and B2 (forward and back projection throughput and
//! the cost of one CG iteration on a standard circular cone-beam scan), B1S (B1's sizes on
//! views the caller gives, e.g. a full sphere), and the paper's size extrapolated from a
//! measured fraction of its projections.

use crate::error::{Error, Result};
use crate::geometry::{BeamKind, Detector, Pose, ProjectionGeometry, Setup, VolumeGrid};
use crate::recon::SolverOptions;
use crate::recon::{
    circular_geometries, conjugate_gradient, memory_needed_bytes, JosephProjector, KernelCounts,
    LinearOperator, RayCensus, SimdPath, SolverKind,
};
use rayon::prelude::*;
use std::time::Instant;

/// A standard geometry: sdd 2160 mm, source–object 400 mm, `frames` views over 360° about
/// the vertical holder axis, principal point at the detector centre, and a cubic volume
/// centred on the holder origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectorCase {
    /// Case name ("B1", "B2").
    pub name: &'static str,
    /// Detector columns = rows.
    pub detector_px: usize,
    /// Pixel pitch (mm).
    pub pixel_mm: f64,
    /// Number of projections.
    pub frames: usize,
    /// Voxels per axis.
    pub voxels: usize,
    /// Voxel size (mm).
    pub voxel_mm: f64,
    /// Timed repetitions of each projection pass.
    pub repetitions: usize,
    /// CG iterations timed.
    pub cg_iterations: usize,
}

/// What a [`ProjectorCase`] measured.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ProjectorTimings {
    /// The kernel path the projector took.
    pub simd: SimdPath,
    /// Rays per kernel over the whole run (passes and CG).
    pub kernels: KernelCounts,
    /// Where the rays go: see [`RayCensus`].
    pub rays: RayCensus,
    /// Ray-voxel updates per pass: projections × pixels × nx.
    pub updates_per_pass: f64,
    /// Forward projection, seconds per pass (mean of the repetitions).
    pub forward_s_per_pass: f64,
    /// Back projection, seconds per pass.
    pub back_s_per_pass: f64,
    /// `updates_per_pass / forward_s_per_pass`.
    pub forward_updates_per_s: f64,
    /// `updates_per_pass / back_s_per_pass`.
    pub back_updates_per_s: f64,
    /// Seconds per CG iteration (mean over the timed iterations).
    pub cg_s_per_iteration: f64,
    /// Processor time (all threads) per forward pass, s; NaN where unknown. On a shared
    /// machine wall time includes waiting for the cores; this does not.
    pub forward_cpu_s_per_pass: f64,
    /// Processor time per back projection pass, s.
    pub back_cpu_s_per_pass: f64,
    /// Processor time per CG iteration, s.
    pub cg_cpu_s_per_iteration: f64,
    /// Processor time of the whole run / (wall time × threads): 1 when the threads had the
    /// cores to themselves.
    pub cpu_share: f64,
}

/// Processor time (user + system) this process has used, s, from /proc/self/stat; `None`
/// where that file does not exist.
fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15,
    // in clock ticks of 1/100 s (USER_HZ).
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Wall and processor seconds of `f`.
pub(super) fn timed(f: &mut dyn FnMut()) -> (f64, f64) {
    let cpu = process_cpu_s();
    let start = Instant::now();
    f();
    let wall = start.elapsed().as_secs_f64();
    let cpu = match (cpu, process_cpu_s()) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };
    (wall, cpu)
}

impl ProjectorCase {
    /// B1: 128 × 128 px of 3.375 mm, 180 projections, 128³ voxels of 0.625 mm.
    pub fn b1() -> Self {
        ProjectorCase {
            name: "B1",
            detector_px: 128,
            pixel_mm: 3.375,
            frames: 180,
            voxels: 128,
            voxel_mm: 0.625,
            repetitions: 5,
            cg_iterations: 5,
        }
    }

    /// B2: 256 × 256 px of 1.6875 mm, 360 projections, 256³ voxels of 0.3125 mm.
    pub fn b2() -> Self {
        ProjectorCase {
            name: "B2",
            detector_px: 256,
            pixel_mm: 1.6875,
            frames: 360,
            voxels: 256,
            voxel_mm: 0.3125,
            repetitions: 2,
            cg_iterations: 3,
        }
    }

    /// B1S: B1's sizes on 180 views the caller gives (robct bench passes the nominal
    /// poses of a full-sphere Fibonacci trajectory, as `robct plan` makes them).
    pub fn b1s() -> Self {
        ProjectorCase {
            name: "B1S",
            ..ProjectorCase::b1()
        }
    }

    /// The case's lab: sdd 2160 mm, a square detector centred on the central ray.
    pub fn setup(&self) -> Setup {
        let n = self.detector_px;
        let centre = (n as f64 - 1.0) / 2.0;
        Setup {
            sdd_mm: 2160.0,
            detector: Detector {
                cols: n,
                rows: n,
                pixel_mm: [self.pixel_mm; 2],
                principal_px: [centre, centre],
            },
            robot: None,
            obstacles: Vec::new(),
        }
    }

    /// Runs the case on the current rayon pool, on the standard circle.
    pub fn run(&self) -> Result<ProjectorTimings> {
        self.run_with(None, None)
    }

    /// Runs the case on the current rayon pool, on the holder poses `poses` (one per
    /// frame; the standard circle where `None`), on kernel path `simd` (the projector's
    /// default where `None`).
    pub fn run_with(
        &self,
        poses: Option<&[Pose]>,
        simd: Option<SimdPath>,
    ) -> Result<ProjectorTimings> {
        let setup = self.setup();
        let n = self.detector_px;
        let geometries = match poses {
            None => circular_geometries(&setup, self.frames, 400.0, BeamKind::Cone),
            Some(poses) => poses
                .iter()
                .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
                .collect(),
        };
        let grid = VolumeGrid::centred([self.voxels; 3], self.voxel_mm, [0.0; 3])?;
        let mut projector = JosephProjector::new(&geometries, grid)?;
        if let Some(simd) = simd {
            projector = projector.with_simd(simd)?;
        }
        let rays = projector.ray_census();
        let volume = cylinder_phantom(&grid);
        let mut projections = vec![0.0f32; projector.range_len()];
        let mut back = vec![0.0f32; projector.domain_len()];
        // Warm-up pass each way (page faults, caches), then the timed ones.
        projector.forward(&volume, &mut projections);
        projector.adjoint(&projections, &mut back);
        let reps = self.repetitions as f64;
        let (forward_s, forward_cpu_s) = timed(&mut || {
            for _ in 0..self.repetitions {
                projector.forward(&volume, &mut projections);
            }
        });
        let (back_s, back_cpu_s) = timed(&mut || {
            for _ in 0..self.repetitions {
                projector.adjoint(&projections, &mut back);
            }
        });
        drop(back);
        let options = SolverOptions {
            iterations: self.cg_iterations,
            tolerance: 0.0,
            ..SolverOptions::default()
        };
        let mut started = None;
        let mut finished = None;
        conjugate_gradient(&projector, &projections, None, &options, &mut |report| {
            let now = (Instant::now(), process_cpu_s().unwrap_or(f64::NAN));
            if report.iteration == 0 {
                started = Some(now);
            }
            finished = Some((report.iteration, now));
        })?;
        let (cg_s, cg_cpu_s) = match (started, finished) {
            (Some(s), Some((iterations, f))) if iterations > 0 => (
                (f.0 - s.0).as_secs_f64() / iterations as f64,
                (f.1 - s.1) / iterations as f64,
            ),
            _ => (f64::NAN, f64::NAN),
        };
        let wall = forward_s + back_s + cg_s * self.cg_iterations as f64;
        let cpu = forward_cpu_s + back_cpu_s + cg_cpu_s * self.cg_iterations as f64;
        let updates = (geometries.len() * n * n * self.voxels) as f64;
        Ok(ProjectorTimings {
            simd: projector.simd(),
            kernels: projector.kernel_counts(),
            rays,
            updates_per_pass: updates,
            forward_s_per_pass: forward_s / reps,
            back_s_per_pass: back_s / reps,
            forward_updates_per_s: updates * reps / forward_s,
            back_updates_per_s: updates * reps / back_s,
            cg_s_per_iteration: cg_s,
            forward_cpu_s_per_pass: forward_cpu_s / reps,
            back_cpu_s_per_pass: back_cpu_s / reps,
            cg_cpu_s_per_iteration: cg_cpu_s,
            cpu_share: cpu / (wall * rayon::current_num_threads() as f64),
        })
    }
}

/// A test object filling most of the grid: a cylinder about z with a denser off-centre rod
/// (0.02 and 0.05 per mm), so every ray carries a value.
fn cylinder_phantom(grid: &VolumeGrid) -> Vec<f32> {
    let [nx, ny, _] = grid.size;
    let half_width = grid.voxel_mm[0] * nx as f64 / 2.0;
    let mut data = vec![0.0f32; grid.len()];
    data.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..ny {
                for i in 0..nx {
                    let p = grid.voxel_centre_mm(i, j, k);
                    let r = (p.x * p.x + p.y * p.y).sqrt();
                    let rod = ((p.x - 0.3 * half_width).powi(2) + p.y * p.y).sqrt();
                    slab[j * nx + i] = if rod < 0.15 * half_width {
                        0.05
                    } else if r < 0.8 * half_width {
                        0.02
                    } else {
                        0.0
                    };
                }
            }
        });
    data
}

/// What [`paper_estimate`] measured and extrapolated: the paper's 1000 frames of 720 × 720
/// (the binned detector) into a 720³ volume of 0.1 mm, on the current rayon pool.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PaperEstimate {
    /// The kernel path the projector took.
    pub simd: SimdPath,
    /// Frames measured: the smaller and the larger fraction (evenly spaced over the
    /// paper's circle).
    pub measured_frames: [usize; 2],
    /// Forward projection, s per frame (the slope between the two fractions).
    pub forward_s_per_frame: f64,
    /// Back projection, s per frame.
    pub back_s_per_frame: f64,
    /// Forward and back projection, s per pass not proportional to the frames (padded
    /// copies, the final sum).
    pub fixed_s_per_pass: f64,
    /// One axpy over a volume-sized vector, s (CG makes three per iteration).
    pub volume_axpy_s: f64,
    /// One axpy over all 1000 frames' pixels, s (CG makes four per iteration).
    pub projection_axpy_s: f64,
    /// Extrapolated forward projection of 1000 frames, s.
    pub forward_s_per_pass: f64,
    /// Extrapolated back projection of 1000 frames, s.
    pub back_s_per_pass: f64,
    /// Extrapolated CG iteration: one forward, one back projection and the vector work.
    pub cg_s_per_iteration: f64,
    /// Threads that ran the measurement.
    pub threads: usize,
    /// Peak memory of an unweighted CG reconstruction (the paper's) at this size, bytes,
    /// as `robct reconstruct` estimates it ([`memory_needed_bytes`]; the same for any
    /// thread count and trajectory).
    pub peak_memory_bytes: u128,
    /// The same for `robct reconstruct`'s default: the TV solver with the counts' weights.
    pub peak_memory_default_bytes: u128,
}

/// The paper's case, from `measured_frames` and twice as many frames actually projected.
pub fn paper_estimate(measured_frames: usize, simd: Option<SimdPath>) -> Result<PaperEstimate> {
    const FRAMES: usize = 1000;
    if measured_frames == 0 || 2 * measured_frames > FRAMES {
        return Err(Error::invalid(format!(
            "paper estimate: measure 1 to {} frames, not {measured_frames}",
            FRAMES / 2
        )));
    }
    let setup = Setup::paper();
    let circle = circular_geometries(&setup, FRAMES, 400.0, BeamKind::Cone);
    let grid = VolumeGrid::centred([720; 3], 0.1, [0.0; 3])?;
    let volume = cylinder_phantom(&grid);
    let mut back = vec![0.0f32; grid.len()];
    let mut passes = Vec::new();
    let mut path = SimdPath::Scalar;
    for frames in [measured_frames, 2 * measured_frames] {
        let subset: Vec<_> = (0..frames).map(|i| circle[i * FRAMES / frames]).collect();
        let mut projector = JosephProjector::new(&subset, grid)?;
        if let Some(simd) = simd {
            projector = projector.with_simd(simd)?;
        }
        path = projector.simd();
        let mut projections = vec![0.0f32; projector.range_len()];
        // The back projection's plan is made once per projector: not timed.
        projector.adjoint(&projections, &mut back);
        let (forward_s, _) = timed(&mut || projector.forward(&volume, &mut projections));
        let (back_s, _) = timed(&mut || projector.adjoint(&projections, &mut back));
        passes.push((frames as f64, forward_s, back_s));
    }
    let (f1, fw1, bk1) = passes[0];
    let (f2, fw2, bk2) = passes[1];
    let forward_s_per_frame = ((fw2 - fw1) / (f2 - f1)).max(fw2 / f2 * 0.5);
    let back_s_per_frame = ((bk2 - bk1) / (f2 - f1)).max(bk2 / f2 * 0.5);
    let fixed_s_per_pass =
        ((fw2 + bk2) - (forward_s_per_frame + back_s_per_frame) * f2).max(0.0) / 2.0;
    let (volume_axpy_s, _) = timed(&mut || axpy(0.5, &volume, &mut back));
    let pixels = setup.detector.cols * setup.detector.rows;
    let mut a = vec![0.0f32; pixels * measured_frames];
    let b = vec![1.0f32; pixels * measured_frames];
    axpy(0.5, &b, &mut a); // first touch of the pages: not timed
    let (fraction_axpy_s, _) = timed(&mut || axpy(0.5, &b, &mut a));
    let projection_axpy_s = fraction_axpy_s * FRAMES as f64 / measured_frames as f64;
    let forward_s_per_pass = fixed_s_per_pass + forward_s_per_frame * FRAMES as f64;
    let back_s_per_pass = fixed_s_per_pass + back_s_per_frame * FRAMES as f64;
    Ok(PaperEstimate {
        simd: path,
        measured_frames: [measured_frames, 2 * measured_frames],
        forward_s_per_frame,
        back_s_per_frame,
        fixed_s_per_pass,
        volume_axpy_s,
        projection_axpy_s,
        forward_s_per_pass,
        back_s_per_pass,
        cg_s_per_iteration: forward_s_per_pass
            + back_s_per_pass
            + 3.0 * volume_axpy_s
            + 4.0 * projection_axpy_s,
        threads: rayon::current_num_threads(),
        peak_memory_bytes: memory_needed_bytes(
            &grid,
            pixels * FRAMES,
            JosephProjector::plan_lines_bound(setup.detector.cols, setup.detector.rows, FRAMES),
            SolverKind::ConjugateGradient,
            false,
            false,
        ),
        peak_memory_default_bytes: memory_needed_bytes(
            &grid,
            pixels * FRAMES,
            JosephProjector::plan_lines_bound(setup.detector.cols, setup.detector.rows, FRAMES),
            SolverKind::default(),
            true,
            false,
        ),
    })
}

/// `y += alpha x`, in parallel, as the solvers do it.
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    y.par_chunks_mut(1 << 16)
        .zip(x.par_chunks(1 << 16))
        .for_each(|(y, x)| y.iter_mut().zip(x).for_each(|(y, x)| *y += alpha * x));
}
