//! Inverse kinematics of a 6-DOF tip pose (holder or flange) for a 7-joint arm.
//!
//! Damped least squares (Levenberg–Marquardt) on the pose error, with the redundant 7th
//! degree of freedom used in the Jacobian's null space to stay close to a seed (the previous
//! waypoint's solution, so consecutive poses do not flip elbow or wrist) and away from the
//! joint limits. Joints are clamped to their limits after every step (strict limits); an
//! attempt that stalls restarts from a random in-limit configuration.
//!
//! One step, with the error `e = [(p* − p) / L; log(R* Rᵀ)]` (L = 1000 mm so that metres and
//! radians weigh alike), the scaled Jacobian `J` and `A = J Jᵀ + λ² I`:
//! `Δq = Jᵀ A⁻¹ e + (I − Jᵀ A⁻¹ J) g`, where `g` pulls towards the seed and the middle of
//! the joint ranges and λ² = μ |e|² adapts like Levenberg–Marquardt's μ (smaller after a
//! step that lowers the error, larger after one that does not, which is undone).
//! Everything is fixed-size (6 × 7, 6 × 6): no allocation.

use super::model::{JointVector, RobotModel, Tip, DOF};
use nalgebra::{Isometry3, Matrix6, SMatrix, Vector3, Vector6};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};

/// Length (mm) that makes a position error weigh like an angle in radians.
const LENGTH_SCALE_MM: f64 = 1000.0;

/// Below this scaled error the null-space terms are switched off so that the last steps
/// are plain Gauss–Newton and converge quadratically.
const POLISH_ERROR: f64 = 1e-2;

/// A stalled attempt whose scaled error is below this is restarted near its best iterate.
const NEAR_MISS_ERROR: f64 = 1e-2;

/// Largest random joint offset (rad) of a restart near a stalled attempt's best iterate.
const NEAR_MISS_KICK_RAD: f64 = 0.1;

/// Tuning and tolerances of [`IkSolver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Largest accepted position error (mm). Default 1e-3 mm (1e-6 m).
    pub position_tolerance_mm: f64,
    /// Largest accepted orientation error (rad). Default 1e-6 rad.
    pub orientation_tolerance_rad: f64,
    /// Iterations per attempt before it counts as stalled.
    pub max_iterations: usize,
    /// Attempts from random seeds after the first (from the given seed) has stalled. Poses
    /// near the stretched-elbow boundary of the workspace may need many.
    pub max_restarts: usize,
    /// Restarts after which the solver gives up if no attempt came near the target (a
    /// scaled error of 1e-2: 10 mm or 0.01 rad): such poses are out of reach, and this
    /// keeps their cost low.
    pub max_far_restarts: usize,
    /// Null-space pull towards the seed, as a fraction of the joint offset per step.
    pub seed_gain: f64,
    /// Null-space push away from the joint limits: at a limit, this fraction of the joint's
    /// half range per step (zero outside the outer 10 % of each half range).
    pub limit_gain: f64,
    /// Largest change of any joint in one step (rad).
    pub max_step_rad: f64,
    /// Seed of the random restarts (each solve starts the same sequence: reproducible).
    pub rng_seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            position_tolerance_mm: 1e-3,
            orientation_tolerance_rad: 1e-6,
            max_iterations: 60,
            max_restarts: 100,
            max_far_restarts: 40,
            seed_gain: 0.1,
            limit_gain: 0.1,
            max_step_rad: 0.5,
            rng_seed: 0x005e_ed1c,
        }
    }
}

/// A converged IK solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// The joint configuration (rad), inside the limits.
    pub q: JointVector,
    /// Remaining position error (mm).
    pub position_error_mm: f64,
    /// Remaining orientation error (rad).
    pub orientation_error_rad: f64,
    /// Iterations over all attempts.
    pub iterations: usize,
    /// Random restarts used (0: converged from the given seed).
    pub restarts: usize,
}

/// IK did not reach the tolerances: the best configuration found and its errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkFailure {
    /// The configuration with the smallest error over all attempts (inside the limits).
    pub best_q: JointVector,
    /// Its position error (mm).
    pub position_error_mm: f64,
    /// Its orientation error (rad).
    pub orientation_error_rad: f64,
    /// Attempts made (1 + restarts).
    pub attempts: usize,
}

