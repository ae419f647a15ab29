//! The robot: URDF model, kinematics, collision scene, planner.

pub mod occlusion;
pub mod pointcloud;
pub mod scene;
pub mod shapes;
pub mod trajectory;
