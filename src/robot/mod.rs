//! The robot: URDF model, kinematics, collision scene, planner.

pub mod kinematics;
pub mod model;
pub mod shapes;

pub use model::{ChainJoint, JointLimits, JointVector, Link, RobotModel, Tip, DOF};
