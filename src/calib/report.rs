//! The calibration report figure (`calibration.png` beside calibration.json): per-frame RMS
//! reprojection, matched spheres, pose standard deviations and status against the frame
//! index, failed frames shaded in every panel and listed with their reasons, and the
//! joint refinement's parameters when `--refine` ran; for a multi-grasp scan, each pass's
//! frames, ok and failed counts and its coverage of the sphere of viewing directions.
//!
//! It is drawn from the calibration manifest as written, so it shows exactly what
//! calibration.json says.

use super::FitOptions;
use crate::figure::chart::Axes;
use crate::figure::{
    self, draw_text, fill_rect, format_value, Anchor, Colour, Legend, Marker, Rect, BLACK, SERIES,
};
use crate::io::manifest::{CalibFrame, CalibrationManifest};
use image::{Rgb, RgbImage};

const WIDTH_PX: u32 = 1400;
const LEFT_PX: i32 = 90;
const PLOT_W_PX: u32 = 1040;
const PANEL_H_PX: u32 = 140;
const PANEL_GAP_PX: i32 = 16;
const TEXT_PX: f32 = 15.0;
/// Colour of an ok frame and of failed frames' marks.
const OK: Colour = [0, 158, 115];
const FAILED: Colour = [200, 30, 30];

/// Why a frame failed, in groups a person can act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FailureKind {
    /// The frame file could not be read.
    Unreadable,
    /// Fewer isolated circles than the fit needs.
    TooFewDetected,
    /// Too few spheres matched to detections.
    TooFewMatched,
    /// Levenberg–Marquardt did not converge.
    NoConvergence,
    /// RMS reprojection above the gate.
    RmsAboveGate,
    /// The pose is implausibly far from the nominal one.
    FarFromNominal,
    /// The matched spheres do not determine the pose well.
    IllDetermined,
    /// Any other reason.
    Other,
}

impl FailureKind {
    /// The group of a calibration.json `status` ("ok" gives None).
    pub fn of_status(status: &str) -> Option<FailureKind> {
        if status == "ok" {
            return None;
        }
        let groups = [
            ("cannot read", FailureKind::Unreadable),
            ("spheres detected", FailureKind::TooFewDetected),
            ("spheres matched", FailureKind::TooFewMatched),
            ("converge", FailureKind::NoConvergence),
            ("RMS", FailureKind::RmsAboveGate),
            ("from nominal", FailureKind::FarFromNominal),
            ("poorly determined", FailureKind::IllDetermined),
        ];
        Some(
            groups
                .iter()
                .find(|(key, _)| status.contains(key))
                .map_or(FailureKind::Other, |g| g.1),
        )
    }

    /// A short label.
    pub fn label(self) -> &'static str {
        match self {
            FailureKind::Unreadable => "frame unreadable",
            FailureKind::TooFewDetected => "too few detected",
            FailureKind::TooFewMatched => "too few matched",
            FailureKind::NoConvergence => "no convergence",
            FailureKind::RmsAboveGate => "RMS above gate",
            FailureKind::FarFromNominal => "far from nominal",
            FailureKind::IllDetermined => "pose ill-determined",
            FailureKind::Other => "other",
        }
    }

    /// Its colour in the status strip.
    pub fn colour(self) -> Colour {
        match self {
            FailureKind::Unreadable => [40, 40, 40],
            FailureKind::TooFewDetected => [230, 159, 0],
            FailureKind::TooFewMatched => [213, 94, 0],
            FailureKind::NoConvergence => [120, 60, 180],
            FailureKind::RmsAboveGate => FAILED,
            FailureKind::FarFromNominal => [140, 90, 40],
            FailureKind::IllDetermined => [204, 121, 167],
            FailureKind::Other => [150, 150, 150],
        }
    }
}

/// Where the report of a calibration written to `calibration` goes: beside it, with the
/// extension `.png` (`calibration.json` → `calibration.png`).
pub fn report_path(calibration: &std::path::Path) -> std::path::PathBuf {
    let png = calibration.with_extension("png");
    if png == calibration {
        calibration.with_extension("report.png")
    } else {
        png
    }
}

/// One frame's numbers as the report plots them (NaN where calibration.json has none).
struct FrameRow {
    rms_px: f64,
    matched: f64,
    detected: f64,
    std_t_um: [f64; 3],
    std_r_deg: [f64; 3],
    failure: Option<FailureKind>,
}

