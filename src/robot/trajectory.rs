//! `trajectory.json`: what the holder should do during a scan, as a list of target holder
//! poses in the source frame (mm). The format is robct's own (`docs/trajectory.md`).
//!
//! Kinds (field `kind`):
//! * `circle` — `count` projections, angle `start_deg + range_deg * k / count`
//!   (k = 0 … count − 1, so a 360° circle does not repeat its first pose) about `axis`
//!   (source frame, through the isocentre; default [0, −1, 0], up), applied to
//!   `start_pose` (default: the holder upright at the isocentre, docs/formats.md's
//!   Rx(90°), t = isocentre). `range_deg` in (0, 360].
//! * `helix` — a circle whose `range_deg` may reach 3600 (ten turns) plus a travel of
//!   `travel_mm` along the axis, linear in the angle, centred on the start pose.
//! * `orientations` — an explicit list `poses` of docs/formats.md poses in the source frame.
//! * `sphere` — `count` viewing directions from a Fibonacci lattice over the full sphere.
//!   A viewing direction d is the beam direction (+z of the source frame) seen in the
//!   holder frame; the holder is turned so that d maps to +z and its grasp end (+w, where
//!   the hand holds it) leans as far as possible towards `grasp_direction` (source frame,
//!   default [0, −1, 0]: up, to the hand above). The directions are visited in latitude bands about w, alternating
//!   in azimuth (a boustrophedon), so consecutive views are neighbours and the holder's
//!   turn about w goes back and forth instead of winding up.
//!
//! * `calibration` — `count` views for calibrating the robot itself (`robct robot
//!   calibrate`): the upright holder turned about the vertical through a full turn while it
//!   also tilts by up to `tilt_deg` (default 30) about axes within ±45° of the beam and shifts by
//!   up to `shift_mm` (default 5) along each source axis, from a low-discrepancy (Halton)
//!   sequence; the views stay in the field of view and drive every joint through clearly
//!   different angles, which a circle about one axis does not.
//!
//! All kinds but `orientations` take `isocentre_mm` (default [0, 0, 400]).

use crate::error::{Error, Result};
use crate::geometry::{Pose, PoseJson};
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

/// Largest number of waypoints a trajectory may have.
pub const MAX_COUNT: usize = 100_000;

/// Start angle of [`Trajectory::paper_circle`] (degrees).
pub const PAPER_CIRCLE_START_DEG: f64 = 240.0;

/// The default isocentre (mm, source frame): 400 mm in front of the focal spot.
pub const DEFAULT_ISOCENTRE_MM: [f64; 3] = [0.0, 0.0, 400.0];

fn default_isocentre() -> [f64; 3] {
    DEFAULT_ISOCENTRE_MM
}
fn default_axis() -> [f64; 3] {
    [0.0, -1.0, 0.0]
}
fn default_range() -> f64 {
    360.0
}
fn default_grasp() -> [f64; 3] {
    [0.0, -1.0, 0.0]
}
fn default_tilt() -> f64 {
    30.0
}
fn default_shift() -> f64 {
    5.0
}

/// A `trajectory.json` as written (tagged by `kind`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Trajectory {
    /// N projections over an angular range about an axis through the isocentre.
    Circle {
        count: usize,
        #[serde(default)]
        start_deg: f64,
        #[serde(default = "default_range")]
        range_deg: f64,
        #[serde(default = "default_axis")]
        axis: [f64; 3],
        #[serde(default = "default_isocentre")]
        isocentre_mm: [f64; 3],
        #[serde(default, skip_serializing_if = "Option::is_none")]
        start_pose: Option<PoseJson>,
    },
    /// A circle plus travel along the axis.
    Helix {
        count: usize,
        #[serde(default)]
        start_deg: f64,
        #[serde(default = "default_range")]
        range_deg: f64,
        travel_mm: f64,
        #[serde(default = "default_axis")]
        axis: [f64; 3],
        #[serde(default = "default_isocentre")]
        isocentre_mm: [f64; 3],
        #[serde(default, skip_serializing_if = "Option::is_none")]
        start_pose: Option<PoseJson>,
    },
    /// An explicit list of holder poses (source frame).
    Orientations { poses: Vec<PoseJson> },
    /// N viewing directions over the full sphere.
    Sphere {
        count: usize,
        #[serde(default = "default_grasp")]
        grasp_direction: [f64; 3],
        #[serde(default = "default_isocentre")]
        isocentre_mm: [f64; 3],
    },
    /// Views that make the robot's kinematic parameters identifiable.
    Calibration {
        count: usize,
        #[serde(default = "default_tilt")]
        tilt_deg: f64,
        #[serde(default = "default_shift")]
        shift_mm: f64,
        #[serde(default = "default_isocentre")]
        isocentre_mm: [f64; 3],
    },
}

