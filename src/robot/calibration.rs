//! Robot calibration from calibrated scans: every ok frame of a calibrated scan pairs a
//! precise measurement of the holder pose (a few µm) with the robot's joint reading. Fitting
//! the robot's kinematic parameters to those pairs turns the ~1 mm absolute error of an
//! uncalibrated arm into its repeatability.
//!
//! The model of a frame with joint reading q is
//! `base_pose ∘ Exp(δ_base) ∘ Π_j (origin_j ∘ E_j(c_j + δ_j) ∘ Rot(axis_j, q_j)) ∘ flange ∘
//! holder_in_flange ∘ Exp(δ_grasp)`, E_j being a [`JointCorrection`]'s rigid motion.
//! The 54 parameters (base 6, grasp 6, per joint offset + 3 shifts + 2 tilts) are more than
//! any data can identify: a revolute chain with base and tool has at most 4 per joint + 6,
//! and a scan identifies only what its joint motion excites. So the parameters are chosen,
//! in the order base, grasp, joint offsets, link parameters, by how much of each one's
//! effect on the poses is new (Gram–Schmidt on the Jacobian, columns scaled by each
//! parameter's typical size) and how precisely the data would pin it; the rest stay at
//! zero and are reported, never fitted into nonsense. The same test over 200 random joint
//! configurations tells a parameter no trajectory can identify (it is redundant with the
//! base, the grasp or an earlier one) from one this scan merely does not excite.
//!
//! The chosen parameters are fitted by Levenberg–Marquardt to the pose residuals
//! (translation in mm; rotation as the rotation vector times [`ROTATION_LEVER_MM`]); their
//! standard deviations come from the Jacobian and the residual scatter.

use super::model::{joint_correction_transform, RobotModel, DOF};
use super::JointVector;
use crate::error::{Error, Result};
use crate::geometry::{JointCorrection, Pose, RobotSetup};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{
    DMatrix, DVector, Dyn, Isometry3, Owned, Translation3, Unit, UnitQuaternion, Vector3,
};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde::Serialize;

/// A rotation error of 1 rad counts like this many mm of translation (a point at this
/// distance from the holder centre moves by it: about the size of the sphere helix).
pub const ROTATION_LEVER_MM: f64 = 50.0;

/// Pose scatter assumed before the first fit (mm): the Panda's repeatability level.
const PRIOR_NOISE_MM: f64 = 0.05;

/// A parameter is chosen only if at least this fraction of its (scaled) effect is not
/// already explained by the parameters chosen before it.
const MIN_INDEPENDENCE: f64 = 0.02;

/// ... and only if the data would determine it to better than this fraction of its typical
/// size.
const MAX_RELATIVE_STD: f64 = 0.5;

/// Number of parameters of the full model.
pub const PARAMETER_COUNT: usize = 12 + 6 * DOF;

/// Random joint configurations of the test that tells structural redundancy apart.
const RICH_CONFIGURATIONS: usize = 200;

/// One frame: the joint reading and the holder pose the X-ray measured.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Joint reading (rad).
    pub q: JointVector,
    /// Measured holder pose (holder → source, mm).
    pub pose: Pose,
}

/// What a parameter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    BaseRotation(usize),
    BaseShift(usize),
    GraspRotation(usize),
    GraspShift(usize),
    JointOffset(usize),
    JointShift(usize, usize),
    JointTilt(usize, usize),
}

impl Kind {
    fn of(k: usize) -> Kind {
        match k {
            0..3 => Kind::BaseRotation(k),
            3..6 => Kind::BaseShift(k - 3),
            6..9 => Kind::GraspRotation(k - 6),
            9..12 => Kind::GraspShift(k - 9),
            _ => {
                let (j, c) = ((k - 12) / 6, (k - 12) % 6);
                match c {
                    0 => Kind::JointOffset(j),
                    1..4 => Kind::JointShift(j, c - 1),
                    _ => Kind::JointTilt(j, c - 4),
                }
            }
        }
    }

