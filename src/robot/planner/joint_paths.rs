//! Checked joint paths between two configurations: the straight segment, else one via
//! point, else RRT-Connect.

use crate::robot::{rrt_connect, JointVector, RrtError, RrtOptions, SegmentChecker, DOF};

/// How a joint path between two waypoints was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PathKind {
    /// The straight joint-space segment.
    Direct,
    /// Two straight pieces through one via point.
    Via,
    /// RRT-Connect, shortcut.
    Rrt,
}

impl PathKind {
    /// The `segments[].kind` of plan.json.
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            PathKind::Direct => "direct",
            PathKind::Via => "via",
            PathKind::Rrt => "rrt",
        }
    }
}

/// Offsets (rad) of the via points tried before RRT-Connect, smallest first.
const VIA_OFFSETS_RAD: [f64; 3] = [0.3, 0.6, 1.0];

/// Random via points tried per offset after the one-joint ones.
const VIA_RANDOM_PER_OFFSET: usize = 24;

/// A path `a → m → b` through one via point `m`, each piece checked as any segment: the
/// straight line's midpoint with one joint moved by an offset, then (seeded, reproducible)
/// points of the line's middle third moved by up to the offset in every joint. Most
/// blocked segments between neighbouring views need only a small step aside, which this
/// finds with a few hundred checks where RRT-Connect needs tens of thousands.
fn via_path(
    checker: &SegmentChecker,
    a: &JointVector,
    b: &JointVector,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> Option<Vec<JointVector>> {
    use rand::{RngExt, SeedableRng};
    let mut try_via = |m: JointVector| {
        let path = [*a, m, *b];
        pieces_valid(checker, &path, &mut *is_valid).then(|| path.to_vec())
    };
    let middle = (a + b) * 0.5;
    for offset in VIA_OFFSETS_RAD {
        for joint in 0..DOF {
            for sign in [1.0, -1.0] {
                let mut m = middle;
                m[joint] += sign * offset;
                if let Some(path) = try_via(m) {
                    return Some(path);
                }
            }
        }
    }
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0x7669_6131);
    for offset in VIA_OFFSETS_RAD {
        for _ in 0..VIA_RANDOM_PER_OFFSET {
            let along = rng.random_range(1.0 / 3.0..=2.0 / 3.0);
            let shift = JointVector::from_fn(|_, _| rng.random_range(-offset..=offset));
            if let Some(path) = try_via(a + (b - a) * along + shift) {
                return Some(path);
            }
        }
    }
    None
}

/// Whether every piece of the joint path `points` passes [`SegmentChecker::segment_valid`]
/// (the same configurations are checked), taken coarse to fine across all pieces at once:
/// a blocked candidate path fails at its coarsest blocked check, whichever piece it is in.
fn pieces_valid(
    checker: &SegmentChecker,
    points: &[JointVector],
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> bool {
    if !points
        .iter()
        .all(|p| checker.within_limits(p) && is_valid(p))
    {
        return false;
    }
    let pieces: Vec<(JointVector, JointVector, usize)> = points
        .windows(2)
        .map(|w| (w[0], w[1] - w[0], checker.steps(&w[0], &w[1])))
        .collect();
    let mut intervals: Vec<(usize, usize, usize)> =
        (0..pieces.len()).map(|k| (k, 0, pieces[k].2)).collect();
    let mut next = Vec::new();
    while !intervals.is_empty() {
        for &(k, lo, hi) in &intervals {
            if hi - lo < 2 {
                continue;
            }
            let mid = lo + (hi - lo) / 2;
            let (start, delta, n) = pieces[k];
            if !is_valid(&(start + delta * (mid as f64 / n as f64))) {
                return false;
            }
            next.push((k, lo, mid));
            next.push((k, mid, hi));
        }
        std::mem::swap(&mut intervals, &mut next);
        next.clear();
    }
    true
}

/// A checked joint path from `a` to `b`: the straight segment, else one via point, else
/// RRT-Connect (the expensive fallback). Every piece passes `checker` with `is_valid`.
pub(crate) fn joint_path(
    checker: &SegmentChecker,
    a: &JointVector,
    b: &JointVector,
    is_valid: &mut impl FnMut(&JointVector) -> bool,
) -> std::result::Result<(Vec<JointVector>, PathKind), RrtError> {
    if checker.segment_valid(a, b, &mut *is_valid) {
        return Ok((vec![*a, *b], PathKind::Direct));
    }
    if let Some(path) = via_path(checker, a, b, is_valid) {
        return Ok((path, PathKind::Via));
    }
    let path = rrt_connect(a, b, checker, &mut *is_valid, &RrtOptions::default())?;
    let kind = if path.len() > 2 {
        PathKind::Rrt
    } else {
        PathKind::Direct
    };
    Ok((path, kind))
}
