//! The holder as built: the 50 sphere centres refined across the frames of a scan,
//! together with every frame's pose (a bundle adjustment).
//!
//! Why: the holder is 3D-printed and its spheres are pressed in by hand, so every real
//! sphere sits ~0.1 mm from its CAD position. Each frame fitted to the CAD model then
//! leaves residuals of ~0.5 px and a pose error of ~0.1 mm; only the views of the whole
//! scan together can tell where each sphere really is.
//!
//! Method: Gauss–Newton with Levenberg damping over 6 pose parameters per frame (the
//! increment of [`super::camera::increment`]) and 3 per sphere, Huber weights (IRLS, scale
//! from the residuals' MAD, re-estimated in rounds), the pose blocks eliminated by the
//! Schur complement so a step costs O(frames) plus one dense solve of the sphere system.
//!
//! Gauge: central projection cannot see a common rotation, translation or scale of all
//! spheres together with all poses. The holder frame is pinned to the CAD model by seven
//! linear constraints on the sphere displacements d (the first-order conditions for the
//! best similarity fit of the refined spheres onto the CAD positions c to be the identity):
//! Σ d = 0, Σ (c − c̄) × d = 0, Σ (c − c̄) · d = 0, imposed through a Lagrange (KKT) system.
//! The scale is the weakest link: the CAD fixes it only to σ/√Σ|c − c̄|² (3.6e-4 for
//! σ = 0.06 mm on the reference holder), and a scale error moves every pose along its
//! ray by that fraction of the source distance (≈ 0.14 mm at 400 mm per 3.6e-4).
//!
//! Sphere diameters are not fitted: a centre is what the pose fit uses, and a 1 % diameter
//! error changes the projected radius by 0.03 px, which the profile fit absorbs per
//! detection (the radius is one of its free parameters).

use super::camera::{increment, Camera};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Point3, SMatrix, Vector2, Vector3, Vector6};

/// One matched sphere of a frame: which sphere and where it was detected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereObservation {
    /// Sphere index into the holder's spheres.
    pub sphere: usize,
    /// Detected centre (col, row; px).
    pub uv_px: Vector2<f64>,
}

/// One frame's starting pose and its matched spheres.
#[derive(Debug, Clone, PartialEq)]
pub struct HolderFrame {
    /// The pose to start from (holder → source frame).
    pub pose: Pose,
    /// Matched spheres.
    pub observations: Vec<SphereObservation>,
}

/// Limits of the holder refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HolderRefineOptions {
    /// Fewest frames with matches for a refinement.
    pub min_frames: usize,
    /// Smallest angle (rad) between the most different viewing directions (holder frame).
    pub min_spread_rad: f64,
    /// A sphere is refined when seen in at least this many frames; others keep CAD.
    pub min_views_per_sphere: usize,
    /// Largest standard deviation (mm, norm over the axes) of a refined sphere; a worse one
    /// means the views do not determine the holder.
    pub max_sphere_std_mm: f64,
    /// Rounds of Huber-scale re-estimation.
    pub rounds: usize,
    /// Most Gauss–Newton steps per round.
    pub max_iterations: usize,
}

impl Default for HolderRefineOptions {
    fn default() -> Self {
        HolderRefineOptions {
            min_frames: 8,
            min_spread_rad: 45f64.to_radians(),
            min_views_per_sphere: 4,
            max_sphere_std_mm: 0.02,
            rounds: 3,
            max_iterations: 30,
        }
    }
}