    fn is_angle(self) -> bool {
        matches!(
            self,
            Kind::BaseRotation(_)
                | Kind::GraspRotation(_)
                | Kind::JointOffset(_)
                | Kind::JointTilt(..)
        )
    }

    /// The typical size of the parameter's error on an uncalibrated arm (mm or rad).
    fn typical_size(self) -> f64 {
        match self {
            Kind::BaseRotation(_) => 1e-3,
            Kind::BaseShift(_) => 1.0,
            Kind::GraspRotation(_) => 2e-3,
            Kind::GraspShift(_) => 0.5,
            Kind::JointOffset(_) => 1e-3,
            Kind::JointShift(..) => 0.3,
            Kind::JointTilt(..) => 5e-4,
        }
    }

    fn name(self) -> String {
        const XYZ: [&str; 3] = ["x", "y", "z"];
        match self {
            Kind::BaseRotation(a) => format!("base rotation {}", XYZ[a]),
            Kind::BaseShift(a) => format!("base shift {}", XYZ[a]),
            Kind::GraspRotation(a) => format!("grasp rotation {}", XYZ[a]),
            Kind::GraspShift(a) => format!("grasp shift {}", XYZ[a]),
            Kind::JointOffset(j) => format!("joint {} zero offset", j + 1),
            Kind::JointShift(j, a) => format!("joint {} shift {}", j + 1, XYZ[a]),
            Kind::JointTilt(j, a) => format!("joint {} tilt {}", j + 1, XYZ[a]),
        }
    }

    fn joint(self) -> Option<usize> {
        match self {
            Kind::JointOffset(j) | Kind::JointShift(j, _) | Kind::JointTilt(j, _) => Some(j),
            _ => None,
        }
    }
}

/// The order in which parameters are offered: base, grasp, joint offsets, then per joint
/// the modified-DH length and twist terms (z, x, tilt x) before the rest (y, tilt y).
fn priority_order() -> Vec<usize> {
    let mut order: Vec<usize> = (0..12).collect();
    order.extend((0..DOF).map(|j| 12 + 6 * j));
    for j in 0..DOF {
        order.extend([3, 1, 4, 2, 5].map(|c| 12 + 6 * j + c));
    }
    order
}

/// One parameter of the report. Angles in degrees, lengths in mm.
#[derive(Debug, Clone, Serialize)]
pub struct ParameterEstimate {
    /// E.g. "joint 3 zero offset".
    pub name: String,
    /// "deg" or "mm".
    pub unit: &'static str,
    /// The fitted correction (0 when not identified).
    pub value: f64,
    /// Its standard deviation (`None` when not identified).
    pub std: Option<f64>,
    /// Whether the data identify it (then it was fitted).
    pub identified: bool,
    /// Why not, and what would.
    pub note: String,
}

/// Statistics of pose errors over frames: translation of the holder centre and rotation.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PoseErrorStats {
    /// Frames.
    pub frames: usize,
    /// Median translation error (mm).
    pub median_mm: f64,
    /// 95th percentile (mm).
    pub p95_mm: f64,
    /// Largest (mm).
    pub max_mm: f64,
    /// Median rotation error (degrees).
    pub median_deg: f64,
}

/// The result of [`calibrate_robot`].
#[derive(Debug, Clone)]
pub struct RobotCalibration {
    /// The corrected robot (base, grasp, joint corrections).
    pub robot: RobotSetup,
    /// Every parameter of the model, identified or not.
    pub parameters: Vec<ParameterEstimate>,
    /// Pose error of the input robot on the frames.
    pub before: PoseErrorStats,
    /// Pose error of the corrected robot on the same frames.
    pub after: PoseErrorStats,
    /// Scatter of the translation residuals (mm, per component): the repeatability the fit sees.
    pub residual_sigma_mm: f64,
    /// Scatter of the rotation residuals (degrees, per component).
    pub residual_sigma_deg: f64,
    /// Which views would identify what this data cannot.
    pub suggestions: Vec<String>,
}

