//! An interactive 3-D view of a plan: a binary glTF 2.0 file (`.glb`) with the lab's
//! obstacles, the beam cone of the first waypoint and the robot's collision shapes
//! animated through the planned motion. It opens in common viewers (Blender, the three.js
//! and Babylon.js viewers, Windows 3D Viewer) where the motion can be played, paused and
//! looked at from any side.
//!
//! The scene root turns the source frame (mm, +y down) into glTF's metres with +y up (a
//! half turn about x and a scale of 0.001). The arm is sampled at every corner of the
//! planned joint paths and at [`SUBSTEPS`] points between (joints linear in time between
//! corners; the viewer interpolates the poses in between).

use super::occlusion::BeamCone;
use super::planner::{PlacedRobot, Plan};
use super::scene::Scene;
use super::JointVector;
use crate::error::{Error, Result};
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::shape::Shape;
use serde_json::{json, Value};

/// Samples per straight joint-space line of the plan.
pub const SUBSTEPS: usize = 6;

/// Collects the binary buffer and the glTF objects that index into it.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    materials: Vec<Value>,
    meshes: Vec<Value>,
    nodes: Vec<Value>,
}

impl Builder {
    /// Appends little-endian words as a buffer view; returns its index.
    fn view(&mut self, words: impl Iterator<Item = [u8; 4]>, target: Option<u32>) -> usize {
        let offset = self.bin.len();
        for w in words {
            self.bin.extend_from_slice(&w);
        }
        let mut v =
            json!({"buffer": 0, "byteOffset": offset, "byteLength": self.bin.len() - offset});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.views.push(v);
        self.views.len() - 1
    }

    /// A float accessor of `kind` ("SCALAR", "VEC3", "VEC4") with `n` components each.
    fn floats(&mut self, data: &[f32], n: usize, kind: &str, target: Option<u32>) -> usize {
        let view = self.view(data.iter().map(|v| v.to_le_bytes()), target);
        let (mut lo, mut hi) = (vec![f32::MAX; n], vec![f32::MIN; n]);
        for chunk in data.chunks(n) {
            for (k, &v) in chunk.iter().enumerate() {
                lo[k] = lo[k].min(v);
                hi[k] = hi[k].max(v);
            }
        }
        self.accessors
            .push(json!({"bufferView": view, "componentType": 5126,
            "count": data.len() / n, "type": kind, "min": lo, "max": hi}));
        self.accessors.len() - 1
    }

    fn material(&mut self, name: &str, rgba: [f32; 4]) -> usize {
        let mut m = json!({"name": name, "doubleSided": true,
            "pbrMetallicRoughness": {"baseColorFactor": rgba, "metallicFactor": 0.0, "roughnessFactor": 0.8}});
        if rgba[3] < 1.0 {
            m["alphaMode"] = json!("BLEND");
        }
        self.materials.push(m);
        self.materials.len() - 1
    }

    /// A triangle mesh (vertices in mm, the shape's own frame).
    fn mesh(
        &mut self,
        name: &str,
        vertices: &[Vector],
        triangles: &[[u32; 3]],
        material: usize,
    ) -> usize {
        let flat: Vec<f32> = vertices
            .iter()
            .flat_map(|v| [v.x as f32, v.y as f32, v.z as f32])
            .collect();
        let position = self.floats(&flat, 3, "VEC3", Some(34962));
        let indices = self.view(
            triangles.iter().flatten().map(|i| i.to_le_bytes()),
            Some(34963),
        );
        self.accessors
            .push(json!({"bufferView": indices, "componentType": 5125,
            "count": triangles.len() * 3, "type": "SCALAR"}));
        let index_accessor = self.accessors.len() - 1;
        self.meshes.push(
            json!({"name": name, "primitives": [{"attributes": {"POSITION": position},
            "indices": index_accessor, "material": material}]}),
        );
        self.meshes.len() - 1
    }

    /// A node showing `mesh` at `pose`; returns its index.
    fn node(&mut self, name: &str, mesh: usize, pose: &PPose) -> usize {
        let (t, r) = (pose.translation, pose.rotation);
        self.nodes.push(json!({"name": name, "mesh": mesh,
            "translation": [t.x, t.y, t.z], "rotation": [r.x, r.y, r.z, r.w]}));
        self.nodes.len() - 1
    }
}

/// The triangles of a shape in its own frame (curved surfaces with 24 segments).
fn shape_triangles(shape: &dyn Shape) -> Option<(Vec<Vector>, Vec<[u32; 3]>)> {
    if let Some(c) = shape.as_capsule() {
        Some(c.to_trimesh(24, 12))
    } else if let Some(b) = shape.as_ball() {
        Some(b.to_trimesh(24, 12))
    } else if let Some(c) = shape.as_cuboid() {
        Some(c.to_trimesh())
    } else if let Some(c) = shape.as_cylinder() {
        Some(c.to_trimesh(24))
    } else if let Some(m) = shape.as_trimesh() {
        Some((m.vertices().to_vec(), m.indices().to_vec()))
    } else {
        shape.as_convex_polyhedron().map(|p| p.to_trimesh())
    }
}

/// The sample times (s) and joint vectors of the plan's motion.
fn motion_samples(plan: &Plan) -> Vec<(f64, [f64; 7])> {
    let mut samples = vec![(0.0, plan.waypoints[0].joints_rad)];
    for seg in &plan.segments {
        for pair in seg.points.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            for k in 1..=SUBSTEPS {
                let f = k as f64 / SUBSTEPS as f64;
                let t = a.t_s + f * (b.t_s - a.t_s);
                let q = std::array::from_fn(|j| {
                    a.joints_rad[j] + f * (b.joints_rad[j] - a.joints_rad[j])
                });
                if t > samples.last().map_or(f64::MIN, |s| s.0) + 1e-6 {
                    samples.push((t, q));
                }
            }
        }
    }
    samples
}

