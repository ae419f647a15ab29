//! Joint refinement across the frames of a scan: the detector's principal point and
//! (optionally) the source–detector distance, which every frame shares, fitted together
//! with every frame's pose to the matched sphere centres (a bundle adjustment).
//!
//! Why across frames: a wrong principal point is almost absorbed by each frame's pose (a
//! sideways shift of c·z/f, ~0.1 mm per pixel at the paper's geometry), so every frame
//! still fits well on its own while every pose is off by the same tenth of a millimetre.
//! Only the perspective difference between the holder's near and far spheres (±20 mm of
//! depth at 400 mm) tells the two apart; one frame cannot resolve it, all frames together
//! can. The sdd is weaker still (it trades against every frame's depth), so it is refined
//! only on request and reported with its standard deviation.
//!
//! Method: Gauss–Newton with Levenberg damping and Huber weights (IRLS, scale from the
//! residuals' MAD) over 6 pose parameters per frame (the increment of
//! [`super::camera::increment`]) and 2–3 detector parameters; the pose blocks are
//! eliminated by the Schur complement, so a step costs O(frames). Correspondences are
//! the per-frame fits' final matches, held fixed.

use super::camera::{increment, Camera};
use super::fit::{fit_spheres, Cost, FitOptions, FrameFit, HolderModel};
use super::robust::{huber_cost, huber_weight};
use super::Detection;
use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use nalgebra::{Matrix2x3, Matrix3, Matrix6, Matrix6x3, SMatrix, Vector2, Vector3, Vector6};
use rayon::prelude::*;

/// One matched sphere of a frame: its centre in the holder frame and its detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Sphere centre (holder frame, mm).
    pub sphere_mm: Vector3<f64>,
    /// Detected centre (col, row; px).
    pub uv_px: Vector2<f64>,
}

/// One frame's starting pose and its matched spheres.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameObservations {
    /// The pose to start from (holder → source frame).
    pub pose: Pose,
    /// Matched spheres.
    pub observations: Vec<Observation>,
}

/// What the joint fit may change besides the poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Refine the principal point.
    pub principal: bool,
    /// Refine the source–detector distance.
    pub sdd: bool,
    /// Most Gauss–Newton steps.
    pub max_iterations: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            principal: false,
            sdd: true,
            max_iterations: 50,
        }
    }
}

/// The result of a joint refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct Refinement {
    /// The setup with the refined principal point and sdd.
    pub setup: Setup,
    /// The refined pose of every frame (same order as the input).
    pub poses: Vec<Pose>,
    /// Standard deviation of the principal point (px), when refined.
    pub principal_std_px: Option<[f64; 2]>,
    /// Standard deviation of the sdd (mm), when refined.
    pub sdd_std_mm: Option<f64>,
    /// RMS reprojection error before (px).
    pub rms_before_px: f64,
    /// RMS reprojection error after (px).
    pub rms_after_px: f64,
    /// Gauss–Newton steps taken.
    pub iterations: usize,
    /// Matched spheres used.
    pub observations: usize,
    /// The largest change of a refined detector parameter in units of its standard
    /// deviation.
    pub change_sigma: f64,
    /// Whether the scan's frames use the refined detector ([`refine_scan`] keeps the
    /// setup when no change is significant, see [`SIGNIFICANT_SIGMA`]).
    pub applied: bool,
}

/// A refined detector replaces the setup's only when it differs by more than this many
/// standard deviations: the per-frame depth is known far better (from the magnification)
/// than the joint fit knows the sdd (from perspective alone), so an insignificant change
/// would only add noise to every pose.
pub const SIGNIFICANT_SIGMA: f64 = 3.0;

/// Detector parameters: principal point (px) and sdd (mm).
type Global = Vector3<f64>;

fn camera_of(setup: &Setup, g: &Global) -> Camera {
    let mut s = setup.clone();
    s.detector.principal_px = [g[0], g[1]];
    s.sdd_mm = g[2];
    Camera::new(&s)
}

