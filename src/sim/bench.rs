//! Renderer throughput, for `robct bench --case render`.

use super::{AnalyticPhantom, Exposure, NoiseStream, RenderOptions, Renderer, Sample};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::Holder;
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::time::Instant;

/// Renders `frames` noisy 720 × 720 frames (paper setup, walnut in the reference holder,
/// default options: 3 × 3 holder supersampling) on `threads` threads, one frame after the
/// other with each frame's rows in parallel, and reports frames per second.
pub fn render(frames: usize, threads: usize) -> Result<serde_json::Value> {
    let frames = frames.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::invalid(format!("cannot start {threads} threads: {e}")))?;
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
    let checksum: Result<u64> = pool.install(|| {
        poses
            .iter()
            .enumerate()
            .map(|(i, pose)| {
                let t = renderer.transmission(&setup, pose)?;
                let counts = exposure.counts(&t, 1, NoiseStream::Frame(i as u64));
                Ok(counts.par_iter().map(|&c| c as u64).sum::<u64>())
            })
            .sum()
    });
    let checksum = checksum?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(serde_json::json!({
        "case": "render",
        "frames": frames,
        "threads": threads,
        "cols": setup.detector.cols,
        "rows": setup.detector.rows,
        "seconds": seconds,
        "seconds_per_frame": seconds / frames as f64,
        "frames_per_second": frames as f64 / seconds,
        "checksum": checksum,
    }))
}