impl Trajectory {
    /// The paper's circle: `count` projections over 360° about the upright holder axis,
    /// starting at 240° — where, in the built-in lab, the whole turn stays on one IK branch
    /// (started at 0° the wrist runs out of range after about 265° and the planner has to
    /// insert a reconfiguration).
    pub fn paper_circle(count: usize) -> Trajectory {
        Trajectory::Circle {
            count,
            start_deg: PAPER_CIRCLE_START_DEG,
            range_deg: 360.0,
            axis: default_axis(),
            isocentre_mm: DEFAULT_ISOCENTRE_MM,
            start_pose: None,
        }
    }

    /// Parses and checks `trajectory.json` text; `path` names the file in messages.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Trajectory> {
        let t: Trajectory = serde_json::from_str(text)
            .map_err(|e| Error::file(path, format!("not a valid trajectory: {e}")))?;
        t.check().map_err(|m| Error::file(path, m))?;
        Ok(t)
    }

    /// Reads and checks a `trajectory.json`.
    pub fn load(path: &Path) -> Result<Trajectory> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Trajectory::from_json_str(&text, path)
    }

    /// The kind's name as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            Trajectory::Circle { .. } => "circle",
            Trajectory::Helix { .. } => "helix",
            Trajectory::Orientations { .. } => "orientations",
            Trajectory::Sphere { .. } => "sphere",
            Trajectory::Calibration { .. } => "calibration",
        }
    }

    /// Checks counts, angles and vectors; the message names the field.
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::invalid)
    }

    /// [`Self::validate`] with the bare message.
    fn check(&self) -> std::result::Result<(), String> {
        let count_ok = |count: usize, min: usize| -> std::result::Result<(), String> {
            if count < min || count > MAX_COUNT {
                return Err(format!(
                    "count must be between {min} and {MAX_COUNT} (got {count})"
                ));
            }
            Ok(())
        };
        let vec_ok = |name: &str, v: &[f64; 3], unit: bool| -> std::result::Result<(), String> {
            if !v.iter().all(|x| x.is_finite()) || (unit && Vector3::from(*v).norm() < 1e-9) {
                return Err(format!(
                    "{name} must be {} (got {v:?})",
                    if unit {
                        "a finite non-zero vector"
                    } else {
                        "finite"
                    }
                ));
            }
            Ok(())
        };
        let angles_ok = |start: f64, range: f64, max_range: f64| {
            if !(start.is_finite() && start.abs() <= 360.0) {
                return Err(format!("start_deg must be within ±360 (got {start})"));
            }
            if !(range > 0.0 && range <= max_range) {
                return Err(format!(
                    "range_deg must be in (0, {max_range}] (got {range})"
                ));
            }
            Ok(())
        };
        let pose_ok = |p: &Option<PoseJson>| match p {
            Some(p) if !p.is_finite() => Err("start_pose must be finite".to_string()),
            _ => Ok(()),
        };
        match self {
            Trajectory::Circle {
                count,
                start_deg,
                range_deg,
                axis,
                isocentre_mm,
                start_pose,
            } => {
                count_ok(*count, 1)?;
                angles_ok(*start_deg, *range_deg, 360.0)?;
                vec_ok("axis", axis, true)?;
                vec_ok("isocentre_mm", isocentre_mm, false)?;
                pose_ok(start_pose)
            }
            Trajectory::Helix {
                count,
                start_deg,
                range_deg,
                travel_mm,
                axis,
                isocentre_mm,
                start_pose,
            } => {
                count_ok(*count, 2)?;
                angles_ok(*start_deg, *range_deg, 3600.0)?;
                if !(travel_mm.is_finite() && travel_mm.abs() <= 2000.0) {
                    return Err(format!(
                        "travel_mm must be a finite length within ±2000 mm (got {travel_mm})"
                    ));
                }
                vec_ok("axis", axis, true)?;
                vec_ok("isocentre_mm", isocentre_mm, false)?;
                pose_ok(start_pose)
            }
            Trajectory::Orientations { poses } => {
                count_ok(poses.len(), 1).map_err(|e| format!("poses: {e}"))?;
                match poses.iter().position(|p| !p.is_finite()) {
                    Some(i) => Err(format!("poses[{i}] must be finite")),
                    None => Ok(()),
                }
            }
            Trajectory::Sphere {
                count,
                grasp_direction,
                isocentre_mm,
            } => {
                count_ok(*count, 2)?;
                vec_ok("grasp_direction", grasp_direction, true)?;
                vec_ok("isocentre_mm", isocentre_mm, false)
            }
            Trajectory::Calibration {
                count,
                tilt_deg,
                shift_mm,
                isocentre_mm,
            } => {
                count_ok(*count, 2)?;
                if !(tilt_deg.is_finite() && (0.0..=60.0).contains(tilt_deg)) {
                    return Err(format!("tilt_deg must be within [0, 60] (got {tilt_deg})"));
                }
                if !(shift_mm.is_finite() && (0.0..=50.0).contains(shift_mm)) {
                    return Err(format!(
                        "shift_mm must be within [0, 50] mm (got {shift_mm})"
                    ));
                }
                vec_ok("isocentre_mm", isocentre_mm, false)
            }
        }
    }

    /// The isocentre (mm, source frame) the trajectory turns about (the default for
    /// `orientations`).
    pub fn isocentre_mm(&self) -> Vector3<f64> {
        match self {
            Trajectory::Circle { isocentre_mm, .. }
            | Trajectory::Helix { isocentre_mm, .. }
            | Trajectory::Sphere { isocentre_mm, .. }
            | Trajectory::Calibration { isocentre_mm, .. } => Vector3::from(*isocentre_mm),
            Trajectory::Orientations { .. } => Vector3::from(DEFAULT_ISOCENTRE_MM),
        }
    }

    /// The target holder poses (holder → source frame, mm), in acquisition order.
    pub fn poses(&self) -> Vec<Pose> {
        match self {
            Trajectory::Circle {
                count,
                start_deg,
                range_deg,
                axis,
                isocentre_mm,
                start_pose,
            } => turning(
                *count,
                *start_deg,
                *range_deg,
                0.0,
                axis,
                isocentre_mm,
                start_pose,
                false,
            ),
            Trajectory::Helix {
                count,
                start_deg,
                range_deg,
                travel_mm,
                axis,
                isocentre_mm,
                start_pose,
            } => turning(
                *count,
                *start_deg,
                *range_deg,
                *travel_mm,
                axis,
                isocentre_mm,
                start_pose,
                true,
            ),
            Trajectory::Orientations { poses } => poses.iter().map(Pose::from_json).collect(),
            Trajectory::Sphere {
                count,
                grasp_direction,
                isocentre_mm,
            } => sphere_views(*count)
                .into_iter()
                .map(|d| {
                    view_pose(
                        &d,
                        &Vector3::from(*grasp_direction),
                        &Vector3::from(*isocentre_mm),
                    )
                })
                .collect(),
            Trajectory::Calibration {
                count,
                tilt_deg,
                shift_mm,
                isocentre_mm,
            } => calibration_views(*count, *tilt_deg, *shift_mm, &Vector3::from(*isocentre_mm)),
        }
    }
}

