//! The robot: URDF model, kinematics, collision scene, planner.

pub mod calibration;
pub mod coverage;
pub mod gltf;
pub mod ik;
pub mod kinematics;
pub mod model;
pub mod multigrasp;
pub mod nominal;
pub mod occlusion;
pub mod path;
pub mod planner;
pub mod pointcloud;
pub mod preview;
pub mod rrt;
pub mod scene;
pub mod shapes;
pub mod timing;
pub mod trajectory;

pub use ik::{
    neutral_q, IkFailure, IkOptions, IkSolution, IkSolver, SequenceFailure, SequenceStop,
};
pub use kinematics::Jacobian;
pub use model::{ChainJoint, JointLimits, JointVector, Link, RobotModel, Tip, DOF};
pub use path::{SegmentChecker, DEFAULT_MAX_STEP_MM};
pub use rrt::{rrt_connect, RrtError, RrtOptions};
pub use timing::{time_path, JointState, SCurve, TimedPath, TimedSegment, TimingLimits};