/// The chain without corrections, and the setup's corrections to start from.
struct Chain {
    origins: [Isometry3<f64>; DOF],
    axes: [Unit<Vector3<f64>>; DOF],
    flange: Isometry3<f64>,
    base: Pose,
    grasp: Isometry3<f64>,
    given: [JointCorrection; DOF],
    lower_rad: JointVector,
    upper_rad: JointVector,
}

impl Chain {
    fn new(robot: &RobotSetup) -> Result<Chain> {
        if robot.joint_corrections.len() > DOF {
            return Err(Error::invalid(format!(
                "robot.joint_corrections has {} entries; the arm has {DOF} joints",
                robot.joint_corrections.len()
            )));
        }
        let model = RobotModel::for_setup(&RobotSetup {
            joint_corrections: Vec::new(),
            ..robot.clone()
        })?;
        let mut given = [JointCorrection::default(); DOF];
        given[..robot.joint_corrections.len()].copy_from_slice(&robot.joint_corrections);
        Ok(Chain {
            origins: model.chain.offsets,
            axes: model.chain.axes,
            flange: model.chain.flange,
            base: Pose::from_json(&robot.base_pose),
            grasp: model.holder_in_flange(),
            given,
            lower_rad: model.lower_rad(),
            upper_rad: model.upper_rad(),
        })
    }

    fn corrections(&self, p: &[f64]) -> [JointCorrection; DOF] {
        let mut out = self.given;
        for (j, c) in out.iter_mut().enumerate() {
            let d = &p[12 + 6 * j..12 + 6 * j + 6];
            c.offset_rad += d[0];
            for a in 0..3 {
                c.t_mm[a] += d[1 + a];
            }
            c.tilt_rad[0] += d[4];
            c.tilt_rad[1] += d[5];
        }
        out
    }

    fn base(&self, p: &[f64]) -> Isometry3<f64> {
        self.base.iso * small_motion(&p[0..3], &p[3..6])
    }

    fn grasp(&self, p: &[f64]) -> Isometry3<f64> {
        self.grasp * small_motion(&p[6..9], &p[9..12])
    }

    /// Holder poses (source frame) of every reading for parameters `p`.
    fn poses(&self, p: &[f64], qs: &[JointVector]) -> Vec<Isometry3<f64>> {
        let corrections = self.corrections(p);
        let fixed: Vec<Isometry3<f64>> = (0..DOF)
            .map(|j| self.origins[j] * joint_correction_transform(&self.axes[j], &corrections[j]))
            .collect();
        let (base, tool) = (self.base(p), self.flange * self.grasp(p));
        qs.iter()
            .map(|q| {
                let mut t = base;
                for j in 0..DOF {
                    t = t
                        * fixed[j]
                        * Isometry3::from_parts(
                            Translation3::identity(),
                            UnitQuaternion::from_axis_angle(&self.axes[j], q[j]),
                        );
                }
                t * tool
            })
            .collect()
    }

    /// The corrected robot setup for parameters `p`.
    fn setup(&self, robot: &RobotSetup, p: &[f64]) -> RobotSetup {
        let corrections = self.corrections(p);
        let all_zero = corrections.iter().all(|c| *c == JointCorrection::default());
        RobotSetup {
            urdf: robot.urdf.clone(),
            base_pose: Pose { iso: self.base(p) }.to_json(),
            holder_in_flange: Pose { iso: self.grasp(p) }.to_json(),
            joint_corrections: if all_zero {
                Vec::new()
            } else {
                corrections.to_vec()
            },
        }
    }
}

/// `Trans(t) · Rot(rotation vector)`.
fn small_motion(rotation: &[f64], shift: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(shift[0], shift[1], shift[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(rotation[0], rotation[1], rotation[2])),
    )
}

