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
//! Detector: with `refine_principal` / `refine_sdd` the principal point and the
//! source–detector distance join the sphere system (three more global parameters, the
//! same elimination), so a holder and a detector that are both off are refined together
//! instead of one absorbing the other's error.
//!
//! Sphere diameters are not fitted: a centre is what the pose fit uses, and a 1 % diameter
//! error changes the projected radius by 0.03 px, which the profile fit absorbs per
//! detection (the radius is one of its free parameters).

use super::camera::{increment, Camera};
use super::robust::{huber_cost, huber_weight};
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
    /// Refine the principal point with the spheres.
    pub refine_principal: bool,
    /// Refine the source–detector distance (the camera's magnification) with the spheres.
    pub refine_sdd: bool,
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
            refine_principal: false,
            refine_sdd: false,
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
    /// The detector refined with the spheres, when asked for.
    pub detector: Option<DetectorRefinement>,
}

/// The detector parameters refined jointly with the holder.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorRefinement {
    /// The refined camera (principal point; focal lengths scaled by `magnification`).
    pub camera: Camera,
    /// The refined sdd over the starting one (1 when the sdd is held).
    pub magnification: f64,
    /// Standard deviation of the principal point (px), when refined.
    pub principal_std_px: Option<[f64; 2]>,
    /// Relative standard deviation of the sdd, when refined.
    pub magnification_std: Option<f64>,
    /// The largest change of a refined parameter in units of its standard deviation.
    pub change_sigma: f64,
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

/// ∂uv/∂(cx, cy, m) of a projection `uv` (px) by `camera`, whose focal lengths are
/// `magnification` times the starting ones: the principal point shifts the image, the
/// magnification scales it about the principal point.
pub(crate) fn detector_jacobian(
    camera: &Camera,
    uv: &Vector2<f64>,
    magnification: f64,
) -> SMatrix<f64, 2, 3> {
    SMatrix::<f64, 2, 3>::new(
        1.0,
        0.0,
        (uv.x - camera.cx_px) / magnification,
        0.0,
        1.0,
        (uv.y - camera.cy_px) / magnification,
    )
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
/// per observed (free) sphere, the pose–detector coupling and the pose right-hand side.
struct FrameNormal {
    a: Matrix6<f64>,
    ra: Vector6<f64>,
    /// (free sphere index, 6 × 3 coupling).
    b: Vec<(usize, SMatrix<f64, 6, 3>)>,
    /// Coupling to the detector parameters (cx, cy, magnification).
    bd: SMatrix<f64, 6, 3>,
}

/// The normal equations of one step.
struct Normal {
    frames: Vec<FrameNormal>,
    /// Sphere blocks (3 × 3 per free sphere, on the diagonal of the sphere system).
    c: Vec<Matrix3<f64>>,
    rc: Vec<Vector3<f64>>,
    /// Sphere–detector blocks (3 × 3 per free sphere).
    csd: Vec<Matrix3<f64>>,
    /// Detector block and right-hand side.
    cdd: Matrix3<f64>,
    rd: Vector3<f64>,
    weighted_sq: f64,
}

/// One solved step: pose steps, sphere steps (free spheres, 3 each), detector steps
/// (cx, cy, magnification; zero where held) and the inverse of the constrained global
/// system (spheres, then the free detector parameters).
struct Solution {
    poses: Vec<Vector6<f64>>,
    spheres: DVector<f64>,
    detector: Vector3<f64>,
    covariance: DMatrix<f64>,
}

/// The current estimate: spheres, poses and the detector (cx, cy, magnification).
#[derive(Clone)]
struct State {
    spheres: Vec<Point3<f64>>,
    poses: Vec<Pose>,
    detector: Vector3<f64>,
}

/// The problem: the starting camera, the frames, the free-sphere numbering, the free
/// detector parameters and the gauge.
struct Problem<'a> {
    camera: &'a Camera,
    frames: &'a [HolderFrame],
    /// Free index of each sphere (None: held at CAD).
    free: Vec<Option<usize>>,
    /// The free detector parameters (indices into cx, cy, magnification).
    detector_free: Vec<usize>,
    /// The seven gauge constraints over the free spheres' displacements (7 × 3n).
    gauge: DMatrix<f64>,
}

