//! Per-frame pose fitting against the holder's individual spheres.
//!
//! 1. Coarse search from the nominal pose: rotations about the holder axis (the helix's
//!    screw direction) combined with the image shift that most detections vote for.
//!    The helix is nearly invariant under a one-sphere screw (≈ 14°, ≈ 1 mm), so the
//!    search stays well inside ±one sphere step around the nominal pose: the nominal pose
//!    is the prior that picks the right sphere identities.
//! 2. Rounds of nearest-neighbour correspondence (one-to-one, with a gate that shrinks
//!    from round to round) and Levenberg–Marquardt over a rotation-vector + translation
//!    increment, with Huber weights (IRLS). Spheres off the detector, spheres whose
//!    projections touch another sphere's, and crowded detections are left out.
//! 3. Status: too few matches, no convergence, RMS above a gate, or a pose implausibly far
//!    from nominal make the frame `failed`, and it keeps its nominal pose.

use super::camera::{increment, left_jacobian, Camera};
use super::detect::Detection;
use super::helix_cost;
use super::robust::huber_sqrt_weight;
use crate::geometry::Pose;
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{
    DVector, Dyn, Matrix3, Matrix6, Owned, Point3, Rotation3, Vector2, Vector3, Vector6, U6,
};

/// Which cost the pose fit minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Cost {
    /// The 50 individual spheres with gated nearest-neighbour correspondences and a
    /// robust loss (robct's default).
    #[default]
    Spheres,
    /// The paper's eq. 10: each detection's distance to the nearest of H points of the
    /// projected fitted helix, squared loss, from the nominal pose (kept for comparison;
    /// it leaves the screw motion along the helix nearly undetermined).
    Helix,
}

/// Limits of the pose fit and of an "ok" frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// The cost.
    pub cost: Cost,
    /// Fewest matched spheres for an ok frame.
    pub min_matches: usize,
    /// Largest RMS reprojection error (px) of an ok frame.
    pub max_rms_px: f64,
    /// Largest distance from the nominal pose of an ok frame (mm, of the holder centre).
    pub max_offset_mm: f64,
    /// Largest rotation away from the nominal pose of an ok frame (rad).
    pub max_offset_rad: f64,
    /// Largest standard deviation of the holder-centre position (mm) of an ok frame.
    pub max_std_mm: f64,
    /// Half-range of the coarse search about the holder axis (rad).
    pub search_rad: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            cost: Cost::Spheres,
            min_matches: 8,
            max_rms_px: 0.3,
            max_offset_mm: 15.0,
            max_offset_rad: 15f64.to_radians(),
            max_std_mm: 0.1,
            search_rad: 7f64.to_radians(),
        }
    }
}

/// Whether a frame's pose can be trusted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameStatus {
    /// Calibrated.
    Ok,
    /// Not calibrated; the reason names the test that failed.
    Failed(String),
}

impl FrameStatus {
    /// The calibration.json spelling: "ok" or "failed: <reason>".
    pub fn as_string(&self) -> String {
        match self {
            FrameStatus::Ok => "ok".to_string(),
            FrameStatus::Failed(reason) => format!("failed: {reason}"),
        }
    }

    /// Whether the status is ok.
    pub fn is_ok(&self) -> bool {
        matches!(self, FrameStatus::Ok)
    }
}

/// Standard deviations of a fitted pose from the Jacobian at the solution: rotations
/// about the source frame's x, y, z through the holder centre, and the holder centre's
/// position along x, y, z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseStd {
    /// Rotation standard deviations (rad).
    pub rotation_rad: [f64; 3],
    /// Translation standard deviations (mm).
    pub translation_mm: [f64; 3],
}

/// The fit of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameFit {
    /// The pose to use: the fitted one when ok, the nominal one when failed.
    pub pose: Pose,
    /// What the fit arrived at (equals `pose` when ok).
    pub fitted: Pose,
    /// Ok or failed with a reason.
    pub status: FrameStatus,
    /// Detections in the frame.
    pub circles_detected: usize,
    /// Spheres matched to detections in the final round (helix cost: detections used).
    pub spheres_matched: usize,
    /// RMS reprojection error of the matches (px).
    pub rms_reprojection_px: f64,
    /// Pose standard deviations, when the fit got that far.
    pub pose_std: Option<PoseStd>,
    /// (sphere index, detection index) pairs of the final round (empty for the helix cost).
    pub matches: Vec<(usize, usize)>,
}