/// The 6 residuals of each frame: translation (mm) times `weights[0]`, rotation vector ×
/// lever (mm) times `weights[1]`.
fn residuals(model: &[Isometry3<f64>], measured: &[Pose], weights: &[f64; 2]) -> DVector<f64> {
    let mut r = DVector::zeros(6 * model.len());
    for (i, (m, o)) in model.iter().zip(measured).enumerate() {
        let dt = m.translation.vector - o.iso.translation.vector;
        let dr = (o.iso.rotation.inverse() * m.rotation).scaled_axis() * ROTATION_LEVER_MM;
        r.fixed_rows_mut::<3>(6 * i).copy_from(&(dt * weights[0]));
        r.fixed_rows_mut::<3>(6 * i + 3)
            .copy_from(&(dr * weights[1]));
    }
    r
}

/// Per-component scatter of the translation (mm) and rotation (lever mm) residuals, with
/// the fitted parameters' share of the degrees of freedom taken out.
fn residual_scatter(model: &[Isometry3<f64>], measured: &[Pose], fitted: usize) -> [f64; 2] {
    let r = residuals(model, measured, &[1.0, 1.0]);
    let m = r.len() as f64;
    let correction = (m / (m - fitted as f64).max(1.0)).sqrt();
    let mut sums = [0.0; 2];
    for (i, v) in r.iter().enumerate() {
        sums[(i % 6) / 3] += v * v;
    }
    sums.map(|s| ((s / (m / 2.0)).sqrt() * correction).max(1e-6))
}

/// Central-difference Jacobian of the model poses' residuals w.r.t. the parameters
/// `columns` at full parameter vector `p`.
fn jacobian(
    chain: &Chain,
    p: &[f64],
    qs: &[JointVector],
    measured: &[Pose],
    columns: &[usize],
    weights: &[f64; 2],
) -> DMatrix<f64> {
    let mut jac = DMatrix::zeros(6 * qs.len(), columns.len());
    let mut x = p.to_vec();
    for (c, &k) in columns.iter().enumerate() {
        let h = 1e-4 * Kind::of(k).typical_size();
        x[k] = p[k] + h;
        let plus = residuals(&chain.poses(&x, qs), measured, weights);
        x[k] = p[k] - h;
        let minus = residuals(&chain.poses(&x, qs), measured, weights);
        x[k] = p[k];
        jac.set_column(c, &((plus - minus) / (2.0 * h)));
    }
    jac
}

/// Why a parameter was left out.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Omission {
    /// Its effect is (almost) all explained by parameters chosen before it.
    Dependent { independence: f64 },
    /// Independent, but the data would leave it uncertain.
    Weak { relative_std: f64 },
}

/// Chooses the identifiable parameters (in priority order) for a Jacobian whose columns are
/// all parameters, the residuals whitened (unit scatter).
fn choose(jac: &DMatrix<f64>) -> (Vec<usize>, Vec<(usize, Omission)>) {
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let (mut chosen, mut left) = (Vec::new(), Vec::new());
    for k in priority_order() {
        let col = jac.column(k).into_owned();
        let norm = col.norm();
        let mut r = col.clone();
        for _ in 0..2 {
            for b in &basis {
                r -= b * b.dot(&r);
            }
        }
        let independent = r.norm();
        let independence = if norm > 0.0 { independent / norm } else { 0.0 };
        let relative_std = 1.0 / independent.max(1e-300) / Kind::of(k).typical_size();
        if independence < MIN_INDEPENDENCE {
            left.push((k, Omission::Dependent { independence }));
        } else if relative_std > MAX_RELATIVE_STD {
            left.push((k, Omission::Weak { relative_std }));
        } else {
            basis.push(r / independent);
            chosen.push(k);
        }
    }
    (chosen, left)
}

/// The least-squares problem over the chosen parameters.
struct Fit<'a> {
    chain: &'a Chain,
    qs: &'a [JointVector],
    measured: &'a [Pose],
    chosen: &'a [usize],
    weights: [f64; 2],
    x: DVector<f64>,
}

impl Fit<'_> {
    fn full(&self, x: &DVector<f64>) -> Vec<f64> {
        let mut p = vec![0.0; PARAMETER_COUNT];
        for (i, &k) in self.chosen.iter().enumerate() {
            p[k] = x[i];
        }
        p
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Fit<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = residuals(
            &self.chain.poses(&self.full(&self.x), self.qs),
            self.measured,
            &self.weights,
        );
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        Some(jacobian(
            self.chain,
            &self.full(&self.x),
            self.qs,
            self.measured,
            self.chosen,
            &self.weights,
        ))
    }
}

