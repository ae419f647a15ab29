//! The collision scene: the lab's obstacles (boxes, cylinders, spheres, STL meshes, point
//! clouds) and the robot's link shapes, queried in f64 with parry3d-f64 (f32 distances are
//! off by up to 1.5 mm at lab scale).
//!
//! Frames and units: everything is placed in the source frame, in mm. A robot link shape
//! ([`LinkShape`]) is placed by the pose of its link in the source frame (base pose ∘ FK).
//!
//! Rules:
//! * robot vs. obstacle: a pair collides when its distance is below the scene's safety
//!   margin `margin_mm`, unless the obstacle lists the shape's name in `allowed_links`;
//! * robot vs. itself: shapes of links that the [`RobotBody`] does not exempt (adjacent
//!   links, the allowed-collision list) collide when they touch (distance ≤ 0): Franka's
//!   self-collision capsules already carry their 30 mm margin.
//!
//! One file per concept: `adapters` (nalgebra ↔ parry and the distance queries),
//! `shape_build` (parry shapes from primitives, meshes and STL files), `body` (the robot's
//! shapes and its self-collision), `obstacles` (the [`Scene`] of the lab's obstacles) and
//! `cloud` (distances to point clouds).

mod adapters;
mod body;
mod cloud;
mod obstacles;
mod shape_build;

#[cfg(test)]
mod mesh_tests;
#[cfg(test)]
mod tests;

pub use adapters::{to_parry, to_parry_point};
pub use body::{PlacedBody, RobotBody, SELF_EXEMPT_JOINTS};
pub use obstacles::Scene;

/// The closest pair found by a query: a robot shape and what it is close to.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// The robot shape's name (its link, e.g. "panda_link5" or "holder").
    pub link: String,
    /// The obstacle's name, or for self-collision the other robot shape's name.
    pub other: String,
    /// Distance in mm (0 when the shapes touch or overlap).
    pub distance_mm: f64,
}

/// Minimum clearances of one robot configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Clearance {
    /// The closest robot-shape/obstacle pair (allowed pairs excluded); `None` in an empty lab.
    pub obstacle: Option<Contact>,
    /// The closest checked pair of robot shapes; `None` when no pair is checked.
    pub self_pair: Option<Contact>,
}