impl Problem<'_> {
    fn n_free(&self) -> usize {
        self.gauge.ncols() / 3
    }

    /// The camera at detector parameters `g` (cx, cy, magnification of the start's).
    fn camera_at(&self, g: &Vector3<f64>) -> Camera {
        Camera {
            fu_px: self.camera.fu_px * g[2],
            fv_px: self.camera.fv_px * g[2],
            cx_px: g[0],
            cy_px: g[1],
            ..*self.camera
        }
    }

    fn residual_norms(&self, state: &State) -> Vec<f64> {
        let camera = self.camera_at(&state.detector);
        residual_norms(&camera, &state.spheres, &state.poses, self.frames)
    }

    fn normal(&self, state: &State, k: f64) -> Normal {
        let n = self.n_free();
        let camera = self.camera_at(&state.detector);
        let magnification = state.detector[2];
        let mut normal = Normal {
            frames: Vec::with_capacity(self.frames.len()),
            c: vec![Matrix3::zeros(); n],
            rc: vec![Vector3::zeros(); n],
            csd: vec![Matrix3::zeros(); n],
            cdd: Matrix3::zeros(),
            rd: Vector3::zeros(),
            weighted_sq: 0.0,
        };
        for (pose, f) in state.poses.iter().zip(self.frames) {
            let mut fnorm = FrameNormal {
                a: Matrix6::zeros(),
                ra: Vector6::zeros(),
                b: Vec::with_capacity(f.observations.len()),
                bd: SMatrix::zeros(),
            };
            for o in &f.observations {
                let (r, jp, js) = residual_and_jacobians(
                    &camera,
                    pose,
                    &state.spheres[o.sphere].coords,
                    &o.uv_px,
                );
                let jg = detector_jacobian(&camera, &(r + o.uv_px), magnification);
                let w = huber_weight(r.norm(), k);
                fnorm.a += jp.transpose() * jp * w;
                fnorm.ra += jp.transpose() * r * w;
                normal.weighted_sq += w * r.norm_squared();
                if !self.detector_free.is_empty() {
                    fnorm.bd += jp.transpose() * jg * w;
                    normal.cdd += jg.transpose() * jg * w;
                    normal.rd += jg.transpose() * r * w;
                }
                if let Some(s) = self.free[o.sphere] {
                    fnorm.b.push((s, jp.transpose() * js * w));
                    normal.c[s] += js.transpose() * js * w;
                    normal.rc[s] += js.transpose() * r * w;
                    if !self.detector_free.is_empty() {
                        normal.csd[s] += js.transpose() * jg * w;
                    }
                }
            }
            normal.frames.push(fnorm);
        }
        normal
    }

    /// The global system (spheres, then free detector parameters) before elimination.
    fn global_system(&self, n: &Normal) -> (DMatrix<f64>, DVector<f64>) {
        let ns = 3 * self.n_free();
        let nd = self.detector_free.len();
        let mut s = DMatrix::<f64>::zeros(ns + nd, ns + nd);
        let mut rhs = DVector::<f64>::zeros(ns + nd);
        for (i, (c, r)) in n.c.iter().zip(&n.rc).enumerate() {
            let mut block = s.fixed_view_mut::<3, 3>(3 * i, 3 * i);
            block += c;
            let mut part = rhs.fixed_rows_mut::<3>(3 * i);
            part -= r;
            for (e, &d) in self.detector_free.iter().enumerate() {
                for a in 0..3 {
                    s[(3 * i + a, ns + e)] += n.csd[i][(a, d)];
                    s[(ns + e, 3 * i + a)] += n.csd[i][(a, d)];
                }
            }
        }
        for (e, &d) in self.detector_free.iter().enumerate() {
            rhs[ns + e] -= n.rd[d];
            for (f, &g) in self.detector_free.iter().enumerate() {
                s[(ns + e, ns + f)] += n.cdd[(d, g)];
            }
        }
        (s, rhs)
    }

    /// The damped, gauge-constrained step and, undamped, the inverse of the constrained
    /// global system (the covariance of spheres and detector up to σ²).
    fn solve(&self, n: &Normal, mu: f64) -> Option<Solution> {
        let ns = 3 * self.n_free();
        let nd = self.detector_free.len();
        let nt = ns + nd;
        let (mut s, mut rhs) = self.global_system(n);
        let mut inverses = Vec::with_capacity(n.frames.len());
        for f in &n.frames {
            let mut a = f.a;
            for d in 0..6 {
                a[(d, d)] += mu * a[(d, d)].max(1e-9);
            }
            let inv = a.try_inverse()?;
            // S −= Bᵀ A⁻¹ B, rhs += Bᵀ A⁻¹ ra, over the frame's spheres and the detector.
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
            if nd > 0 {
                let gd = inv * f.bd;
                let rd = f.bd.transpose() * ainv_ra;
                let dd = f.bd.transpose() * gd;
                for (e, &d) in self.detector_free.iter().enumerate() {
                    rhs[ns + e] += rd[d];
                    for (h, &dh) in self.detector_free.iter().enumerate() {
                        s[(ns + e, ns + h)] -= dd[(d, dh)];
                    }
                    for (si, bi) in &f.b {
                        let sd = bi.transpose() * gd;
                        for a in 0..3 {
                            s[(3 * si + a, ns + e)] -= sd[(a, d)];
                            s[(ns + e, 3 * si + a)] -= sd[(a, d)];
                        }
                    }
                }
            }
            inverses.push(inv);
        }
        for d in 0..nt {
            s[(d, d)] += mu * s[(d, d)].max(1e-12);
        }
        // KKT system [S Kᵀ; K 0] [dp; λ] = [rhs; 0]; the gauge involves the spheres only.
        let m = self.gauge.nrows();
        let mut kkt = DMatrix::<f64>::zeros(nt + m, nt + m);
        kkt.view_mut((0, 0), (nt, nt)).copy_from(&s);
        kkt.view_mut((nt, 0), (m, ns)).copy_from(&self.gauge);
        kkt.view_mut((0, nt), (ns, m))
            .copy_from(&self.gauge.transpose());
        let mut b = DVector::<f64>::zeros(nt + m);
        b.rows_mut(0, nt).copy_from(&rhs);
        let inverse = kkt.try_inverse()?;
        let solution = &inverse * b;
        let dp = solution.rows(0, ns).into_owned();
        let mut detector = Vector3::zeros();
        for (e, &d) in self.detector_free.iter().enumerate() {
            detector[d] = solution[ns + e];
        }
        let poses = n
            .frames
            .iter()
            .zip(&inverses)
            .map(|(f, inv)| {
                let mut coupling = -f.ra - f.bd * detector;
                for (si, bi) in &f.b {
                    coupling -= bi * dp.fixed_rows::<3>(3 * si);
                }
                inv * coupling
            })
            .collect();
        let covariance = inverse.view((0, 0), (nt, nt)).into_owned();
        Some(Solution {
            poses,
            spheres: dp,
            detector,
            covariance,
        })
    }

    fn apply(&self, state: &State, step: &Solution) -> State {
        let spheres = state
            .spheres
            .iter()
            .zip(&self.free)
            .map(|(p, f)| match f {
                Some(s) => p + step.spheres.fixed_rows::<3>(3 * s),
                None => *p,
            })
            .collect();
        let poses = state
            .poses
            .iter()
            .zip(&step.poses)
            .map(|(p, s)| {
                increment(
                    p,
                    &Vector3::new(s[0], s[1], s[2]),
                    &Vector3::new(s[3], s[4], s[5]),
                )
            })
            .collect();
        State {
            spheres,
            poses,
            detector: state.detector + step.detector,
        }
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
/// pinned to the CAD model `cad`; with `refine_principal` / `refine_sdd` the detector too,
/// starting from `camera`. Call [`check_support`] first: this errors only when the system
/// cannot be solved at all, or a refined sphere is not determined by the views.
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
    if start.len() != cad.len() {
        return Err(Error::invalid("start and CAD spheres differ in number"));
    }
    let mut detector_free = Vec::new();
    if options.refine_principal {
        detector_free.extend([0, 1]);
    }
    if options.refine_sdd {
        detector_free.push(2);
    }
    let problem = Problem {
        camera,
        frames,
        gauge: gauge_constraints(cad, &free, n_free),
        free,
        detector_free,
    };
    let start = State {
        spheres: start.to_vec(),
        poses: frames.iter().map(|f| f.pose).collect(),
        detector: Vector3::new(camera.cx_px, camera.cy_px, 1.0),
    };
    let rms_before_px = rms(&problem.residual_norms(&start));
    let (state, k, iterations) = minimise(&problem, start, options);
    summarise(&problem, cad, state, k, iterations, rms_before_px, options)
}