impl std::fmt::Display for IkFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "no joint solution within limits after {} attempts (best: {:.3} mm, {:.4}°)",
            self.attempts,
            self.position_error_mm,
            self.orientation_error_rad.to_degrees()
        )
    }
}

impl std::error::Error for IkFailure {}

/// Inverse kinematics of one tip frame of a model.
#[derive(Debug, Clone)]
pub struct IkSolver<'a> {
    model: &'a RobotModel,
    tip: Tip,
    options: IkOptions,
    lower: JointVector,
    upper: JointVector,
}

/// The pose error: position (mm) and rotation vector (rad), both in the base frame.
fn pose_error(target: &Isometry3<f64>, pose: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let dp = target.translation.vector - pose.translation.vector;
    let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
    (dp, dr)
}

/// Fraction of each joint's half range next to either limit where the null space pushes
/// the joint back towards the middle.
const LIMIT_ZONE: f64 = 0.1;

/// The push (rad, towards the middle when subtracted) of a joint at `q`: zero in the middle
/// of the range, growing quadratically in the zone next to a limit to `half` at the limit.
fn limit_push(q: f64, mid: f64, half: f64) -> f64 {
    let s = (q - mid) / half;
    let depth = ((s.abs() - (1.0 - LIMIT_ZONE)) / LIMIT_ZONE).max(0.0);
    depth * depth * half * s.signum()
}