/// The refined holder and poses.
#[derive(Debug, Clone, PartialEq)]
pub struct HolderRefinement {
    /// Refined sphere centres (holder frame, mm); spheres seen too rarely keep CAD.
    pub spheres_mm: Vec<Point3<f64>>,
    /// Standard deviation per axis (mm) of each sphere; zero for a sphere held at CAD.
    pub spheres_std_mm: Vec<[f64; 3]>,
    /// Whether each sphere was refined.
    pub refined: Vec<bool>,
    /// The refined pose of every input frame.
    pub poses: Vec<Pose>,
    /// RMS reprojection error before and after (px).
    pub rms_before_px: f64,
    /// RMS reprojection error after (px).
    pub rms_after_px: f64,
    /// χ² of the sphere displacements from CAD per degree of freedom (≈ 1 when the CAD
    /// model is right, ≫ 1 when the holder differs from it by more than the noise).
    pub chi2_per_dof: f64,
    /// Gauss–Newton steps taken in all rounds.
    pub iterations: usize,
    /// Frames and matched spheres used.
    pub frames: usize,
    /// Matched spheres used.
    pub observations: usize,
}

impl HolderRefinement {
    /// Displacement (mm) of each sphere from `cad`.
    pub fn displacements_mm(&self, cad: &[Point3<f64>]) -> Vec<f64> {
        self.spheres_mm
            .iter()
            .zip(cad)
            .map(|(a, c)| (a - c).norm())
            .collect()
    }
}

/// Whether the frames can support a holder refinement: enough frames, spread widely
/// enough. The error says what is missing in plain words.
pub fn check_support(frames: &[HolderFrame], options: &HolderRefineOptions) -> Result<()> {
    let used: Vec<&HolderFrame> = frames
        .iter()
        .filter(|f| f.observations.len() >= 6)
        .collect();
    if used.len() < options.min_frames {
        return Err(Error::invalid(format!(
            "the scan is too short to refine the holder: {} frames with matched spheres, \
             at least {} well-spread views are needed",
            used.len(),
            options.min_frames
        )));
    }
    // Viewing direction (towards the source) in the holder frame.
    let views: Vec<Vector3<f64>> = used
        .iter()
        .map(|f| (f.pose.rotation_matrix().transpose() * -f.pose.translation_mm()).normalize())
        .collect();
    let mut spread: f64 = 0.0;
    for (i, a) in views.iter().enumerate() {
        for b in &views[i + 1..] {
            spread = spread.max(a.dot(b).clamp(-1.0, 1.0).acos());
        }
    }
    if spread < options.min_spread_rad {
        return Err(Error::invalid(format!(
            "the views are too alike to refine the holder: they span {:.0}° of viewing \
             direction, at least {:.0}° are needed",
            spread.to_degrees(),
            options.min_spread_rad.to_degrees()
        )));
    }
    Ok(())
}

/// Residual (px) of one observation and its derivatives with respect to the pose
/// increment (ω, δ) at zero and to the sphere centre (holder frame).
pub(crate) fn residual_and_jacobians(
    camera: &Camera,
    pose: &Pose,
    sphere_mm: &Vector3<f64>,
    uv_px: &Vector2<f64>,
) -> (Vector2<f64>, SMatrix<f64, 2, 6>, SMatrix<f64, 2, 3>) {
    let rotation = pose.rotation_matrix();
    let rotated = rotation * sphere_mm;
    let (uv, jp) =
        camera.project_with_pose_jacobian(&rotated, &pose.translation_mm(), &Matrix3::identity());
    // ∂q/∂p = R, and the δ columns of jp are ∂uv/∂q.
    let js = jp.fixed_view::<2, 3>(0, 3) * rotation;
    (uv - uv_px, jp, js)
}

fn huber_weight(r: f64, k: f64) -> f64 {
    if r <= k {
        1.0
    } else {
        k / r
    }
}

fn huber_cost(norms: &[f64], k: f64) -> f64 {
    norms
        .iter()
        .map(|&r| {
            if r <= k {
                0.5 * r * r
            } else {
                k * r - 0.5 * k * k
            }
        })
        .sum()
}

/// Reprojection error (px) of every observation.
fn residual_norms(
    camera: &Camera,
    spheres: &[Point3<f64>],
    poses: &[Pose],
    frames: &[HolderFrame],
) -> Vec<f64> {
    poses
        .iter()
        .zip(frames)
        .flat_map(|(pose, f)| {
            f.observations.iter().map(move |o| {
                let q = pose.apply(&spheres[o.sphere]).coords;
                (camera.project(&q) - o.uv_px).norm()
            })
        })
        .collect()
}

