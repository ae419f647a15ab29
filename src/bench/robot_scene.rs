//! Speed benchmarks of the collision scene and the planner (`robct bench --case collision`
//! and `--case plan`).

use crate::geometry::Setup;
use crate::robot::planner::{plan_in, PlacedRobot, PlanOptions};
use crate::robot::scene::Scene;
use crate::robot::trajectory::Trajectory;
use crate::robot::JointVector;
use nalgebra::Point3;
use std::time::Instant;

/// Configurations of the built-in arm along the paper's circle (from a plan), so the
/// checks see the arm where it works: near the table, the source and the beam.
fn circle_configurations(count: usize) -> (Setup, PlacedRobot, Vec<JointVector>) {
    let setup = Setup::paper();
    let robot = PlacedRobot::from_setup(&setup).expect("the built-in robot loads");
    let scene = Scene::from_setup(&setup, 10.0).expect("the built-in lab loads");
    let plan = plan_in(
        &setup,
        &robot,
        &scene,
        &Trajectory::paper_circle(count),
        &PlanOptions::default(),
    )
    .expect("the built-in circle plans");
    let qs = plan
        .waypoints
        .iter()
        .map(|w| JointVector::from(w.joints_rad))
        .collect();
    (setup, robot, qs)
}

/// A depth-camera-like cloud of `count` points (mm, source frame): half on the table top
/// around the robot's base, half on the wall behind the robot and the floor strip before
/// it, deterministic.
pub fn synthetic_lab_cloud(count: usize) -> Vec<Point3<f64>> {
    // A low-discrepancy (golden-ratio) sequence keeps it deterministic and even.
    let (g1, g2) = (0.618_033_988_749_894_9, 0.754_877_666_246_692_7);
    (0..count)
        .map(|k| {
            let (u, v) = ((k as f64 * g1).fract(), (k as f64 * g2).fract());
            if k % 2 == 0 {
                // Table top y = 400, x ∈ [−850, −50], z ∈ [0, 800].
                Point3::new(-850.0 + 800.0 * u, 400.0, 800.0 * v)
            } else {
                // Wall x = −1000, y ∈ [−800, 400], z ∈ [−200, 1000].
                Point3::new(-1000.0, -800.0 + 1200.0 * u, -200.0 + 1200.0 * v)
            }
        })
        .collect()
}

/// What `robct bench --case collision` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CollisionReport {
    /// "collision".
    pub case: &'static str,
    /// Configurations checked.
    pub configurations: usize,
    /// Collision shapes of the robot.
    pub robot_shapes: usize,
    /// Link pairs checked for self-collision.
    pub self_pairs: usize,
    /// Obstacles of the default lab.
    pub lab_obstacles: usize,
    /// Checks against the default lab.
    pub lab: CheckTimes,
    /// Checks against the lab plus the point cloud.
    pub lab_plus_50k_cloud: CheckTimes,
    /// Points of the cloud.
    pub cloud_points: usize,
}

/// One scene's checks, without and with forward kinematics.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CheckTimes {
    /// Placing the shapes from the link poses, and the obstacle and self checks.
    pub check: CallTimes,
    /// The same with forward kinematics of every link.
    pub fk_and_check: CallTimes,
}

/// Median, 95th percentile and max of per-call times in µs, and the configurations found
/// in collision.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CallTimes {
    /// Median, µs.
    pub median_us: f64,
    /// 95th percentile, µs.
    pub p95_us: f64,
    /// Slowest call, µs.
    pub max_us: f64,
    /// Configurations in collision.
    pub colliding_configurations: usize,
}

impl CallTimes {
    fn new(mut times_us: Vec<f64>, colliding_configurations: usize) -> Self {
        times_us.sort_by(f64::total_cmp);
        let pick = |f: f64| times_us[((times_us.len() - 1) as f64 * f).round() as usize];
        CallTimes {
            median_us: pick(0.5),
            p95_us: pick(0.95),
            max_us: pick(1.0),
            colliding_configurations,
        }
    }
}

