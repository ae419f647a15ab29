//! Speed benchmarks of the robot kinematics (`robct bench --case ik`).

use crate::robot::ik::{neutral_q, IkOptions, IkSolver};
use crate::robot::model::{JointVector, RobotModel, Tip};
use nalgebra::{Isometry3, Translation3};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use std::time::Instant;

/// Largest joint offset (rad) of the "nearby" seeds from the true configuration: about the
/// joint motion between consecutive waypoints of a 360-projection scan.
const NEARBY_SEED_OFFSET_RAD: f64 = 0.05;

/// Out-of-reach targets timed (each costs every allowed restart).
const UNREACHABLE_POSES: usize = 20;

/// What `robct bench --case ik` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct IkReport {
    /// "ik".
    pub case: &'static str,
    /// The robot and tip solved for.
    pub robot: &'static str,
    /// Reachable targets solved.
    pub poses: usize,
    /// The tolerances a solution meets.
    pub tolerance: IkTolerance,
    /// Solved from a seed near the truth (like the previous waypoint).
    pub nearby_seed: SeedReport,
    /// Solved from the neutral "ready" seed.
    pub neutral_seed: SeedReport,
    /// The cost of a "no": targets out of reach.
    pub unreachable: UnreachableReport,
}

/// The tolerances of [`IkReport`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct IkTolerance {
    /// Position, mm.
    pub position_mm: f64,
    /// Orientation, rad.
    pub orientation_rad: f64,
}

/// Solves of every target from one kind of seed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeedReport {
    /// Median wall time per solve, µs.
    pub median_us: f64,
    /// 95th percentile, µs.
    pub p95_us: f64,
    /// Slowest solve, µs.
    pub max_us: f64,
    /// Share of targets solved.
    pub success_rate: f64,
    /// Mean iterations of the solved ones.
    pub mean_iterations: f64,
    /// Restarts over all solves.
    pub restarts: usize,
    /// Worst position error of a solution's own forward kinematics, mm.
    pub worst_position_error_mm: f64,
    /// Worst orientation error, rad.
    pub worst_orientation_error_rad: f64,
    /// Whether every solution is within the joint limits.
    pub solutions_within_limits: bool,
}

/// Time to give up on targets out of reach.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UnreachableReport {
    /// Targets tried.
    pub poses: usize,
    /// Median time to give up, µs.
    pub median_us: f64,
}

/// IK of the built-in Panda's holder pose on `poses` reachable targets (forward kinematics
/// of uniformly random in-limit joints, fixed RNG seed), solved once from a nearby seed
/// (truth + uniform ±0.05 rad per joint, like the previous waypoint) and once from the
/// neutral "ready" seed. Reports per-solve wall time (median, p95, max in µs), success rate
/// at the default tolerances (1e-3 mm, 1e-6 rad), mean iterations and the worst error of
/// the solutions' own forward kinematics against their targets; and the median time to
/// give up on a pose out of reach.
pub fn ik(poses: usize) -> IkReport {
    let model = RobotModel::builtin_panda();
    let solver = IkSolver::new(&model, Tip::Holder, IkOptions::default());
    let (lo, hi) = (model.lower_rad(), model.upper_rad());
    let mut rng = SmallRng::seed_from_u64(2024);
    let cases: Vec<(JointVector, JointVector)> = (0..poses)
        .map(|_| {
            let truth = JointVector::from_fn(|i, _| rng.random_range(lo[i]..hi[i]));
            let nearby = JointVector::from_fn(|i, _| {
                let offset = rng.random_range(-NEARBY_SEED_OFFSET_RAD..NEARBY_SEED_OFFSET_RAD);
                (truth[i] + offset).clamp(lo[i], hi[i])
            });
            (truth, nearby)
        })
        .collect();
    let targets: Vec<_> = cases
        .iter()
        .map(|(truth, _)| model.tip_pose(truth, Tip::Holder))
        .collect();

    let nearby = solve_all(&model, &solver, &targets, &|k| cases[k].1);
    let neutral = solve_all(&model, &solver, &targets, &|_| neutral_q());
    let unreachable = give_up_times(&solver, &targets[..targets.len().min(UNREACHABLE_POSES)]);
    IkReport {
        case: "ik",
        robot: "built-in panda, holder tip",
        poses,
        tolerance: IkTolerance {
            position_mm: 1e-3,
            orientation_rad: 1e-6,
        },
        nearby_seed: nearby,
        neutral_seed: neutral,
        unreachable,
    }
}

