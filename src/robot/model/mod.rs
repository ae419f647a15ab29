//! The robot model read from a URDF at run time: the link tree, the serial chain of seven
//! revolute joints from the base to the holder, joint limits, collision shapes per link and
//! the adjacent link pairs that may touch.
//!
//! Units: the URDF is in metres; everything here is in **mm** and radians. Link frames are
//! the URDF link frames; "base frame" is the frame of the URDF's root link.
//!
//! Conventions taken from URDF: a joint's `origin` places the child link frame in the parent
//! link frame at joint value 0 (`rpy` = `Rz(yaw) Ry(pitch) Rx(roll)`), and a revolute joint
//! turns the child about `axis` (child frame) through the child frame's origin. Movable
//! joints that are not on the chain to the holder (e.g. gripper fingers) are held at 0.

use super::shapes::{LinkShape, Primitive};
use crate::error::{Error, Result};
use crate::geometry::{JointCorrection, Pose, RobotSetup};
use nalgebra::{Isometry3, SVector, Translation3, Unit, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use urdf::parse;

mod urdf;

/// Number of joints of the arm chain. robct's IK and planner work on 7-DOF arms.
pub const DOF: usize = 7;

/// A joint configuration (rad), joint 1 first.
pub type JointVector = SVector<f64, DOF>;

/// The built-in Panda model (`assets/panda.urdf`): Franka's modified-DH chain, limits,
/// self-collision capsules with a 30 mm margin, flange, Franka Hand and sample holder.
pub const BUILTIN_PANDA_URDF: &str = include_str!("../../../assets/panda.urdf");

/// The meshes the built-in URDF names, by file name (binary STL, mm; `assets/holder.stl` is
/// written by `robct holder --stl`).
const BUILTIN_PANDA_MESHES: &[(&str, &[u8])] =
    &[("holder.stl", include_bytes!("../../../assets/holder.stl"))];

/// Name of the flange link in the built-in model (Franka's `panda_link8`).
pub const PANDA_FLANGE_LINK: &str = "panda_link8";

/// Name of the holder link in the built-in model (frame: holder u, v, w).
pub const PANDA_HOLDER_LINK: &str = "holder";

/// Joint acceleration used when a URDF gives none (URDF < 1.2): conservative, below every
/// Panda joint's limit (rad/s²).
pub const FALLBACK_ACCELERATION_RAD_S2: f64 = 5.0;

/// Joint jerk used when a URDF gives none (rad/s³).
pub const FALLBACK_JERK_RAD_S3: f64 = 2500.0;

/// Limits of one joint, as the URDF gives them (acceleration and jerk may fall back to
/// [`FALLBACK_ACCELERATION_RAD_S2`] and [`FALLBACK_JERK_RAD_S3`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest position (rad).
    pub lower_rad: f64,
    /// Highest position (rad).
    pub upper_rad: f64,
    /// Largest speed (rad/s).
    pub velocity_rad_s: f64,
    /// Largest acceleration (rad/s²).
    pub acceleration_rad_s2: f64,
    /// Largest jerk (rad/s³).
    pub jerk_rad_s3: f64,
}

/// One link of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// The URDF link name.
    pub name: String,
    /// Index of the parent link; `None` for the root (base) link.
    pub parent: Option<usize>,
    /// The joint origin: this link's frame in the parent's frame at joint value 0 (mm).
    pub origin: Isometry3<f64>,
    /// Index into the chain ([`RobotModel::joints`]) of the joint that moves this link
    /// relative to its parent; `None` for fixed (or held) joints.
    pub chain_joint: Option<usize>,
}

/// One revolute joint of the arm chain.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// The URDF joint name.
    pub name: String,
    /// Index of the child link the joint moves.
    pub link: usize,
    /// The rotation axis in the child link frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// Position, velocity, acceleration and jerk limits.
    pub limits: JointLimits,
}

/// Which frame of the arm a pose or Jacobian refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tip {
    /// The flange (Franka's `panda_link8`).
    Flange,
    /// The holder frame (u, v, w): origin at the holder centre, w along the cylinder axis.
    Holder,
}