fn rms(norms: &[f64]) -> f64 {
    (norms.iter().map(|r| r * r).sum::<f64>() / norms.len().max(1) as f64).sqrt()
}

/// One frame's part of the normal equations: its pose block, the pose–sphere coupling
/// per observed (free) sphere, and the pose right-hand side.
struct FrameNormal {
    a: Matrix6<f64>,
    ra: Vector6<f64>,
    /// (free sphere index, 6 × 3 coupling).
    b: Vec<(usize, SMatrix<f64, 6, 3>)>,
}

/// The normal equations of one step.
struct Normal {
    frames: Vec<FrameNormal>,
    /// Sphere blocks (3 × 3 per free sphere, on the diagonal of the sphere system).
    c: Vec<Matrix3<f64>>,
    rc: Vec<Vector3<f64>>,
    weighted_sq: f64,
}

/// One solved step: pose steps, sphere steps (free spheres, 3 each) and the inverse of
/// the constrained sphere system.
struct Solution {
    poses: Vec<Vector6<f64>>,
    spheres: DVector<f64>,
    covariance: DMatrix<f64>,
}

/// The problem: the camera, the CAD spheres, the free-sphere numbering and the gauge.
struct Problem<'a> {
    camera: &'a Camera,
    frames: &'a [HolderFrame],
    /// Free index of each sphere (None: held at CAD).
    free: Vec<Option<usize>>,
    /// The seven gauge constraints over the free spheres' displacements (7 × 3n).
    gauge: DMatrix<f64>,
}