/// Pose errors of `robot` on the observations.
pub fn pose_errors(robot: &RobotSetup, observations: &[Observation]) -> Result<PoseErrorStats> {
    let chain = Chain::new(robot)?;
    let qs: Vec<JointVector> = observations.iter().map(|o| o.q).collect();
    let poses = chain.poses(&[0.0; PARAMETER_COUNT], &qs);
    Ok(stats(&poses, observations))
}

fn stats(model: &[Isometry3<f64>], observations: &[Observation]) -> PoseErrorStats {
    let (mut mm, mut deg): (Vec<f64>, Vec<f64>) = model
        .iter()
        .zip(observations)
        .map(|(m, o)| {
            let (angle, dist) = Pose { iso: *m }.distance_to(&o.pose);
            (dist, angle.to_degrees())
        })
        .unzip();
    mm.sort_by(f64::total_cmp);
    deg.sort_by(f64::total_cmp);
    let quantile = |v: &[f64], f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    PoseErrorStats {
        frames: mm.len(),
        median_mm: quantile(&mm, 0.5),
        p95_mm: quantile(&mm, 0.95),
        max_mm: *mm.last().unwrap_or(&f64::NAN),
        median_deg: quantile(&deg, 0.5),
    }
}

/// Fits the robot's kinematic corrections to calibrated frames (see the module docs).
/// Needs at least 3 frames; `robot` is where the fit starts (its corrections are kept and
/// refined).
pub fn calibrate_robot(
    robot: &RobotSetup,
    observations: &[Observation],
) -> Result<RobotCalibration> {
    if observations.len() < 3 {
        return Err(Error::invalid(format!(
            "robot calibration needs at least 3 calibrated frames with joint readings (got {})",
            observations.len()
        )));
    }
    let chain = Chain::new(robot)?;
    let qs: Vec<JointVector> = observations.iter().map(|o| o.q).collect();
    let measured: Vec<Pose> = observations.iter().map(|o| o.pose).collect();
    let zero = vec![0.0; PARAMETER_COUNT];
    let all: Vec<usize> = (0..PARAMETER_COUNT).collect();
    let before = stats(&chain.poses(&zero, &qs), observations);

    // Choose with the assumed scatter, fit, estimate the scatter of translations and of
    // rotations separately (they differ: repeatability moves the holder by tens of µm but
    // turns it by only a few thousandths of a degree), and choose and fit again with those
    // weights until the choice and the scatter settle.
    let mut scatter = [PRIOR_NOISE_MM, PRIOR_NOISE_MM];
    let mut chosen: Vec<usize> = Vec::new();
    let mut left = Vec::new();
    let mut p = zero.clone();
    for round in 0..4 {
        let weights = [1.0 / scatter[0], 1.0 / scatter[1]];
        let jac = jacobian(&chain, &p, &qs, &measured, &all, &weights);
        let (now_chosen, now_left) = choose(&jac);
        let same_choice = round > 0 && now_chosen == chosen;
        (chosen, left) = (now_chosen, now_left);
        let problem = Fit {
            chain: &chain,
            qs: &qs,
            measured: &measured,
            chosen: &chosen,
            weights,
            x: DVector::zeros(chosen.len()),
        };
        let (solved, report) = LevenbergMarquardt::new().minimize(problem);
        if !report.termination.was_successful() {
            return Err(Error::invalid(format!(
                "robot calibration did not converge ({:?})",
                report.termination
            )));
        }
        p = solved.full(&solved.x);
        let new_scatter = residual_scatter(&chain.poses(&p, &qs), &measured, chosen.len());
        let settled = (0..2).all(|i| (new_scatter[i] / scatter[i] - 1.0).abs() < 0.1);
        scatter = new_scatter;
        if settled && same_choice {
            break;
        }
    }

    let weights = [1.0 / scatter[0], 1.0 / scatter[1]];
    let jac = jacobian(&chain, &p, &qs, &measured, &chosen, &weights);
    let covariance = (jac.transpose() * &jac)
        .try_inverse()
        .ok_or_else(|| Error::invalid("robot calibration: the chosen parameters are degenerate"))?;
    let structural = structural_redundancy(&chain);
    let ranges = joint_ranges_deg(&qs);
    let mut parameters = Vec::with_capacity(PARAMETER_COUNT);
    for (k, &fitted) in p.iter().enumerate() {
        let kind = Kind::of(k);
        let to_unit = if kind.is_angle() {
            180.0 / std::f64::consts::PI
        } else {
            1.0
        };
        let unit = if kind.is_angle() { "deg" } else { "mm" };
        let estimate = match chosen.iter().position(|&c| c == k) {
            Some(i) => ParameterEstimate {
                name: kind.name(),
                unit,
                value: fitted * to_unit,
                std: Some(covariance[(i, i)].sqrt() * to_unit),
                identified: true,
                note: String::new(),
            },
            None => {
                let omission = left.iter().find(|(c, _)| *c == k).map(|(_, o)| *o);
                ParameterEstimate {
                    name: kind.name(),
                    unit,
                    value: 0.0,
                    std: None,
                    identified: false,
                    note: omission_note(kind, omission, structural.contains(&k), &ranges),
                }
            }
        };
        parameters.push(estimate);
    }
    let after = stats(&chain.poses(&p, &qs), observations);
    let suggestions = suggestions(&ranges, &structural, &left);
    Ok(RobotCalibration {
        robot: chain.setup(robot, &p),
        parameters,
        before,
        after,
        residual_sigma_mm: scatter[0],
        residual_sigma_deg: (scatter[1] / ROTATION_LEVER_MM).to_degrees(),
        suggestions,
    })
}