/// The fixed transforms of the chain, precomputed so that forward kinematics of the tip is
/// seven compositions (see `kinematics.rs`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ChainFrames {
    /// Frame of chain joint j's child at q_j = 0 in the frame of chain joint j-1's child
    /// (the base frame for j = 0), mm.
    pub offsets: [Isometry3<f64>; DOF],
    /// Joint axes in their child frames.
    pub axes: [Unit<Vector3<f64>>; DOF],
    /// The flange in the frame of the last chain link (mm).
    pub flange: Isometry3<f64>,
    /// The holder frame in the frame of the last chain link (mm).
    pub holder: Isometry3<f64>,
}

/// A robot arm read from a URDF: links, the 7-joint chain to the holder, collision shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    name: String,
    source: PathBuf,
    links: Vec<Link>,
    joints: Vec<ChainJoint>,
    flange_link: usize,
    holder_link: usize,
    shapes: Vec<LinkShape>,
    adjacent_pairs: Vec<(usize, usize)>,
    pub(crate) chain: ChainFrames,
}

impl RobotModel {
    /// The built-in Panda with its sample holder.
    pub fn builtin_panda() -> RobotModel {
        parse(
            BUILTIN_PANDA_URDF,
            Path::new("built-in panda.urdf"),
            PANDA_FLANGE_LINK,
            PANDA_HOLDER_LINK,
            BUILTIN_PANDA_MESHES,
        )
        .expect("the built-in panda.urdf is valid")
    }

