//! The demo's report: the tables (markdown, as printed and in report.md), the coverage
//! sentence of a multi-grasp plan, report.md itself and the paper-size time estimate.

use super::score::{CalibrationRow, Row};
use crate::error::Result;
use crate::robot::planner::Plan;
use std::fmt::Write as _;
use std::path::Path;

/// The reconstruction table.
pub fn table_markdown(rows: &[Row]) -> String {
    let mut t = String::from(
        "| reconstruction | method | poses | RMSE (1/mm) | PSNR (dB) | SSIM | pose error median (µm) | p95 (µm) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {:.5} | {:.2} | {:.4} | {:.1} | {:.1} |",
            r.name,
            r.method,
            r.poses,
            r.rmse_per_mm,
            r.psnr_db,
            r.ssim,
            r.pose_error_median_um,
            r.pose_error_p95_um
        );
    }
    t
}

/// The calibration table.
pub fn calibration_markdown(rows: &[CalibrationRow]) -> String {
    let mut out = String::from(
        "| holder model | frames ok | raw median | raw p95 | aligned median | aligned p95 |\n|---|---|---|---|---|---|\n",
    );
    // No ok frame means no score: a dash, not "NaN".
    let um = |v: f64| {
        if v.is_finite() {
            format!("{v:.1}")
        } else {
            "—".to_string()
        }
    };
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} / {} | {} | {} | {} | {} |",
            r.holder,
            r.frames_ok,
            r.frames,
            um(r.raw_median_um),
            um(r.raw_p95_um),
            um(r.aligned_median_um),
            um(r.aligned_p95_um)
        );
    }
    out
}

/// The time of each stage.
pub fn timing_markdown(times: &[(String, f64)]) -> String {
    let mut t = String::from("| stage | time (s) |\n|---|---|\n");
    for (name, secs) in times {
        let _ = writeln!(t, "| {name} | {secs:.1} |");
    }
    t
}

/// Per-pass coverage of a multi-grasp plan and the views no grasp reached (of
/// `requested`, with `frames` planned), for the report ("" for a one-grasp plan that
/// reached every view).
pub fn coverage_sentence(plan: &Plan, requested: usize, frames: usize) -> String {
    let passes: Vec<String> = plan
        .passes
        .iter()
        .enumerate()
        .map(|(k, p)| {
            format!(
                "pass {} ({} grasp) {} views",
                k + 1,
                p.grasp,
                p.indices.len()
            )
        })
        .collect();
    let mut coverage = if passes.is_empty() {
        String::new()
    } else {
        format!(
            " The views were planned over {} grasps with a regrasp stop between passes: {}.",
            passes.len(),
            passes.join(", ")
        )
    };
    if requested > frames {
        let _ = write!(
            coverage,
            " Of {requested} requested views, {} could not be reached in any grasp \
             (collision, or the hand in the beam); plan.json lists each with its reason.",
            requested - frames
        );
    }
    coverage
}

/// What report.md says.
pub struct Report<'a> {
    /// The trajectory's name ("Circle", "Sphere").
    pub trajectory: &'a str,
    /// The demo's size ("Small", "Paper").
    pub size: &'a str,
    /// The seed of placement errors and noise.
    pub seed: u64,
    /// Frames scanned.
    pub frames: usize,
    /// Frames that failed calibration.
    pub failed: usize,
    /// σ of the placement error per axis (mm).
    pub error_mm: f64,
    /// σ of the placement error per axis (°).
    pub error_deg: f64,
    /// Voxels of the reconstructions.
    pub volume: [usize; 3],
    /// Their size (mm).
    pub voxel_mm: f64,
    /// Binning of the frames for reconstruction.
    pub recon_bin: usize,
    /// Plain CG iterations of the "before" runs.
    pub iterations: usize,
    /// The two tables ([`table_markdown`], [`calibration_markdown`]).
    pub table: &'a str,
    /// [`timing_markdown`].
    pub timing: &'a str,
    /// Whether calibrate reported failed frames.
    pub any_failed: bool,
    /// [`coverage_sentence`] and the single-grasp comparison.
    pub coverage: &'a str,
}