/// Parameters that no trajectory identifies: left out even over random joint
/// configurations with noise-free data.
fn structural_redundancy(chain: &Chain) -> Vec<usize> {
    let (lo, hi) = (chain.lower_rad, chain.upper_rad);
    let mut rng = SmallRng::seed_from_u64(17);
    let qs: Vec<JointVector> = (0..RICH_CONFIGURATIONS)
        .map(|_| JointVector::from_fn(|i, _| rng.random_range(lo[i]..hi[i])))
        .collect();
    let zero = vec![0.0; PARAMETER_COUNT];
    let reference: Vec<Pose> = chain
        .poses(&zero, &qs)
        .into_iter()
        .map(|iso| Pose { iso })
        .collect();
    let all: Vec<usize> = (0..PARAMETER_COUNT).collect();
    // Noise-free: a tiny scatter, so that only dependence leaves a parameter out.
    let jac = jacobian(chain, &zero, &qs, &reference, &all, &[1e9, 1e9]);
    let (_, left) = choose(&jac);
    left.into_iter().map(|(k, _)| k).collect()
}

/// Range of each joint over the readings (degrees).
fn joint_ranges_deg(qs: &[JointVector]) -> [f64; DOF] {
    let mut out = [0.0; DOF];
    for (j, r) in out.iter_mut().enumerate() {
        let (lo, hi) = qs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
                (lo.min(q[j]), hi.max(q[j]))
            });
        *r = (hi - lo).to_degrees();
    }
    out
}

fn omission_note(
    kind: Kind,
    omission: Option<Omission>,
    structural: bool,
    ranges: &[f64; DOF],
) -> String {
    if structural {
        return match kind.joint() {
            Some(0) => "redundant with the base pose (no trajectory separates them)".to_string(),
            Some(6) => "redundant with the grasp (no trajectory separates them)".to_string(),
            _ => "redundant with the parameters fitted before it (no trajectory separates them)"
                .to_string(),
        };
    }
    let what = match omission {
        Some(Omission::Dependent { independence }) => format!(
            "these views cannot tell it from the fitted parameters ({:.1} % of its effect is new)",
            100.0 * independence
        ),
        Some(Omission::Weak { relative_std }) => format!(
            "these views determine it only to {:.0} % of its typical size",
            100.0 * relative_std
        ),
        None => "not fitted".to_string(),
    };
    match kind.joint() {
        Some(j) => format!(
            "{what}; views that turn joint {} (moved {:.0}° here) and the joints after it through a wider range would",
            j + 1,
            ranges[j]
        ),
        None => format!("{what}; views with more varied holder orientations would"),
    }
}

