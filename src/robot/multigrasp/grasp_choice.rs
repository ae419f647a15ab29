//! Step 2: which grasps to plan with — the `--grasps` choice, and the grasps it picks from
//! each candidate's reach.

use super::reach::Reach;
use crate::error::{Error, Result};
use crate::holder::Grasp;

/// Which grasps to plan with.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspChoice {
    /// The fewest of the holder's grasps that reach the most views.
    Auto,
    /// These grasps (names), passes in this order.
    Named(Vec<String>),
}

impl GraspChoice {
    /// Parses `--grasps`: "auto" or a comma-separated list of names.
    pub fn parse(text: &str) -> GraspChoice {
        if text.trim() == "auto" {
            GraspChoice::Auto
        } else {
            GraspChoice::Named(
                text.split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .collect(),
            )
        }
    }
}

/// Step 2: the chosen grasp indices (into `candidates`), passes in order.
pub(super) fn choose(
    candidates: &[Grasp],
    reaches: &[Reach],
    choice: &GraspChoice,
) -> Result<Vec<usize>> {
    if let GraspChoice::Named(names) = choice {
        return names
            .iter()
            .map(|n| {
                candidates.iter().position(|g| &g.name == n).ok_or_else(|| {
                    let known: Vec<&str> = candidates.iter().map(|g| g.name.as_str()).collect();
                    Error::invalid(format!(
                        "--grasps: no grasp named {n:?} (the holder has {})",
                        known.join(", ")
                    ))
                })
            })
            .collect();
    }
    let views = reaches.first().map_or(0, Vec::len);
    let covered = |set: &[usize]| {
        (0..views)
            .filter(|&i| set.iter().any(|&g| reaches[g][i].is_ok()))
            .count()
    };
    let all: Vec<usize> = (0..candidates.len()).collect();
    let best = covered(&all);
    // Subsets by size, then by the first grasp's own reach: few candidates, so all of them.
    let n = candidates.len().min(16);
    let mut subsets: Vec<Vec<usize>> = (1u32..(1 << n))
        .map(|mask| (0..n).filter(|&g| mask & (1 << g) != 0).collect())
        .filter(|set: &Vec<usize>| covered(set) == best)
        .collect();
    let own = |g: usize| reaches[g].iter().filter(|r| r.is_ok()).count();
    for set in &mut subsets {
        set.sort_by_key(|&g| (usize::MAX - own(g), g));
    }
    subsets.sort_by_key(|set| (set.len(), usize::MAX - own(set[0]), set.clone()));
    subsets
        .into_iter()
        .next()
        .ok_or_else(|| Error::invalid("no grasp of the holder reaches any view"))
}