/// What the pose fit knows about the holder and the lab.
#[derive(Debug, Clone)]
pub struct HolderModel {
    /// Sphere centres in the holder frame (mm).
    pub spheres_mm: Vec<Point3<f64>>,
    /// Sphere radius (mm).
    pub sphere_radius_mm: f64,
    /// The fitted helix through the spheres (for the helix cost).
    pub helix: Option<crate::holder::Helix>,
    /// The PLA tube (a known background for the refined sphere fit).
    pub tube: Option<super::tube::Tube>,
}

/// One correspondence for the least-squares problem: `a = R0 p` of a holder point (mm),
/// its target (px), and the square root of its IRLS weight.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Target {
    pub rotated_mm: Vector3<f64>,
    pub uv_px: Vector2<f64>,
    pub sqrt_weight: f64,
}

/// Residuals `sqrt(w) (proj(exp(ω) a + t0 + δ) − target)` over x = [ω, δ].
pub(crate) struct PoseProblem<'a> {
    pub camera: &'a Camera,
    pub translation_mm: Vector3<f64>,
    pub targets: Vec<Target>,
    pub x: Vector6<f64>,
}

impl PoseProblem<'_> {
    fn omega(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(0).into_owned()
    }
    fn delta(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(3).into_owned()
    }
}

impl LeastSquaresProblem<f64, Dyn, U6> for PoseProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U6>;
    type ParameterStorage = Owned<f64, U6>;

    fn set_params(&mut self, x: &Vector6<f64>) {
        self.x = *x;
    }

    fn params(&self) -> Vector6<f64> {
        self.x
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let rot = Rotation3::from_scaled_axis(self.omega());
        let t = self.translation_mm + self.delta();
        let mut r = DVector::zeros(2 * self.targets.len());
        for (i, tg) in self.targets.iter().enumerate() {
            let q = rot * tg.rotated_mm + t;
            if q.z <= 0.0 {
                return None;
            }
            let e = (self.camera.project(&q) - tg.uv_px) * tg.sqrt_weight;
            r[2 * i] = e.x;
            r[2 * i + 1] = e.y;
        }
        Some(r)
    }

    fn jacobian(&self) -> Option<nalgebra::OMatrix<f64, Dyn, U6>> {
        let omega = self.omega();
        let rot = Rotation3::from_scaled_axis(omega);
        let jl = left_jacobian(&omega);
        let t = self.translation_mm + self.delta();
        let mut j = nalgebra::OMatrix::<f64, Dyn, U6>::zeros(2 * self.targets.len());
        for (i, tg) in self.targets.iter().enumerate() {
            let (_, jp) = self
                .camera
                .project_with_pose_jacobian(&(rot * tg.rotated_mm), &t, &jl);
            j.fixed_rows_mut::<2>(2 * i)
                .copy_from(&(jp * tg.sqrt_weight));
        }
        Some(j)
    }
}

/// Runs LM on `targets` from `base`; returns the new pose and whether LM converged.
pub(crate) fn solve(camera: &Camera, base: &Pose, targets: Vec<Target>) -> (Pose, bool) {
    let rot0 = base.rotation_matrix();
    let targets = targets
        .into_iter()
        .map(|t| Target {
            rotated_mm: rot0 * t.rotated_mm,
            ..t
        })
        .collect();
    let problem = PoseProblem {
        camera,
        translation_mm: base.translation_mm(),
        targets,
        x: Vector6::zeros(),
    };
    let (solved, report) = LevenbergMarquardt::new()
        .with_patience(50)
        .minimize(problem);
    let omega = solved.omega();
    let delta = solved.delta();
    let pose = increment(base, &omega, &delta);
    (pose, report.termination.was_successful())
}