/// Residual (px) of one observation and its derivatives with respect to the pose
/// increment (ω, δ) at zero and to the detector parameters.
pub(crate) fn residual_and_jacobians(
    camera: &Camera,
    sdd_mm: f64,
    pose: &Pose,
    o: &Observation,
) -> (Vector2<f64>, SMatrix<f64, 2, 6>, Matrix2x3<f64>) {
    let (uv, jp) = camera.project_with_pose_jacobian(
        &(pose.rotation_matrix() * o.sphere_mm),
        &pose.translation_mm(),
        &Matrix3::identity(),
    );
    let jg = Matrix2x3::new(
        1.0,
        0.0,
        (uv.x - camera.cx_px) / sdd_mm,
        0.0,
        1.0,
        (uv.y - camera.cy_px) / sdd_mm,
    );
    (uv - o.uv_px, jp, jg)
}

/// Reprojection error (px) of every observation, frame by frame.
fn residual_norms(
    setup: &Setup,
    g: &Global,
    poses: &[Pose],
    frames: &[FrameObservations],
) -> Vec<f64> {
    let camera = camera_of(setup, g);
    poses
        .iter()
        .zip(frames)
        .flat_map(|(pose, f)| {
            f.observations.iter().map(move |o| {
                let q = pose.apply(&nalgebra::Point3::from(o.sphere_mm)).coords;
                (camera.project(&q) - o.uv_px).norm()
            })
        })
        .collect()
}

fn rms(norms: &[f64]) -> f64 {
    (norms.iter().map(|r| r * r).sum::<f64>() / norms.len().max(1) as f64).sqrt()
}

/// The normal equations of one Gauss–Newton step: per-frame pose blocks, their coupling
/// to the detector parameters, the detector block, and the weighted squared residuals.
struct Normal {
    a: Vec<Matrix6<f64>>,
    b: Vec<Matrix6x3<f64>>,
    ra: Vec<Vector6<f64>>,
    c: Matrix3<f64>,
    rc: Vector3<f64>,
    weighted_sq: f64,
}

fn normal_equations(
    setup: &Setup,
    g: &Global,
    poses: &[Pose],
    frames: &[FrameObservations],
    k: f64,
) -> Normal {
    let camera = camera_of(setup, g);
    let mut n = Normal {
        a: Vec::with_capacity(frames.len()),
        b: Vec::with_capacity(frames.len()),
        ra: Vec::with_capacity(frames.len()),
        c: Matrix3::zeros(),
        rc: Vector3::zeros(),
        weighted_sq: 0.0,
    };
    for (pose, f) in poses.iter().zip(frames) {
        let (mut a, mut b, mut ra) = (Matrix6::zeros(), Matrix6x3::zeros(), Vector6::zeros());
        for o in &f.observations {
            let (r, jp, jg) = residual_and_jacobians(&camera, g[2], pose, o);
            let w = huber_weight(r.norm(), k);
            a += jp.transpose() * jp * w;
            b += jp.transpose() * jg * w;
            ra += jp.transpose() * r * w;
            n.c += jg.transpose() * jg * w;
            n.rc += jg.transpose() * r * w;
            n.weighted_sq += w * r.norm_squared();
        }
        n.a.push(a);
        n.b.push(b);
        n.ra.push(ra);
    }
    n
}

/// A solved step: pose steps, the detector step and the (damped) Schur complement.
struct Step {
    poses: Vec<Vector6<f64>>,
    detector: Vector3<f64>,
    schur: Matrix3<f64>,
}

