//! The robot: URDF model, kinematics, collision scene, planner.

pub mod bench;
pub mod ik;
pub mod kinematics;
pub mod model;
pub mod path;
pub mod rrt;
pub mod shapes;
pub mod timing;

pub use ik::{
    neutral_q, IkFailure, IkOptions, IkSolution, IkSolver, SequenceFailure, SequenceStop,
};
pub use kinematics::Jacobian;
pub use model::{ChainJoint, JointLimits, JointVector, Link, RobotModel, Tip, DOF};
pub use path::{SegmentChecker, DEFAULT_MAX_STEP_MM};
pub use rrt::{rrt_connect, RrtError, RrtOptions};
pub use timing::{time_path, JointState, SCurve, TimedPath, TimedSegment, TimingLimits};