fn frame_row(f: &CalibFrame) -> FrameRow {
    let triple = |key: &str, scale: f64| -> [f64; 3] {
        let v = f.extra.get("pose_std").and_then(|s| s.get(key));
        std::array::from_fn(|k| {
            v.and_then(|a| a.get(k))
                .and_then(|x| x.as_f64())
                .map_or(f64::NAN, |x| x * scale)
        })
    };
    FrameRow {
        rms_px: f.rms_reprojection_px.unwrap_or(f64::NAN),
        matched: f.spheres_matched.map_or(f64::NAN, |m| m as f64),
        detected: f.circles_detected.map_or(f64::NAN, |m| m as f64),
        std_t_um: triple("t_mm", 1000.0),
        std_r_deg: triple("rotation_deg", 1.0),
        failure: FailureKind::of_status(&f.status),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The top of a y axis: the largest ok value (or `floor`) with some headroom, so a
/// failed frame's huge value does not flatten the rest (it is drawn at the top edge).
fn y_top(rows: &[FrameRow], value: impl Fn(&FrameRow) -> f64, floor: f64) -> f64 {
    let ok_max = rows
        .iter()
        .filter(|r| r.failure.is_none())
        .map(&value)
        .filter(|v| v.is_finite())
        .fold(floor, f64::max);
    ok_max * 1.15
}

/// The calibration report of `manifest` (`title` names the scan); `gates` are the
/// thresholds the frames were judged by.
pub fn calibration_report(
    manifest: &CalibrationManifest,
    gates: &FitOptions,
    title: &str,
) -> RgbImage {
    let rows: Vec<FrameRow> = manifest.frames.iter().map(frame_row).collect();
    let notes = notes(manifest, &rows);
    let panels_h = 4 * (PANEL_H_PX as i32 + PANEL_GAP_PX);
    let strip_y = 78 + panels_h;
    let notes_y = strip_y + 110;
    let height = notes_y + 24 + 20 * notes.len().max(1) as i32 + 10;
    let mut img = RgbImage::from_pixel(WIDTH_PX, height as u32, Rgb([255, 255, 255]));
    let n = rows.len();
    let failed = rows.iter().filter(|r| r.failure.is_some()).count();
    draw_text(
        &mut img,
        &format!("Calibration report — {title}"),
        (LEFT_PX - 60, 10),
        Anchor::TopLeft,
        22.0,
        BLACK,
    );
    let summary = format!(
        "{n} frames: {} ok, {failed} failed (shaded red, listed below) · median RMS reprojection {} px · median spheres matched {}",
        n - failed,
        format_value(median(rows.iter().map(|r| r.rms_px).collect())),
        format_value(median(rows.iter().map(|r| r.matched).collect())),
    );
    draw_text(
        &mut img,
        &summary,
        (LEFT_PX - 60, 42),
        Anchor::TopLeft,
        TEXT_PX,
        BLACK,
    );
    let x_range = (-0.5, n.max(1) as f64 - 0.5);
    draw_panels(&mut img, &rows, gates, x_range);
    draw_status_strip(&mut img, &rows, x_range, strip_y);
    draw_text(
        &mut img,
        "Notes",
        (LEFT_PX - 60, notes_y),
        Anchor::TopLeft,
        17.0,
        BLACK,
    );
    for (k, line) in notes.iter().enumerate() {
        let at = (LEFT_PX - 60, notes_y + 24 + 20 * k as i32);
        draw_text(&mut img, line, at, Anchor::TopLeft, TEXT_PX - 1.0, BLACK);
    }
    img
}

/// The four panels against the frame index: RMS reprojection, spheres, pose σ position
/// and rotation, with the gates as dashed lines and failed frames shaded.
fn draw_panels(img: &mut RgbImage, rows: &[FrameRow], gates: &FitOptions, x_range: (f64, f64)) {
    let mut y = 78;
    let mut next_axes = |top: f64| {
        let area = Rect::new(LEFT_PX, y, PLOT_W_PX, PANEL_H_PX);
        y += PANEL_H_PX as i32 + PANEL_GAP_PX;
        Axes::new(area, x_range, (0.0, top))
    };
    let rms_axes = next_axes(y_top(rows, |r| r.rms_px, gates.max_rms_px * 1.2));
    let match_axes = next_axes(y_top(
        rows,
        |r| r.matched.max(r.detected),
        gates.min_matches as f64,
    ));
    let t_axes = next_axes(y_top(
        rows,
        |r| r.std_t_um.iter().fold(0.0, |a, &b| a.max(b)),
        1.0,
    ));
    let r_axes = next_axes(y_top(
        rows,
        |r| r.std_r_deg.iter().fold(0.0, |a, &b| a.max(b)),
        1e-3,
    ));
    for axes in [&rms_axes, &match_axes, &t_axes, &r_axes] {
        axes.draw_frame(img, None, "", TEXT_PX);
        for (i, r) in rows.iter().enumerate() {
            if r.failure.is_some() {
                axes.shade_index(img, i as f64, [255, 120, 120], 0.35);
            }
        }
    }
    draw_series(
        img,
        rows,
        &rms_axes,
        "RMS reprojection (px)",
        &[("RMS reprojection", |r| r.rms_px)],
    );
    rms_axes.threshold(
        img,
        gates.max_rms_px,
        FAILED,
        &format!("gate {} px", gates.max_rms_px),
        TEXT_PX,
    );
    draw_series(
        img,
        rows,
        &match_axes,
        "spheres",
        &[
            ("matched", |r| r.matched),
            ("detected circles", |r| r.detected),
        ],
    );
    match_axes.threshold(
        img,
        gates.min_matches as f64,
        FAILED,
        &format!("fewest for ok: {}", gates.min_matches),
        TEXT_PX,
    );
    draw_series(
        img,
        rows,
        &t_axes,
        "pose σ position (µm)",
        &[
            ("σ x", |r| r.std_t_um[0]),
            ("σ y", |r| r.std_t_um[1]),
            ("σ z (depth)", |r| r.std_t_um[2]),
        ],
    );
    draw_series(
        img,
        rows,
        &r_axes,
        "pose σ rotation (°)",
        &[
            ("σ about x", |r| r.std_r_deg[0]),
            ("σ about y", |r| r.std_r_deg[1]),
            ("σ about z", |r| r.std_r_deg[2]),
        ],
    );
}

/// A series getter.
type Series = (&'static str, fn(&FrameRow) -> f64);

/// Plots each series (ok frames as dots joined by lines, failed frames as red crosses) and
/// its legend to the right of the panel.
fn draw_series(
    img: &mut RgbImage,
    rows: &[FrameRow],
    axes: &Axes,
    y_label: &str,
    series: &[Series],
) {
    let area = axes.area;
    figure::draw_text_vertical(
        img,
        y_label,
        (area.x - 58, area.y + area.h as i32 / 2),
        Anchor::Centre,
        TEXT_PX,
        BLACK,
    );
    let mut legend = Legend::new(TEXT_PX - 1.0);
    for (k, (label, get)) in series.iter().enumerate() {
        let colour = SERIES[k];
        let ok: Vec<(f64, f64)> = rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                (
                    i as f64,
                    if r.failure.is_none() {
                        get(r)
                    } else {
                        f64::NAN
                    },
                )
            })
            .collect();
        if rows.len() <= 400 {
            axes.polyline(img, &ok, colour);
        }
        axes.points(img, &ok, Marker::Dot, colour);
        let bad: Vec<(f64, f64)> = rows
            .iter()
            .enumerate()
            .filter(|(_, r)| r.failure.is_some())
            .map(|(i, r)| (i as f64, if get(r).is_finite() { get(r) } else { 0.0 }))
            .collect();
        axes.points(img, &bad, Marker::XMark, FAILED);
        legend = legend.entry(Marker::Dot, colour, *label);
    }
    if rows.iter().any(|r| r.failure.is_some()) {
        legend = legend.entry(Marker::XMark, FAILED, "failed frame");
    }
    legend.draw(img, (area.right() + 12, area.y));
}

/// One cell per frame coloured by its status, the frame index under it, and a legend of
/// the status groups with their counts.
fn draw_status_strip(img: &mut RgbImage, rows: &[FrameRow], x_range: (f64, f64), y: i32) {
    let axes = Axes::new(Rect::new(LEFT_PX, y, PLOT_W_PX, 26), x_range, (0.0, 1.0));
    axes.draw_frame(img, Some("frame index"), "", TEXT_PX);
    draw_text(
        img,
        "status",
        (LEFT_PX - 8, y + 13),
        Anchor::Right,
        TEXT_PX,
        BLACK,
    );
    for (i, r) in rows.iter().enumerate() {
        let colour = r.failure.map_or(OK, FailureKind::colour);
        let (l, rgt) = (axes.px_x(i as f64 - 0.5), axes.px_x(i as f64 + 0.5));
        let l = l.max(LEFT_PX as f32);
        let w = ((rgt - l).round() as u32).max(1);
        fill_rect(img, Rect::new(l.round() as i32, y + 1, w, 24), colour, 1.0);
    }
    let mut counts: Vec<(Option<FailureKind>, usize)> = Vec::new();
    for r in rows {
        match counts.iter_mut().find(|c| c.0 == r.failure) {
            Some(c) => c.1 += 1,
            None => counts.push((r.failure, 1)),
        }
    }
    counts.sort();
    let mut x = LEFT_PX;
    for (kind, count) in counts {
        let (label, colour) = kind.map_or(("ok", OK), |k| (k.label(), k.colour()));
        let legend =
            Legend::new(TEXT_PX - 1.0).entry(Marker::Patch, colour, format!("{label}: {count}"));
        let rect = legend.draw(img, (x, y + 66));
        x = rect.right() + 8;
    }
}

/// A view "covers" the viewing directions within this angle of its own (about the spacing
/// of a 400-view sphere).
pub const COVERAGE_ANGLE_DEG: f64 = 10.0;

/// Probe directions over which coverage is counted.
const COVERAGE_PROBES: usize = 2000;

/// One pass of a multi-grasp scan as calibrated.
#[derive(Debug, Clone, PartialEq)]
pub struct PassSummary {
    /// Pass number (1 = the first); `None` for the total over all passes.
    pub pass: Option<usize>,
    /// Its grasp (`"all"` for the total).
    pub grasp: String,
    /// Frames in the pass.
    pub frames: usize,
    /// Frames with status ok.
    pub ok: usize,
    /// Share (0–1) of the sphere of viewing directions (holder frame) within
    /// [`COVERAGE_ANGLE_DEG`] of an ok frame's calibrated view.
    pub coverage: f64,
}

impl PassSummary {
    /// One line of the report, e.g. "pass 1 (side): 238 frames, 236 ok, 2 failed; …".
    pub fn line(&self) -> String {
        let name = match self.pass {
            Some(p) => format!("pass {p} ({})", self.grasp),
            None => "all passes".to_string(),
        };
        format!(
            "{name}: {} frames, {} ok, {} failed; covers {:.0} % of the viewing directions (within {COVERAGE_ANGLE_DEG}° of an ok view)",
            self.frames,
            self.ok,
            self.frames - self.ok,
            100.0 * self.coverage
        )
    }
}

/// The passes of a multi-grasp calibration (frames tagged `pass` / `grasp`, copied from
/// scan.json), then the total; empty when no frame carries a pass.
pub fn pass_summaries(frames: &[CalibFrame]) -> Vec<PassSummary> {
    let pass_of = |f: &CalibFrame| f.extra.get("pass").and_then(|p| p.as_u64());
    let mut passes: Vec<u64> = frames.iter().filter_map(pass_of).collect();
    if passes.is_empty() {
        return Vec::new();
    }
    passes.sort_unstable();
    passes.dedup();
    let probes = crate::robot::trajectory::sphere_views(COVERAGE_PROBES);
    let cos_limit = COVERAGE_ANGLE_DEG.to_radians().cos();
    let summary = |pass: Option<usize>, grasp: String, members: Vec<&CalibFrame>| {
        let views: Vec<_> = members
            .iter()
            .filter(|f| f.is_ok())
            .map(|f| {
                crate::robot::coverage::view_direction(&crate::geometry::Pose::from_json(&f.pose))
            })
            .collect();
        let covered = probes
            .iter()
            .filter(|p| views.iter().any(|v| p.dot(v) >= cos_limit))
            .count();
        PassSummary {
            pass,
            grasp,
            frames: members.len(),
            ok: views.len(),
            coverage: covered as f64 / probes.len() as f64,
        }
    };
    let mut out: Vec<PassSummary> = passes
        .iter()
        .map(|&p| {
            let members: Vec<&CalibFrame> =
                frames.iter().filter(|f| pass_of(f) == Some(p)).collect();
            let grasp = members
                .iter()
                .find_map(|f| f.extra.get("grasp").and_then(|g| g.as_str()))
                .unwrap_or("?")
                .to_string();
            summary(Some(p as usize), grasp, members)
        })
        .collect();
    out.push(summary(None, "all".to_string(), frames.iter().collect()));
    out
}

/// The text under the plots: failed frames with their reasons, the passes of a
/// multi-grasp scan, and the refinements.
fn notes(manifest: &CalibrationManifest, rows: &[FrameRow]) -> Vec<String> {
    const MAX_LISTED: usize = 12;
    let mut lines: Vec<String> = pass_summaries(&manifest.frames)
        .iter()
        .map(PassSummary::line)
        .collect();
    let failed: Vec<(usize, &CalibFrame)> = manifest
        .frames
        .iter()
        .enumerate()
        .filter(|(i, _)| rows[*i].failure.is_some())
        .collect();
    if failed.is_empty() {
        lines.push("Every frame calibrated (status ok).".to_string());
    }
    for (i, f) in failed.iter().take(MAX_LISTED) {
        lines.push(format!(
            "frame {i} ({}): {} — keeps its nominal pose",
            f.file, f.status
        ));
    }
    if failed.len() > MAX_LISTED {
        lines.push(format!(
            "… and {} more failed frames (calibration.json lists every one)",
            failed.len() - MAX_LISTED
        ));
    }
    if let Some(r) = manifest.extra.get("detector_refinement") {
        lines.extend(detector_refinement_lines(r));
    }
    for (key, value) in &manifest.extra {
        if key != "detector_refinement" && key.ends_with("_refinement") {
            lines.push(format!(
                "{}: {}",
                key.replace('_', " "),
                scalar_fields(value)
            ));
        }
    }
    lines
}

fn detector_refinement_lines(r: &serde_json::Value) -> Vec<String> {
    let num = |k: &str| r.get(k).and_then(|v| v.as_f64());
    let pair = |k: &str| -> Option<[f64; 2]> {
        let a = r.get(k)?.as_array()?;
        Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?])
    };
    let refined: Vec<&str> = r
        .get("refined")
        .and_then(|v| v.as_array())
        .map(|a| a.iter().filter_map(|s| s.as_str()).collect())
        .unwrap_or_default();
    let mut lines = vec![format!(
        "Joint detector refinement (--refine {}) over {} sphere observations, {} iterations:",
        refined.join(","),
        num("observations").map_or("?".into(), |v| format!("{v:.0}")),
        num("iterations").map_or("?".into(), |v| format!("{v:.0}")),
    )];
    if let (Some(from), Some(to), Some(std)) =
        (num("setup_sdd_mm"), num("sdd_mm"), num("sdd_std_mm"))
    {
        lines.push(format!(
            "    source–detector distance: setup {from:.3} mm → fitted {to:.3} ± {std:.3} mm"
        ));
    }
    if let (Some(from), Some(to), Some(std)) = (
        pair("setup_principal_px"),
        pair("principal_px"),
        pair("principal_std_px"),
    ) {
        lines.push(format!(
            "    principal point: setup ({:.2}, {:.2}) px → fitted ({:.2} ± {:.2}, {:.2} ± {:.2}) px",
            from[0], from[1], to[0], std[0], to[1], std[1]
        ));
    }
    let applied = r.get("applied").and_then(|v| v.as_bool()).unwrap_or(false);
    lines.push(format!(
        "    change {} σ: {}; RMS reprojection {} → {} px",
        num("change_sigma").map_or("?".into(), |v| format!("{v:.1}")),
        if applied {
            "applied, every frame refitted with it"
        } else {
            "not significant (≤ 3 σ), the setup's values kept"
        },
        num("rms_before_px").map_or("?".into(), |v| format!("{v:.4}")),
        num("rms_after_px").map_or("?".into(), |v| format!("{v:.4}")),
    ));
    lines
}

