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
use nalgebra::{Isometry3, Point3, SVector, Translation3, Unit, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};

/// Number of joints of the arm chain. robct's IK and planner work on 7-DOF arms.
pub const DOF: usize = 7;

/// A joint configuration (rad), joint 1 first.
pub type JointVector = SVector<f64, DOF>;

/// The built-in Panda model (`assets/panda.urdf`): Franka's modified-DH chain, limits,
/// self-collision capsules with a 30 mm margin, flange, Franka Hand and sample holder.
pub const BUILTIN_PANDA_URDF: &str = include_str!("../../assets/panda.urdf");

/// The meshes the built-in URDF names, by file name (binary STL, mm; `assets/holder.stl` is
/// written by `robct holder --stl`).
const BUILTIN_PANDA_MESHES: &[(&str, &[u8])] =
    &[("holder.stl", include_bytes!("../../assets/holder.stl"))];

/// Name of the flange link in the built-in model (Franka's `panda_link8`).
pub const PANDA_FLANGE_LINK: &str = "panda_link8";

/// Name of the holder link in the built-in model (frame: holder u, v, w).
pub const PANDA_HOLDER_LINK: &str = "holder";

/// Joint acceleration used when a URDF gives none (URDF < 1.2): conservative, below every
/// Panda joint's limit (rad/s²).
pub const FALLBACK_ACCELERATION_RAD_S2: f64 = 5.0;

/// Joint jerk used when a URDF gives none (rad/s³).
pub const FALLBACK_JERK_RAD_S3: f64 = 2500.0;

/// Metres (URDF) to millimetres (robct).
const MM_PER_M: f64 = 1000.0;

/// How close (mm) a sphere must sit to a cylinder's end and match its radius for the
/// cylinder + two spheres to be read as one capsule.
const CAPSULE_MATCH_TOLERANCE_MM: f64 = 1e-3;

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

fn iso_from_urdf(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x * MM_PER_M, y * MM_PER_M, z * MM_PER_M),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