/// Writes report.md into the demo folder `dir` (which holds overlays/ with at most one
/// overlay, and the figures the report shows).
pub fn write_report(dir: &Path, report: &Report) -> Result<()> {
    let overlay = std::fs::read_dir(dir.join("overlays"))
        .ok()
        .and_then(|mut d| d.next())
        .and_then(|e| e.ok())
        .map(|e| format!("overlays/{}", e.file_name().to_string_lossy()));
    let Report {
        frames,
        failed,
        volume,
        recon_bin,
        coverage,
        table,
        timing,
        ..
    } = *report;
    let mut r = String::new();
    let _ = writeln!(
        r,
        "# robct demo — {} trajectory, {} size, seed {}\n",
        report.trajectory, report.size, report.seed
    );
    let _ = writeln!(
        r,
        "{frames} projections of the built-in walnut in the calibration holder, robot placement \
         errors σ {} mm and {}° per axis; reconstructions of {}×{}×{} voxels of {} mm from frames \
         binned {}×{}, each by the default (TV with its weight scaled to the measured noise) and, \
         as before this default, by plain CG for {} iterations; scores inside the holder interior \
         (radius 17 mm).{coverage}\n",
        report.error_mm,
        report.error_deg,
        volume[0],
        volume[1],
        volume[2],
        report.voxel_mm,
        recon_bin,
        recon_bin,
        report.iterations
    );
    let _ = writeln!(r, "## Against the phantom\n\n{table}");
    let _ =
        writeln!(
        r,
        "Pose error: RMS 3-D displacement of a grid filling the holder interior between the poses \
         used and the true poses. {failed} of {frames} frames failed calibration{}.\n",
        if report.any_failed { " and kept their nominal poses" } else { "" }
    );
    let _ = writeln!(
        r,
        "## Centre slices\n\nColumns (default reconstructions): reference (true poses), uncalibrated \
         (nominal poses), calibrated, phantom. Rows: xy, xz, yz planes through the holder centre (one gray window for all).\n\n\
         ![centre slices](figure_slices.png)\n"
    );
    let _ = writeln!(
        r,
        "## Calibration report\n\nPer frame: RMS reprojection, matched spheres, pose standard deviations \
         and status; failed frames are shaded and listed with their reasons.\n\n\
         ![calibration report](calibration.png)\n"
    );
    if let Some(o) = overlay {
        let _ = writeln!(
            r,
            "## Calibration of one frame\n\nRed crosses: detected spheres; blue: the holder's spheres \
             projected at the nominal pose; green: at the calibrated pose.\n\n![overlay]({o})\n"
        );
    }
    let _ = writeln!(
        r,
        "## The plan\n\n![plan](plan.png)\n\n## Time per stage\n\n{timing}"
    );
    let _ = writeln!(
        r,
        "Files: `trajectory.json` → `plan.json` → `scan/` → `calibration.json` → `vol_*.raw/.mhd`; \
         `poses_true.json` and `poses_nominal.json` are calibration files with the true and nominal \
         poses; `metrics.json` holds the numbers of the table; `phantom.raw` is the voxelised phantom."
    );
    crate::io::atomic_write_bytes(&dir.join("report.md"), r.as_bytes())
}

/// How long a demo of `projections` frames of 720 × 720 and `iterations` per
/// reconstruction into `volume` will take, from the benchmark throughputs of this kind of
/// machine scaled to its sizes: the message printed before anything starts.
pub fn paper_estimate(
    projections: usize,
    volume: [usize; 3],
    voxel_mm: f64,
    iterations: usize,
) -> String {
    let frames = projections as f64;
    let pixels = 720.0 * 720.0;
    let updates = frames * pixels * volume[0] as f64;
    // Figures measured with `robct bench` on 2 cores (README "Performance").
    let (render_s, calib_s, forward_rate, back_rate) = (0.035, 0.03, 1.7e9, 1.3e9);
    let recon_s = iterations as f64 * (updates / forward_rate + updates / back_rate);
    // Three pose sets, each by the default and by plain CG (about as long).
    let total_s = frames * (render_s + calib_s) + 6.0 * recon_s;
    let volume_gb = volume.iter().product::<usize>() as f64 * 4.0 / 1e9;
    format!(
        "paper size: {projections} frames of 720 × 720, {}³ volume of {voxel_mm} mm ({volume_gb:.1} GB per volume).\n\
         Estimated time on 2 cores: scan {:.0} min, calibrate {:.0} min, six reconstructions \
         {:.1} h each — about {:.1} h in all.",
        volume[0],
        frames * render_s / 60.0,
        frames * calib_s / 60.0,
        recon_s / 3600.0,
        total_s / 3600.0
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &'static str, psnr_db: f64) -> Row {
        Row {
            name,
            method: "default (TV, automatic)",
            volume_file: format!("vol_{name}.raw"),
            poses: "calibrated poses",
            rmse_per_mm: 0.001234567,
            psnr_db,
            ssim: 0.98765,
            pose_error_median_um: 12.34,
            pose_error_p95_um: 56.78,
        }
    }

    #[test]
    fn tables_round_as_the_report_promises_and_a_missing_score_is_a_dash() {
        let t = table_markdown(&[row("calibrated", 33.456)]);
        assert!(
            t.contains("| calibrated | default (TV, automatic) | calibrated poses | 0.00123 | 33.46 | 0.9877 | 12.3 | 56.8 |"),
            "{t}"
        );
        let c = calibration_markdown(&[CalibrationRow {
            holder: "CAD".into(),
            frames_ok: 0,
            frames: 12,
            raw_median_um: f64::NAN,
            raw_p95_um: f64::NAN,
            aligned_median_um: f64::NAN,
            aligned_p95_um: f64::NAN,
        }]);
        assert!(c.contains("| CAD | 0 / 12 | — | — | — | — |"), "{c}");
        let timing = timing_markdown(&[("scan".into(), 1.26)]);
        assert!(timing.ends_with("| scan | 1.3 |\n"), "{timing}");
    }

    #[test]
    fn the_paper_estimate_scales_with_frames_and_iterations() {
        let small = paper_estimate(100, [720; 3], 0.1, 50);
        let large = paper_estimate(1000, [720; 3], 0.1, 50);
        assert!(
            small.contains("100 frames") && small.contains("1.5 GB"),
            "{small}"
        );
        let hours = |s: &str| -> f64 {
            let tail = &s[s.find("about ").unwrap() + 6..];
            tail[..tail.find(' ').unwrap()].parse().unwrap()
        };
        assert!(
            (hours(&large) / hours(&small) - 10.0).abs() < 0.5,
            "{small} / {large}"
        );
    }
}
