//! Reading a URDF into a [`RobotModel`]: the link tree in breadth-first order, the chain of
//! revolute joints from the root to the holder, the flange rigidly on its last link, the
//! collision shapes (capsules merged, STL meshes read) and the adjacent pairs.

use super::*;
use crate::io::stl::StlMesh;
use nalgebra::Point3;

/// Metres (URDF) to millimetres (robct).
const MM_PER_M: f64 = 1000.0;

/// How close (mm) a sphere must sit to a cylinder's end and match its radius for the
/// cylinder + two spheres to be read as one capsule.
const CAPSULE_MATCH_TOLERANCE_MM: f64 = 1e-3;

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
pub(super) fn parse(
    text: &str,
    source: &Path,
    flange_link: &str,
    holder_link: &str,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<RobotModel> {
    let urdf = urdf_rs::read_from_string(&with_limit_extensions(text))
        .map_err(|e| Error::file(source, format!("not a valid URDF: {e}")))?;
    build(&urdf, source, flange_link, holder_link, embedded_meshes)
}

/// The URDF text with `<robot version="1.0">` (or no version) read as 1.2: ROS's urdfdom
/// accepts only 1.0, so robct's URDF declares 1.0 and carries `acceleration` and `jerk` on
/// `<limit>` as extra attributes (docs/robot.md), which urdf-rs would drop below 1.2.
fn with_limit_extensions(text: &str) -> std::borrow::Cow<'_, str> {
    let Some(at) = text
        .match_indices("<robot")
        .map(|(i, _)| i)
        .find(|&i| text[i + 6..].starts_with(|c: char| c.is_whitespace() || c == '>'))
    else {
        return text.into();
    };
    let end = text[at..].find('>').map_or(text.len(), |e| at + e);
    let tag = &text[at..end];
    let declared = ["version=\"1.0\"", "version='1.0'"]
        .into_iter()
        .find(|v| tag.contains(v));
    let new_tag = match declared {
        Some(v) => tag.replacen(v, "version=\"1.2\"", 1),
        None if !tag.contains("version") => format!("{tag} version=\"1.2\""),
        None => return text.into(),
    };
    format!("{}{new_tag}{}", &text[..at], &text[end..]).into()
}