/// The k-th element of the van der Corput sequence in `base` (in [0, 1)).
fn halton(mut k: usize, base: usize) -> f64 {
    let (mut value, mut scale) = (0.0, 1.0 / base as f64);
    while k > 0 {
        value += (k % base) as f64 * scale;
        k /= base;
        scale /= base as f64;
    }
    value
}

/// The views of [`Trajectory::Calibration`]: spin about the vertical in acquisition order
/// (a full turn, so consecutive views are neighbours), tilt and shift from Halton
/// sequences in bases 2, 3 (tilt) and 5, 7, 11 (shift).
fn calibration_views(
    count: usize,
    tilt_deg: f64,
    shift_mm: f64,
    isocentre_mm: &Vector3<f64>,
) -> Vec<Pose> {
    let upright = upright_pose(isocentre_mm);
    let up = Vector3::new(0.0, -1.0, 0.0);
    (0..count)
        .map(|k| {
            // From the paper circle's start, where a full turn stays on one IK branch.
            let spin =
                (PAPER_CIRCLE_START_DEG + 360.0 * (k as f64 + 0.5) / count as f64).to_radians();
            // Tilts mostly in the image plane (about axes within ±45° of the beam): leaning
            // the top towards or away from the source would bring the hand above the holder
            // into the beam.
            let tilt = tilt_deg.to_radians() * (2.0 * halton(k + 1, 2) - 1.0);
            let heading = PI / 4.0 * (2.0 * halton(k + 1, 3) - 1.0);
            let tilt_axis = Unit::new_normalize(Vector3::new(heading.sin(), 0.0, heading.cos()));
            let rotation = UnitQuaternion::from_axis_angle(&tilt_axis, tilt)
                * UnitQuaternion::from_axis_angle(&Unit::new_normalize(up), spin)
                * upright.rotation();
            let shift = Vector3::new(
                2.0 * halton(k + 1, 5) - 1.0,
                2.0 * halton(k + 1, 7) - 1.0,
                2.0 * halton(k + 1, 11) - 1.0,
            ) * shift_mm;
            Pose::new(rotation, isocentre_mm + shift)
        })
        .collect()
}