/// Full collision checks of single configurations (robot vs. the default lab plus
/// self-collision), with and without a 50k-point cloud, over `count` configurations along
/// the circle, each checked `REPEAT` times. "check" = place the shapes from the link poses
/// + obstacle and self checks; "fk_and_check" adds forward kinematics of every link.
pub fn collision(count: usize) -> CollisionReport {
    const REPEAT: usize = 20;
    let (setup, robot, qs) = circle_configurations(count.max(2));
    let lab = Scene::from_setup(&setup, 10.0).expect("the built-in lab loads");
    let mut with_cloud = Scene::from_setup(&setup, 10.0).expect("the built-in lab loads");
    let cloud = synthetic_lab_cloud(50_000);
    with_cloud.add_cloud(
        "camera",
        &cloud,
        0.0,
        vec!["panda_link0".into(), "panda_link1".into()],
    );
    let mut buf = Vec::new();
    let mut measure = |scene: &Scene, with_fk: bool| {
        let mut times = Vec::with_capacity(qs.len());
        let mut collisions = 0usize;
        for q in &qs {
            robot.link_poses_src(q, &mut buf);
            let start = Instant::now();
            for _ in 0..REPEAT {
                if with_fk {
                    robot.link_poses_src(q, &mut buf);
                }
                let placed = robot.body.place(&buf);
                if std::hint::black_box(scene.collision(&robot.body, &placed)).is_some() {
                    collisions += 1;
                }
            }
            times.push(start.elapsed().as_secs_f64() * 1e6 / REPEAT as f64);
        }
        CallTimes::new(times, collisions / REPEAT)
    };
    CollisionReport {
        case: "collision",
        configurations: qs.len(),
        robot_shapes: robot.body.len(),
        self_pairs: robot.body.self_pairs().len(),
        lab_obstacles: lab.obstacle_names().len(),
        lab: CheckTimes {
            check: measure(&lab, false),
            fk_and_check: measure(&lab, true),
        },
        lab_plus_50k_cloud: CheckTimes {
            check: measure(&with_cloud, false),
            fk_and_check: measure(&with_cloud, true),
        },
        cloud_points: cloud.len(),
    }
}

/// What `robct bench --case plan` measured: the plan's totals, or why it failed.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(untagged)]
pub enum PlanReport {
    /// The circle planned.
    Planned {
        /// "plan".
        case: &'static str,
        /// Waypoints asked for.
        waypoints: usize,
        /// Waypoints planned.
        planned: usize,
        /// Wall seconds of planning.
        plan_s: f64,
        /// Wall seconds of loading the robot and the lab.
        setup_s: f64,
        /// Segments of the plan.
        segments: usize,
        /// Segments that needed RRT-Connect.
        rrt_segments: usize,
        /// Reconfigurations between waypoints.
        reconfigurations: usize,
        /// Smallest clearance to the lab, mm.
        min_clearance_mm: f64,
        /// Motion time of the whole plan, s.
        motion_time_s: f64,
        /// Threads of the pool.
        threads: usize,
    },
    /// The planner refused.
    Failed {
        /// "plan".
        case: &'static str,
        /// Waypoints asked for.
        waypoints: usize,
        /// Why.
        error: String,
        /// Wall seconds until it refused.
        plan_s: f64,
    },
}

/// Plans the paper's circle with `count` waypoints (default lab, default options: every
/// segment checked at 2 mm) and reports the wall time and the plan's totals.
pub fn plan(count: usize) -> PlanReport {
    let setup = Setup::paper();
    let start = Instant::now();
    let robot = PlacedRobot::from_setup(&setup).expect("the built-in robot loads");
    let scene = Scene::from_setup(&setup, 10.0).expect("the built-in lab loads");
    let setup_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let result = plan_in(
        &setup,
        &robot,
        &scene,
        &Trajectory::paper_circle(count),
        &PlanOptions::default(),
    );
    let plan_s = start.elapsed().as_secs_f64();
    match result {
        Ok(plan) => PlanReport::Planned {
            case: "plan",
            waypoints: count,
            planned: plan.summary.planned_waypoints,
            plan_s,
            setup_s,
            segments: plan.segments.len(),
            rrt_segments: plan.summary.rrt_segments,
            reconfigurations: plan.summary.reconfigurations,
            min_clearance_mm: plan.summary.min_clearance_mm,
            motion_time_s: plan.summary.motion_time_s,
            threads: rayon::current_num_threads(),
        },
        Err(e) => PlanReport::Failed {
            case: "plan",
            waypoints: count,
            error: e.to_string(),
            plan_s,
        },
    }
}