impl<'a> IkSolver<'a> {
    /// A solver for `tip` of `model`.
    pub fn new(model: &'a RobotModel, tip: Tip, options: IkOptions) -> Self {
        IkSolver {
            model,
            tip,
            options,
            lower: model.lower_rad(),
            upper: model.upper_rad(),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &IkOptions {
        &self.options
    }

    /// Solves `tip_pose(q) = target` (base frame, mm) starting from `seed`, preferring
    /// solutions near `seed`.
    pub fn solve(
        &self,
        target: &Isometry3<f64>,
        seed: &JointVector,
    ) -> Result<IkSolution, IkFailure> {
        let seed = self.clamp(seed);
        let mut best = (f64::INFINITY, seed, 0.0, 0.0);
        let mut iterations = 0;
        let mut rng = SmallRng::seed_from_u64(self.options.rng_seed);
        let mut attempts = 0;
        for attempt in 0..=self.options.max_restarts {
            if attempt > self.options.max_far_restarts && best.0 >= NEAR_MISS_ERROR {
                // Never close after this many tries: the pose is out of reach.
                break;
            }
            attempts += 1;
            let start = if attempt == 0 {
                seed
            } else if attempt % 2 == 1 && best.0 < NEAR_MISS_ERROR {
                // Close but stalled (typically on the stretched-elbow singularity at the
                // workspace boundary, where the Jacobian loses the radial direction): kick
                // the best iterate instead of starting over.
                self.clamp(&JointVector::from_fn(|i, _| {
                    best.1[i] + rng.random_range(-NEAR_MISS_KICK_RAD..NEAR_MISS_KICK_RAD)
                }))
            } else {
                JointVector::from_fn(|i, _| rng.random_range(self.lower[i]..=self.upper[i]))
            };
            match self.attempt(target, &start, &seed, &mut iterations) {
                Ok((q, ep, er)) => {
                    return Ok(IkSolution {
                        q,
                        position_error_mm: ep,
                        orientation_error_rad: er,
                        iterations,
                        restarts: attempt,
                    })
                }
                Err((q, ep, er)) => {
                    let score = ep / LENGTH_SCALE_MM + er;
                    if score < best.0 {
                        best = (score, q, ep, er);
                    }
                }
            }
        }
        Err(IkFailure {
            best_q: best.1,
            position_error_mm: best.2,
            orientation_error_rad: best.3,
            attempts,
        })
    }

    /// Solves consecutive targets (base frame, mm), each seeded with the previous solution
    /// (the first with `seed`). A step in which some joint changes by more than
    /// `max_joint_step_rad` is a branch flip (elbow, wrist or joint-7 wrap) and ends the
    /// sequence. Returns every solution or where and why it stopped, with the solutions
    /// before that point.
    pub fn solve_sequence(
        &self,
        targets: &[Isometry3<f64>],
        seed: &JointVector,
        max_joint_step_rad: f64,
    ) -> Result<Vec<IkSolution>, SequenceFailure> {
        let mut solutions: Vec<IkSolution> = Vec::with_capacity(targets.len());
        for (index, target) in targets.iter().enumerate() {
            let from = solutions.last().map(|s| s.q).unwrap_or(*seed);
            let reason = match self.solve(target, &from) {
                Ok(sol) if index == 0 || (sol.q - from).amax() <= max_joint_step_rad => {
                    solutions.push(sol);
                    continue;
                }
                Ok(sol) => SequenceStop::Flip {
                    step_rad: (sol.q - from).amax(),
                },
                Err(failure) => SequenceStop::Unreachable(failure),
            };
            return Err(SequenceFailure {
                index,
                reason,
                solved: solutions,
            });
        }
        Ok(solutions)
    }

    /// [`IkSolver::solve_sequence`] from each of `seeds` for the first target; the first
    /// seed that solves the whole sequence wins, otherwise the failure that got furthest.
    pub fn solve_sequence_from_seeds(
        &self,
        targets: &[Isometry3<f64>],
        seeds: &[JointVector],
        max_joint_step_rad: f64,
    ) -> Result<Vec<IkSolution>, SequenceFailure> {
        let mut furthest: Option<SequenceFailure> = None;
        for seed in seeds {
            match self.solve_sequence(targets, seed, max_joint_step_rad) {
                Ok(all) => return Ok(all),
                Err(f) => {
                    if furthest.as_ref().is_none_or(|b| f.index > b.index) {
                        furthest = Some(f);
                    }
                }
            }
        }
        Err(furthest.expect("at least one seed"))
    }

    fn clamp(&self, q: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| q[i].clamp(self.lower[i], self.upper[i]))
    }

    /// One damped-least-squares run from `start`. Ok: converged; Err: stalled. Both carry
    /// (q, position error mm, orientation error rad) of the best iterate.
    #[allow(clippy::type_complexity)]
    fn attempt(
        &self,
        target: &Isometry3<f64>,
        start: &JointVector,
        seed: &JointVector,
        iterations: &mut usize,
    ) -> Result<(JointVector, f64, f64), (JointVector, f64, f64)> {
        let o = &self.options;
        let mut q = *start;
        let mut mu: f64 = 1.0;
        let mut accepted: Option<(JointVector, f64)> = None;
        let mut best = (q, f64::INFINITY, f64::INFINITY);
        let mid = (self.lower + self.upper) * 0.5;
        let half = (self.upper - self.lower) * 0.5;
        for _ in 0..o.max_iterations {
            *iterations += 1;
            let (pose, jac) = self.model.pose_and_jacobian(&q, self.tip);
            let (dp, dr) = pose_error(target, &pose);
            let (ep, er) = (dp.norm(), dr.norm());
            if ep <= o.position_tolerance_mm && er <= o.orientation_tolerance_rad {
                return Ok((q, ep, er));
            }
            let e = Vector6::new(
                dp.x / LENGTH_SCALE_MM,
                dp.y / LENGTH_SCALE_MM,
                dp.z / LENGTH_SCALE_MM,
                dr.x,
                dr.y,
                dr.z,
            );
            let err2 = e.norm_squared();
            // Levenberg–Marquardt acceptance: undo a step that made things worse.
            if let Some((q_prev, err2_prev)) = accepted {
                if err2 >= err2_prev {
                    q = q_prev;
                    mu *= 8.0;
                    if mu > 1e8 {
                        break;
                    }
                    // Re-evaluate at the restored point next time round (cheap: 7 joints).
                    accepted = None;
                    continue;
                }
                mu = (mu * 0.25).max(1e-6);
            }
            if ep + er * LENGTH_SCALE_MM < best.1 + best.2 * LENGTH_SCALE_MM {
                best = (q, ep, er);
            }
            accepted = Some((q, err2));

            let mut js: SMatrix<f64, 6, DOF> = jac;
            for j in 0..DOF {
                for r in 0..3 {
                    js[(r, j)] /= LENGTH_SCALE_MM;
                }
            }
            let lambda2 = mu * err2 + 1e-12;
            let g = if err2.sqrt() > POLISH_ERROR {
                (seed - q) * o.seed_gain
                    - JointVector::from_fn(|i, _| limit_push(q[i], mid[i], half[i])) * o.limit_gain
            } else {
                JointVector::zeros()
            };
            // A joint that sits on a limit and would be pushed past it is locked for this
            // step (its column removed), so the step stays a least-squares step of the free
            // joints instead of being spoiled by clamping.
            let mut locked = [false; DOF];
            let mut dq = JointVector::zeros();
            for _ in 0..DOF {
                let mut jm = js;
                let mut gm = g;
                for j in (0..DOF).filter(|&j| locked[j]) {
                    jm.column_mut(j).fill(0.0);
                    gm[j] = 0.0;
                }
                let a: Matrix6<f64> = jm * jm.transpose() + Matrix6::identity() * lambda2;
                let Some(chol) = a.cholesky() else {
                    return Err(best);
                };
                dq = jm.transpose() * chol.solve(&e);
                dq += gm - jm.transpose() * chol.solve(&(jm * gm));
                for j in (0..DOF).filter(|&j| locked[j]) {
                    dq[j] = 0.0;
                }
                let mut newly_locked = false;
                for j in 0..DOF {
                    let at_lower = q[j] <= self.lower[j] && dq[j] < 0.0;
                    let at_upper = q[j] >= self.upper[j] && dq[j] > 0.0;
                    if !locked[j] && (at_lower || at_upper) {
                        locked[j] = true;
                        newly_locked = true;
                    }
                }
                if !newly_locked {
                    break;
                }
            }
            let largest = dq.amax();
            if largest > o.max_step_rad {
                dq *= o.max_step_rad / largest;
            }
            q = self.clamp(&(q + dq));
        }
        Err(best)
    }
}

/// Why [`IkSolver::solve_sequence`] stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum SequenceStop {
    /// No solution within the limits.
    Unreachable(IkFailure),
    /// The solution is on another branch: some joint would jump by `step_rad`.
    Flip {
        /// The largest joint change (rad).
        step_rad: f64,
    },
}

