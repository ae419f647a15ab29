//! Grasp features: the places where the Franka Hand may hold the holder, each with its own
//! `holder_in_flange`, so that one scan can be taken in several passes (a regrasp between
//! them) and reach the whole sphere of viewing directions.
//!
//! Why these grasps. Held by its stem at +w (today's mount) the hand sits on the holder's
//! axis side: views within about 50° of ±w put the hand (or the flange) into the beam
//! cone, so one grasp reaches only the band around the equator (169 of 400 Fibonacci
//! views in the built-in lab). Turning the hand about the stem does not help: the hand
//! stays on the axis (the planner's free roll about the beam already tries every turn). A
//! grip that holds the tube from the *side* puts the hand perpendicular to w: a side stem
//! at azimuth a misses only the views whose beam runs near the plane of w and a (the
//! hand then lies along the beam), so two side stems 90° apart miss nothing between them,
//! and the stem takes the equator both miss worst. The built-in side stems sit at −u
//! (opposite to the stem's 30° lean) and +v: the two azimuths where the helix leaves the
//! tube's top 15 mm free of spheres. The planner picks the fewest grasps that cover the
//! trajectory.
//!
//! A grasp's mount follows from its gripped box: the hand holds every box the way the
//! built-in URDF holds the stem, so `holder_in_flange(side) = holder_in_flange(stem) ·
//! B_stem · B_side⁻¹` (B: the box frame in the holder frame).

use super::stl::{holder_mesh, GraspedBase, TriMesh};
use super::Holder;
use crate::error::{Error, Result};
use crate::geometry::{Pose, PoseJson};
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The gripped part of a grasp: a box in the holder frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripBox {
    /// The box centre and axes in the holder frame (its +z points from the hand to the
    /// tube).
    pub pose: PoseJson,
    /// Half extents along the box axes (mm).
    pub half_extents_mm: [f64; 3],
}

/// One grasp of the holder (`holder.json` `grasps[]`, robct's extension).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Name used in plan.json and scan.json ("stem", "side", ...).
    pub name: String,
    /// The holder frame in the flange frame for this grasp (`p_flange = holder_in_flange ·
    /// p_holder`, mm).
    pub holder_in_flange: PoseJson,
    /// The box the fingers hold, when it is not the built-in stem: it is added to the
    /// holder's collision mesh (and to `robct holder --stl --grasps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grip: Option<GripBox>,
}

impl Grasp {
    /// The mount as a pose.
    pub fn mount(&self) -> Pose {
        Pose::from_json(&self.holder_in_flange)
    }
}

/// Name of the grasp by the stem at +w (today's mount, `setup.robot.holder_in_flange`).
pub const STEM_GRASP: &str = "stem";

/// Half extents (mm) of the side stem: 15 mm along w (it fits between the tube's top and
/// the lid, clear of the spheres), 20 mm across the fingers (like the stem), 81.6 mm long.
const SIDE_HALF_EXTENTS_MM: [f64; 3] = [7.5, 10.0, 60.0];

/// How far the side stem reaches into the tube wall (mm), so it is fused to it.
const SIDE_EMBED_MM: f64 = 1.0;

/// Azimuths (degrees from +u towards +v) of the built-in side stems: −u ("side") and +v
/// ("side_v"), both where the helix leaves the tube's top 15 mm free of spheres.
pub const SIDE_AZIMUTHS_DEG: [(&str, f64); 2] = [("side", 180.0), ("side_v", 90.0)];