/// Solves the damped system by eliminating the pose blocks (the Schur complement is the
/// undamped one, the detector's information matrix, when `mu` = 0). Detector parameters that are not
/// refined are held by a unit diagonal with a zero right-hand side.
fn solve_step(n: &Normal, mu: f64, free: [bool; 3]) -> Option<Step> {
    let mut s = n.c;
    let mut rhs = -n.rc;
    let mut inverses = Vec::with_capacity(n.a.len());
    for i in 0..n.a.len() {
        let mut a = n.a[i];
        for d in 0..6 {
            a[(d, d)] += mu * a[(d, d)].max(1e-9);
        }
        let inv = a.try_inverse()?;
        s -= n.b[i].transpose() * inv * n.b[i];
        rhs += n.b[i].transpose() * inv * n.ra[i];
        inverses.push(inv);
    }
    for d in 0..3 {
        if free[d] {
            s[(d, d)] += mu * s[(d, d)].max(1e-12);
        } else {
            s.row_mut(d).fill(0.0);
            s.column_mut(d).fill(0.0);
            s[(d, d)] = 1.0;
            rhs[d] = 0.0;
        }
    }
    let dg = s.try_inverse()? * rhs;
    let poses = (0..n.a.len())
        .map(|i| inverses[i] * (-n.ra[i] - n.b[i] * dg))
        .collect();
    Some(Step {
        poses,
        detector: dg,
        schur: s,
    })
}

/// Refines the detector of `setup` and the poses of `frames` jointly. Needs at least three
/// frames with matches; an error names what is missing.
pub fn refine_detector(
    setup: &Setup,
    frames: &[FrameObservations],
    options: &RefineOptions,
) -> Result<Refinement> {
    let used = frames.iter().filter(|f| f.observations.len() >= 4).count();
    if used < 3 {
        return Err(Error::invalid(format!(
            "joint refinement needs at least 3 calibrated frames with matched spheres (got {used})"
        )));
    }
    let free = [options.principal, options.principal, options.sdd];
    let d = &setup.detector;
    let mut g = Global::new(d.principal_px[0], d.principal_px[1], setup.sdd_mm);
    let mut poses: Vec<Pose> = frames.iter().map(|f| f.pose).collect();
    let observations: usize = frames.iter().map(|f| f.observations.len()).sum();
    let mut norms = residual_norms(setup, &g, &poses, frames);
    let rms_before_px = rms(&norms);

    // Huber scale from the starting residuals (MAD), as in the per-frame fit.
    norms.sort_by(f64::total_cmp);
    let k = (2.0 * 1.4826 * norms[norms.len() / 2]).max(0.02);

    let mut cost = huber_cost(&norms, k);
    let mut mu = 1e-4;
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..options.max_iterations {
        iterations += 1;
        let n = normal_equations(setup, &g, &poses, frames, k);
        let mut accepted = false;
        for _ in 0..12 {
            let Some(Step {
                poses: steps,
                detector: dg,
                ..
            }) = solve_step(&n, mu, free)
            else {
                mu *= 10.0;
                continue;
            };
            let g_new = g + dg;
            let poses_new: Vec<Pose> = poses
                .iter()
                .zip(&steps)
                .map(|(p, s)| {
                    increment(
                        p,
                        &Vector3::new(s[0], s[1], s[2]),
                        &Vector3::new(s[3], s[4], s[5]),
                    )
                })
                .collect();
            let cost_new = huber_cost(&residual_norms(setup, &g_new, &poses_new, frames), k);
            if cost_new.is_finite() && cost_new <= cost {
                let decrease = cost - cost_new;
                g = g_new;
                poses = poses_new;
                cost = cost_new;
                mu = (mu / 3.0).max(1e-12);
                accepted = true;
                converged = decrease <= 1e-12 * cost.max(1e-30);
                break;
            }
            mu *= 4.0;
        }
        if !accepted || converged {
            break;
        }
    }
    Ok(finish(
        setup,
        g,
        poses,
        frames,
        k,
        free,
        rms_before_px,
        iterations,
        observations,
    ))
}