/// Where and why a sequence of IK targets stopped.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceFailure {
    /// Index of the first target that was not solved.
    pub index: usize,
    /// Why.
    pub reason: SequenceStop,
    /// The solutions of the targets before `index`.
    pub solved: Vec<IkSolution>,
}

impl std::fmt::Display for SequenceFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.reason {
            SequenceStop::Unreachable(e) => write!(f, "pose {}: {e}", self.index),
            SequenceStop::Flip { step_rad } => write!(
                f,
                "pose {}: the arm would change branch (a joint jumps {:.1}°)",
                self.index,
                step_rad.to_degrees()
            ),
        }
    }
}

impl std::error::Error for SequenceFailure {}

/// Franka's "ready" configuration `(0, −π/4, 0, −3π/4, 0, π/2, π/4)`: a neutral seed in the
/// middle of the workspace.
pub fn neutral_q() -> JointVector {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
    JointVector::from_column_slice(&[
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_q(model: &RobotModel, rng: &mut SmallRng) -> JointVector {
        let (lo, hi) = (model.lower_rad(), model.upper_rad());
        JointVector::from_fn(|i, _| rng.random_range(lo[i]..hi[i]))
    }

    fn check(model: &RobotModel, tip: Tip, target: &Isometry3<f64>, sol: &IkSolution) {
        assert!(model.within_limits(&sol.q), "outside limits: {}", sol.q);
        let pose = model.tip_pose(&sol.q, tip);
        let (dp, dr) = pose_error(target, &pose);
        assert!(dp.norm() <= 1e-3, "position {} mm", dp.norm());
        assert!(dr.norm() <= 1e-6, "orientation {} rad", dr.norm());
    }

    #[test]
    fn round_trip_on_random_reachable_poses() {
        let model = RobotModel::builtin_panda();
        let solver = IkSolver::new(&model, Tip::Holder, IkOptions::default());
        let neutral = neutral_q();
        let mut rng = SmallRng::seed_from_u64(42);
        let n = 600;
        let mut ok = 0;
        for _ in 0..n {
            let truth = random_q(&model, &mut rng);
            let target = model.tip_pose(&truth, Tip::Holder);
            if let Ok(sol) = solver.solve(&target, &neutral) {
                check(&model, Tip::Holder, &target, &sol);
                ok += 1;
            }
        }
        let rate = ok as f64 / n as f64;
        assert!(rate >= 0.995, "success rate {rate}");
    }

    #[test]
    fn flange_round_trip_from_nearby_seed_stays_near_it() {
        let model = RobotModel::builtin_panda();
        let solver = IkSolver::new(&model, Tip::Flange, IkOptions::default());
        let mut rng = SmallRng::seed_from_u64(3);
        for _ in 0..200 {
            let truth = random_q(&model, &mut rng);
            let target = model.tip_pose(&truth, Tip::Flange);
            let seed = model.lower_rad().sup(
                &model
                    .upper_rad()
                    .inf(&(truth + JointVector::from_fn(|_, _| rng.random_range(-0.05..0.05)))),
            );
            let sol = solver
                .solve(&target, &seed)
                .expect("converges from a nearby seed");
            check(&model, Tip::Flange, &target, &sol);
            assert_eq!(sol.restarts, 0);
            // The same branch: no elbow or wrist flip.
            assert!((sol.q - truth).amax() < 0.3, "{} vs {}", sol.q, truth);
        }
    }

    #[test]
    fn unreachable_pose_fails_with_best_effort() {
        let model = RobotModel::builtin_panda();
        let options = IkOptions::default();
        let solver = IkSolver::new(&model, Tip::Holder, options);
        let far = Isometry3::translation(3000.0, 0.0, 500.0);
        let err = solver.solve(&far, &neutral_q()).unwrap_err();
        assert!(err.position_error_mm > 1000.0);
        assert!(model.within_limits(&err.best_q));
        // Far from reach: the solver gives up early instead of using every restart.
        assert_eq!(err.attempts, options.max_far_restarts + 1);
        assert!(err.to_string().contains("no joint solution"));
    }

    /// 1° steps of a full turn about the base z axis through (450, 0, 400) mm (the default
    /// lab's isocentre), holder w up, starting with u at `start_deg` from the base x axis.
    fn circle(start_deg: f64) -> Vec<Isometry3<f64>> {
        (0..360)
            .map(|i| {
                let angle = (start_deg + i as f64).to_radians();
                Isometry3::from_parts(
                    nalgebra::Translation3::new(450.0, 0.0, 400.0),
                    nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, angle),
                )
            })
            .collect()
    }

    #[test]
    fn full_circle_follows_one_branch_or_says_where_it_cannot() {
        let model = RobotModel::builtin_panda();
        let solver = IkSolver::new(&model, Tip::Holder, IkOptions::default());
        // Started at 240°, the whole turn stays on one branch with small joint steps.
        let sols = solver
            .solve_sequence(&circle(240.0), &neutral_q(), 0.1)
            .expect("a full circle from 240°");
        assert_eq!(sols.len(), 360);
        for w in sols.windows(2) {
            assert!((w[1].q - w[0].q).amax() < 0.06);
            assert!(model.within_limits(&w[1].q));
        }
        // Started at 0°, the branch runs out (joint limits) part-way: reported, not flipped.
        let stop = solver
            .solve_sequence(&circle(0.0), &neutral_q(), 0.1)
            .unwrap_err();
        assert!(stop.index > 180 && stop.index < 360, "{}", stop);
        assert_eq!(stop.solved.len(), stop.index);
        assert!(stop
            .to_string()
            .starts_with(&format!("pose {}", stop.index)));
        // Several seeds: the first that covers the sequence wins.
        let both = solver
            .solve_sequence_from_seeds(&circle(240.0), &[neutral_q(), model.lower_rad()], 0.1)
            .unwrap();
        assert_eq!(both.len(), 360);
    }
}