impl Problem<'_> {
    fn n_free(&self) -> usize {
        self.gauge.ncols() / 3
    }

    fn normal(&self, spheres: &[Point3<f64>], poses: &[Pose], k: f64) -> Normal {
        let n = self.n_free();
        let mut c = vec![Matrix3::zeros(); n];
        let mut rc = vec![Vector3::zeros(); n];
        let mut weighted_sq = 0.0;
        let mut frames = Vec::with_capacity(self.frames.len());
        for (pose, f) in poses.iter().zip(self.frames) {
            let mut fnorm = FrameNormal {
                a: Matrix6::zeros(),
                ra: Vector6::zeros(),
                b: Vec::with_capacity(f.observations.len()),
            };
            for o in &f.observations {
                let (r, jp, js) =
                    residual_and_jacobians(self.camera, pose, &spheres[o.sphere].coords, &o.uv_px);
                let w = huber_weight(r.norm(), k);
                fnorm.a += jp.transpose() * jp * w;
                fnorm.ra += jp.transpose() * r * w;
                weighted_sq += w * r.norm_squared();
                if let Some(s) = self.free[o.sphere] {
                    fnorm.b.push((s, jp.transpose() * js * w));
                    c[s] += js.transpose() * js * w;
                    rc[s] += js.transpose() * r * w;
                }
            }
            frames.push(fnorm);
        }
        Normal {
            frames,
            c,
            rc,
            weighted_sq,
        }
    }

    /// The damped, gauge-constrained step (pose steps, sphere steps) and, undamped, the
    /// inverse of the constrained sphere system (the sphere covariance up to σ²).
    fn solve(&self, n: &Normal, mu: f64) -> Option<Solution> {
        let ns = 3 * self.n_free();
        let mut s = DMatrix::<f64>::zeros(ns, ns);
        let mut rhs = DVector::<f64>::zeros(ns);
        for (i, (c, r)) in n.c.iter().zip(&n.rc).enumerate() {
            let mut block = s.fixed_view_mut::<3, 3>(3 * i, 3 * i);
            block += c;
            let mut part = rhs.fixed_rows_mut::<3>(3 * i);
            part -= r;
        }
        let mut inverses = Vec::with_capacity(n.frames.len());
        for f in &n.frames {
            let mut a = f.a;
            for d in 0..6 {
                a[(d, d)] += mu * a[(d, d)].max(1e-9);
            }
            let inv = a.try_inverse()?;
            // S −= Bᵀ A⁻¹ B, rhs += Bᵀ A⁻¹ ra.
            let g: Vec<SMatrix<f64, 6, 3>> = f.b.iter().map(|(_, b)| inv * b).collect();
            let ainv_ra = inv * f.ra;
            for (si, bi) in &f.b {
                let mut part = rhs.fixed_rows_mut::<3>(3 * si);
                part += bi.transpose() * ainv_ra;
                for ((sj, _), gj) in f.b.iter().zip(&g) {
                    let mut block = s.fixed_view_mut::<3, 3>(3 * si, 3 * sj);
                    block -= bi.transpose() * gj;
                }
            }
            inverses.push(inv);
        }
        for d in 0..ns {
            s[(d, d)] += mu * s[(d, d)].max(1e-12);
        }
        // KKT system [S Kᵀ; K 0] [dp; λ] = [rhs; 0].
        let m = self.gauge.nrows();
        let mut kkt = DMatrix::<f64>::zeros(ns + m, ns + m);
        kkt.view_mut((0, 0), (ns, ns)).copy_from(&s);
        kkt.view_mut((ns, 0), (m, ns)).copy_from(&self.gauge);
        kkt.view_mut((0, ns), (ns, m))
            .copy_from(&self.gauge.transpose());
        let mut b = DVector::<f64>::zeros(ns + m);
        b.rows_mut(0, ns).copy_from(&rhs);
        let inverse = kkt.try_inverse()?;
        let solution = &inverse * b;
        let dp = solution.rows(0, ns).into_owned();
        let poses = n
            .frames
            .iter()
            .zip(&inverses)
            .map(|(f, inv)| {
                let mut coupling = -f.ra;
                for (si, bi) in &f.b {
                    coupling -= bi * dp.fixed_rows::<3>(3 * si);
                }
                inv * coupling
            })
            .collect();
        let covariance = inverse.view((0, 0), (ns, ns)).into_owned();
        Some(Solution {
            poses,
            spheres: dp,
            covariance,
        })
    }

    fn apply(
        &self,
        spheres: &[Point3<f64>],
        poses: &[Pose],
        steps: &[Vector6<f64>],
        dp: &DVector<f64>,
    ) -> (Vec<Point3<f64>>, Vec<Pose>) {
        let spheres = spheres
            .iter()
            .zip(&self.free)
            .map(|(p, f)| match f {
                Some(s) => p + dp.fixed_rows::<3>(3 * s),
                None => *p,
            })
            .collect();
        let poses = poses
            .iter()
            .zip(steps)
            .map(|(p, s)| {
                increment(
                    p,
                    &Vector3::new(s[0], s[1], s[2]),
                    &Vector3::new(s[3], s[4], s[5]),
                )
            })
            .collect();
        (spheres, poses)
    }
}

/// The seven gauge rows over the displacements of the free spheres: translation,
/// rotation and scale of their best similarity fit onto the CAD positions.
fn gauge_constraints(cad: &[Point3<f64>], free: &[Option<usize>], n_free: usize) -> DMatrix<f64> {
    let centroid = cad.iter().map(|p| p.coords).sum::<Vector3<f64>>() / cad.len().max(1) as f64;
    let mut k = DMatrix::<f64>::zeros(7, 3 * n_free);
    for (p, f) in cad.iter().zip(free) {
        let Some(s) = f else { continue };
        let c = p.coords - centroid;
        // Rows normalised to comparable size: translation by 1, rotation and scale by |c|.
        k.view_mut((0, 3 * s), (3, 3))
            .copy_from(&Matrix3::identity());
        let skew = super::camera::skew(&c);
        k.view_mut((3, 3 * s), (3, 3)).copy_from(&(skew / 20.0));
        for a in 0..3 {
            k[(6, 3 * s + a)] = c[a] / 20.0;
        }
    }
    k
}