/// The model of a parsed URDF: its link tree, the chain to `holder_name` with the flange
/// `flange_name` rigidly on the chain's last link, the precomputed chain frames, the
/// collision shapes and the adjacent link pairs.
fn build(
    urdf: &urdf_rs::Robot,
    source: &Path,
    flange_name: &str,
    holder_name: &str,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<RobotModel> {
    let tree = UrdfTree::new(urdf, source)?;
    let mut links = tree.links();
    let flange_link = tree.link_named(&links, flange_name, "flange")?;
    let holder_link = tree.link_named(&links, holder_name, "holder")?;
    let joints = tree.chain_to(&links, holder_link, holder_name)?;
    for (j, cj) in joints.iter().enumerate() {
        links[cj.link].chain_joint = Some(j);
    }
    tree.check_flange_is_rigid(&links, &joints, flange_link, flange_name)?;
    let chain = chain_frames(&links, &joints, flange_link, holder_link);
    let shapes = tree.shapes(embedded_meshes)?;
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

/// A URDF checked to be one tree: each link's parent joint and the breadth-first link order
/// that becomes the model's link indices.
struct UrdfTree<'a> {
    urdf: &'a urdf_rs::Robot,
    source: &'a Path,
    /// The joint (index into `urdf.joints`) whose child each URDF link is; None for the root.
    parent_joint: Vec<Option<usize>>,
    /// URDF link indices, parents before children: model link `i` is URDF link `order[i]`.
    order: Vec<usize>,
}

impl<'a> UrdfTree<'a> {
    /// Checks that every joint names defined links, no link has two parents, there is one
    /// root, no loop and no link unconnected; orders the links breadth-first from the root.
    fn new(urdf: &'a urdf_rs::Robot, source: &'a Path) -> Result<Self> {
        let mut tree = UrdfTree {
            urdf,
            source,
            parent_joint: vec![None; urdf.links.len()],
            order: Vec::new(),
        };
        tree.parent_joint = tree.parent_joints()?;
        let root = tree.root()?;
        tree.order = tree.breadth_first_from(root)?;
        Ok(tree)
    }

    fn err(&self, msg: String) -> Error {
        Error::file(self.source, msg)
    }

    /// Index of the URDF link called `name`.
    fn find(&self, name: &str) -> Option<usize> {
        self.urdf.links.iter().position(|l| l.name == name)
    }

    /// The parent joint of every URDF link.
    fn parent_joints(&self) -> Result<Vec<Option<usize>>> {
        let urdf = self.urdf;
        let mut parent_joint: Vec<Option<usize>> = vec![None; urdf.links.len()];
        for (ji, joint) in urdf.joints.iter().enumerate() {
            let child = self.find(&joint.child.link).ok_or_else(|| {
                self.err(format!(
                    "joint '{}': child link '{}' is not defined",
                    joint.name, joint.child.link
                ))
            })?;
            self.find(&joint.parent.link).ok_or_else(|| {
                self.err(format!(
                    "joint '{}': parent link '{}' is not defined",
                    joint.name, joint.parent.link
                ))
            })?;
            if let Some(other) = parent_joint[child] {
                return Err(self.err(format!(
                    "link '{}' is the child of two joints ('{}' and '{}')",
                    joint.child.link, urdf.joints[other].name, joint.name
                )));
            }
            parent_joint[child] = Some(ji);
        }
        Ok(parent_joint)
    }

    /// The one link that is no joint's child.
    fn root(&self) -> Result<usize> {
        let roots: Vec<usize> = (0..self.urdf.links.len())
            .filter(|&i| self.parent_joint[i].is_none())
            .collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots
                .iter()
                .map(|&i| self.urdf.links[i].name.as_str())
                .collect();
            return Err(self.err(format!(
                "a robot needs exactly one root link, found {}: {names:?}",
                roots.len()
            )));
        }
        Ok(roots[0])
    }

    /// The URDF links in breadth-first order from `root` (parents before children).
    fn breadth_first_from(&self, root: usize) -> Result<Vec<usize>> {
        let urdf = self.urdf;
        let mut order = vec![root];
        let mut cursor = 0;
        while cursor < order.len() {
            let at = &urdf.links[order[cursor]].name;
            for joint in &urdf.joints {
                if &joint.parent.link == at {
                    let child = self.find(&joint.child.link).expect("checked above");
                    if order.contains(&child) {
                        return Err(self.err(format!("joint '{}' closes a loop", joint.name)));
                    }
                    order.push(child);
                }
            }
            cursor += 1;
        }
        if order.len() != urdf.links.len() {
            return Err(self.err("some links are not connected to the root link".into()));
        }
        Ok(order)
    }

    /// The model's links in tree order, each with its parent's model index and its joint
    /// origin (no chain joints assigned yet).
    fn links(&self) -> Vec<Link> {
        let mut index_of = vec![0usize; self.urdf.links.len()];
        for (new, &old) in self.order.iter().enumerate() {
            index_of[old] = new;
        }
        self.order
            .iter()
            .map(|&old| {
                let (parent, origin) = match self.parent_joint[old] {
                    None => (None, Isometry3::identity()),
                    Some(ji) => {
                        let joint = &self.urdf.joints[ji];
                        let parent = index_of[self.find(&joint.parent.link).expect("checked")];
                        (Some(parent), iso_from_urdf(&joint.origin))
                    }
                };
                Link {
                    name: self.urdf.links[old].name.clone(),
                    parent,
                    origin,
                    chain_joint: None,
                }
            })
            .collect()
    }

    /// The model index of the link `name`, which robct needs as its `what` link.
    fn link_named(&self, links: &[Link], name: &str, what: &str) -> Result<usize> {
        links.iter().position(|l| l.name == name).ok_or_else(|| {
            self.err(format!(
                "the {what} link '{name}' is not defined (robct needs a {what} link)"
            ))
        })
    }

    /// The URDF joint that moves model link `link` relative to its parent.
    fn joint_of_link(&self, link: usize) -> Option<&'a urdf_rs::Joint> {
        self.parent_joint[self.order[link]].map(|ji| &self.urdf.joints[ji])
    }

    /// The movable joints on the path from the root to `holder_link`: exactly [`DOF`]
    /// revolute ones (fixed joints are skipped, other types refused).
    fn chain_to(
        &self,
        links: &[Link],
        holder_link: usize,
        holder_name: &str,
    ) -> Result<Vec<ChainJoint>> {
        let mut path = vec![holder_link];
        while let Some(parent) = links[*path.last().expect("non-empty")].parent {
            path.push(parent);
        }
        path.reverse();
        let mut joints = Vec::new();
        for &link in &path {
            let Some(joint) = self.joint_of_link(link) else {
                continue;
            };
            match joint.joint_type {
                urdf_rs::JointType::Fixed => {}
                urdf_rs::JointType::Revolute => joints.push(chain_joint(joint, link, self.source)?),
                ref other => {
                    return Err(self.err(format!(
                        "joint '{}': type {other:?} on the chain to '{holder_name}' is not \
                         supported (robct needs {DOF} revolute joints)",
                        joint.name
                    )))
                }
            }
        }
        if joints.len() != DOF {
            return Err(self.err(format!(
                "the chain from '{}' to '{holder_name}' has {} revolute joints; robct needs {DOF}",
                links[0].name,
                joints.len()
            )));
        }
        Ok(joints)
    }

    /// Checks that only fixed joints lie between the flange and the last chain link.
    fn check_flange_is_rigid(
        &self,
        links: &[Link],
        joints: &[ChainJoint],
        flange_link: usize,
        flange_name: &str,
    ) -> Result<()> {
        let last = joints[DOF - 1].link;
        let mut at = flange_link;
        while at != last {
            let movable = self
                .joint_of_link(at)
                .map(|j| j.joint_type != urdf_rs::JointType::Fixed)
                .unwrap_or(false);
            match links[at].parent {
                Some(p) if !movable => at = p,
                _ => {
                    return Err(self.err(format!(
                        "the flange link '{flange_name}' is not rigidly attached to '{}', the \
                         child of the last chain joint '{}'",
                        links[last].name,
                        joints[DOF - 1].name
                    )))
                }
            }
        }
        Ok(())
    }

    /// The collision shapes of every link, in model link order.
    fn shapes(&self, embedded_meshes: &[(&str, &[u8])]) -> Result<Vec<LinkShape>> {
        let base_dir = self.source.parent().unwrap_or(Path::new("."));
        let mut shapes = Vec::new();
        for (new, &old) in self.order.iter().enumerate() {
            shapes.extend(link_shapes(
                &self.urdf.links[old],
                new,
                self.source,
                base_dir,
                embedded_meshes,
            )?);
        }
        Ok(shapes)
    }
}