#[allow(clippy::too_many_arguments)]
fn finish(
    setup: &Setup,
    g: Global,
    poses: Vec<Pose>,
    frames: &[FrameObservations],
    k: f64,
    free: [bool; 3],
    rms_before_px: f64,
    iterations: usize,
    observations: usize,
) -> Refinement {
    let n = normal_equations(setup, &g, &poses, frames, k);
    let dof = (2 * observations)
        .saturating_sub(6 * frames.len() + free.iter().filter(|&&f| f).count())
        .max(1) as f64;
    let sigma2 = n.weighted_sq / dof;
    let cov = solve_step(&n, 0.0, free).and_then(|step| step.schur.try_inverse());
    let std = |d: usize| cov.map(|c| (c[(d, d)].max(0.0) * sigma2).sqrt());
    let mut refined = setup.clone();
    refined.detector.principal_px = [g[0], g[1]];
    refined.sdd_mm = g[2];
    let start = [
        setup.detector.principal_px[0],
        setup.detector.principal_px[1],
        setup.sdd_mm,
    ];
    let change_sigma = (0..3)
        .filter(|&d| free[d])
        .map(|d| {
            let change = (g[d] - start[d]).abs();
            match std(d) {
                Some(s) if s > 0.0 => change / s,
                _ if change == 0.0 => 0.0,
                _ => f64::INFINITY,
            }
        })
        .fold(0.0, f64::max);
    Refinement {
        change_sigma,
        applied: true,
        rms_after_px: rms(&residual_norms(setup, &g, &poses, frames)),
        setup: refined,
        poses,
        principal_std_px: if free[0] {
            std(0).zip(std(1)).map(|(a, b)| [a, b])
        } else {
            None
        },
        sdd_std_mm: if free[2] { std(2) } else { None },
        rms_before_px,
        iterations,
        observations,
    }
}

/// One frame of a scan as the per-frame pass left it: its nominal pose, detections and fit
/// (`None` for a frame that could not be read).
pub struct ScanFrameFit<'a> {
    /// The nominal pose.
    pub nominal: &'a Pose,
    /// The detections (tube-refined where the fit did that).
    pub detections: &'a [Detection],
    /// The per-frame fit.
    pub fit: &'a FrameFit,
}