/// Pose covariance from the unweighted Jacobian of `points` (holder frame) at `pose`
/// and the residual variance `sigma2_px`.
pub(crate) fn pose_std(
    camera: &Camera,
    pose: &Pose,
    points: &[Point3<f64>],
    sigma2_px: f64,
) -> Option<PoseStd> {
    let mut jtj = Matrix6::<f64>::zeros();
    for p in points {
        let (_, j) = camera.project_with_pose_jacobian(
            &(pose.rotation_matrix() * p.coords),
            &pose.translation_mm(),
            &Matrix3::identity(),
        );
        jtj += j.transpose() * j;
    }
    let cov = jtj.try_inverse()? * sigma2_px;
    let s = |k: usize| cov[(k, k)].max(0.0).sqrt();
    Some(PoseStd {
        rotation_rad: [s(0), s(1), s(2)],
        translation_mm: [s(3), s(4), s(5)],
    })
}

/// Projected sphere centres at `pose` (px), `None` behind the source.
pub(crate) fn project_all(
    camera: &Camera,
    pose: &Pose,
    spheres: &[Point3<f64>],
) -> Vec<Option<Vector2<f64>>> {
    spheres
        .iter()
        .map(|p| {
            let q = pose.apply(p).coords;
            (q.z > 1.0).then(|| camera.project(&q))
        })
        .collect()
}

/// The spheres usable at `pose`: fully on the detector and not touching another sphere's
/// projection (their blobs merge and bias the centre).
pub(crate) fn usable_spheres(
    camera: &Camera,
    projected: &[Option<Vector2<f64>>],
    radius_px: f64,
) -> Vec<bool> {
    let touch = 2.0 * radius_px + 1.5;
    projected
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let Some(p) = p else { return false };
            camera.inside(p, radius_px + 1.0)
                && projected
                    .iter()
                    .enumerate()
                    .all(|(j, o)| j == i || o.is_none_or(|o| (o - p).norm() >= touch))
        })
        .collect()
}

/// One-to-one nearest-neighbour matches within `gate_px`: each usable sphere takes its
/// nearest free detection; a detection claimed twice goes to the closer sphere.
pub(crate) fn match_nearest(
    projected: &[Option<Vector2<f64>>],
    usable: &[bool],
    detections: &[Detection],
    gate_px: f64,
) -> Vec<(usize, usize, f64)> {
    let mut best_for_detection: Vec<Option<(usize, f64)>> = vec![None; detections.len()];
    for (i, p) in projected.iter().enumerate() {
        let (Some(p), true) = (p, usable[i]) else {
            continue;
        };
        let mut best: Option<(usize, f64)> = None;
        for (j, d) in detections.iter().enumerate() {
            if d.crowded {
                continue;
            }
            let dist = (d.col - p.x).hypot(d.row - p.y);
            if dist < gate_px && best.is_none_or(|b| dist < b.1) {
                best = Some((j, dist));
            }
        }
        if let Some((j, dist)) = best {
            if best_for_detection[j].is_none_or(|b| dist < b.1) {
                best_for_detection[j] = Some((i, dist));
            }
        }
    }
    best_for_detection
        .iter()
        .enumerate()
        .filter_map(|(j, b)| b.map(|(i, d)| (i, j, d)))
        .collect()
}

