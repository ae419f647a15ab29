//! Renderer throughput, for `robct bench --case render`.

use crate::error::Result;
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use crate::sim::{AnalyticPhantom, Exposure, NoiseStream, RenderOptions, Renderer, Sample};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::time::Instant;

/// What `robct bench --case render` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RenderReport {
    /// "render".
    pub case: &'static str,
    /// Frames rendered.
    pub frames: usize,
    /// Threads of the pool.
    pub threads: usize,
    /// Detector columns.
    pub cols: usize,
    /// Detector rows.
    pub rows: usize,
    /// Wall seconds of all frames.
    pub seconds: f64,
    /// Wall seconds per frame.
    pub seconds_per_frame: f64,
    /// Frames per wall second.
    pub frames_per_second: f64,
    /// Sum of every frame's counts (the same for every run: the frames were made).
    pub checksum: u64,
}

/// Renders `frames` noisy 720 × 720 frames (paper setup, walnut in the reference holder,
/// default options: 3 × 3 holder supersampling) on the current rayon pool, one frame after
/// the other with each frame's rows in parallel, and reports frames per second
/// (`robct bench --case render --threads 2`).
pub fn render(frames: usize) -> Result<RenderReport> {
    let frames = frames.max(1);
    let setup = Setup::paper();
    let renderer = Renderer::new(
        Some(&Holder::builtin()),
        Sample::Analytic(AnalyticPhantom::walnut()),
        RenderOptions::default(),
    )?;
    let exposure = Exposure::default();
    let upright = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let poses: Vec<Pose> = (0..frames)
        .map(|i| {
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.37 * i as f64);
            Pose::new(upright * turn, Vector3::new(0.0, 0.0, 400.0))
        })
        .collect();
    let start = Instant::now();
    let checksum: u64 = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| -> Result<u64> {
            let t = renderer.transmission(&setup, pose)?;
            let counts = exposure.counts(&t, 1, NoiseStream::Frame(i as u64));
            Ok(counts.par_iter().map(|&c| c as u64).sum::<u64>())
        })
        .sum::<Result<u64>>()?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(RenderReport {
        case: "render",
        frames,
        threads: rayon::current_num_threads(),
        cols: setup.detector.cols,
        rows: setup.detector.rows,
        seconds,
        seconds_per_frame: seconds / frames as f64,
        frames_per_second: frames as f64 / seconds,
        checksum,
    })
}