    /// Reads a URDF file; `flange_link` and `holder_link` name the two tip links (for the
    /// built-in Panda [`PANDA_FLANGE_LINK`] and [`PANDA_HOLDER_LINK`]). STL meshes are
    /// resolved relative to the file's folder.
    pub fn load(path: &Path, flange_link: &str, holder_link: &str) -> Result<RobotModel> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        RobotModel::from_urdf_str(&text, path, flange_link, holder_link)
    }

    /// Parses URDF text. `source` names the file in messages and is the base for relative
    /// mesh paths.
    pub fn from_urdf_str(
        text: &str,
        source: &Path,
        flange_link: &str,
        holder_link: &str,
    ) -> Result<RobotModel> {
        parse(text, source, flange_link, holder_link, &[])
    }

    /// The URDF robot name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The file (or description) the model was read from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// All links, parents before children. [`LinkShape::link`] and the link poses of
    /// forward kinematics index this list.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// Index of the link called `name`.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// The seven revolute joints of the chain, from the base out.
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// Index of the flange link.
    pub fn flange_link(&self) -> usize {
        self.flange_link
    }

    /// Index of the holder link.
    pub fn holder_link(&self) -> usize {
        self.holder_link
    }

    /// Index of the link a [`Tip`] belongs to.
    pub fn tip_link(&self, tip: Tip) -> usize {
        match tip {
            Tip::Flange => self.flange_link,
            Tip::Holder => self.holder_link,
        }
    }

    /// Collision shapes of all links (mm, in link frames). Cylinders with a sphere of the
    /// same radius on each end are merged into [`Primitive::Capsule`].
    pub fn shapes(&self) -> &[LinkShape] {
        &self.shapes
    }

    /// Pairs `(a, b)` with `a < b` of links that carry collision shapes and are separated by
    /// at most one chain joint (links without shapes and fixed joints in between do not
    /// count): they touch by construction, so self-collision checks skip them.
    pub fn adjacent_pairs(&self) -> &[(usize, usize)] {
        &self.adjacent_pairs
    }

    /// Whether links `a` and `b` are an adjacent pair (order does not matter).
    pub fn is_adjacent(&self, a: usize, b: usize) -> bool {
        let key = (a.min(b), a.max(b));
        a == b || self.adjacent_pairs.contains(&key)
    }

    /// Lower position limits (rad).
    pub fn lower_rad(&self) -> JointVector {
        JointVector::from_fn(|i, _| self.joints[i].limits.lower_rad)
    }

    /// Upper position limits (rad).
    pub fn upper_rad(&self) -> JointVector {
        JointVector::from_fn(|i, _| self.joints[i].limits.upper_rad)
    }

    /// Velocity limits (rad/s).
    pub fn velocity_limits_rad_s(&self) -> JointVector {
        JointVector::from_fn(|i, _| self.joints[i].limits.velocity_rad_s)
    }

    /// Acceleration limits (rad/s²).
    pub fn acceleration_limits_rad_s2(&self) -> JointVector {
        JointVector::from_fn(|i, _| self.joints[i].limits.acceleration_rad_s2)
    }

    /// Jerk limits (rad/s³).
    pub fn jerk_limits_rad_s3(&self) -> JointVector {
        JointVector::from_fn(|i, _| self.joints[i].limits.jerk_rad_s3)
    }

    /// The joint farthest outside its position limits, as (joint index from 0, how far
    /// outside in rad, a description); `None` when every joint is within its limits.
    pub fn limit_excess(&self, q: &JointVector) -> Option<(usize, f64, String)> {
        self.joints
            .iter()
            .zip(q.iter())
            .enumerate()
            .map(|(i, (j, &x))| {
                let l = &j.limits;
                (i, (l.lower_rad - x).max(x - l.upper_rad), x, l)
            })
            .filter(|(_, excess, _, _)| *excess > 0.0)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, excess, x, l)| {
                let text = format!(
                    "joint {} is {x:.4} rad, outside its limits [{:.4}, {:.4}] rad",
                    i + 1,
                    l.lower_rad,
                    l.upper_rad
                );
                (i, excess, text)
            })
    }

    /// Whether every joint lies within its position limits.
    pub fn within_limits(&self, q: &JointVector) -> bool {
        self.joints
            .iter()
            .zip(q.iter())
            .all(|(j, &x)| x >= j.limits.lower_rad && x <= j.limits.upper_rad)
    }

    /// The holder frame in the flange frame (`p_flange = holder_in_flange * p_holder`, mm).
    pub fn holder_in_flange(&self) -> Isometry3<f64> {
        self.chain.flange.inverse() * self.chain.holder
    }

    /// Re-mounts the holder: places the holder link (and its shapes) at `holder_in_flange`
    /// (`p_flange = holder_in_flange * p_holder`, mm), e.g. from `setup.json`.
    pub fn set_holder_in_flange(&mut self, holder_in_flange: &Isometry3<f64>) {
        let holder = self.holder_link;
        let parent = self.links[holder]
            .parent
            .expect("the holder link is below the chain, so it has a parent");
        // The holder's parent is rigidly attached to the last chain link; express the new
        // mount as an origin relative to that parent.
        let last = self.joints[DOF - 1].link;
        let parent_in_last = fixed_transform(&self.links, last, parent);
        let holder_in_last = self.chain.flange * holder_in_flange;
        self.links[holder].origin = parent_in_last.inverse() * holder_in_last;
        self.chain.holder = holder_in_last;
    }

    /// Replaces the holder link's collision shapes by one mesh (holder frame, mm): a holder
    /// variant with more grip features than the URDF's.
    pub fn set_holder_mesh(&mut self, vertices_mm: Vec<[f64; 3]>, triangles: Vec<[u32; 3]>) {
        let holder = self.holder_link;
        self.shapes.retain(|s| s.link != holder);
        self.shapes.push(LinkShape {
            link: holder,
            name: "holder_mesh".to_string(),
            origin: Isometry3::identity(),
            primitive: Primitive::Mesh {
                vertices_mm,
                triangles,
            },
        });
    }
}

impl RobotModel {
    /// The robot a setup describes: its URDF (or the built-in Panda), the holder mounted at
    /// `holder_in_flange` and the `joint_corrections` applied. Poses stay in the base frame;
    /// compose with `base_pose` for the source frame.
    pub fn for_setup(robot: &RobotSetup) -> Result<RobotModel> {
        let mut model = match &robot.urdf {
            None => RobotModel::builtin_panda(),
            Some(path) => RobotModel::load(Path::new(path), PANDA_FLANGE_LINK, PANDA_HOLDER_LINK)?,
        };
        model.set_holder_in_flange(&Pose::from_json(&robot.holder_in_flange).iso);
        model.apply_joint_corrections(&robot.joint_corrections);
        Ok(model)
    }

    /// Moves each chain joint's origin by its [`JointCorrection`] (joint 1 first; missing
    /// entries are no correction). The link tree and the chain move together, so collision
    /// shapes follow the corrected kinematics.
    pub fn apply_joint_corrections(&mut self, corrections: &[JointCorrection]) {
        for (j, c) in corrections.iter().enumerate().take(DOF) {
            let e = joint_correction_transform(&self.joints[j].axis, c);
            let link = self.joints[j].link;
            self.links[link].origin *= e;
            self.chain.offsets[j] *= e;
        }
    }
}