/// Joint refinement of a whole scan: the detector is refined over the ok frames' matches;
/// when the change is significant, every frame is fitted again with the refined detector — ok frames from their
/// jointly refined pose, failed frames from their nominal pose — so that each frame's
/// status, matches, RMS and standard deviations describe the final geometry (otherwise the
/// per-frame fits are returned as they were and `applied` is false). Needs the
/// sphere cost (the helix cost has no sphere matches).
pub fn refine_scan(
    setup: &Setup,
    holder: &HolderModel,
    frames: &[ScanFrameFit],
    fit_options: &FitOptions,
    options: &RefineOptions,
) -> Result<(Refinement, Vec<FrameFit>)> {
    if fit_options.cost != Cost::Spheres {
        return Err(Error::invalid(
            "joint refinement needs the sphere cost (--cost spheres)",
        ));
    }
    let ok: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].fit.status.is_ok())
        .collect();
    let observations: Vec<FrameObservations> = ok
        .iter()
        .map(|&i| {
            let f = &frames[i];
            FrameObservations {
                pose: f.fit.pose,
                observations: f
                    .fit
                    .matches
                    .iter()
                    .map(|&(sphere, det)| Observation {
                        sphere_mm: holder.spheres_mm[sphere].coords,
                        uv_px: Vector2::new(f.detections[det].col, f.detections[det].row),
                    })
                    .collect(),
            }
        })
        .collect();
    let mut refinement = refine_detector(setup, &observations, options)?;
    if refinement.change_sigma <= SIGNIFICANT_SIGMA {
        refinement.applied = false;
        return Ok((refinement, frames.iter().map(|f| f.fit.clone()).collect()));
    }
    let camera = Camera::new(&refinement.setup);
    let mut start: Vec<Option<Pose>> = vec![None; frames.len()];
    for (k, &i) in ok.iter().enumerate() {
        start[i] = Some(refinement.poses[k]);
    }
    let fits = frames
        .par_iter()
        .zip(&start)
        .map(|(f, s)| {
            fit_spheres(
                &camera,
                holder,
                f.nominal,
                f.detections,
                fit_options,
                s.as_ref(),
            )
        })
        .collect();
    Ok((refinement, fits))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::score::{interior_grid, pose_error};
    use crate::holder::Holder;
    use nalgebra::UnitQuaternion;
    use rand::{rngs::SmallRng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    #[test]
    fn jacobians_match_finite_differences() {
        let setup = Setup::paper();
        let camera = Camera::new(&setup);
        let pose = Pose::from_rz_ry_rx(0.3, -0.2, 1.4, Vector3::new(3.0, -2.0, 410.0));
        let o = Observation {
            sphere_mm: Vector3::new(18.0, -4.0, 12.0),
            uv_px: Vector2::new(300.0, 200.0),
        };
        let (r0, jp, jg) = residual_and_jacobians(&camera, setup.sdd_mm, &pose, &o);
        let h = 1e-6;
        for k in 0..6 {
            let mut s = Vector6::zeros();
            s[k] = h;
            let at = |s: Vector6<f64>| {
                let p = increment(
                    &pose,
                    &Vector3::new(s[0], s[1], s[2]),
                    &Vector3::new(s[3], s[4], s[5]),
                );
                residual_and_jacobians(&camera, setup.sdd_mm, &p, &o).0
            };
            let fd = (at(s) - at(-s)) / (2.0 * h);
            assert!(
                (fd - jp.column(k)).norm() < 1e-5,
                "pose {k}: {fd} vs {}",
                jp.column(k)
            );
        }
        let g0 = Global::new(
            setup.detector.principal_px[0],
            setup.detector.principal_px[1],
            setup.sdd_mm,
        );
        for k in 0..3 {
            let mut dg = Vector3::zeros();
            dg[k] = 1e-5;
            let at = |g: Global| residual_and_jacobians(&camera_of(&setup, &g), g[2], &pose, &o).0;
            let fd = (at(g0 + dg) - at(g0 - dg)) / 2e-5;
            assert!((fd - jg.column(k)).norm() < 1e-6, "detector {k}");
        }
        assert!(r0.norm() > 0.0);
    }

    /// Exact projections of the holder's spheres with a `truth` detector, with Gaussian
    /// centre noise, for `n` frames of a circle with placement errors.
    fn observed(truth: &Setup, n: usize, noise_px: f64) -> (Vec<Pose>, Vec<Vec<Observation>>) {
        let camera = Camera::new(truth);
        let spheres = Holder::builtin().sphere_centres();
        let mut rng = SmallRng::seed_from_u64(3);
        let noise = Normal::new(0.0, noise_px).unwrap();
        let err = Normal::new(0.0, 0.5).unwrap();
        let mut poses = Vec::new();
        let mut obs = Vec::new();
        for k in 0..n {
            let theta = std::f64::consts::TAU * k as f64 / n as f64;
            let nominal =
                Pose::from_rz_ry_rx(0.0, 0.0, 90f64.to_radians(), Vector3::new(0.0, 0.0, 400.0))
                    .compose(&Pose::new(
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
                        Vector3::zeros(),
                    ));
            let mut e = || err.sample(&mut rng);
            let t = increment(
                &nominal,
                &Vector3::new(e(), e(), e()).map(|x: f64| x.to_radians()),
                &Vector3::new(e(), e(), e()),
            );
            let mut o = Vec::new();
            for p in &spheres {
                let uv = camera.project(&t.apply(p).coords);
                o.push(Observation {
                    sphere_mm: p.coords,
                    uv_px: uv + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)),
                });
            }
            poses.push(t);
            obs.push(o);
        }
        (poses, obs)
    }

    fn shifted(setup: &Setup, dc: [f64; 2], dsdd: f64) -> Setup {
        let mut s = setup.clone();
        s.detector.principal_px[0] += dc[0];
        s.detector.principal_px[1] += dc[1];
        s.sdd_mm += dsdd;
        s
    }

    fn frames_at(poses: &[Pose], obs: &[Vec<Observation>]) -> Vec<FrameObservations> {
        obs.iter()
            .zip(poses)
            .map(|(o, p)| FrameObservations {
                pose: *p,
                observations: o.clone(),
            })
            .collect()
    }

    fn median_error_um(truth: &Setup, poses: &[Pose], true_poses: &[Pose]) -> f64 {
        let camera = Camera::new(truth);
        let grid = interior_grid();
        let mut e: Vec<f64> = poses
            .iter()
            .zip(true_poses)
            .map(|(p, t)| pose_error(&camera, &grid, p, t).rms_displacement_mm * 1000.0)
            .collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    }

    /// Per-frame pose fits with the detector held (the same solver), from the true poses.
    fn per_frame(nominal: &Setup, poses: &[Pose], obs: &[Vec<Observation>]) -> Vec<Pose> {
        let held = RefineOptions {
            principal: false,
            sdd: false,
            ..RefineOptions::default()
        };
        refine_detector(nominal, &frames_at(poses, obs), &held)
            .unwrap()
            .poses
    }

    #[test]
    fn a_wrong_sdd_biases_every_pose_and_the_joint_fit_recovers_it() {
        let nominal = Setup::paper();
        let truth = shifted(&nominal, [0.0, 0.0], 10.0);
        let (true_poses, obs) = observed(&truth, 36, 0.04);
        let start = per_frame(&nominal, &true_poses, &obs);
        let before = median_error_um(&truth, &start, &true_poses);
        let joint = refine_detector(
            &nominal,
            &frames_at(&start, &obs),
            &RefineOptions::default(),
        )
        .unwrap();
        let after = median_error_um(&truth, &joint.poses, &true_poses);
        let std = joint.sdd_std_mm.unwrap();
        eprintln!(
            "sdd {:.2} mm (truth {}, std {std:.2}); median pose error {before:.1} -> {after:.1} µm; rms {:.4} -> {:.4} px",
            joint.setup.sdd_mm, truth.sdd_mm, joint.rms_before_px, joint.rms_after_px
        );
        assert!((joint.setup.sdd_mm - truth.sdd_mm).abs() < (4.0 * std).max(0.5));
        assert!(std < 1.5, "{std}");
        assert!(
            before > 500.0,
            "a 10 mm sdd error moves every frame in depth"
        );
        assert!(after < before / 5.0);
        assert_eq!(
            joint.setup.detector.principal_px,
            nominal.detector.principal_px
        );
        assert!(joint.principal_std_px.is_none());
        assert!(joint.rms_after_px <= joint.rms_before_px);
    }

    #[test]
    fn a_principal_point_shift_is_nearly_a_rotation_about_the_source() {
        // Shifting the principal point by c px is, to (x/z)² ≈ 0.3 %, the same projection as
        // turning the whole setup about the source by c·du/sdd: per-frame poses absorb it
        // with residuals at the noise level, and the joint fit can bound it only loosely.
        let nominal = Setup::paper();
        let truth = shifted(&nominal, [2.5, -1.5], 0.0);
        let (true_poses, obs) = observed(&truth, 36, 0.04);
        let start = per_frame(&nominal, &true_poses, &obs);
        let options = RefineOptions {
            principal: true,
            sdd: false,
            ..RefineOptions::default()
        };
        let joint = refine_detector(&nominal, &frames_at(&start, &obs), &options).unwrap();
        let c = joint.setup.detector.principal_px;
        let t = truth.detector.principal_px;
        let std = joint.principal_std_px.unwrap();
        eprintln!(
            "principal {c:?} (truth {t:?}, std {std:?}); rms {:.4} -> {:.4} px",
            joint.rms_before_px, joint.rms_after_px
        );
        assert!(
            joint.rms_before_px < 0.06,
            "absorbed: {}",
            joint.rms_before_px
        );
        for k in 0..2 {
            assert!((c[k] - t[k]).abs() < 4.0 * std[k], "{k}");
            assert!(
                std[k] > 0.1,
                "the principal point is only weakly determined"
            );
        }
    }

    /// A 24-frame circle rendered with the true sdd `sdd_error_mm` longer than the setup
    /// says, calibrated per frame with the setup, then jointly: median pose errors (µm)
    /// per frame and after the refit, and the refined sdd.
    fn simulated_scan(sdd_error_mm: f64) -> (f64, f64, f64) {
        use crate::calib::{calibrate_frame, FrameOptions};
        use crate::scenes::{nominal_poses, render_frame, SceneSpec};
        let spec = SceneSpec::default_circular(24);
        let nominal = Setup::paper();
        let truth = shifted(&nominal, [0.0, 0.0], sdd_error_mm);
        let camera = Camera::new(&nominal);
        let holder = HolderModel::new(&Holder::builtin());
        let options = FrameOptions::default();
        let frames: Vec<_> = nominal_poses(&spec)
            .par_iter()
            .enumerate()
            .map(|(k, n)| {
                let f = render_frame(&spec, &truth, n, k);
                let (d, fit) =
                    calibrate_frame(&f.line_integrals, &camera, &holder, &f.nominal, &options);
                (f.nominal, f.truth, d, fit)
            })
            .collect();
        let truths: Vec<Pose> = frames.iter().map(|f| f.1).collect();
        let per_frame: Vec<Pose> = frames.iter().map(|f| f.3.pose).collect();
        assert!(frames.iter().all(|f| f.3.status.is_ok()));
        let input: Vec<ScanFrameFit> = frames
            .iter()
            .map(|f| ScanFrameFit {
                nominal: &f.0,
                detections: &f.2.spheres,
                fit: &f.3,
            })
            .collect();
        let (r, fits) = refine_scan(
            &nominal,
            &holder,
            &input,
            &options.fit,
            &RefineOptions::default(),
        )
        .unwrap();
        let refitted: Vec<Pose> = fits.iter().map(|f| f.pose).collect();
        let before = median_error_um(&truth, &per_frame, &truths);
        let joint = median_error_um(&truth, &r.poses, &truths);
        let after = median_error_um(&truth, &refitted, &truths);
        eprintln!(
            "simulated scan: sdd {:.2} ± {:.2} mm (truth {}); median pose error {before:.1} µm per frame -> {joint:.1} µm joint -> {after:.1} µm refitted; rms {:.4} -> {:.4} px",
            r.setup.sdd_mm,
            r.sdd_std_mm.unwrap(),
            truth.sdd_mm,
            r.rms_before_px,
            r.rms_after_px
        );
        eprintln!("change {:.1} σ, applied {}", r.change_sigma, r.applied);
        assert!(fits.iter().all(|f| f.status.is_ok()));
        assert_eq!(r.applied, r.change_sigma > SIGNIFICANT_SIGMA);
        (before, after, r.setup.sdd_mm - truth.sdd_mm)
    }

    #[test]
    fn simulated_scan_with_a_wrong_sdd_gains_from_joint_refinement() {
        let (before, after, sdd_error) = simulated_scan(10.0);
        assert!(sdd_error.abs() < 3.0, "{sdd_error}");
        assert!(before > 1000.0, "{before}");
        assert!(after < before / 4.0 && after < 60.0, "{after} vs {before}");
        // With the right sdd the change is not significant and the poses stay as they were.
        let (before, after, sdd_error) = simulated_scan(0.0);
        assert!(sdd_error.abs() < 3.0, "{sdd_error}");
        assert_eq!(after, before);
    }

    #[test]
    fn too_few_frames_is_a_clear_error() {
        let e = refine_detector(&Setup::paper(), &[], &RefineOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 3"), "{e}");
    }
}
