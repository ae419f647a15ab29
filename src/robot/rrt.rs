//! RRT-Connect in joint space (Kuffner & LaValle 2000) with shortcutting, for the segments
//! between waypoints whose straight joint path is blocked.
//!
//! The planner knows nothing of the scene: it takes a validity closure (collision, beam,
//! anything) and a [`SegmentChecker`] that bounds robot motion between checks. Distances
//! are the checker's sweep bound `Σ |Δq_i| r_i` (mm), so "one step" means about the same
//! Cartesian motion whichever joints move. The random sequence comes from a seed: the same
//! inputs give the same path.

use super::model::JointVector;
use super::path::SegmentChecker;
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};

/// Settings of [`rrt_connect`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RrtOptions {
    /// Largest number of tree extensions before giving up.
    pub max_iterations: usize,
    /// Longest tree edge (mm of robot motion, the checker's sweep bound).
    pub step_mm: f64,
    /// Random shortcut attempts on the found path.
    pub shortcut_attempts: usize,
    /// Seed of the random sampling.
    pub rng_seed: u64,
}

impl Default for RrtOptions {
    fn default() -> Self {
        RrtOptions {
            max_iterations: 20_000,
            step_mm: 150.0,
            shortcut_attempts: 200,
            rng_seed: 0x0072_72c0,
        }
    }
}

/// Why no path came back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RrtError {
    /// The start configuration is outside the limits or invalid.
    StartInvalid,
    /// The goal configuration is outside the limits or invalid.
    GoalInvalid,
    /// No connection within the iteration budget.
    NotFound {
        /// Extensions tried.
        iterations: usize,
    },
}

impl std::fmt::Display for RrtError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RrtError::StartInvalid => write!(f, "the start configuration is invalid"),
            RrtError::GoalInvalid => write!(f, "the goal configuration is invalid"),
            RrtError::NotFound { iterations } => write!(
                f,
                "no collision-free joint path found in {iterations} RRT-Connect iterations"
            ),
        }
    }
}

impl std::error::Error for RrtError {}

/// A tree of configurations; node 0 is the root.
struct Tree {
    nodes: Vec<JointVector>,
    parents: Vec<usize>,
}

impl Tree {
    fn new(root: JointVector) -> Self {
        Tree {
            nodes: vec![root],
            parents: vec![0],
        }
    }

    fn nearest(&self, checker: &SegmentChecker, q: &JointVector) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, n) in self.nodes.iter().enumerate() {
            let d = checker.sweep_mm(n, q);
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }

    fn add(&mut self, q: JointVector, parent: usize) -> usize {
        self.nodes.push(q);
        self.parents.push(parent);
        self.nodes.len() - 1
    }

    /// Root → node.
    fn path_to(&self, mut node: usize) -> Vec<JointVector> {
        let mut path = vec![self.nodes[node]];
        while node != 0 {
            node = self.parents[node];
            path.push(self.nodes[node]);
        }
        path.reverse();
        path
    }
}

enum Extend {
    Reached(usize),
    Advanced(usize),
    Trapped,
}