fn suggestions(
    ranges: &[f64; DOF],
    structural: &[usize],
    left: &[(usize, Omission)],
) -> Vec<String> {
    let missing: Vec<usize> = left
        .iter()
        .map(|(k, _)| *k)
        .filter(|k| !structural.contains(k))
        .collect();
    if missing.is_empty() {
        return Vec::new();
    }
    let mut joints: Vec<usize> = missing
        .iter()
        .filter_map(|&k| Kind::of(k).joint())
        .collect();
    joints.sort_unstable();
    joints.dedup();
    let mut out = Vec::new();
    out.push(format!(
        "{} parameters a richer trajectory would identify are not identified by these views.",
        missing.len()
    ));
    if !joints.is_empty() {
        let list: Vec<String> = joints
            .iter()
            .map(|&j| format!("joint {} (moved {:.0}°)", j + 1, ranges[j]))
            .collect();
        out.push(format!(
            "They belong to {}: add views in which these joints take clearly different angles.",
            list.join(", ")
        ));
    }
    out.push(
        "A calibration trajectory does that: robct plan --trajectory t.json --skip-unreachable with {\"kind\": \"calibration\", \"count\": 40} (diverse holder orientations and positions in view, every view collision- and beam-checked), then scan, calibrate and robct robot calibrate again with both calibrations."
            .to_string(),
    );
    out
}

/// The frames of one calibrated scan usable for robot calibration.
#[derive(Debug, Clone)]
pub struct ObservationSet {
    /// Ok frames with a 7-angle joint reading.
    pub observations: Vec<Observation>,
    /// The lab of the calibration (its robot is the one the nominal poses came from).
    pub setup: crate::geometry::Setup,
    /// Frames left out, each with the reason.
    pub skipped: Vec<String>,
}

/// Reads a `calibration.json` and the joint readings of its scan.json: every ok frame
/// with a joint reading becomes an [`Observation`]; the others are listed with the reason.
pub fn observations_from(calibration: &std::path::Path) -> Result<ObservationSet> {
    use crate::io::manifest::{LoadedCalibration, LoadedScan};
    let cal = LoadedCalibration::load(calibration)?;
    let scan_path = cal.scan_path();
    let scan = LoadedScan::load(&scan_path)?;
    let joints: std::collections::HashMap<&str, &Vec<f64>> = scan
        .manifest
        .frames
        .iter()
        .filter_map(|f| f.joints_rad.as_ref().map(|q| (f.file.as_str(), q)))
        .collect();
    let (mut observations, mut skipped) = (Vec::new(), Vec::new());
    for f in &cal.manifest.frames {
        let name = format!("{}: {}", calibration.display(), f.file);
        if !f.is_ok() {
            skipped.push(format!("{name}: status {}", f.status));
            continue;
        }
        match joints.get(f.file.as_str()) {
            None => skipped.push(format!(
                "{name}: {} has no joints_rad for it",
                scan_path.display()
            )),
            Some(q) if q.len() != DOF => skipped.push(format!(
                "{name}: joints_rad has {} angles, expected {DOF}",
                q.len()
            )),
            Some(q) => observations.push(Observation {
                q: JointVector::from_column_slice(q),
                pose: Pose::from_json(&f.pose),
            }),
        }
    }
    let mut setup = cal.manifest.setup.clone();
    if setup.robot.is_none() {
        setup.robot = scan.manifest.setup.robot.clone();
    }
    Ok(ObservationSet {
        observations,
        setup,
        skipped,
    })
}

#[cfg(test)]
#[path = "calibration_tests.rs"]
mod tests;
