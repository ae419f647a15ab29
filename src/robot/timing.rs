//! Time parametrisation of a joint path: every straight segment is run rest to rest with
//! a jerk-limited ("s-curve", seven constant-jerk phases) profile of the path parameter, the
//! same profile for all joints, so the robot follows exactly the straight joint segment that
//! was collision-checked and all joints start and stop together.
//!
//! For a segment `q(s) = q_a + s Δq`, s ∈ [0, 1], joint limits `v_i, a_i, j_i` bound the path
//! parameter by `V = min v_i / |Δq_i|`, `A = min a_i / |Δq_i|`, `J = min j_i / |Δq_i|`;
//! the time-optimal rest-to-rest profile for those bounds gives the duration.
//!
//! Limits carry libfranka's margins (docs/robot.md §2): its rate limiter uses the table value
//! minus `kLimitEps` = 1e-3 and, for velocities, minus 3 lost packets × 1 ms × q̈_max; on top
//! of that robct plans at a fraction of the limits (default 90 %).

use super::model::{JointVector, RobotModel, DOF};

/// libfranka's `kLimitEps` (rad/s, rad/s², rad/s³).
const LIMIT_EPS: f64 = 1e-3;

/// libfranka tolerates this many lost 1 ms packets; velocity limits keep room for them (s).
const LOST_PACKETS_S: f64 = 3e-3;

/// Velocity, acceleration and jerk limits used for planning (already with margins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingLimits {
    /// Per-joint speed limits (rad/s).
    pub velocity_rad_s: JointVector,
    /// Per-joint acceleration limits (rad/s²).
    pub acceleration_rad_s2: JointVector,
    /// Per-joint jerk limits (rad/s³).
    pub jerk_rad_s3: JointVector,
}

impl TimingLimits {
    /// The model's limits with libfranka's margins, then scaled: velocities by
    /// `velocity_scale`, accelerations and jerks by `acceleration_scale` (both in (0, 1]).
    pub fn with_margins(model: &RobotModel, velocity_scale: f64, acceleration_scale: f64) -> Self {
        assert!(velocity_scale > 0.0 && velocity_scale <= 1.0);
        assert!(acceleration_scale > 0.0 && acceleration_scale <= 1.0);
        let a = model.acceleration_limits_rad_s2();
        let v = model.velocity_limits_rad_s();
        let j = model.jerk_limits_rad_s3();
        TimingLimits {
            velocity_rad_s: JointVector::from_fn(|i, _| {
                (v[i] - LIMIT_EPS - LOST_PACKETS_S * a[i]) * velocity_scale
            }),
            acceleration_rad_s2: a.map(|x| (x - LIMIT_EPS) * acceleration_scale),
            jerk_rad_s3: j.map(|x| (x - LIMIT_EPS) * acceleration_scale),
        }
    }

    /// [`TimingLimits::with_margins`] at 90 % of velocity and acceleration.
    pub fn default_for(model: &RobotModel) -> Self {
        TimingLimits::with_margins(model, 0.9, 0.9)
    }
}

/// A rest-to-rest jerk-limited motion of a scalar from 0 to 1: seven phases of constant
/// jerk (+J, 0, −J, 0, −J, 0, +J), some possibly of zero length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SCurve {
    /// Phase durations (s).
    pub phases_s: [f64; 7],
    /// Jerk of the first phase (1/s³); the others are ±this or 0.
    pub jerk: f64,
}

impl SCurve {
    /// The time-optimal profile over distance 1 with speed ≤ `v`, acceleration ≤ `a` and
    /// jerk ≤ `j` (all positive, per second powers).
    pub fn rest_to_rest(v: f64, a: f64, j: f64) -> SCurve {
        let distance = 1.0;
        // Accelerating to the top speed: ramp times t_j (jerk) and total t_a.
        let phase = |top: f64| {
            if top * j >= a * a {
                (a / j, top / a + a / j)
            } else {
                let tj = (top / j).sqrt();
                (tj, 2.0 * tj)
            }
        };
        let (mut tj, mut ta) = phase(v);
        let mut cruise = 0.0;
        if v * ta <= distance {
            cruise = (distance - v * ta) / v;
        } else {
            // The top speed is never reached: the peak speed makes accel + decel = distance.
            let with_full_accel =
                (-a * a / j + (a.powi(4) / (j * j) + 4.0 * a * distance).sqrt()) / 2.0;
            let top = if with_full_accel * j >= a * a {
                with_full_accel
            } else {
                (distance * j.sqrt() / 2.0).powf(2.0 / 3.0)
            };
            (tj, ta) = phase(top);
        }
        let hold = (ta - 2.0 * tj).max(0.0);
        SCurve {
            phases_s: [tj, hold, tj, cruise, tj, hold, tj],
            jerk: j,
        }
    }