/// Coarse starts: the nominal pose tilted by each of `tilts_rad` about the holder's u and
/// v axes, turned about the holder axis within
/// ±`search_rad`, and shifted by the image offset most detections vote for. Returns the
/// `keep` best (score = spheres landing within 6 px of a detection; the nominal pose
/// breaks ties: smaller turns, tilts and shifts win).
fn coarse_starts(
    camera: &Camera,
    nominal: &Pose,
    holder: &HolderModel,
    detections: &[Detection],
    search_rad: f64,
    tilts_rad: &[f64],
    keep: usize,
) -> Vec<Pose> {
    let z = nominal.translation_mm().z.max(1.0);
    let px_per_mm = camera.px_per_mm_at(z);
    let max_shift_px = 12.0 * px_per_mm;
    let bin_px = 3.0;
    let bins = (2.0 * max_shift_px / bin_px).ceil() as usize + 2;
    // Each vote goes into its bin and the eight around it, so the peak of this histogram
    // is the peak of 3 × 3 bin sums; only touched bins are cleared afterwards.
    let mut histogram = vec![0u32; bins * bins];
    let mut touched: Vec<usize> = Vec::new();
    let step = 1.5f64.to_radians();
    let n_steps = (search_rad / step).round() as i64;
    let radius_px = holder.sphere_radius_mm * px_per_mm;
    let mut scored: Vec<(f64, Pose)> = Vec::new();
    for &tx in tilts_rad {
        for &ty in tilts_rad {
            let tilted = nominal.compose(&Pose::new(
                nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(tx, ty, 0.0)),
                Vector3::zeros(),
            ));
            for k in -n_steps..=n_steps {
                let theta = k as f64 * step;
                let turned = tilted.compose(&Pose::new(
                    nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
                    Vector3::zeros(),
                ));
                let projected = project_all(camera, &turned, &holder.spheres_mm);
                let mut peak = (0u32, 0usize);
                for p in projected.iter().flatten() {
                    if !camera.inside(p, radius_px) {
                        continue;
                    }
                    for d in detections {
                        let (ox, oy) = (d.col - p.x, d.row - p.y);
                        if ox.abs() >= max_shift_px || oy.abs() >= max_shift_px {
                            continue;
                        }
                        let bx = ((ox + max_shift_px) / bin_px) as usize + 1;
                        let by = ((oy + max_shift_px) / bin_px) as usize + 1;
                        for yy in by - 1..=by + 1 {
                            for xx in bx - 1..=bx + 1 {
                                let i = yy * bins + xx;
                                if histogram[i] == 0 {
                                    touched.push(i);
                                }
                                histogram[i] += 1;
                                if histogram[i] > peak.0 {
                                    peak = (histogram[i], i);
                                }
                            }
                        }
                    }
                }
                for &i in &touched {
                    histogram[i] = 0;
                }
                touched.clear();
                let shift = Vector2::new(
                    ((peak.1 % bins) as f64 - 0.5) * bin_px - max_shift_px,
                    ((peak.1 / bins) as f64 - 0.5) * bin_px - max_shift_px,
                );
                let mut matched = 0.0;
                for p in projected.iter().flatten() {
                    let target = p + shift;
                    if detections
                        .iter()
                        .any(|d| (d.col - target.x).hypot(d.row - target.y) < 6.0)
                    {
                        matched += 1.0;
                    }
                }
                let score = matched
                    - 0.01 * (theta.abs() / step)
                    - 0.01 * (tx.abs() + ty.abs()).to_degrees()
                    - 0.001 * shift.norm();
                let candidate = Pose::new(
                    turned.rotation(),
                    turned.translation_mm()
                        + Vector3::new(shift.x * z / camera.fu_px, shift.y * z / camera.fv_px, 0.0),
                );
                scored.push((score, candidate));
            }
        }
    }
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    scored.into_iter().take(keep).map(|s| s.1).collect()
}

/// Fits the pose of one frame from its detections, starting from `nominal`.
pub fn fit_frame(
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    detections: &[Detection],
    options: &FitOptions,
) -> FrameFit {
    match options.cost {
        Cost::Spheres => fit_spheres(camera, holder, nominal, detections, options, None),
        Cost::Helix => helix_cost::fit_helix_cost(camera, holder, nominal, detections, options),
    }
}

fn failed(nominal: &Pose, fitted: Pose, detections: usize, reason: String) -> FrameFit {
    FrameFit {
        pose: *nominal,
        fitted,
        status: FrameStatus::Failed(reason),
        circles_detected: detections,
        spheres_matched: 0,
        rms_reprojection_px: f64::NAN,
        pose_std: None,
        matches: Vec::new(),
    }
}