/// The holder upright at `isocentre`: docs/formats.md's Rx(90°), w → −y.
pub fn upright_pose(isocentre_mm: &Vector3<f64>) -> Pose {
    Pose::from_rz_ry_rx(0.0, 0.0, PI / 2.0, *isocentre_mm)
}

#[allow(clippy::too_many_arguments)]
fn turning(
    count: usize,
    start_deg: f64,
    range_deg: f64,
    travel_mm: f64,
    axis: &[f64; 3],
    isocentre_mm: &[f64; 3],
    start_pose: &Option<PoseJson>,
    helix: bool,
) -> Vec<Pose> {
    let axis = Unit::new_normalize(Vector3::from(*axis));
    let iso = Vector3::from(*isocentre_mm);
    let start = start_pose.map_or_else(|| upright_pose(&iso), |p| Pose::from_json(&p));
    (0..count)
        .map(|k| {
            // A helix visits both ends of its travel; a circle spaces its views evenly.
            let f = if helix {
                k as f64 / (count - 1) as f64
            } else {
                k as f64 / count as f64
            };
            let angle = (start_deg + range_deg * f).to_radians();
            let turn = UnitQuaternion::from_axis_angle(&axis, angle);
            let shift = axis.into_inner() * (travel_mm * (f - 0.5));
            let offset = start.translation_mm() - iso;
            Pose::new(
                turn * start.rotation(),
                iso + turn * offset + if helix { shift } else { Vector3::zeros() },
            )
        })
        .collect()
}

/// `count` unit viewing directions (holder frame) from a Fibonacci lattice, polar angle
/// measured from w, ordered in latitude bands with alternating azimuth.
pub fn sphere_views(count: usize) -> Vec<Vector3<f64>> {
    let golden = PI * (3.0 - 5.0f64.sqrt());
    let mut views: Vec<(f64, f64, Vector3<f64>)> = (0..count)
        .map(|k| {
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / count as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * k as f64;
            let d = Vector3::new(r * phi.cos(), r * phi.sin(), z);
            (z.acos(), d.y.atan2(d.x), d)
        })
        .collect();
    // Bands as wide as the lattice spacing (about sqrt(4π/N) rad).
    let band = (4.0 * PI / count as f64).sqrt();
    views.sort_by(|a, b| {
        let (ba, bb) = ((a.0 / band) as usize, (b.0 / band) as usize);
        let within = if ba % 2 == 0 {
            a.1.total_cmp(&b.1)
        } else {
            b.1.total_cmp(&a.1)
        };
        ba.cmp(&bb).then(within)
    });
    views.into_iter().map(|v| v.2).collect()
}