/// A side stem's box: radial at `azimuth_deg` (from +u towards +v), its near end 1 mm
/// inside the tube wall, from the lid's top face down over the top 15 mm of the tube,
/// fingers closing across it (tangentially) as on the stem.
pub fn side_grip_box(holder: &Holder, azimuth_deg: f64) -> GripBox {
    let c = &holder.cylinder;
    let ro = c.outer_diameter_mm / 2.0;
    let lid_top = c.height_mm / 2.0 + GraspedBase::default().lid_thickness_mm;
    let [hx, _, hz] = SIDE_HALF_EXTENTS_MM;
    // Box axes: z = −radial (towards the tube), y = −tangential, x = y × z = +w; at 180°
    // (−u) y is −v as on the stem.
    let a = azimuth_deg.to_radians();
    let radial = Vector3::new(a.cos(), a.sin(), 0.0);
    let tangential = Vector3::new(-a.sin(), a.cos(), 0.0);
    let axes = Matrix3::from_columns(&[Vector3::z(), tangential, -radial]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let centre = radial * (ro - SIDE_EMBED_MM + hz) + Vector3::new(0.0, 0.0, lid_top - hx);
    GripBox {
        pose: Pose::new(rotation, centre).to_json(),
        half_extents_mm: SIDE_HALF_EXTENTS_MM,
    }
}

/// The built-in stem's box.
fn stem_box() -> Pose {
    GraspedBase::default().pose
}

/// The built-in grasps for a holder mounted by its stem at `stem_mount`
/// (`setup.robot.holder_in_flange`): "stem", then the side stems of
/// [`SIDE_AZIMUTHS_DEG`].
pub fn builtin_grasps(holder: &Holder, stem_mount: &Pose) -> Vec<Grasp> {
    let stem = stem_box();
    let mut grasps = vec![Grasp {
        name: STEM_GRASP.to_string(),
        holder_in_flange: stem_mount.to_json(),
        grip: None,
    }];
    for (name, azimuth_deg) in SIDE_AZIMUTHS_DEG {
        let grip = side_grip_box(holder, azimuth_deg);
        let mount = stem_mount
            .compose(&stem)
            .compose(&Pose::from_json(&grip.pose).inverse());
        grasps.push(Grasp {
            name: name.to_string(),
            holder_in_flange: mount.to_json(),
            grip: Some(grip),
        });
    }
    grasps
}

/// The grasps of `holder`: its `grasps` when it names any, else [`builtin_grasps`].
pub fn holder_grasps(holder: &Holder, stem_mount: &Pose) -> Vec<Grasp> {
    if holder.grasps.is_empty() {
        builtin_grasps(holder, stem_mount)
    } else {
        holder.grasps.clone()
    }
}

/// Checks `grasps` (names unique and non-empty, poses finite, boxes positive); `path`
/// names the file.
pub fn validate_grasps(grasps: &[Grasp], path: &Path) -> Result<()> {
    for (i, g) in grasps.iter().enumerate() {
        if g.name.trim().is_empty() || grasps[..i].iter().any(|o| o.name == g.name) {
            return Err(Error::file(
                path,
                format!(
                    "grasps[{i}].name must be non-empty and unique (got {:?})",
                    g.name
                ),
            ));
        }
        if !g.holder_in_flange.is_finite() {
            return Err(Error::file(
                path,
                format!("grasps[{i}].holder_in_flange must be finite"),
            ));
        }
        if let Some(b) = &g.grip {
            if !b.pose.is_finite() || !b.half_extents_mm.iter().all(|h| *h > 0.0 && h.is_finite()) {
                return Err(Error::file(
                    path,
                    format!("grasps[{i}].grip needs a finite pose and positive half_extents_mm"),
                ));
            }
        }
    }
    Ok(())
}

/// The holder variant that carries every grip of `grasps`, as planning's collision shape:
/// the holder mesh (tube, lid, stem) plus one closed box per extra grip, a separate shell
/// reaching 1 mm into the tube wall. The shells' union is the printed solid
/// ([`fused_grip_variant_mesh`]) but for the wall's facets, and each shell keeps its own
/// tight convex hull, which the collision checks test first.
pub fn grip_variant_mesh(holder: &Holder, grasps: &[Grasp]) -> TriMesh {
    let mut mesh = holder_mesh(holder, &GraspedBase::default());
    let mut added: Vec<GripBox> = Vec::new();
    for grip in grasps.iter().filter_map(|g| g.grip) {
        if !added.contains(&grip) {
            add_grip_box(&mut mesh, &grip);
            added.push(grip);
        }
    }
    mesh
}

/// Writes [`fused_grip_variant_mesh`] as binary STL (atomically).
pub fn write_grip_variant_stl(path: &Path, holder: &Holder, grasps: &[Grasp]) -> Result<TriMesh> {
    let mesh = fused_grip_variant_mesh(holder, grasps)?;
    crate::io::atomic_write_bytes(path, &mesh.to_stl_bytes()?)?;
    Ok(mesh)
}

/// The holder variant for printing: the holder mesh and every side stem of `grasps` as one
/// closed, outward-oriented solid (their union, every edge shared by two faces). Each side
/// stem leaves the tube's outer wall exactly along the wall's grid: the wall faces under
/// its footprint and the lid's side faces there are removed, and the stem's bottom, top
/// and end faces meet the wall's vertices, its top lying in the lid's top face. That needs
/// a stem as [`side_grip_box`] makes them — radial, at an azimuth and a half width on the
/// wall's 3° grid, its bottom on a 1 mm row, its top the lid's top face, its near end
/// inside the wall; any other grip is an error naming it.
///
/// The stem in the solid runs from the wall's outer surface to the box's far end, so the
/// solid is the union of the holder and the grip boxes up to the wall's facets (the box
/// reaches into the wall; the solid fills only to the wall's polygonal surface, at most
/// 0.2 mm of the wall's own curvature).
pub fn fused_grip_variant_mesh(holder: &Holder, grasps: &[Grasp]) -> Result<TriMesh> {
    let mut mesh = holder_mesh(holder, &GraspedBase::default());
    let mut added: Vec<GripBox> = Vec::new();
    for g in grasps {
        let Some(grip) = g.grip else { continue };
        if added.contains(&grip) {
            continue;
        }
        let stem = SideStem::of(holder, &grip).ok_or_else(|| {
            Error::invalid(format!(
                "grasp {:?}: its grip is not a side stem on the tube wall's grid, which the printable variant can fuse (see holder::side_grip_box)",
                g.name
            ))
        })?;
        if added
            .iter()
            .filter_map(|a| SideStem::of(holder, a))
            .any(|a| a.overlaps(&stem))
        {
            return Err(Error::invalid(format!(
                "grasp {:?}: its side stem overlaps another one",
                g.name
            )));
        }
        stem.fuse_into(&mut mesh, holder)?;
        added.push(grip);
    }
    Ok(mesh)
}

/// Angular step of the tube wall's grid (degrees), as `holder::stl` builds it.
const WALL_STEP_DEG: f64 = 3.0;

/// A side stem on the tube's outer wall, in the wall grid's terms.
#[derive(Debug, Clone, Copy)]
struct SideStem {
    /// Azimuth of its axis, in grid steps from +u.
    azimuth_step: i64,
    /// Half width in grid steps (its side faces run through wall vertices).
    half_steps: i64,
    /// Bottom and top (w, mm).
    w_bottom: f64,
    w_top: f64,
    /// Radial distance of the far end face (mm).
    far_mm: f64,
}

impl SideStem {
    /// The grid form of `grip`, if it is a side stem the wall's grid can take.
    fn of(holder: &Holder, grip: &GripBox) -> Option<SideStem> {
        let c = &holder.cylinder;
        let (ri, ro, h) = (
            c.inner_diameter_mm / 2.0,
            c.outer_diameter_mm / 2.0,
            c.height_mm,
        );
        let lid_top = h / 2.0 + GraspedBase::default().lid_thickness_mm;
        let pose = Pose::from_json(&grip.pose);
        let [hx, hy, hz] = grip.half_extents_mm;
        let near = pose.apply(&Point3::new(0.0, 0.0, hz));
        let axis_w = pose.apply_vector(&Vector3::x());
        let inward = pose.apply_vector(&Vector3::z());
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        let azimuth_deg = near.y.atan2(near.x).to_degrees();
        let azimuth_step = (azimuth_deg / WALL_STEP_DEG).round();
        let half_steps = ((hy / ro).asin().to_degrees() / WALL_STEP_DEG).round();
        let radial = Vector3::new(near.x, near.y, 0.0).normalize();
        let w_bottom = near.z - hx;
        let row_mm = h / (h.round().max(2.0));
        let on_row = close(
            ((w_bottom + h / 2.0) / row_mm).round() * row_mm,
            w_bottom + h / 2.0,
        );
        let near_radius = near.x.hypot(near.y);
        let fits = close(axis_w.z.abs(), 1.0)
            && close(inward.dot(&-radial), 1.0)
            && close(azimuth_step * WALL_STEP_DEG, azimuth_deg)
            && half_steps >= 1.0
            && close(ro * (half_steps * WALL_STEP_DEG).to_radians().sin(), hy)
            && close(near.z + hx, lid_top)
            && on_row
            && w_bottom > -h / 2.0
            && w_bottom < h / 2.0
            && near_radius >= ri
            && near_radius <= ro;
        fits.then_some(SideStem {
            azimuth_step: azimuth_step as i64,
            half_steps: half_steps as i64,
            w_bottom,
            w_top: lid_top,
            far_mm: near_radius + 2.0 * hz,
        })
    }

    /// Whether two stems share wall faces.
    fn overlaps(&self, other: &SideStem) -> bool {
        let steps = (360.0 / WALL_STEP_DEG) as i64;
        let gap = (self.azimuth_step - other.azimuth_step).rem_euclid(steps);
        gap.min(steps - gap) < self.half_steps + other.half_steps
    }

    /// Angles (rad) of the wall vertices across the stem, from its −tangential side.
    fn angles(&self) -> Vec<f64> {
        (-self.half_steps..=self.half_steps)
            .map(|k| ((self.azimuth_step + k) as f64 * WALL_STEP_DEG).to_radians())
            .collect()
    }

    /// Step of the module docs: the wall and lid faces under the stem out, the stem's
    /// faces in.
    fn fuse_into(&self, mesh: &mut TriMesh, holder: &Holder) -> Result<()> {
        let ro = holder.cylinder.outer_diameter_mm / 2.0;
        let angles = self.angles();
        let (lo, hi) = (angles[0], angles[angles.len() - 1]);
        let eps = 1e-6;
        let in_patch = |v: &[f64; 3]| {
            let a = v[1].atan2(v[0]);
            let mid = (lo + hi) / 2.0;
            let da = (a - mid + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            (v[0].hypot(v[1]) - ro).abs() < eps
                && da.abs() <= (hi - lo) / 2.0 + eps
                && v[2] >= self.w_bottom - eps
                && v[2] <= self.w_top + eps
        };
        let before = mesh.triangles.len();
        let vertices = mesh.vertices_mm.clone();
        mesh.triangles
            .retain(|t| !t.iter().all(|&i| in_patch(&vertices[i as usize])));
        // The wall's vertices along the stem's boundary, found by position.
        let find = |a: f64, w: f64| -> Result<u32> {
            let p = [ro * a.cos(), ro * a.sin(), w];
            vertices
                .iter()
                .position(|v| (0..3).all(|k| (v[k] - p[k]).abs() < eps))
                .map(|i| i as u32)
                .ok_or_else(|| {
                    Error::invalid(format!(
                        "side stem at {:.0}°: the tube wall has no vertex at w = {w} mm (a sphere pocket under the stem?)",
                        ((lo + hi) / 2.0).to_degrees()
                    ))
                })
        };
        let mut side_heights: Vec<f64> = vertices
            .iter()
            .filter(|v| {
                let off = (v[1].atan2(v[0]) - lo).rem_euclid(std::f64::consts::TAU);
                in_patch(v) && (off < eps || off > std::f64::consts::TAU - eps)
            })
            .map(|v| v[2])
            .collect();
        side_heights.sort_by(f64::total_cmp);
        side_heights.dedup_by(|a, b| (*a - *b).abs() < eps);
        if mesh.triangles.len() == before || side_heights.len() < 2 {
            return Err(Error::invalid("side stem: no tube wall under it"));
        }
        let bottom: Vec<u32> = angles
            .iter()
            .map(|&a| find(a, self.w_bottom))
            .collect::<Result<_>>()?;
        let top: Vec<u32> = angles
            .iter()
            .map(|&a| find(a, self.w_top))
            .collect::<Result<_>>()?;
        let mid = (lo + hi) / 2.0;
        let radial = Vector3::new(mid.cos(), mid.sin(), 0.0);
        let tangential = Vector3::new(-mid.sin(), mid.cos(), 0.0);
        let mut far = |a: f64, w: f64| {
            let t = ro * (a - mid).sin();
            let p = radial * self.far_mm + tangential * t + Vector3::new(0.0, 0.0, w);
            mesh_push(mesh, p)
        };
        let far_bottom: Vec<u32> = angles.iter().map(|&a| far(a, self.w_bottom)).collect();
        let far_top: Vec<u32> = angles.iter().map(|&a| far(a, self.w_top)).collect();
        let z = Vector3::z();
        for k in 0..angles.len() - 1 {
            let bottom_quad = [bottom[k], bottom[k + 1], far_bottom[k + 1], far_bottom[k]];
            push_facing(mesh, &bottom_quad, &-z);
            let top_quad = [top[k], top[k + 1], far_top[k + 1], far_top[k]];
            push_facing(mesh, &top_quad, &z);
            let end = [far_bottom[k], far_bottom[k + 1], far_top[k + 1], far_top[k]];
            push_facing(mesh, &end, &radial);
        }
        for (side, a, outward) in [(0, lo, -tangential), (angles.len() - 1, hi, tangential)] {
            // A fan from the far bottom corner over the wall's vertical line, then the top.
            let mut polygon = vec![far_bottom[side]];
            for &w in &side_heights {
                polygon.push(find(a, w)?);
            }
            polygon.push(far_top[side]);
            push_facing(mesh, &polygon, &outward);
        }
        Ok(())
    }
}

fn mesh_push(mesh: &mut TriMesh, p: Vector3<f64>) -> u32 {
    mesh.vertices_mm.push([p.x, p.y, p.z]);
    (mesh.vertices_mm.len() - 1) as u32
}

/// Adds the planar convex `polygon` as a fan from its first vertex, turned so that its
/// normal points along `outward`.
fn push_facing(mesh: &mut TriMesh, polygon: &[u32], outward: &Vector3<f64>) {
    let p = |i: u32| Vector3::from(mesh.vertices_mm[i as usize]);
    let mut normal = Vector3::zeros();
    for k in 0..polygon.len() {
        normal += p(polygon[k]).cross(&p(polygon[(k + 1) % polygon.len()]));
    }
    let mut order = polygon.to_vec();
    if normal.dot(outward) < 0.0 {
        order[1..].reverse();
    }
    for k in 1..order.len() - 1 {
        mesh.triangles.push([order[0], order[k], order[k + 1]]);
    }
}

fn add_grip_box(mesh: &mut TriMesh, grip: &GripBox) {
    let pose = Pose::from_json(&grip.pose);
    let [hx, hy, hz] = grip.half_extents_mm;
    let base = mesh.vertices_mm.len() as u32;
    for k in 0..8 {
        let sign = |bit: usize| if k & bit == 0 { -1.0 } else { 1.0 };
        let p = pose.apply(&Point3::new(sign(1) * hx, sign(2) * hy, sign(4) * hz));
        mesh.vertices_mm.push([p.x, p.y, p.z]);
    }
    // Corner k: x from bit 0, y from bit 1, z from bit 2; faces counter-clockwise from
    // outside.
    for [a, b, c, d] in [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ] {
        mesh.triangles.push([base + a, base + b, base + c]);
        mesh.triangles.push([base + a, base + c, base + d]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PAPER_HOLDER_IN_FLANGE;

    #[test]
    fn side_stems_are_clear_of_every_sphere_and_fused_to_tube_and_lid() {
        let holder = Holder::builtin();
        for (name, azimuth) in SIDE_AZIMUTHS_DEG {
            side_stem_clear(&holder, name, azimuth);
        }
    }

    fn side_stem_clear(holder: &Holder, name: &str, azimuth_deg: f64) {
        let grip = side_grip_box(holder, azimuth_deg);
        let to_box = Pose::from_json(&grip.pose).inverse();
        let h = Vector3::from(grip.half_extents_mm);
        for (i, s) in holder.sphere_centres().iter().enumerate() {
            let local = to_box.apply(s);
            let outside = (local.coords.abs() - h).map(|d| d.max(0.0)).norm();
            assert!(
                outside > 1.0 + holder.sphere_radius_mm(),
                "sphere {i} is {outside:.2} mm from the {name} stem"
            );
        }
        // The near end sits inside the wall (radius 17.5..20) at the top of the tube.
        let near = Pose::from_json(&grip.pose).apply(&Point3::new(0.0, 0.0, h.z));
        let radius = near.x.hypot(near.y);
        assert!(radius > 17.5 && radius < 20.0, "{name}: {near}");
        let a = near.y.atan2(near.x).to_degrees().rem_euclid(360.0);
        assert!((a - azimuth_deg).abs() < 1e-9, "{name}: {a}");
        let top = Pose::from_json(&grip.pose).apply(&Point3::new(h.x, 0.0, 0.0));
        assert!(
            (top.z - 31.0).abs() < 1e-9,
            "reaches the lid's top face: {top}"
        );
    }

    #[test]
    fn hand_holds_the_side_stem_as_it_holds_the_stem() {
        let holder = Holder::builtin();
        let stem_mount = Pose::from_json(&PAPER_HOLDER_IN_FLANGE);
        let grasps = builtin_grasps(&holder, &stem_mount);
        let (angle, dist) = grasps[0].mount().distance_to(&stem_mount);
        assert!(angle < 1e-9 && dist < 1e-9);
        let side = &grasps[1];
        let side_box = Pose::from_json(&side.grip.unwrap().pose);
        let (angle, dist) = side
            .mount()
            .compose(&side_box)
            .distance_to(&stem_mount.compose(&stem_box()));
        assert!(angle < 1e-9 && dist < 1e-9);
        // In the side grasp the holder axis w lies across the fingers' box, perpendicular
        // to the axis along which the hand holds the stem.
        let w_in_flange = side.mount().apply_vector(&Vector3::z());
        let stem_axis = stem_mount.compose(&stem_box()).apply_vector(&Vector3::z());
        assert!(w_in_flange.dot(&stem_axis).abs() < 1e-9);
        validate_grasps(&grasps, Path::new("h.json")).unwrap();
        let mut twice = grasps.clone();
        twice[1].name = "stem".into();
        let err = validate_grasps(&twice, Path::new("h.json")).unwrap_err();
        assert!(err.to_string().contains("grasps[1].name"), "{err}");
    }

    #[test]
    fn a_grip_off_the_wall_grid_is_refused_for_printing() {
        let holder = Holder::builtin();
        let mut grasps = builtin_grasps(&holder, &Pose::from_json(&PAPER_HOLDER_IN_FLANGE));
        fused_grip_variant_mesh(&holder, &grasps).unwrap();
        grasps[1].grip = Some(side_grip_box(&holder, 181.0));
        let err = fused_grip_variant_mesh(&holder, &grasps).unwrap_err();
        assert!(err.to_string().contains("\"side\""), "{err}");
        grasps[1].grip = Some(side_grip_box(&holder, 117.0));
        let err = fused_grip_variant_mesh(&holder, &grasps).unwrap_err();
        assert!(err.to_string().contains("overlaps"), "{err}");
    }

    #[test]
    fn variant_mesh_adds_each_side_stem_once_as_a_closed_box() {
        let holder = Holder::builtin();
        let grasps = builtin_grasps(&holder, &Pose::from_json(&PAPER_HOLDER_IN_FLANGE));
        let plain = holder_mesh(&holder, &GraspedBase::default());
        let mut twice = grasps.clone();
        twice.extend(grasps.iter().cloned());
        let variant = grip_variant_mesh(&holder, &twice);
        assert_eq!(variant.triangles.len(), plain.triangles.len() + 2 * 12);
        let volume = |m: &TriMesh| -> f64 {
            m.triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| Vector3::from(m.vertices_mm[i as usize]));
                    a.dot(&b.cross(&c)) / 6.0
                })
                .sum()
        };
        let added = volume(&variant) - volume(&plain);
        let expected = 2.0 * 8.0 * SIDE_HALF_EXTENTS_MM.iter().product::<f64>();
        assert!((added - expected).abs() < 1e-6, "{added} vs {expected}");
        let bytes = variant.to_stl_bytes().unwrap();
        stl_io::read_stl(&mut std::io::Cursor::new(bytes))
            .unwrap()
            .validate()
            .unwrap();
    }
}