/// The sphere cost from `start` (a pose already close, e.g. from a first pass: no coarse
/// search, small gates), or from the nominal pose with the coarse search when `None`.
pub fn fit_spheres(
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    detections: &[Detection],
    options: &FitOptions,
    start: Option<&Pose>,
) -> FrameFit {
    let n_det = detections.len();
    let usable_detections = detections.iter().filter(|d| !d.crowded).count();
    if usable_detections < options.min_matches {
        return failed(
            nominal,
            *nominal,
            n_det,
            format!(
                "too few spheres detected ({usable_detections} isolated circles, need {})",
                options.min_matches
            ),
        );
    }
    if let Some(p) = start {
        return icp(
            camera,
            holder,
            nominal,
            detections,
            options,
            *p,
            &[1.5, 1.0, 1.0, 1.0],
        );
    }
    const GATES_PX: [f64; 6] = [20.0, 8.0, 3.0, 1.5, 1.0, 1.0];
    let first = coarse_starts(
        camera,
        nominal,
        holder,
        detections,
        options.search_rad,
        &[0.0],
        1,
    );
    let fit = icp(
        camera, holder, nominal, detections, options, first[0], &GATES_PX,
    );
    if fit.status.is_ok() {
        return fit;
    }
    // The nominal pose may be off by several degrees of tilt too: search wider, refine
    // the best few starts, keep the one that matches most spheres.
    let tilts: Vec<f64> = [-6.0f64, -3.0, 0.0, 3.0, 6.0]
        .iter()
        .map(|d| d.to_radians())
        .collect();
    let starts = coarse_starts(
        camera,
        nominal,
        holder,
        detections,
        options.search_rad + 3f64.to_radians(),
        &tilts,
        3,
    );
    let mut best = fit;
    for s in starts {
        let candidate = icp(camera, holder, nominal, detections, options, s, &GATES_PX);
        let better = match (candidate.status.is_ok(), best.status.is_ok()) {
            (true, false) => true,
            (false, true) => false,
            _ => {
                candidate.spheres_matched > best.spheres_matched
                    || (candidate.spheres_matched == best.spheres_matched
                        && candidate.rms_reprojection_px < best.rms_reprojection_px)
            }
        };
        if better {
            best = candidate;
        }
    }
    best
}