/// Solves every target from the seed `seed_of` gives its index, timed one by one; each
/// solution checked outside the timing by forward kinematics of its joints.
fn solve_all(
    model: &RobotModel,
    solver: &IkSolver,
    targets: &[Isometry3<f64>],
    seed_of: &dyn Fn(usize) -> JointVector,
) -> SeedReport {
    let mut times_us = Vec::with_capacity(targets.len());
    let mut ok = 0usize;
    let mut iterations = 0usize;
    let mut restarts = 0usize;
    let (mut worst_position_mm, mut worst_orientation_rad) = (0.0f64, 0.0f64);
    let mut all_within_limits = true;
    for (k, target) in targets.iter().enumerate() {
        let seed = seed_of(k);
        let start = Instant::now();
        let result = solver.solve(target, &seed);
        times_us.push(start.elapsed().as_secs_f64() * 1e6);
        if let Ok(sol) = result {
            ok += 1;
            iterations += sol.iterations;
            restarts += sol.restarts;
            let reached = model.tip_pose(&sol.q, Tip::Holder);
            worst_position_mm = worst_position_mm
                .max((reached.translation.vector - target.translation.vector).norm());
            worst_orientation_rad =
                worst_orientation_rad.max(reached.rotation.angle_to(&target.rotation));
            all_within_limits &= model.within_limits(&sol.q);
        }
    }
    times_us.sort_by(f64::total_cmp);
    let pick = |f: f64| times_us[((times_us.len() - 1) as f64 * f).round() as usize];
    SeedReport {
        median_us: pick(0.5),
        p95_us: pick(0.95),
        max_us: pick(1.0),
        success_rate: ok as f64 / targets.len() as f64,
        mean_iterations: iterations as f64 / ok.max(1) as f64,
        restarts,
        worst_position_error_mm: worst_position_mm,
        worst_orientation_error_rad: worst_orientation_rad,
        solutions_within_limits: all_within_limits,
    }
}

/// Time to give up on each of `targets` moved out of reach (1.5 m from the base, beyond
/// the arm's ~1.1 m, same orientation): the cost of a "no".
fn give_up_times(solver: &IkSolver, targets: &[Isometry3<f64>]) -> UnreachableReport {
    let mut far_us: Vec<f64> = targets
        .iter()
        .map(|t| {
            let direction = t.translation.vector.normalize();
            let far = Isometry3::from_parts(Translation3::from(direction * 1500.0), t.rotation);
            let start = Instant::now();
            let result = solver.solve(&far, &neutral_q());
            assert!(result.is_err(), "a pose 1.5 m away is out of reach");
            start.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    far_us.sort_by(f64::total_cmp);
    UnreachableReport {
        poses: far_us.len(),
        median_us: far_us[far_us.len() / 2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ik_bench_solutions_reach_their_targets_within_tolerance() {
        let v = ik(20);
        let tolerance = IkOptions::default();
        for (key, report) in [
            ("nearby_seed", &v.nearby_seed),
            ("neutral_seed", &v.neutral_seed),
        ] {
            let rate = report.success_rate;
            assert!(rate > 0.9, "{key}: success rate {rate}");
            assert!(report.median_us > 0.0);
            // What the solver calls a solution is one: its joints, put through forward
            // kinematics again, land on the target within the tolerances and the limits.
            let position = report.worst_position_error_mm;
            let orientation = report.worst_orientation_error_rad;
            assert!(
                position <= tolerance.position_tolerance_mm * (1.0 + 1e-9),
                "{key}: {position} mm"
            );
            assert!(
                orientation <= tolerance.orientation_tolerance_rad * (1.0 + 1e-6),
                "{key}: {orientation} rad"
            );
            assert!(report.solutions_within_limits, "{key}");
        }
        assert_eq!(v.unreachable.poses, UNREACHABLE_POSES);
    }
}