/// One step from the nearest node of `tree` towards `target`.
fn extend(
    tree: &mut Tree,
    target: &JointVector,
    checker: &SegmentChecker,
    step_mm: f64,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> Extend {
    let near = tree.nearest(checker, target);
    let from = tree.nodes[near];
    let d = checker.sweep_mm(&from, target);
    let (to, reached) = if d <= step_mm {
        (*target, true)
    } else {
        (from + (target - from) * (step_mm / d), false)
    };
    if !checker.segment_valid(&from, &to, &mut *is_valid) {
        return Extend::Trapped;
    }
    let id = tree.add(to, near);
    if reached {
        Extend::Reached(id)
    } else {
        Extend::Advanced(id)
    }
}

/// A joint path from `start` to `goal` (both included) whose every segment passes
/// `checker.segment_valid` with `is_valid`, inside the joint limits, shortcut afterwards.
/// Tries the straight segment first.
pub fn rrt_connect(
    start: &JointVector,
    goal: &JointVector,
    checker: &SegmentChecker,
    mut is_valid: impl FnMut(&JointVector) -> bool,
    options: &RrtOptions,
) -> Result<Vec<JointVector>, RrtError> {
    if !(checker.within_limits(start) && is_valid(start)) {
        return Err(RrtError::StartInvalid);
    }
    if !(checker.within_limits(goal) && is_valid(goal)) {
        return Err(RrtError::GoalInvalid);
    }
    if checker.segment_valid(start, goal, &mut is_valid) {
        return Ok(vec![*start, *goal]);
    }
    let mut rng = SmallRng::seed_from_u64(options.rng_seed);
    let (lo, hi) = (*checker.lower_rad(), *checker.upper_rad());
    let mut trees = [Tree::new(*start), Tree::new(*goal)];
    // trees[0] grows towards samples, trees[1] tries to connect; they swap every iteration.
    let mut start_first = true;
    for _ in 0..options.max_iterations {
        let sample = JointVector::from_fn(|i, _| rng.random_range(lo[i]..=hi[i]));
        let [a, b] = &mut trees;
        let new = match extend(a, &sample, checker, options.step_mm, &mut is_valid) {
            Extend::Trapped => None,
            Extend::Reached(id) | Extend::Advanced(id) => Some(id),
        };
        if let Some(new) = new {
            let target = a.nodes[new];
            loop {
                match extend(b, &target, checker, options.step_mm, &mut is_valid) {
                    Extend::Advanced(_) => continue,
                    Extend::Trapped => break,
                    Extend::Reached(joined) => {
                        let mut from_a = a.path_to(new);
                        let mut from_b = b.path_to(joined);
                        from_b.pop(); // the joint node appears in both halves
                        from_b.reverse();
                        from_a.extend(from_b);
                        if !start_first {
                            from_a.reverse();
                        }
                        let path = shortcut(from_a, checker, &mut is_valid, options, &mut rng);
                        return Ok(path);
                    }
                }
            }
        }
        trees.swap(0, 1);
        start_first = !start_first;
    }
    Err(RrtError::NotFound {
        iterations: options.max_iterations,
    })
}

/// Random shortcuts (replace the stretch between two path nodes by a straight segment
/// when that segment is valid), then a greedy pass from the start to the farthest node
/// each node can see.
fn shortcut(
    mut path: Vec<JointVector>,
    checker: &SegmentChecker,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
    options: &RrtOptions,
    rng: &mut SmallRng,
) -> Vec<JointVector> {
    for _ in 0..options.shortcut_attempts {
        if path.len() < 3 {
            break;
        }
        let i = rng.random_range(0..path.len() - 2);
        let j = rng.random_range(i + 2..path.len());
        if checker.segment_valid(&path[i], &path[j], &mut *is_valid) {
            path.drain(i + 1..j);
        }
    }
    let mut out = vec![path[0]];
    let mut at = 0;
    while at < path.len() - 1 {
        let far = (at + 1..path.len())
            .rev()
            .find(|&k| k == at + 1 || checker.segment_valid(&path[at], &path[k], &mut *is_valid))
            .expect("the next node is always reachable");
        out.push(path[far]);
        at = far;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::ik::neutral_q;
    use crate::robot::model::RobotModel;

    /// A slab of joint 1 around 0 that can only be crossed with joint 2 below −0.6 rad and
    /// joint 4 above −2.2 rad: a narrow-ish window off the straight line.
    fn slab(q: &JointVector) -> bool {
        q[0].abs() > 0.25 || (q[1] < -0.6 && q[3] > -2.2)
    }

    #[test]
    fn finds_a_path_around_a_blocked_slab() {
        let model = RobotModel::builtin_panda();
        let checker = SegmentChecker::new(&model);
        let mut start = neutral_q();
        let mut goal = neutral_q();
        start[0] = -1.0;
        goal[0] = 1.0;
        assert!(!checker.segment_valid(&start, &goal, slab));
        let calls = std::cell::Cell::new(0usize);
        let counted = |q: &JointVector| {
            calls.set(calls.get() + 1);
            slab(q)
        };
        let path = rrt_connect(&start, &goal, &checker, counted, &RrtOptions::default())
            .expect("a path exists");
        assert_eq!(path.first(), Some(&start));
        assert_eq!(path.last(), Some(&goal));
        assert!(path.iter().all(|q| checker.within_limits(q)));
        assert!(checker.path_valid(&path, slab));
        // Independently: sample each segment at 1e-3 rad and never enter the slab.
        for w in path.windows(2) {
            let n = ((w[1] - w[0]).amax() / 1e-3).ceil() as usize;
            for k in 0..=n {
                let q = w[0] + (w[1] - w[0]) * (k as f64 / n as f64);
                assert!(slab(&q), "segment enters the slab at {q}");
            }
        }
        // Shortcutting leaves few corners.
        assert!(path.len() <= 6, "{} nodes", path.len());
        // Same seed, same path.
        let again = rrt_connect(&start, &goal, &checker, slab, &RrtOptions::default()).unwrap();
        assert_eq!(again, path);
    }

    #[test]
    fn invalid_ends_and_impossible_goals_are_reported() {
        let model = RobotModel::builtin_panda();
        let checker = SegmentChecker::new(&model);
        let mut start = neutral_q();
        let mut goal = neutral_q();
        start[0] = -1.0;
        goal[0] = 1.0;
        let options = RrtOptions {
            max_iterations: 200,
            ..RrtOptions::default()
        };
        let wall = |q: &JointVector| q[0].abs() > 0.25;
        assert_eq!(
            rrt_connect(&start, &goal, &checker, wall, &options),
            Err(RrtError::NotFound { iterations: 200 })
        );
        assert_eq!(
            rrt_connect(&start, &goal, &checker, |q| q[0] > 0.0, &options),
            Err(RrtError::StartInvalid)
        );
        let mut beyond = goal;
        beyond[3] = 0.5;
        assert_eq!(
            rrt_connect(&start, &beyond, &checker, |_| true, &options),
            Err(RrtError::GoalInvalid)
        );
        let straight = rrt_connect(&start, &goal, &checker, |_| true, &options).unwrap();
        assert_eq!(straight, vec![start, goal]);
    }
}
