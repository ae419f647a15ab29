//! The robot: URDF model, kinematics, collision scene, planner.

pub mod shapes;