/// Refines the sphere centres (from `start`, e.g. `cad` itself or an earlier refinement
/// that already satisfies the gauge) and the poses of `frames` jointly, the holder frame
/// pinned to the CAD model `cad`. Call [`check_support`] first: this errors only when the
/// system cannot be solved at all, or a refined sphere is not determined by the views.
pub fn refine_holder(
    camera: &Camera,
    cad: &[Point3<f64>],
    start: &[Point3<f64>],
    frames: &[HolderFrame],
    options: &HolderRefineOptions,
) -> Result<HolderRefinement> {
    let mut views = vec![0usize; cad.len()];
    for f in frames {
        for o in &f.observations {
            if o.sphere >= cad.len() {
                return Err(Error::invalid(format!(
                    "sphere index {} out of range (holder has {})",
                    o.sphere,
                    cad.len()
                )));
            }
            views[o.sphere] += 1;
        }
    }
    let mut free = vec![None; cad.len()];
    let mut n_free = 0;
    for (i, &v) in views.iter().enumerate() {
        if v >= options.min_views_per_sphere {
            free[i] = Some(n_free);
            n_free += 1;
        }
    }
    if n_free < 4 {
        return Err(Error::invalid(format!(
            "only {n_free} spheres are seen in at least {} frames",
            options.min_views_per_sphere
        )));
    }
    let problem = Problem {
        camera,
        frames,
        gauge: gauge_constraints(cad, &free, n_free),
        free,
    };
    if start.len() != cad.len() {
        return Err(Error::invalid("start and CAD spheres differ in number"));
    }
    let mut spheres: Vec<Point3<f64>> = start.to_vec();
    let mut poses: Vec<Pose> = frames.iter().map(|f| f.pose).collect();
    let observations: usize = frames.iter().map(|f| f.observations.len()).sum();
    let rms_before_px = rms(&residual_norms(camera, &spheres, &poses, frames));
    let mut iterations = 0;
    let mut k = 1.0;
    for _ in 0..options.rounds {
        let mut norms = residual_norms(camera, &spheres, &poses, frames);
        norms.sort_by(f64::total_cmp);
        k = (2.0 * 1.4826 * norms[norms.len() / 2]).max(0.02);
        let mut cost = huber_cost(&norms, k);
        let mut mu = 1e-4;
        for _ in 0..options.max_iterations {
            iterations += 1;
            let normal = problem.normal(&spheres, &poses, k);
            let mut accepted = false;
            let mut converged = false;
            for _ in 0..12 {
                let Some(Solution {
                    poses: steps,
                    spheres: dp,
                    ..
                }) = problem.solve(&normal, mu)
                else {
                    mu *= 10.0;
                    continue;
                };
                let (s_new, p_new) = problem.apply(&spheres, &poses, &steps, &dp);
                let cost_new = huber_cost(&residual_norms(camera, &s_new, &p_new, frames), k);
                if cost_new.is_finite() && cost_new <= cost {
                    converged = cost - cost_new <= 1e-10 * cost.max(1e-30);
                    spheres = s_new;
                    poses = p_new;
                    cost = cost_new;
                    mu = (mu / 3.0).max(1e-12);
                    accepted = true;
                    break;
                }
                mu *= 4.0;
            }
            if !accepted || converged {
                break;
            }
        }
    }
    let normal = problem.normal(&spheres, &poses, k);
    let covariance = problem
        .solve(&normal, 0.0)
        .ok_or_else(|| Error::invalid("the holder refinement's system is singular"))?
        .covariance;
    let dof = (2 * observations)
        .saturating_sub(6 * frames.len() + 3 * n_free - 7)
        .max(1) as f64;
    let sigma2 = normal.weighted_sq / dof;
    let mut spheres_std_mm = vec![[0.0; 3]; cad.len()];
    let mut displacement = DVector::<f64>::zeros(3 * n_free);
    for (i, f) in problem.free.iter().enumerate() {
        let Some(s) = f else { continue };
        for a in 0..3 {
            spheres_std_mm[i][a] = (covariance[(3 * s + a, 3 * s + a)].max(0.0) * sigma2).sqrt();
            displacement[3 * s + a] = spheres[i][a] - cad[i][a];
        }
    }
    if let Some((i, std)) = spheres_std_mm
        .iter()
        .map(|s| Vector3::from(*s).norm())
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .filter(|m| m.1 > options.max_sphere_std_mm)
    {
        return Err(Error::invalid(format!(
            "the views do not determine the holder: sphere {i} is only known to ±{std:.3} mm \
             (limit {} mm)",
            options.max_sphere_std_mm
        )));
    }
    // χ² of the displacements with the (pseudo-)inverse of the constrained covariance.
    let information = (covariance * sigma2)
        .pseudo_inverse(1e-12)
        .unwrap_or_else(|_| DMatrix::identity(3 * n_free, 3 * n_free));
    let chi2 = (displacement.transpose() * information * &displacement)[(0, 0)];
    let chi2_per_dof = chi2 / (3 * n_free - 7).max(1) as f64;
    Ok(HolderRefinement {
        rms_after_px: rms(&residual_norms(camera, &spheres, &poses, frames)),
        refined: problem.free.iter().map(Option::is_some).collect(),
        spheres_mm: spheres,
        spheres_std_mm,
        poses,
        rms_before_px,
        chi2_per_dof,
        iterations,
        frames: frames.len(),
        observations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::score::{interior_grid, quantile, raw_and_aligned_um, truth_in_cad_gauge};
    use crate::geometry::Setup;
    use crate::holder::Holder;
    use rand::{rngs::SmallRng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    #[test]
    fn sphere_jacobian_matches_finite_differences() {
        let camera = Camera::new(&Setup::paper());
        let pose = Pose::from_rz_ry_rx(0.3, -0.2, 1.4, Vector3::new(3.0, -2.0, 410.0));
        let p = Vector3::new(18.0, -4.0, 12.0);
        let uv = Vector2::new(300.0, 200.0);
        let (_, jp, js) = residual_and_jacobians(&camera, &pose, &p, &uv);
        let h = 1e-6;
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let fd = (residual_and_jacobians(&camera, &pose, &(p + d), &uv).0
                - residual_and_jacobians(&camera, &pose, &(p - d), &uv).0)
                / (2.0 * h);
            assert!((fd - js.column(k)).norm() < 1e-6, "sphere {k}");
        }
        for k in 0..6 {
            let mut s = Vector6::zeros();
            s[k] = h;
            let at = |s: Vector6<f64>| {
                let q = increment(
                    &pose,
                    &Vector3::new(s[0], s[1], s[2]),
                    &Vector3::new(s[3], s[4], s[5]),
                );
                residual_and_jacobians(&camera, &q, &p, &uv).0
            };
            let fd = (at(s) - at(-s)) / (2.0 * h);
            assert!((fd - jp.column(k)).norm() < 1e-5, "pose {k}");
        }
    }

    /// Nominal poses of `n` frames about the holder axis, tilted by ±`tilt_deg`
    /// (sinusoidally over the turn), turning through `range_deg`.
    fn circle(n: usize, tilt_deg: f64, range_deg: f64) -> Vec<Pose> {
        (0..n)
            .map(|k| {
                let theta = (range_deg * k as f64 / n as f64).to_radians();
                let tilt =
                    tilt_deg.to_radians() * (std::f64::consts::TAU * k as f64 / n as f64).sin();
                Pose::from_rz_ry_rx(
                    0.0,
                    theta,
                    90f64.to_radians() + tilt,
                    Vector3::new(0.0, 0.0, 400.0),
                )
            })
            .collect()
    }

    /// Exact projections of `spheres` at `poses` with Gaussian centre noise.
    fn observe(spheres: &[Point3<f64>], poses: &[Pose], noise_px: f64) -> Vec<HolderFrame> {
        let camera = Camera::new(&Setup::paper());
        let mut rng = SmallRng::seed_from_u64(9);
        let noise = Normal::new(0.0, noise_px).unwrap();
        let err = Normal::new(0.0, 0.3).unwrap();
        poses
            .iter()
            .map(|pose| {
                let observations = spheres
                    .iter()
                    .enumerate()
                    .map(|(sphere, p)| SphereObservation {
                        sphere,
                        uv_px: camera.project(&pose.apply(p).coords)
                            + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)),
                    })
                    .collect();
                // Start each frame from a pose that is off, as a CAD fit would be.
                let mut e = || err.sample(&mut rng);
                let start = increment(
                    pose,
                    &Vector3::new(e(), e(), e()).map(|x: f64| x.to_radians()),
                    &Vector3::new(e(), e(), e()),
                );
                HolderFrame {
                    pose: start,
                    observations,
                }
            })
            .collect()
    }

    #[test]
    fn a_holder_as_built_is_recovered_in_the_cad_gauge() {
        let cad = Holder::builtin().sphere_centres();
        let built = Holder::builtin()
            .perturbed(0.06, 4)
            .unwrap()
            .sphere_centres();
        let truth = circle(24, 20.0, 360.0);
        let frames = observe(&built, &truth, 0.04);
        check_support(&frames, &HolderRefineOptions::default()).unwrap();
        let camera = Camera::new(&Setup::paper());
        let r = refine_holder(
            &camera,
            &cad,
            &cad,
            &frames,
            &HolderRefineOptions::default(),
        )
        .unwrap();
        // The truth expressed in the frame the CAD model pins; the refined spheres and
        // poses must land there.
        let gauge = truth_in_cad_gauge(&cad, &built, &truth);
        let src: Vec<Vector3<f64>> = cad.iter().map(|p| p.coords).collect();
        let dst: Vec<Vector3<f64>> = built.iter().map(|p| p.coords).collect();
        let (scale, s) = crate::calib::score::similarity_fit(&src, &dst, true);
        let sphere_err_um: Vec<f64> = r
            .spheres_mm
            .iter()
            .zip(&built)
            .map(|(p, b)| {
                let expected = s.inverse().apply(b).coords / scale;
                (p.coords - expected).norm() * 1000.0
            })
            .collect();
        let grid = interior_grid();
        let (in_gauge, _) = raw_and_aligned_um(&camera, &grid, &r.poses, &gauge);
        let std_um = r
            .spheres_std_mm
            .iter()
            .map(|s| Vector3::from(*s).norm() * 1000.0);
        let max_std_um = std_um.fold(0.0, f64::max);
        eprintln!(
            "spheres {:.2} µm median / {:.2} max from truth (std ≤ {max_std_um:.2}); poses {:.2} µm median, {:.2} p95 in the gauge; chi2/dof {:.0}; rms {:.3} -> {:.3} px; {} steps",
            quantile(&sphere_err_um, 0.5),
            quantile(&sphere_err_um, 1.0),
            quantile(&in_gauge, 0.5),
            quantile(&in_gauge, 0.95),
            r.chi2_per_dof,
            r.rms_before_px,
            r.rms_after_px,
            r.iterations
        );
        assert!(r.refined.iter().all(|&f| f));
        assert!(quantile(&sphere_err_um, 1.0) < 6.0 * max_std_um.max(0.5));
        assert!(quantile(&sphere_err_um, 0.5) < 3.0, "{sphere_err_um:?}");
        // The same views of a perfect holder: the per-frame noise floor (mostly depth,
        // which one frame knows only from its magnification).
        let perfect = refine_holder(
            &camera,
            &cad,
            &cad,
            &observe(&cad, &truth, 0.04),
            &HolderRefineOptions::default(),
        )
        .unwrap();
        let (floor, _) = raw_and_aligned_um(&camera, &grid, &perfect.poses, &truth);
        eprintln!(
            "perfect holder, same views: {:.2} µm median, {:.2} p95",
            quantile(&floor, 0.5),
            quantile(&floor, 0.95)
        );
        assert!(quantile(&in_gauge, 0.5) < 1.3 * quantile(&floor, 0.5) + 1.0);
        assert!(quantile(&in_gauge, 0.95) < 1.3 * quantile(&floor, 0.95) + 2.0);
        assert!(r.chi2_per_dof > 50.0);
        assert!(r.rms_after_px < 0.07 && r.rms_before_px > 0.2);
    }

    #[test]
    fn a_perfect_holder_is_left_unchanged_within_noise() {
        let cad = Holder::builtin().sphere_centres();
        let truth = circle(24, 20.0, 360.0);
        let frames = observe(&cad, &truth, 0.04);
        let camera = Camera::new(&Setup::paper());
        let r = refine_holder(
            &camera,
            &cad,
            &cad,
            &frames,
            &HolderRefineOptions::default(),
        )
        .unwrap();
        let d = r.displacements_mm(&cad);
        eprintln!(
            "perfect holder: chi2/dof {:.2}, displacement median {:.2} µm, max {:.2} µm",
            r.chi2_per_dof,
            quantile(&d, 0.5) * 1000.0,
            quantile(&d, 1.0) * 1000.0
        );
        assert!(r.chi2_per_dof < 2.0, "{}", r.chi2_per_dof);
        for (i, (m, s)) in d.iter().zip(&r.spheres_std_mm).enumerate() {
            assert!(*m < 5.0 * Vector3::from(*s).norm(), "sphere {i}: {m} mm");
        }
    }

    #[test]
    fn short_or_alike_views_are_refused_and_a_plain_circle_is_not_degenerate() {
        let cad = Holder::builtin().sphere_centres();
        let options = HolderRefineOptions::default();
        let short = observe(&cad, &circle(3, 20.0, 360.0), 0.04);
        let e = check_support(&short, &options).unwrap_err().to_string();
        assert!(e.contains("too short") && e.contains("3 frames"), "{e}");
        let alike = observe(&cad, &circle(12, 2.0, 20.0), 0.04);
        let e = check_support(&alike, &options).unwrap_err().to_string();
        assert!(e.contains("too alike"), "{e}");
        // Views about one axis with no tilt triangulate every sphere as well: the
        // axis coordinate is seen in every view, the other two from the turn.
        let built = Holder::builtin()
            .perturbed(0.06, 5)
            .unwrap()
            .sphere_centres();
        let flat = circle(24, 0.0, 360.0);
        let frames = observe(&built, &flat, 0.04);
        check_support(&frames, &options).unwrap();
        let camera = Camera::new(&Setup::paper());
        let r = refine_holder(&camera, &cad, &cad, &frames, &options).unwrap();
        let gauge = truth_in_cad_gauge(&cad, &built, &flat);
        let (in_gauge, _) = raw_and_aligned_um(&camera, &interior_grid(), &r.poses, &gauge);
        eprintln!(
            "no tilt: poses {:.2} µm median in the gauge",
            quantile(&in_gauge, 0.5)
        );
        assert!(quantile(&in_gauge, 0.5) < 12.0);
        assert!(r
            .spheres_std_mm
            .iter()
            .all(|s| Vector3::from(*s).norm() < 0.005));
        // Sixteen views within 10° of one direction leave the depth of every sphere
        // poorly determined: refused by the standard deviations, not refined into noise.
        let narrow = observe(&built, &circle(16, 1.0, 10.0), 0.04);
        let loose = HolderRefineOptions {
            min_spread_rad: 0.0,
            ..options
        };
        let e = refine_holder(&camera, &cad, &cad, &narrow, &loose)
            .unwrap_err()
            .to_string();
        assert!(e.contains("do not determine"), "{e}");
    }
}