/// The rigid motion of a [`JointCorrection`] in the joint's child frame for a joint turning
/// about `axis`: `A · Trans(t) · RotX(rx) · RotY(ry) · RotZ(offset) · A⁻¹`, A taking z to
/// the axis.
pub fn joint_correction_transform(
    axis: &Unit<Vector3<f64>>,
    c: &JointCorrection,
) -> Isometry3<f64> {
    let to_axis = UnitQuaternion::rotation_between(&Vector3::z(), axis).unwrap_or_else(|| {
        // z and the axis are opposite: any half turn about a perpendicular axis.
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let local = Isometry3::from_parts(
        Translation3::new(c.t_mm[0], c.t_mm[1], c.t_mm[2]),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), c.tilt_rad[0])
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), c.tilt_rad[1])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c.offset_rad),
    );
    let a = Isometry3::from_parts(Translation3::identity(), to_axis);
    a * local * a.inverse()
}

/// The [`JointCorrection`] whose [`joint_correction_transform`] is `e` (the inverse map:
/// X-Y-Z Euler angles of the rotation in the axis frame).
pub fn joint_correction_of(axis: &Unit<Vector3<f64>>, e: &Isometry3<f64>) -> JointCorrection {
    let a = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::rotation_between(&Vector3::z(), axis).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        }),
    );
    let local = a.inverse() * e * a;
    let r = local.rotation.to_rotation_matrix();
    let m = r.matrix();
    // R = Rx(a) Ry(b) Rz(c): m02 = sin b, m12 = −sin a cos b, m22 = cos a cos b,
    // m01 = −cos b sin c, m00 = cos b cos c.
    let rx = (-m[(1, 2)]).atan2(m[(2, 2)]);
    let ry = m[(0, 2)].clamp(-1.0, 1.0).asin();
    let rz = (-m[(0, 1)]).atan2(m[(0, 0)]);
    let t = local.translation.vector;
    JointCorrection {
        offset_rad: rz,
        t_mm: [t.x, t.y, t.z],
        tilt_rad: [rx, ry],
    }
}

/// The product of joint origins from `ancestor` down to `link` (all joints between must be
/// fixed or held; callers guarantee it).
fn fixed_transform(links: &[Link], ancestor: usize, link: usize) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    let mut at = link;
    while at != ancestor {
        t = links[at].origin * t;
        at = links[at]
            .parent
            .expect("ancestor lies on the path to the root");
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_correction_round_trips_through_its_transform() {
        let axes = [
            Vector3::z_axis(),
            Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)),
        ];
        for axis in axes {
            let c = JointCorrection {
                offset_rad: 0.003,
                t_mm: [0.2, -0.4, 0.7],
                tilt_rad: [-0.002, 0.0015],
            };
            let back = joint_correction_of(&axis, &joint_correction_transform(&axis, &c));
            assert!((back.offset_rad - c.offset_rad).abs() < 1e-12);
            for a in 0..3 {
                assert!((back.t_mm[a] - c.t_mm[a]).abs() < 1e-12);
            }
            for a in 0..2 {
                assert!((back.tilt_rad[a] - c.tilt_rad[a]).abs() < 1e-12);
            }
            // The offset turns about the joint axis itself.
            let pure = JointCorrection {
                offset_rad: 0.01,
                ..JointCorrection::default()
            };
            let e = joint_correction_transform(&axis, &pure);
            assert!((e.rotation.axis().unwrap().into_inner() - axis.into_inner()).norm() < 1e-9);
        }
    }

    #[test]
    fn holder_mount_can_be_replaced() {
        let mut m = RobotModel::builtin_panda();
        let mount = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 150.0),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        m.set_holder_in_flange(&mount);
        let back = m.holder_in_flange();
        assert!((back.to_homogeneous() - mount.to_homogeneous()).norm() < 1e-12);
        // The link tree agrees with the chain's shortcut.
        let h = m.holder_link();
        let last = m.joints()[DOF - 1].link;
        let via_links = fixed_transform(m.links(), last, h);
        assert!((via_links.to_homogeneous() - m.chain.holder.to_homogeneous()).norm() < 1e-9);
    }
}
