//! The robot of a setup as the planner uses it: kinematic model, base pose and collision
//! body, placed in the source frame for joint configurations.

use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::holder::TriMesh;
use crate::robot::scene::{PlacedBody, RobotBody};
use crate::robot::{JointVector, RobotModel};
use nalgebra::Isometry3;

/// The robot of a setup: model (built-in or the setup's URDF, holder re-mounted per
/// `holder_in_flange`), base pose, collision body.
pub struct PlacedRobot {
    /// The kinematic model.
    pub model: RobotModel,
    /// Base frame → source frame (mm).
    pub base: Pose,
    /// Collision shapes.
    pub body: RobotBody,
}

impl PlacedRobot {
    /// The robot a setup describes; an error if it has none.
    pub fn from_setup(setup: &Setup) -> Result<PlacedRobot> {
        let robot = setup.robot.as_ref().ok_or_else(|| {
            Error::invalid("the setup has no `robot` section: planning needs one")
        })?;
        PlacedRobot::for_grasp(setup, &Pose::from_json(&robot.holder_in_flange), None)
    }

    /// The robot of a setup holding the holder at `holder_in_flange` (a grasp), its
    /// holder's collision shape replaced by `holder_mesh` when given (a holder variant).
    pub fn for_grasp(
        setup: &Setup,
        holder_in_flange: &Pose,
        holder_mesh: Option<&TriMesh>,
    ) -> Result<PlacedRobot> {
        let robot = setup.robot.as_ref().ok_or_else(|| {
            Error::invalid("the setup has no `robot` section: planning needs one")
        })?;
        let mut model = RobotModel::for_setup(robot)?;
        model.set_holder_in_flange(&holder_in_flange.iso);
        if let Some(mesh) = holder_mesh {
            model.set_holder_mesh(mesh.vertices_mm.clone(), mesh.triangles.clone());
        }
        let body = RobotBody::from_model(&model)?;
        Ok(PlacedRobot {
            model,
            base: Pose::from_json(&robot.base_pose),
            body,
        })
    }

    /// Link poses in the source frame (mm) for joints `q`, written into `buf`.
    pub fn link_poses_src(&self, q: &JointVector, buf: &mut Vec<Isometry3<f64>>) {
        buf.resize(self.model.links().len(), Isometry3::identity());
        self.model.link_poses_into(q, buf);
        for pose in buf.iter_mut() {
            *pose = self.base.iso * *pose;
        }
    }

    /// The collision shapes placed for joints `q`.
    pub fn place(&self, q: &JointVector) -> PlacedBody {
        let mut buf = Vec::new();
        self.link_poses_src(q, &mut buf);
        self.body.place(&buf)
    }

    /// The holder pose in the source frame for joints `q`.
    pub fn holder_pose(&self, q: &JointVector) -> Pose {
        self.base.compose(&self.model.holder_pose(q))
    }
}