    /// Total duration (s).
    pub fn duration_s(&self) -> f64 {
        self.phases_s.iter().sum()
    }

    /// (position, speed, acceleration) at time `t_s`, clamped to [0, duration].
    pub fn sample(&self, t_s: f64) -> (f64, f64, f64) {
        const SIGNS: [f64; 7] = [1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0];
        if t_s >= self.duration_s() {
            return (1.0, 0.0, 0.0);
        }
        let (mut s, mut v, mut a) = (0.0, 0.0, 0.0);
        let mut left = t_s.max(0.0);
        for (k, &dt_full) in self.phases_s.iter().enumerate() {
            let dt = dt_full.min(left);
            let jerk = SIGNS[k] * self.jerk;
            s += v * dt + a * dt * dt / 2.0 + jerk * dt * dt * dt / 6.0;
            v += a * dt + jerk * dt * dt / 2.0;
            a += jerk * dt;
            left -= dt;
            if left <= 0.0 {
                break;
            }
        }
        (s, v, a)
    }
}

/// One straight joint segment with its timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedSegment {
    /// Start configuration (rad).
    pub from: JointVector,
    /// End configuration (rad).
    pub to: JointVector,
    /// Time the segment starts, from the start of the path (s).
    pub start_s: f64,
    /// The path-parameter profile.
    pub profile: SCurve,
}

impl TimedSegment {
    /// Duration (s).
    pub fn duration_s(&self) -> f64 {
        self.profile.duration_s()
    }
}

/// Joint position, velocity and acceleration at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Positions (rad).
    pub q: JointVector,
    /// Velocities (rad/s).
    pub qd: JointVector,
    /// Accelerations (rad/s²).
    pub qdd: JointVector,
}

/// A timed joint path: segments run one after the other, each from rest to rest.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedPath {
    /// The segments in order (zero-length segments of the input are dropped).
    pub segments: Vec<TimedSegment>,
}

impl TimedPath {
    /// Total motion time (s).
    pub fn duration_s(&self) -> f64 {
        self.segments
            .last()
            .map(|s| s.start_s + s.duration_s())
            .unwrap_or(0.0)
    }

    /// The joint state at time `t_s` (clamped to the path's time span). Panics on an empty
    /// path.
    pub fn sample(&self, t_s: f64) -> JointState {
        let seg = self
            .segments
            .iter()
            .rev()
            .find(|s| t_s >= s.start_s)
            .unwrap_or(&self.segments[0]);
        let (s, sd, sdd) = seg.profile.sample(t_s - seg.start_s);
        let delta = seg.to - seg.from;
        JointState {
            q: seg.from + delta * s,
            qd: delta * sd,
            qdd: delta * sdd,
        }
    }
}