/// The colour of an obstacle by name (walls and the floor faint, so the view stays open).
fn obstacle_rgba(name: &str) -> [f32; 4] {
    match name {
        "source" => [0.9, 0.35, 0.35, 1.0],
        "detector" => [0.35, 0.45, 0.9, 1.0],
        "table" => [0.75, 0.62, 0.45, 1.0],
        _ => [0.6, 0.6, 0.6, 0.15],
    }
}

/// The `.glb` bytes of a plan's 3-D view.
pub fn plan_glb(
    plan: &Plan,
    robot: &PlacedRobot,
    scene: &Scene,
    holder_cylinder_mm: (f64, f64),
) -> Result<Vec<u8>> {
    if plan.waypoints.is_empty() {
        return Err(Error::Invalid("the plan has no waypoints to show".into()));
    }
    let mut b = Builder::default();
    let mut children = Vec::new();
    for (name, shape, pose) in scene.solids() {
        if let Some((v, t)) = shape_triangles(&**shape) {
            let material = b.material(name, obstacle_rgba(name));
            let mesh = b.mesh(name, &v, &t, material);
            children.push(b.node(name, mesh, pose));
        }
    }
    let first = crate::geometry::Pose::from_json(&plan.waypoints[0].pose);
    let cone = BeamCone::new(
        &first,
        holder_cylinder_mm.0 / 2.0,
        holder_cylinder_mm.1,
        plan.setup.sdd_mm,
    )?;
    let mut apex = vec![Vector::ZERO];
    apex.extend(
        cone.footprint_mm
            .iter()
            .map(|p| Vector::new(p.x, p.y, plan.setup.sdd_mm)),
    );
    let fan: Vec<[u32; 3]> = (1..apex.len() as u32)
        .map(|k| [0, k, k % (apex.len() as u32 - 1) + 1])
        .collect();
    let cone_material = b.material("beam cone", [1.0, 0.8, 0.1, 0.3]);
    let cone_mesh = b.mesh("beam cone (first waypoint)", &apex, &fan, cone_material);
    children.push(b.node("beam cone", cone_mesh, &PPose::IDENTITY));

    let samples = motion_samples(plan);
    let placed: Vec<_> = samples
        .iter()
        .map(|(_, q)| robot.place(&JointVector::from(*q)))
        .collect();
    let times: Vec<f32> = samples.iter().map(|s| s.0 as f32).collect();
    let input = b.floats(&times, 1, "SCALAR", None);
    let arm = b.material("robot", [0.95, 0.55, 0.15, 1.0]);
    let holder = b.material("holder", [0.3, 0.3, 0.3, 1.0]);
    let (mut samplers, mut channels) = (Vec::new(), Vec::new());
    for i in 0..robot.body.len() {
        let Some((v, t)) = shape_triangles(&**robot.body.shape(i)) else {
            continue;
        };
        let name = robot.body.shape_name(i).to_string();
        let material = if name.contains("holder") { holder } else { arm };
        let mesh = b.mesh(&name, &v, &t, material);
        let node = b.node(&name, mesh, &placed[0].poses[i]);
        children.push(node);
        let translations: Vec<f32> = placed
            .iter()
            .flat_map(|p| {
                let t = p.poses[i].translation;
                [t.x as f32, t.y as f32, t.z as f32]
            })
            .collect();
        // Consecutive quaternions on one hemisphere, so the viewer's slerp takes the short way.
        let mut previous = placed[0].poses[i].rotation;
        let mut rotations = Vec::with_capacity(4 * placed.len());
        for p in &placed {
            let mut r = p.poses[i].rotation;
            if r.dot(previous) < 0.0 {
                r = -r;
            }
            previous = r;
            rotations.extend([r.x as f32, r.y as f32, r.z as f32, r.w as f32]);
        }
        for (path, data, n, kind) in [
            ("translation", translations, 3, "VEC3"),
            ("rotation", rotations, 4, "VEC4"),
        ] {
            let output = b.floats(&data, n, kind, None);
            samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}),
            );
        }
    }
    // Source frame (mm, +y down) → glTF (m, +y up): a half turn about x, then mm → m.
    b.nodes.push(
        json!({"name": "lab (robct source frame, mm)", "children": children,
        "rotation": [1.0, 0.0, 0.0, 0.0], "scale": [0.001, 0.001, 0.001]}),
    );
    let root = b.nodes.len() - 1;
    let doc = json!({
        "asset": {"version": "2.0", "generator": "robct plan --gltf"},
        "scene": 0, "scenes": [{"name": "plan", "nodes": [root]}],
        "nodes": b.nodes, "meshes": b.meshes, "materials": b.materials,
        "accessors": b.accessors, "bufferViews": b.views,
        "buffers": [{"byteLength": b.bin.len()}],
        "animations": [{"name": format!("planned motion, {:.1} s", plan.summary.motion_time_s),
            "samplers": samplers, "channels": channels}],
    });
    Ok(glb(&doc, b.bin))
}

/// Packs a glTF document and its binary buffer as a `.glb` (header, JSON chunk padded
/// with spaces, BIN chunk padded with zeros, each to 4 bytes).
fn glb(doc: &Value, mut bin: Vec<u8>) -> Vec<u8> {
    let mut text = doc.to_string().into_bytes();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
