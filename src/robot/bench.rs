//! Speed benchmarks of the robot kinematics (`robct bench --case ik`).

use super::ik::{neutral_q, IkOptions, IkSolver};
use super::model::{JointVector, RobotModel, Tip};
use nalgebra::{Isometry3, Translation3};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::time::Instant;

/// Largest joint offset (rad) of the "nearby" seeds from the true configuration: about the
/// joint motion between consecutive waypoints of a 360-projection scan.
const NEARBY_SEED_OFFSET_RAD: f64 = 0.05;

/// Out-of-reach targets timed (each costs every allowed restart).
const UNREACHABLE_POSES: usize = 20;

/// IK of the built-in Panda's holder pose on `poses` reachable targets (forward kinematics
/// of uniformly random in-limit joints, fixed RNG seed), solved once from a nearby seed
/// (truth + uniform ±0.05 rad per joint, like the previous waypoint) and once from the
/// neutral "ready" seed. Reports per-solve wall time (median, p95, max in µs), success rate
/// at the default tolerances (1e-3 mm, 1e-6 rad) and mean iterations; and the median time
/// to give up on a pose out of reach.
pub fn ik(poses: usize) -> serde_json::Value {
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

    let run = |seed_of: &dyn Fn(usize) -> JointVector| {
        let mut times_us = Vec::with_capacity(poses);
        let mut ok = 0usize;
        let mut iterations = 0usize;
        let mut restarts = 0usize;
        for (k, target) in targets.iter().enumerate() {
            let seed = seed_of(k);
            let start = Instant::now();
            let result = solver.solve(target, &seed);
            times_us.push(start.elapsed().as_secs_f64() * 1e6);
            if let Ok(sol) = result {
                ok += 1;
                iterations += sol.iterations;
                restarts += sol.restarts;
            }
        }
        times_us.sort_by(f64::total_cmp);
        let pick = |f: f64| times_us[((times_us.len() - 1) as f64 * f).round() as usize];
        json!({
            "median_us": pick(0.5),
            "p95_us": pick(0.95),
            "max_us": pick(1.0),
            "success_rate": ok as f64 / poses as f64,
            "mean_iterations": iterations as f64 / ok.max(1) as f64,
            "restarts": restarts,
        })
    };
    let nearby = run(&|k| cases[k].1);
    let neutral = run(&|_| neutral_q());
    // Out of reach (1.5 m from the base, beyond the arm's ~1.1 m): the cost of a "no".
    let far_targets: Vec<_> = targets
        .iter()
        .take(UNREACHABLE_POSES)
        .map(|t| {
            let direction = t.translation.vector.normalize();
            Isometry3::from_parts(Translation3::from(direction * 1500.0), t.rotation)
        })
        .collect();
    let mut far_us: Vec<f64> = far_targets
        .iter()
        .map(|t| {
            let start = Instant::now();
            let result = solver.solve(t, &neutral_q());
            assert!(result.is_err(), "a pose 1.5 m away is out of reach");
            start.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    far_us.sort_by(f64::total_cmp);
    json!({
        "case": "ik",
        "robot": "built-in panda, holder tip",
        "poses": poses,
        "tolerance": {"position_mm": 1e-3, "orientation_rad": 1e-6},
        "nearby_seed": nearby,
        "neutral_seed": neutral,
        "unreachable": {"poses": far_us.len(), "median_us": far_us[far_us.len() / 2]},
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn ik_bench_reports_both_seedings() {
        let v = super::ik(20);
        for key in ["nearby_seed", "neutral_seed"] {
            let rate = v[key]["success_rate"].as_f64().unwrap();
            assert!(rate > 0.9, "{key}: {rate}");
            assert!(v[key]["median_us"].as_f64().unwrap() > 0.0);
        }
    }
}