/// Times a joint path (a polyline of configurations) rest to rest per segment within
/// `limits`. A path of one configuration, or of identical ones, takes no time and has no
/// segments.
pub fn time_path(path: &[JointVector], limits: &TimingLimits) -> TimedPath {
    let mut segments = Vec::new();
    let mut t = 0.0;
    for w in path.windows(2) {
        let delta = w[1] - w[0];
        let (mut v, mut a, mut j) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for i in 0..DOF {
            let d = delta[i].abs();
            if d > 0.0 {
                v = v.min(limits.velocity_rad_s[i] / d);
                a = a.min(limits.acceleration_rad_s2[i] / d);
                j = j.min(limits.jerk_rad_s3[i] / d);
            }
        }
        if !v.is_finite() {
            continue;
        }
        let profile = SCurve::rest_to_rest(v, a, j);
        segments.push(TimedSegment {
            from: w[0],
            to: w[1],
            start_s: t,
            profile,
        });
        t += profile.duration_s();
    }
    TimedPath { segments }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::ik::neutral_q;

    fn check_profile(c: &SCurve, v: f64, a: f64, j: f64) {
        let t_end = c.duration_s();
        let n = 20_000;
        let dt = t_end / n as f64;
        let (mut prev_s, mut prev_v, mut prev_a) = (0.0, 0.0, 0.0);
        for k in 1..=n {
            let (s, sv, sa) = c.sample(k as f64 * dt);
            assert!(sv <= v * (1.0 + 1e-9) && sv >= -1e-9, "speed {sv} > {v}");
            assert!(sa.abs() <= a * (1.0 + 1e-9), "acceleration {sa} > {a}");
            // Finite differences agree with the reported derivatives (no hidden jumps).
            assert!((s - prev_s) <= v * dt * (1.0 + 1e-6));
            assert!((sv - prev_v).abs() <= a * dt * (1.0 + 1e-6) + 1e-12);
            assert!((sa - prev_a).abs() <= j * dt * (1.0 + 1e-6) + 1e-9);
            (prev_s, prev_v, prev_a) = (s, sv, sa);
        }
        let (s_end, v_end, a_end) = c.sample(t_end * (1.0 - 1e-12));
        assert!((s_end - 1.0).abs() < 1e-9, "ends at {s_end}");
        assert!(v_end.abs() < 1e-6 && a_end.abs() < 1e-3);
    }

    #[test]
    fn s_curve_cases_respect_limits_and_reach_the_end() {
        // Cruise phase; no cruise but full acceleration; neither (short move).
        for &(v, a, j) in &[(0.5, 2.0, 100.0), (3.0, 10.0, 1000.0), (10.0, 100.0, 500.0)] {
            let c = SCurve::rest_to_rest(v, a, j);
            check_profile(&c, v, a, j);
        }
        // With a cruise, the duration is the classic 1/v + t_a.
        let c = SCurve::rest_to_rest(0.5, 2.0, 100.0);
        assert!((c.duration_s() - (1.0 / 0.5 + 0.5 / 2.0 + 2.0 / 100.0)).abs() < 1e-12);
    }

    #[test]
    fn timed_path_respects_joint_limits_with_margins() {
        let model = RobotModel::builtin_panda();
        let limits = TimingLimits::default_for(&model);
        // libfranka's margin on joint 1: 0.9 (2.175 − 0.001 − 0.045).
        assert!((limits.velocity_rad_s[0] - 0.9 * 2.129).abs() < 1e-12);
        let mut b = neutral_q();
        b[0] += 1.5;
        b[3] += 0.7;
        let mut c = b;
        c[6] -= 2.0;
        let path = [neutral_q(), b, b, c, neutral_q()];
        let timed = time_path(&path, &limits);
        assert_eq!(timed.segments.len(), 3);
        let total = timed.duration_s();
        assert!(total > 0.0);
        let dt = 2e-4;
        let steps = (total / dt).ceil() as usize;
        let mut prev = timed.sample(0.0);
        for k in 1..=steps {
            let state = timed.sample(k as f64 * dt);
            for i in 0..DOF {
                assert!(state.qd[i].abs() <= limits.velocity_rad_s[i] * (1.0 + 1e-9));
                assert!(state.qdd[i].abs() <= limits.acceleration_rad_s2[i] * (1.0 + 1e-9));
                let fd_velocity = (state.q[i] - prev.q[i]) / dt;
                assert!(fd_velocity.abs() <= limits.velocity_rad_s[i] * (1.0 + 1e-6));
                let fd_jerk = (state.qdd[i] - prev.qdd[i]) / dt;
                assert!(fd_jerk.abs() <= limits.jerk_rad_s3[i] * (1.0 + 1e-6) + 1e-6);
            }
            prev = state;
        }
        // Every joint arrives at every corner and at the end.
        assert!((timed.sample(total).q - neutral_q()).amax() < 1e-12);
        let corner = timed.segments[1].start_s;
        assert!((timed.sample(corner).q - b).amax() < 1e-9);
        assert!(timed.sample(corner).qd.amax() < 1e-6);
    }
}