/// Parses URDF text; meshes named in `embedded_meshes` are taken from there, others are
/// read relative to `source`'s folder.
fn parse(
    text: &str,
    source: &Path,
    flange_link: &str,
    holder_link: &str,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<RobotModel> {
    let urdf = urdf_rs::read_from_string(text)
        .map_err(|e| Error::file(source, format!("not a valid URDF: {e}")))?;
    build(&urdf, source, flange_link, holder_link, embedded_meshes)
}

fn build(
    urdf: &urdf_rs::Robot,
    source: &Path,
    flange_name: &str,
    holder_name: &str,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<RobotModel> {
    let err = |msg: String| Error::file(source, msg);
    let find = |name: &str| urdf.links.iter().position(|l| l.name == name);

    // Parent joint of every URDF link.
    let mut parent_joint: Vec<Option<usize>> = vec![None; urdf.links.len()];
    for (ji, joint) in urdf.joints.iter().enumerate() {
        let child = find(&joint.child.link).ok_or_else(|| {
            err(format!(
                "joint '{}': child link '{}' is not defined",
                joint.name, joint.child.link
            ))
        })?;
        find(&joint.parent.link).ok_or_else(|| {
            err(format!(
                "joint '{}': parent link '{}' is not defined",
                joint.name, joint.parent.link
            ))
        })?;
        if let Some(other) = parent_joint[child] {
            return Err(err(format!(
                "link '{}' is the child of two joints ('{}' and '{}')",
                joint.child.link, urdf.joints[other].name, joint.name
            )));
        }
        parent_joint[child] = Some(ji);
    }
    let roots: Vec<usize> = (0..urdf.links.len())
        .filter(|&i| parent_joint[i].is_none())
        .collect();
    if roots.len() != 1 {
        let names: Vec<&str> = roots.iter().map(|&i| urdf.links[i].name.as_str()).collect();
        return Err(err(format!(
            "a robot needs exactly one root link, found {}: {names:?}",
            roots.len()
        )));
    }

    // Breadth-first order from the root: parents come before children.
    let mut order = vec![roots[0]];
    let mut cursor = 0;
    while cursor < order.len() {
        let at = &urdf.links[order[cursor]].name;
        for joint in &urdf.joints {
            if &joint.parent.link == at {
                let child = find(&joint.child.link).expect("checked above");
                if order.contains(&child) {
                    return Err(err(format!("joint '{}' closes a loop", joint.name)));
                }
                order.push(child);
            }
        }
        cursor += 1;
    }
    if order.len() != urdf.links.len() {
        return Err(err("some links are not connected to the root link".into()));
    }
    let mut index_of = vec![0usize; urdf.links.len()];
    for (new, &old) in order.iter().enumerate() {
        index_of[old] = new;
    }

    let mut links: Vec<Link> = order
        .iter()
        .map(|&old| {
            let (parent, origin) = match parent_joint[old] {
                None => (None, Isometry3::identity()),
                Some(ji) => {
                    let joint = &urdf.joints[ji];
                    let parent = index_of[find(&joint.parent.link).expect("checked")];
                    (Some(parent), iso_from_urdf(&joint.origin))
                }
            };
            Link {
                name: urdf.links[old].name.clone(),
                parent,
                origin,
                chain_joint: None,
            }
        })
        .collect();
    let link_named = |name: &str, what: &str| {
        links.iter().position(|l| l.name == name).ok_or_else(|| {
            err(format!(
                "the {what} link '{name}' is not defined (robct needs a {what} link)"
            ))
        })
    };
    let flange_link = link_named(flange_name, "flange")?;
    let holder_link = link_named(holder_name, "holder")?;

    // The chain: movable joints on the path root -> holder.
    let joint_of_link = |link: usize| -> Option<&urdf_rs::Joint> {
        parent_joint[order[link]].map(|ji| &urdf.joints[ji])
    };
    let mut path = vec![holder_link];
    while let Some(parent) = links[*path.last().expect("non-empty")].parent {
        path.push(parent);
    }
    path.reverse();
    let mut joints = Vec::new();
    for &link in &path {
        let Some(joint) = joint_of_link(link) else {
            continue;
        };
        match joint.joint_type {
            urdf_rs::JointType::Fixed => {}
            urdf_rs::JointType::Revolute => joints.push(chain_joint(joint, link, source)?),
            ref other => {
                return Err(err(format!(
                    "joint '{}': type {other:?} on the chain to '{holder_name}' is not supported \
                     (robct needs {DOF} revolute joints)",
                    joint.name
                )))
            }
        }
    }
    if joints.len() != DOF {
        return Err(err(format!(
            "the chain from '{}' to '{holder_name}' has {} revolute joints; robct needs {DOF}",
            links[0].name,
            joints.len()
        )));
    }
    for (j, cj) in joints.iter().enumerate() {
        links[cj.link].chain_joint = Some(j);
    }
    let last = joints[DOF - 1].link;
    // The flange must be rigidly attached to the last chain link.
    let mut at = flange_link;
    loop {
        if at == last {
            break;
        }
        let movable = joint_of_link(at)
            .map(|j| j.joint_type != urdf_rs::JointType::Fixed)
            .unwrap_or(false);
        match links[at].parent {
            Some(p) if !movable => at = p,
            _ => {
                return Err(err(format!(
                    "the flange link '{flange_name}' is not rigidly attached to '{}', the \
                     child of the last chain joint '{}'",
                    links[last].name,
                    joints[DOF - 1].name
                )))
            }
        }
    }

    let mut offsets = [Isometry3::identity(); DOF];
    let mut axes = [Unit::new_unchecked(Vector3::z()); DOF];
    for j in 0..DOF {
        let from = if j == 0 { 0 } else { joints[j - 1].link };
        offsets[j] = fixed_transform(&links, from, joints[j].link);
        axes[j] = joints[j].axis;
    }
    let chain = ChainFrames {
        offsets,
        axes,
        flange: fixed_transform(&links, last, flange_link),
        holder: fixed_transform(&links, last, holder_link),
    };

    let base_dir = source.parent().unwrap_or(Path::new("."));
    let mut shapes = Vec::new();
    for (new, &old) in order.iter().enumerate() {
        shapes.extend(link_shapes(
            &urdf.links[old],
            new,
            source,
            base_dir,
            embedded_meshes,
        )?);
    }
    let adjacent_pairs = adjacent_pairs(&links, &shapes);

    Ok(RobotModel {
        name: urdf.name.clone(),
        source: source.to_path_buf(),
        links,
        joints,
        flange_link,
        holder_link,
        shapes,
        adjacent_pairs,
        chain,
    })
}

fn chain_joint(joint: &urdf_rs::Joint, link: usize, source: &Path) -> Result<ChainJoint> {
    let err = |msg: String| Error::file(source, format!("joint '{}': {msg}", joint.name));
    let axis = Vector3::from(joint.axis.xyz.0);
    let axis = Unit::try_new(axis, 1e-12).ok_or_else(|| err("axis is zero".into()))?;
    let l = &joint.limit;
    if !(l.lower.is_finite() && l.upper.is_finite() && l.lower < l.upper) {
        return Err(err(format!(
            "limit lower/upper must be finite with lower < upper (got {} .. {})",
            l.lower, l.upper
        )));
    }
    if !(l.velocity.is_finite() && l.velocity > 0.0) {
        return Err(err(format!(
            "limit velocity must be a positive number of rad/s (got {})",
            l.velocity
        )));
    }
    let or_fallback = |value: f64, fallback: f64| {
        if value.is_finite() && value > 0.0 {
            value
        } else {
            fallback
        }
    };
    Ok(ChainJoint {
        name: joint.name.clone(),
        link,
        axis,
        limits: JointLimits {
            lower_rad: l.lower,
            upper_rad: l.upper,
            velocity_rad_s: l.velocity,
            acceleration_rad_s2: or_fallback(l.acceleration, FALLBACK_ACCELERATION_RAD_S2),
            jerk_rad_s3: or_fallback(l.jerk, FALLBACK_JERK_RAD_S3),
        },
    })
}

/// The collision shapes of one link, with cylinder + two end spheres merged into capsules.
fn link_shapes(
    link: &urdf_rs::Link,
    index: usize,
    source: &Path,
    base_dir: &Path,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<Vec<LinkShape>> {
    let mut raw = Vec::with_capacity(link.collision.len());
    for (k, collision) in link.collision.iter().enumerate() {
        let name = collision
            .name
            .clone()
            .unwrap_or_else(|| format!("{}#{k}", link.name));
        let primitive = match &collision.geometry {
            urdf_rs::Geometry::Box { size } => Primitive::Cuboid {
                half_extents_mm: Vector3::from(size.0) * (MM_PER_M / 2.0),
            },
            urdf_rs::Geometry::Cylinder { radius, length } => Primitive::Cylinder {
                half_height_mm: length * MM_PER_M / 2.0,
                radius_mm: radius * MM_PER_M,
            },
            urdf_rs::Geometry::Capsule { radius, length } => Primitive::Capsule {
                half_length_mm: length * MM_PER_M / 2.0,
                radius_mm: radius * MM_PER_M,
            },
            urdf_rs::Geometry::Sphere { radius } => Primitive::Sphere {
                radius_mm: radius * MM_PER_M,
            },
            urdf_rs::Geometry::Mesh { filename, scale } => {
                let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
                read_stl_mesh(filename, scale, base_dir, embedded_meshes).map_err(|msg| {
                    Error::file(
                        source,
                        format!("link '{}', collision '{name}': {msg}", link.name),
                    )
                })?
            }
        };
        raw.push(LinkShape {
            link: index,
            name,
            origin: iso_from_urdf(&collision.origin),
            primitive,
        });
    }
    Ok(merge_capsules(raw))
}

/// Replaces each cylinder that has a sphere of its radius centred on each end cap by one
/// capsule (URDF before 1.2 has no capsule element).
fn merge_capsules(raw: Vec<LinkShape>) -> Vec<LinkShape> {
    let mut used = vec![false; raw.len()];
    let mut merged: Vec<(usize, LinkShape)> = Vec::new();
    for (i, shape) in raw.iter().enumerate() {
        let Primitive::Cylinder {
            half_height_mm,
            radius_mm,
        } = shape.primitive
        else {
            continue;
        };
        let end = |sign: f64| shape.origin * Point3::new(0.0, 0.0, sign * half_height_mm);
        let sphere_at = |p: Point3<f64>, used: &[bool]| {
            raw.iter().enumerate().position(|(k, s)| {
                !used[k]
                    && matches!(s.primitive, Primitive::Sphere { radius_mm: r }
                        if (r - radius_mm).abs() <= CAPSULE_MATCH_TOLERANCE_MM)
                    && (Point3::from(s.origin.translation.vector) - p).norm()
                        <= CAPSULE_MATCH_TOLERANCE_MM
            })
        };
        let Some(low) = sphere_at(end(-1.0), &used) else {
            continue;
        };
        used[low] = true;
        let Some(high) = sphere_at(end(1.0), &used) else {
            used[low] = false;
            continue;
        };
        used[high] = true;
        used[i] = true;
        merged.push((
            i,
            LinkShape {
                primitive: Primitive::Capsule {
                    half_length_mm: half_height_mm,
                    radius_mm,
                },
                ..shape.clone()
            },
        ));
    }
    // Keep the URDF order: a capsule takes its cylinder's place.
    let mut out = Vec::with_capacity(raw.len());
    for (i, shape) in raw.into_iter().enumerate() {
        if let Some((_, capsule)) = merged.iter().find(|(k, _)| *k == i) {
            out.push(capsule.clone());
        } else if !used[i] {
            out.push(shape);
        }
    }
    out
}

fn read_stl_mesh(
    filename: &str,
    scale: [f64; 3],
    base_dir: &Path,
    embedded_meshes: &[(&str, &[u8])],
) -> std::result::Result<Primitive, String> {
    if filename.contains("://") && !filename.starts_with("file://") {
        return Err(format!(
            "mesh '{filename}': only plain or file:// paths are supported (no package://)"
        ));
    }
    let path = base_dir.join(filename.trim_start_matches("file://"));
    if !path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("stl"))
    {
        return Err(format!(
            "mesh '{}': only STL meshes are supported",
            path.display()
        ));
    }
    let mesh = match embedded_meshes.iter().find(|(name, _)| *name == filename) {
        Some((_, bytes)) => stl_io::read_stl(&mut std::io::Cursor::new(bytes)),
        None => {
            let mut file =
                std::fs::File::open(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            stl_io::read_stl(&mut file)
        }
    }
    .map_err(|e| format!("{}: {e}", path.display()))?;
    let vertices_mm = mesh
        .vertices
        .iter()
        .map(|v| {
            [
                v.0[0] as f64 * scale[0] * MM_PER_M,
                v.0[1] as f64 * scale[1] * MM_PER_M,
                v.0[2] as f64 * scale[2] * MM_PER_M,
            ]
        })
        .collect();
    let triangles = mesh
        .faces
        .iter()
        .map(|f| f.vertices.map(|v| v as u32))
        .collect();
    Ok(Primitive::Mesh {
        vertices_mm,
        triangles,
    })
}

/// Links with shapes that are separated by at most one chain joint.
fn adjacent_pairs(links: &[Link], shapes: &[LinkShape]) -> Vec<(usize, usize)> {
    let mut has_shape = vec![false; links.len()];
    for s in shapes {
        has_shape[s.link] = true;
    }
    let ancestors = |mut at: usize| {
        let mut path = vec![at];
        while let Some(p) = links[at].parent {
            path.push(p);
            at = p;
        }
        path
    };
    let mut pairs = Vec::new();
    for a in 0..links.len() {
        for b in a + 1..links.len() {
            if !(has_shape[a] && has_shape[b]) {
                continue;
            }
            let (pa, pb) = (ancestors(a), ancestors(b));
            // Joints between a and b: those of the links below the common ancestor.
            let common = pa
                .iter()
                .find(|x| pb.contains(x))
                .copied()
                .expect("one tree");
            let moving_below = |path: &[usize]| {
                path.iter()
                    .take_while(|&&l| l != common)
                    .filter(|&&l| links[l].chain_joint.is_some())
                    .count()
            };
            let moving = moving_below(&pa) + moving_below(&pb);
            if moving <= 1 {
                pairs.push((a, b));
            }
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_panda_has_the_chain_limits_and_capsules() {
        let m = RobotModel::builtin_panda();
        assert_eq!(m.joints().len(), DOF);
        let names: Vec<&str> = m.joints().iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names[0], "panda_joint1");
        assert_eq!(names[6], "panda_joint7");
        let l4 = m.joints()[3].limits;
        assert_eq!((l4.lower_rad, l4.upper_rad), (-3.0718, -0.0698));
        assert_eq!(l4.velocity_rad_s, 2.175);
        assert_eq!(l4.acceleration_rad_s2, 12.5);
        assert_eq!(l4.jerk_rad_s3, 6250.0);
        // 12 Franka capsules (link0..hand) merged from cylinder + spheres, plus the holder's
        // mesh (assets/holder.stl, embedded).
        let capsules: Vec<&LinkShape> = m
            .shapes()
            .iter()
            .filter(|s| matches!(s.primitive, Primitive::Capsule { .. }))
            .collect();
        assert_eq!(capsules.len(), 12, "{:#?}", m.shapes());
        assert_eq!(m.shapes().len(), 13);
        let link3 = capsules.iter().find(|s| s.name == "link3").unwrap();
        assert_eq!(m.links()[link3.link].name, "panda_link3");
        match link3.primitive {
            Primitive::Capsule {
                half_length_mm,
                radius_mm,
            } => {
                assert!((half_length_mm - 75.0).abs() < 1e-9);
                assert!((radius_mm - 90.0).abs() < 1e-9);
            }
            _ => unreachable!(),
        }
        let holder = m.shapes().iter().find(|s| s.name == "holder_mesh").unwrap();
        assert_eq!(holder.link, m.holder_link());
        let Primitive::Mesh {
            vertices_mm,
            triangles,
        } = &holder.primitive
        else {
            unreachable!("the holder is a mesh: {:?}", holder.primitive);
        };
        // The embedded STL is the one `robct holder --stl` writes (holder frame, mm).
        let built = crate::holder::holder_mesh(
            &crate::holder::Holder::builtin(),
            &crate::holder::GraspedBase::default(),
        );
        assert_eq!(triangles.len(), built.triangles.len());
        let extent = |vs: &[[f64; 3]], k: usize| {
            vs.iter()
                .map(|v| v[k])
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                })
        };
        for k in 0..3 {
            let (a, b) = (extent(vertices_mm, k), extent(&built.vertices_mm, k));
            assert!((a.0 - b.0).abs() < 1e-3 && (a.1 - b.1).abs() < 1e-3);
        }
    }

    #[test]
    fn adjacent_pairs_are_neighbours_across_one_joint() {
        let m = RobotModel::builtin_panda();
        let idx = |n: &str| m.link_index(n).unwrap();
        assert!(m.is_adjacent(idx("panda_link2"), idx("panda_link3")));
        assert!(m.is_adjacent(idx("panda_link7"), idx("panda_hand")));
        assert!(m.is_adjacent(idx("panda_hand"), idx("holder")));
        assert!(m.is_adjacent(idx("panda_link6"), idx("holder")));
        assert!(!m.is_adjacent(idx("panda_link5"), idx("panda_link7")));
        assert!(!m.is_adjacent(idx("panda_link2"), idx("panda_link4")));
        assert!(!m.is_adjacent(idx("panda_link0"), idx("holder")));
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

    #[test]
    fn malformed_urdf_names_file_and_element() {
        let bad = r#"<robot name="r"><link name="a"/><joint name="j" type="revolute">
            <parent link="a"/><child link="nowhere"/><limit lower="-1" upper="1" velocity="1"/>
            </joint></robot>"#;
        let e = RobotModel::from_urdf_str(bad, Path::new("lab.urdf"), "a", "a")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("lab.urdf") && e.contains("'j'") && e.contains("nowhere"),
            "{e}"
        );

        let not_xml = "<robot name='r'><link name='a'>";
        let e = RobotModel::from_urdf_str(not_xml, Path::new("broken.urdf"), "a", "a")
            .unwrap_err()
            .to_string();
        assert!(e.contains("broken.urdf") && e.contains("URDF"), "{e}");

        let no_holder = BUILTIN_PANDA_URDF.replace("\"holder\"", "\"sample\"");
        let e = RobotModel::from_urdf_str(
            &no_holder,
            Path::new("x.urdf"),
            PANDA_FLANGE_LINK,
            PANDA_HOLDER_LINK,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("x.urdf") && e.contains("holder link 'holder'"),
            "{e}"
        );

        let bad_limit = BUILTIN_PANDA_URDF.replacen("lower=\"-2.8973\"", "lower=\"3\"", 1);
        let e = RobotModel::from_urdf_str(
            &bad_limit,
            Path::new("y.urdf"),
            PANDA_FLANGE_LINK,
            PANDA_HOLDER_LINK,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("y.urdf") && e.contains("panda_joint1"), "{e}");
    }

    #[test]
    fn lab_urdf_file_with_mesh_box_and_capsule_loads() {
        let dir = tempfile::tempdir().unwrap();
        let stl = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 0.1 0 0\nvertex 0 0.1 0\nendloop\nendfacet\nendsolid t\n";
        std::fs::write(dir.path().join("tool.stl"), stl).unwrap();
        let mut links = String::from("<link name=\"l0\"/>");
        let mut joints = String::new();
        for k in 1..=7 {
            links.push_str(&format!("<link name=\"l{k}\"/>"));
            joints.push_str(&format!(
                "<joint name=\"j{k}\" type=\"revolute\"><parent link=\"l{}\"/><child link=\"l{k}\"/>\
                 <origin xyz=\"0 0 0.1\"/><axis xyz=\"0 1 0\"/>\
                 <limit lower=\"-1\" upper=\"1\" velocity=\"2\" effort=\"1\"/></joint>",
                k - 1
            ));
        }
        let urdf = format!(
            "<robot name=\"lab\">{links}\
             <link name=\"tool\"><collision><geometry><mesh filename=\"tool.stl\" scale=\"2 2 2\"/></geometry></collision>\
             <collision><geometry><box size=\"0.1 0.2 0.3\"/></geometry></collision>\
             <collision><geometry><cylinder radius=\"0.01\" length=\"0.05\"/></geometry></collision></link>\
             {joints}<joint name=\"jt\" type=\"fixed\"><parent link=\"l7\"/><child link=\"tool\"/></joint></robot>"
        );
        let path = dir.path().join("lab.urdf");
        std::fs::write(&path, urdf).unwrap();
        let m = RobotModel::load(&path, "l7", "tool").unwrap();
        assert_eq!(m.joints().len(), DOF);
        // URDF < 1.2 has no acceleration or jerk: the fallbacks apply.
        assert_eq!(
            m.joints()[0].limits.acceleration_rad_s2,
            FALLBACK_ACCELERATION_RAD_S2
        );
        let kinds: Vec<&Primitive> = m.shapes().iter().map(|s| &s.primitive).collect();
        match kinds[0] {
            Primitive::Mesh {
                vertices_mm,
                triangles,
            } => {
                assert_eq!(triangles.len(), 1);
                assert!(vertices_mm.iter().any(|v| (v[0] - 200.0).abs() < 1e-3));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            kinds[1],
            &Primitive::Cuboid {
                half_extents_mm: Vector3::new(50.0, 100.0, 150.0)
            }
        );
        // A lone cylinder stays a cylinder.
        assert!(matches!(kinds[2], Primitive::Cylinder { .. }));

        let bad = std::fs::read_to_string(&path)
            .unwrap()
            .replace("tool.stl", "missing.stl");
        let bad_path = dir.path().join("bad.urdf");
        std::fs::write(&bad_path, bad).unwrap();
        let e = RobotModel::load(&bad_path, "l7", "tool")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.urdf") && e.contains("link 'tool'") && e.contains("missing.stl"),
            "{e}"
        );
    }
}
