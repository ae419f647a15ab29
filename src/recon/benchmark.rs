//! The projector benchmark cases B1 and B2: forward and back projection throughput and
//! the cost of one CG iteration on a standard circular cone-beam scan.

use super::SolverOptions;
use super::{circular_geometries, conjugate_gradient, JosephProjector, LinearOperator};
use crate::error::Result;
use crate::geometry::{BeamKind, Detector, Setup, VolumeGrid};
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
fn timed(f: &mut dyn FnMut()) -> (f64, f64) {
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

    /// Runs the case on the current rayon pool.
    pub fn run(&self) -> Result<ProjectorTimings> {
        let n = self.detector_px;
        let centre = (n as f64 - 1.0) / 2.0;
        let setup = Setup {
            sdd_mm: 2160.0,
            detector: Detector {
                cols: n,
                rows: n,
                pixel_mm: [self.pixel_mm; 2],
                principal_px: [centre, centre],
            },
            robot: None,
            obstacles: Vec::new(),
        };
        let geometries = circular_geometries(&setup, self.frames, 400.0, BeamKind::Cone);
        let grid = VolumeGrid::centred([self.voxels; 3], self.voxel_mm, [0.0; 3])?;
        let projector = JosephProjector::new(&geometries, grid)?;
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
        let updates = (self.frames * n * n * self.voxels) as f64;
        Ok(ProjectorTimings {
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
    let [nx, ny, nz] = grid.size;
    let half_width = grid.voxel_mm[0] * nx as f64 / 2.0;
    let mut data = vec![0.0f32; grid.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = grid.voxel_centre_mm(i, j, k);
                let r = (p.x * p.x + p.y * p.y).sqrt();
                let rod = ((p.x - 0.3 * half_width).powi(2) + p.y * p.y).sqrt();
                data[grid.index(i, j, k)] = if rod < 0.15 * half_width {
                    0.05
                } else if r < 0.8 * half_width {
                    0.02
                } else {
                    0.0
                };
            }
        }
    }
    data
}