/// "key value, …" of an object's numbers, booleans and strings (other tools' records).
fn scalar_fields(v: &serde_json::Value) -> String {
    let Some(map) = v.as_object() else {
        return v.to_string();
    };
    map.iter()
        .filter_map(|(k, v)| match v {
            serde_json::Value::Number(x) => x.as_f64().map(|x| format!("{k} {}", format_value(x))),
            serde_json::Value::Bool(b) => Some(format!("{k} {b}")),
            serde_json::Value::String(s) => Some(format!("{k} {s}")),
            _ => None,
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pose, Setup};
    use crate::io::manifest::HolderRef;

    fn frame(status: &str, rms: Option<f64>, matched: Option<usize>) -> CalibFrame {
        let mut extra = serde_json::Map::new();
        if status == "ok" {
            extra.insert(
                "pose_std".into(),
                serde_json::json!({"rotation_deg": [0.001, 0.002, 0.001], "t_mm": [0.002, 0.002, 0.03]}),
            );
        }
        CalibFrame {
            file: "f.tif".into(),
            status: status.into(),
            pose: Pose::identity().to_json(),
            nominal: None,
            circles_detected: matched.map(|m| m + 1),
            spheres_matched: matched,
            rms_reprojection_px: rms,
            extra,
        }
    }

    #[test]
    fn statuses_fall_into_groups() {
        let of = FailureKind::of_status;
        assert_eq!(of("ok"), None);
        assert_eq!(
            of("failed: cannot read the frame (x)"),
            Some(FailureKind::Unreadable)
        );
        assert_eq!(
            of("failed: too few spheres matched (3, need 8)"),
            Some(FailureKind::TooFewMatched)
        );
        assert_eq!(
            of("failed: RMS reprojection 0.5 px above the gate of 0.3 px"),
            Some(FailureKind::RmsAboveGate)
        );
        assert_eq!(of("failed: something new"), Some(FailureKind::Other));
    }

    /// A failed frame is marked in the status strip in its group's colour, shaded in the
    /// panels, and listed with its reason; ok frames are green in the strip.
    #[test]
    fn failed_frames_are_marked_where_they_are() {
        let mut frames: Vec<CalibFrame> =
            (0..10).map(|_| frame("ok", Some(0.08), Some(48))).collect();
        frames[6] = frame("failed: too few spheres matched (3, need 8)", None, Some(3));
        let manifest = CalibrationManifest {
            setup: Setup::paper(),
            holder: HolderRef::Inline(Box::new(crate::holder::Holder::builtin())),
            scan: "scan.json".into(),
            frames,
            extra: serde_json::Map::new(),
        };
        let img = calibration_report(&manifest, &FitOptions::default(), "test");
        let rows: Vec<FrameRow> = manifest.frames.iter().map(frame_row).collect();
        assert_eq!(notes(&manifest, &rows).len(), 1);
        assert!(notes(&manifest, &rows)[0].starts_with("frame 6 (f.tif): failed: too few"));
        let strip_y = 78 + 4 * (PANEL_H_PX as i32 + PANEL_GAP_PX) + 13;
        let axes = Axes::new(
            Rect::new(LEFT_PX, 0, PLOT_W_PX, 10),
            (-0.5, 9.5),
            (0.0, 1.0),
        );
        for i in 0..10 {
            let x = axes.px_x(i as f64).round() as u32;
            let expected = if i == 6 {
                FailureKind::TooFewMatched.colour()
            } else {
                OK
            };
            assert_eq!(img.get_pixel(x, strip_y as u32).0, expected, "frame {i}");
        }
        // The first panel is shaded red behind frame 6 only: most pixels of the column
        // beside its centre are reddish (data marks and grid lines aside).
        let shaded = |i: usize| {
            let x = axes.px_x(i as f64).round() as u32 + 3;
            let red = (80..78 + PANEL_H_PX - 2)
                .filter(|&y| {
                    let p = img.get_pixel(x, y);
                    p[0] as i32 > p[1] as i32 + 30
                })
                .count();
            red > PANEL_H_PX as usize / 2
        };
        assert!(shaded(6), "frame 6 not shaded");
        assert!(!shaded(2) && !shaded(7), "an ok frame is shaded");
    }

    #[test]
    fn refinement_is_described() {
        let r = serde_json::json!({"refined": ["sdd"], "applied": true, "change_sigma": 24.3,
            "setup_sdd_mm": 2160.0, "sdd_mm": 2170.004, "sdd_std_mm": 0.41,
            "rms_before_px": 0.31, "rms_after_px": 0.08, "observations": 800, "iterations": 7});
        let lines = detector_refinement_lines(&r);
        assert!(
            lines[1].contains("2160.000 mm → fitted 2170.004 ± 0.410 mm"),
            "{lines:?}"
        );
        assert!(lines.last().unwrap().contains("applied"), "{lines:?}");
    }
}