/// Rounds of gated nearest-neighbour matching and robust LM from `start`, then the
/// frame's status.
fn icp(
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    detections: &[Detection],
    options: &FitOptions,
    start: Pose,
    gates_px: &[f64],
) -> FrameFit {
    let n_det = detections.len();
    let mut pose = start;
    let stable_from = gates_px.len().saturating_sub(2);
    let radius_px =
        holder.sphere_radius_mm * camera.px_per_mm_at(nominal.translation_mm().z.max(1.0));
    let mut matches: Vec<(usize, usize, f64)> = Vec::new();
    let mut converged = false;
    for (round, &gate) in gates_px.iter().enumerate() {
        let projected = project_all(camera, &pose, &holder.spheres_mm);
        let usable = usable_spheres(camera, &projected, radius_px);
        let new_matches = match_nearest(&projected, &usable, detections, gate);
        let stable = round >= stable_from
            && new_matches
                .iter()
                .map(|m| (m.0, m.1))
                .eq(matches.iter().map(|m| (m.0, m.1)));
        matches = new_matches;
        if matches.len() < 4 {
            break;
        }
        if stable && converged {
            break;
        }
        // Robust scale from the current residuals (MAD), bounded by the gate.
        let mut abs: Vec<f64> = matches.iter().map(|m| m.2).collect();
        abs.sort_by(f64::total_cmp);
        let median = abs[abs.len() / 2];
        let huber_px = (2.0 * 1.4826 * median).clamp(0.05, gate / 2.0);
        let targets: Vec<Target> = matches
            .iter()
            .map(|&(i, j, dist)| Target {
                rotated_mm: holder.spheres_mm[i].coords,
                uv_px: Vector2::new(detections[j].col, detections[j].row),
                sqrt_weight: huber_sqrt_weight(dist, huber_px),
            })
            .collect();
        let (new_pose, ok) = solve(camera, &pose, targets);
        pose = new_pose;
        converged = ok;
    }
    // Final residuals at the solution.
    let projected = project_all(camera, &pose, &holder.spheres_mm);
    let mut sq = 0.0;
    let mut points = Vec::with_capacity(matches.len());
    for &(i, j, _) in &matches {
        let p = projected[i].expect("matched spheres project");
        sq += (detections[j].col - p.x).powi(2) + (detections[j].row - p.y).powi(2);
        points.push(holder.spheres_mm[i]);
    }
    let m = matches.len();
    let rms = if m > 0 {
        (sq / m as f64).sqrt()
    } else {
        f64::NAN
    };
    let dof = (2 * m).saturating_sub(6).max(1) as f64;
    let std = pose_std(camera, &pose, &points, (sq / dof).max(1e-6));
    let (angle, dist) = pose.distance_to(nominal);
    let reason = if m < options.min_matches {
        Some(format!(
            "too few spheres matched ({m}, need {})",
            options.min_matches
        ))
    } else if !converged {
        Some("pose fit did not converge".to_string())
    } else if rms.is_nan() || rms > options.max_rms_px {
        Some(format!(
            "RMS reprojection {rms:.3} px above the gate of {} px",
            options.max_rms_px
        ))
    } else if dist > options.max_offset_mm || angle > options.max_offset_rad {
        Some(format!(
            "pose {dist:.1} mm / {:.1}° from nominal (limit {} mm / {:.0}°)",
            angle.to_degrees(),
            options.max_offset_mm,
            options.max_offset_rad.to_degrees()
        ))
    } else if std.is_none_or(|s| s.translation_mm.iter().any(|&v| v > options.max_std_mm)) {
        Some("pose poorly determined by the matched spheres".to_string())
    } else {
        None
    };
    FrameFit {
        pose: if reason.is_some() { *nominal } else { pose },
        fitted: pose,
        status: reason.map_or(FrameStatus::Ok, FrameStatus::Failed),
        circles_detected: n_det,
        spheres_matched: m,
        rms_reprojection_px: rms,
        pose_std: std,
        matches: matches.iter().map(|&(i, j, _)| (i, j)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use crate::calib::frame::FrameOptions;
    use crate::calib::Cost;
    use crate::scenes::{run_scene, SceneResult, SceneSpec, SceneTrajectory};

    #[test]
    fn default_circular_scan_meets_targets() {
        let r = run_scene(&SceneSpec::default_circular(12), &FrameOptions::default());
        report(&r);
        assert!(r.median_um() <= 15.0 && r.p95_um() <= 40.0);
        assert_eq!(r.ok_worse_than(200.0), 0);
        assert!(r.detected_ratio() >= 0.97);
        assert!(
            r.centre_rms_px() <= 0.05,
            "centre RMS {}",
            r.centre_rms_px()
        );
    }

    fn report(r: &SceneResult) {
        for (k, (f, e)) in r.fits.iter().zip(&r.errors_um).enumerate() {
            eprintln!(
                "frame {k}: {} det {} matched {} rms {:.3} px err {e:.1} µm",
                f.status.as_string(),
                f.circles_detected,
                f.spheres_matched,
                f.rms_reprojection_px
            );
        }
        eprintln!(
            "median {:.1} µm p95 {:.1} µm ratio {:.3} centre rms {:.3} px",
            r.median_um(),
            r.p95_um(),
            r.detected_ratio(),
            r.centre_rms_px()
        );
    }

    #[test]
    fn random_orientations_meet_targets() {
        let spec = SceneSpec {
            trajectory: SceneTrajectory::Random,
            seed: 23,
            ..SceneSpec::default_circular(12)
        };
        let r = run_scene(&spec, &FrameOptions::default());
        report(&r);
        assert!(r.median_um() <= 15.0 && r.p95_um() <= 40.0);
        assert_eq!(r.ok_worse_than(200.0), 0);
        assert!(r.detected_ratio() >= 0.97);
    }

    #[test]
    fn hard_case_low_dose_large_errors_spheres_off_the_edge() {
        let spec = SceneSpec {
            dose: 3000.0,
            error_mm: 2.0,
            error_deg: 2.0,
            edge_shift_every: Some(3),
            seed: 31,
            ..SceneSpec::default_circular(12)
        };
        let r = run_scene(&spec, &FrameOptions::default());
        report(&r);
        assert!(r.median_um() <= 40.0);
        assert_eq!(r.ok_worse_than(200.0), 0);
    }

    #[test]
    fn helix_cost_reproduces_the_papers_weakness() {
        let mut options = FrameOptions::default();
        options.fit.cost = Cost::Helix;
        // The paper reports every converged frame; gate only gross RMS.
        options.fit.max_rms_px = 5.0;
        let r = run_scene(&SceneSpec::default_circular(12), &options);
        report(&r);
        // Far worse than the sphere cost: the screw motion along the helix is free.
        assert!(r.median_um() > 50.0, "median {}", r.median_um());
    }
}