/// Gauss–Newton with Levenberg damping in rounds of Huber-scale re-estimation. Returns
/// the final state, Huber scale and the steps taken.
fn minimise(
    problem: &Problem,
    mut state: State,
    options: &HolderRefineOptions,
) -> (State, f64, usize) {
    let mut iterations = 0;
    let mut k = 1.0;
    for _ in 0..options.rounds {
        let mut norms = problem.residual_norms(&state);
        norms.sort_by(f64::total_cmp);
        k = (2.0 * 1.4826 * norms[norms.len() / 2]).max(0.02);
        let mut cost = huber_cost(&norms, k);
        let mut mu = 1e-4;
        for _ in 0..options.max_iterations {
            iterations += 1;
            let normal = problem.normal(&state, k);
            let mut accepted = false;
            let mut converged = false;
            for _ in 0..12 {
                let Some(step) = problem.solve(&normal, mu) else {
                    mu *= 10.0;
                    continue;
                };
                let next = problem.apply(&state, &step);
                let cost_new = huber_cost(&problem.residual_norms(&next), k);
                if cost_new.is_finite() && cost_new <= cost {
                    converged = cost - cost_new <= 1e-10 * cost.max(1e-30);
                    state = next;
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
    (state, k, iterations)
}

/// Standard deviations, the χ² of the displacements from CAD and the detector record of
/// a converged state; errors when a refined sphere is not determined by the views.
fn summarise(
    problem: &Problem,
    cad: &[Point3<f64>],
    state: State,
    k: f64,
    iterations: usize,
    rms_before_px: f64,
    options: &HolderRefineOptions,
) -> Result<HolderRefinement> {
    let frames = problem.frames;
    let n_free = problem.n_free();
    let nd = problem.detector_free.len();
    let observations: usize = frames.iter().map(|f| f.observations.len()).sum();
    let normal = problem.normal(&state, k);
    let covariance = problem
        .solve(&normal, 0.0)
        .ok_or_else(|| Error::invalid("the holder refinement's system is singular"))?
        .covariance;
    let dof = (2 * observations)
        .saturating_sub(6 * frames.len() + 3 * n_free + nd - 7)
        .max(1) as f64;
    let sigma2 = normal.weighted_sq / dof;
    let mut spheres_std_mm = vec![[0.0; 3]; cad.len()];
    let mut displacement = DVector::<f64>::zeros(3 * n_free);
    for (i, f) in problem.free.iter().enumerate() {
        let Some(s) = f else { continue };
        for a in 0..3 {
            spheres_std_mm[i][a] = (covariance[(3 * s + a, 3 * s + a)].max(0.0) * sigma2).sqrt();
            displacement[3 * s + a] = state.spheres[i][a] - cad[i][a];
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
    // χ² of the displacements with the (pseudo-)inverse of their marginal covariance.
    let ns = 3 * n_free;
    let information = (covariance.view((0, 0), (ns, ns)) * sigma2)
        .pseudo_inverse(1e-12)
        .unwrap_or_else(|_| DMatrix::identity(ns, ns));
    let chi2 = (displacement.transpose() * information * &displacement)[(0, 0)];
    let chi2_per_dof = chi2 / (ns.saturating_sub(7)).max(1) as f64;
    let detector = (nd > 0).then(|| {
        let std = |d: usize| {
            problem
                .detector_free
                .iter()
                .position(|&e| e == d)
                .map(|e| (covariance[(ns + e, ns + e)].max(0.0) * sigma2).sqrt())
        };
        let start = Vector3::new(problem.camera.cx_px, problem.camera.cy_px, 1.0);
        let change_sigma = problem
            .detector_free
            .iter()
            .map(|&d| {
                let change = (state.detector[d] - start[d]).abs();
                match std(d) {
                    Some(s) if s > 0.0 => change / s,
                    _ if change == 0.0 => 0.0,
                    _ => f64::INFINITY,
                }
            })
            .fold(0.0, f64::max);
        DetectorRefinement {
            camera: problem.camera_at(&state.detector),
            magnification: state.detector[2],
            principal_std_px: std(0).zip(std(1)).map(|(a, b)| [a, b]),
            magnification_std: std(2),
            change_sigma,
        }
    });
    let camera = problem.camera_at(&state.detector);
    Ok(HolderRefinement {
        rms_after_px: rms(&residual_norms(
            &camera,
            &state.spheres,
            &state.poses,
            frames,
        )),
        refined: problem.free.iter().map(Option::is_some).collect(),
        spheres_mm: state.spheres,
        spheres_std_mm,
        poses: state.poses,
        rms_before_px,
        chi2_per_dof,
        iterations,
        frames: frames.len(),
        observations,
        detector,
    })
}

#[cfg(test)]
mod tests;