/// The holder pose at `isocentre` that sees viewing direction `d` (holder frame): `d` is
/// turned onto the beam (+z) and the grasp end +w leans towards `grasp` (source frame).
pub fn view_pose(d: &Vector3<f64>, grasp: &Vector3<f64>, isocentre_mm: &Vector3<f64>) -> Pose {
    let d = d.normalize();
    let w = Vector3::z();
    // Holder-frame basis: e1 = d, e2 = the part of w perpendicular to d.
    let mut e2 = w - d * d.dot(&w);
    if e2.norm() < 1e-9 {
        e2 = Vector3::x() - d * d.x;
    }
    let e2 = e2.normalize();
    let e3 = d.cross(&e2);
    // Source-frame basis: f1 = +z (beam), f2 = the part of `grasp` perpendicular to z.
    let z = Vector3::z();
    let mut f2 = grasp - z * grasp.z;
    if f2.norm() < 1e-9 {
        f2 = Vector3::y();
    }
    let f2 = f2.normalize();
    let f3 = z.cross(&f2);
    let holder = Matrix3::from_columns(&[d, e2, e3]);
    let source = Matrix3::from_columns(&[z, f2, f3]);
    let r = Rotation3::from_matrix_unchecked(source * holder.transpose());
    Pose::new(UnitQuaternion::from_rotation_matrix(&r), *isocentre_mm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Trajectory> {
        Trajectory::from_json_str(text, Path::new("traj.json"))
    }

    #[test]
    fn circle_turns_the_upright_holder_about_the_vertical() {
        let t = parse(r#"{"kind": "circle", "count": 4}"#).unwrap();
        let poses = t.poses();
        assert_eq!(poses.len(), 4);
        for (k, p) in poses.iter().enumerate() {
            let w = p.apply_vector(&Vector3::z());
            assert!(
                (w - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12,
                "w stays up"
            );
            assert!((p.translation_mm() - Vector3::new(0.0, 0.0, 400.0)).norm() < 1e-12);
            // Right-handed turn about −y by k·90°: the holder's u axis.
            let u = p.apply_vector(&Vector3::x());
            let a = (k as f64 * 90.0).to_radians();
            let expected = Vector3::new(a.cos(), 0.0, a.sin());
            assert!((u - expected).norm() < 1e-12, "k {k}: {u} vs {expected}");
        }
    }

    #[test]
    fn helix_travels_along_the_axis_through_both_ends() {
        let t =
            parse(r#"{"kind": "helix", "count": 5, "range_deg": 720, "travel_mm": 40}"#).unwrap();
        let poses = t.poses();
        assert!((poses[0].translation_mm().y - 20.0).abs() < 1e-12);
        assert!((poses[4].translation_mm().y + 20.0).abs() < 1e-12);
        assert!(
            poses[0].distance_to(&poses[4]).0 < 1e-9,
            "720° returns to the start"
        );
    }

    #[test]
    fn sphere_views_cover_the_sphere_with_short_steps() {
        let views = sphere_views(400);
        assert_eq!(views.len(), 400);
        let mean = views.iter().sum::<Vector3<f64>>() / 400.0;
        assert!(mean.norm() < 0.01, "uniform: {mean}");
        // Any direction is within about the lattice spacing of a view.
        let spacing = (4.0 * PI / 400.0).sqrt();
        for probe in [
            Vector3::x(),
            Vector3::z(),
            Vector3::new(1.0, -2.0, 0.5).normalize(),
        ] {
            let nearest = views.iter().map(|v| v.angle(&probe)).fold(PI, f64::min);
            assert!(nearest < spacing, "{nearest}");
        }
        // The ordering keeps the median step near the spacing (the lattice index order
        // jumps by the golden angle, about 2.4 rad of azimuth).
        let mut steps: Vec<f64> = views.windows(2).map(|w| w[0].angle(&w[1])).collect();
        steps.sort_by(f64::total_cmp);
        assert!(
            steps[steps.len() / 2] < 1.5 * spacing,
            "median step {}",
            steps[200]
        );
    }

    #[test]
    fn view_pose_puts_the_view_on_the_beam_and_the_grasp_up() {
        let iso = Vector3::new(0.0, 0.0, 400.0);
        let d = Vector3::new(0.3, -0.5, 0.2).normalize();
        let up = -Vector3::y();
        let p = view_pose(&d, &up, &iso);
        assert!((p.apply_vector(&d) - Vector3::z()).norm() < 1e-12);
        let grasp = p.apply_vector(&Vector3::z());
        assert!(grasp.x.abs() < 1e-12 && grasp.y < 0.0, "{grasp}");
        // A view perpendicular to w is the paper's circle: holder upright.
        let p = view_pose(&Vector3::x(), &up, &iso);
        assert!((p.apply_vector(&Vector3::z()) + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn bad_input_names_file_and_field() {
        let cases = [
            (r#"{"kind": "spiral", "count": 3}"#, "spiral"),
            (r#"{"kind": "circle"}"#, "count"),
            (r#"{"kind": "circle", "count": 0}"#, "count"),
            (
                r#"{"kind": "circle", "count": 10, "range_deg": 400}"#,
                "range_deg",
            ),
            (
                r#"{"kind": "circle", "count": 10, "axis": [0, 0, 0]}"#,
                "axis",
            ),
            (r#"{"kind": "helix", "count": 10}"#, "travel_mm"),
            (r#"{"kind": "sphere", "count": 1000000}"#, "count"),
            (r#"{"kind": "orientations", "poses": []}"#, "poses"),
            (r#"{"kind": "circle", "count": 3"#, "EOF"),
        ];
        for (text, field) in cases {
            let err = parse(text).unwrap_err().to_string();
            assert!(
                err.contains("traj.json") && err.contains(field),
                "{text}: {err}"
            );
        }
    }
}
