//! `robct bench --case calibrate`: detection and fitting time per 720 × 720 frame on one
//! thread, and the accuracy of both costs on a simulated default scan.

use super::frame::{detect_frame, fit_detections, FrameOptions};
use super::scenes::{nominal_poses, render_frame, SceneSpec};
use super::score::{interior_grid, pose_error, quantile};
use super::{Camera, Cost, HolderModel};
use crate::geometry::Setup;
use crate::holder::Holder;
use std::time::Instant;

/// CPU time of the calling thread (ms) from Linux's schedstat, when available: on a
/// shared machine wall time also counts other processes' turns.
fn thread_cpu_ms() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(text.split_whitespace().next()?.parse::<f64>().ok()? / 1e6)
}

/// Renders `frames` frames of the default circular scan (walnut inside, dose 20000,
/// errors 0.7 mm / 0.7°), then times detection and fitting per frame on the calling
/// thread and scores both costs. Returns a JSON report.
pub fn calibrate(frames: usize) -> serde_json::Value {
    let frames = frames.max(1);
    let spec = SceneSpec::default_circular(frames);
    let setup = Setup::paper();
    let camera = Camera::new(&setup);
    let holder = HolderModel::new(&Holder::builtin());
    let grid = interior_grid();
    let scene: Vec<_> = nominal_poses(&spec)
        .iter()
        .enumerate()
        .map(|(k, n)| render_frame(&spec, &setup, n, k))
        .collect();
    let mut report = serde_json::Map::new();
    for (name, cost) in [("spheres", Cost::Spheres), ("helix", Cost::Helix)] {
        let mut options = FrameOptions::default();
        options.fit.cost = cost;
        let (mut detect_s, mut fit_s) = (0.0, 0.0);
        let (mut detect_cpu, mut fit_cpu) = (Some(0.0), Some(0.0));
        let mut errors_um = Vec::new();
        let mut ok = 0;
        for f in &scene {
            let (t0, c0) = (Instant::now(), thread_cpu_ms());
            let mut det = detect_frame(&f.line_integrals, &camera, &holder, &f.nominal, false);
            let (t1, c1) = (Instant::now(), thread_cpu_ms());
            let fit = fit_detections(
                &f.line_integrals,
                &camera,
                &holder,
                &f.nominal,
                &mut det,
                &options,
            );
            let (t2, c2) = (Instant::now(), thread_cpu_ms());
            let add = |acc: Option<f64>, a: Option<f64>, b: Option<f64>| Some(acc? + b? - a?);
            detect_cpu = add(detect_cpu, c0, c1);
            fit_cpu = add(fit_cpu, c1, c2);
            detect_s += (t1 - t0).as_secs_f64();
            fit_s += (t2 - t1).as_secs_f64();
            // The fitted pose is scored whatever the status, to show the cost's accuracy.
            errors_um.push(
                pose_error(&camera, &grid, &fit.fitted, &f.truth).rms_displacement_mm * 1000.0,
            );
            ok += usize::from(fit.status.is_ok());
        }
        let n = scene.len() as f64;
        report.insert(
            name.to_string(),
            serde_json::json!({
                "detect_ms_per_frame": 1000.0 * detect_s / n,
                "fit_ms_per_frame": 1000.0 * fit_s / n,
                "detect_cpu_ms_per_frame": detect_cpu.map(|c| c / n),
                "fit_cpu_ms_per_frame": fit_cpu.map(|c| c / n),
                "median_um": quantile(&errors_um, 0.5),
                "p95_um": quantile(&errors_um, 0.95),
                "frames_ok": ok,
                "frames": scene.len(),
            }),
        );
    }
    serde_json::Value::Object(report)
}