/// The chain's fixed transforms: each joint's child frame at zero in the previous joint's
/// child frame, the axes, and flange and holder in the last chain link's frame.
fn chain_frames(
    links: &[Link],
    joints: &[ChainJoint],
    flange_link: usize,
    holder_link: usize,
) -> ChainFrames {
    let last = joints[DOF - 1].link;
    let mut offsets = [Isometry3::identity(); DOF];
    let mut axes = [Unit::new_unchecked(Vector3::z()); DOF];
    for j in 0..DOF {
        let from = if j == 0 { 0 } else { joints[j - 1].link };
        offsets[j] = fixed_transform(links, from, joints[j].link);
        axes[j] = joints[j].axis;
    }
    ChainFrames {
        offsets,
        axes,
        flange: fixed_transform(links, last, flange_link),
        holder: fixed_transform(links, last, holder_link),
    }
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
                mesh_primitive(filename, scale, base_dir, embedded_meshes).map_err(|e| {
                    Error::file(
                        source,
                        format!("link '{}', collision '{name}': {e}", link.name),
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

/// A URDF `<mesh>`: the STL file `filename` (relative to `base_dir`, or embedded) scaled by
/// `scale` from metres into mm.
fn mesh_primitive(
    filename: &str,
    scale: [f64; 3],
    base_dir: &Path,
    embedded_meshes: &[(&str, &[u8])],
) -> Result<Primitive> {
    if filename.contains("://") && !filename.starts_with("file://") {
        return Err(Error::invalid(format!(
            "mesh '{filename}': only plain or file:// paths are supported (no package://)"
        )));
    }
    let path = base_dir.join(filename.trim_start_matches("file://"));
    if !path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("stl"))
    {
        return Err(Error::invalid(format!(
            "mesh '{}': only STL meshes are supported",
            path.display()
        )));
    }
    let mesh = match embedded_meshes.iter().find(|(name, _)| *name == filename) {
        Some((_, bytes)) => StlMesh::from_bytes(bytes, &path)?,
        None => StlMesh::read_file(&path)?,
    };
    let mesh = mesh.scaled(scale).scaled([MM_PER_M; 3]);
    Ok(Primitive::Mesh {
        vertices_mm: mesh.vertices,
        triangles: mesh.triangles,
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
