//! A picture of a plan before it runs: orthographic side and top views of the lab (source,
//! detector, table, walls, point clouds, the beam cone) with the arm drawn at a few
//! waypoints.
//!
//! Left panel: the side view, looking along −x: the beam (+z) runs to the right and +y
//! (down, docs/formats.md row direction) points down the image. Right panel: the top view,
//! looking down (along +y): +z to the right, +x up the image. Both panels share one scale.

use super::occlusion::{convex_hull_2d, BeamCone};
use super::scene::{PlacedBody, RobotBody, Scene};
use image::{Rgb, RgbImage};
use imageproc::drawing::{
    draw_filled_circle_mut, draw_hollow_polygon_mut, draw_line_segment_mut, draw_polygon_mut,
};
use imageproc::point::Point;
use nalgebra::Point2;
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::shape::Shape;

/// Width and height (px) of one panel.
const PANEL_PX: (u32, u32) = (900, 640);
/// Colours of the arm at successive drawn waypoints.
const ARM_COLOURS: [[u8; 3]; 5] = [
    [30, 130, 40],
    [200, 40, 160],
    [20, 140, 200],
    [230, 120, 0],
    [120, 60, 200],
];

/// The two views: (horizontal, vertical) image axes as source-frame coordinates.
#[derive(Clone, Copy)]
enum View {
    /// z right, y down.
    Side,
    /// z right, x up.
    Top,
}

impl View {
    fn project(self, p: Vector) -> Point2<f64> {
        match self {
            View::Side => Point2::new(p.z, p.y),
            View::Top => Point2::new(p.z, -p.x),
        }
    }
}

/// Points whose projected convex hull is the outline of `shape` at `pose` (mm).
fn silhouette_points(shape: &dyn Shape, pose: &PPose) -> Vec<Vector> {
    let sphere_dirs = || {
        let mut dirs = Vec::new();
        for i in 0..8 {
            let a = std::f64::consts::PI * i as f64 / 4.0;
            dirs.push(Vector::new(a.cos(), a.sin(), 0.0));
            dirs.push(Vector::new(a.cos(), 0.0, a.sin()));
            dirs.push(Vector::new(0.0, a.cos(), a.sin()));
        }
        dirs
    };
    let local: Vec<Vector> = if let Some(c) = shape.as_capsule() {
        let mut pts = Vec::new();
        for end in [c.segment.a, c.segment.b] {
            pts.extend(sphere_dirs().into_iter().map(|d| end + d * c.radius));
        }
        pts
    } else if let Some(b) = shape.as_ball() {
        sphere_dirs().into_iter().map(|d| d * b.radius).collect()
    } else if let Some(c) = shape.as_cuboid() {
        let h = c.half_extents;
        (0..8)
            .map(|i| {
                Vector::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                )
            })
            .collect()
    } else if let Some(c) = shape.as_cylinder() {
        let mut pts = Vec::new();
        for y in [-c.half_height, c.half_height] {
            for i in 0..16 {
                let a = std::f64::consts::PI * i as f64 / 8.0;
                pts.push(Vector::new(c.radius * a.cos(), y, c.radius * a.sin()));
            }
        }
        pts
    } else if let Some(m) = shape.as_trimesh() {
        m.vertices().to_vec()
    } else if let Some(p) = shape.as_convex_polyhedron() {
        p.points().to_vec()
    } else {
        let aabb = shape.compute_local_aabb();
        aabb.vertices().to_vec()
    };
    local.into_iter().map(|p| pose.transform_point(p)).collect()
}

/// Maps source-frame mm to panel pixels.
struct Frame {
    origin_mm: Point2<f64>,
    px_per_mm: f64,
}

impl Frame {
    fn px(&self, p: Point2<f64>) -> (f32, f32) {
        (
            ((p.x - self.origin_mm.x) * self.px_per_mm) as f32,
            ((p.y - self.origin_mm.y) * self.px_per_mm) as f32,
        )
    }
}

fn draw_outline(
    img: &mut RgbImage,
    frame: &Frame,
    view: View,
    pts: &[Vector],
    fill: Option<[u8; 3]>,
    line: [u8; 3],
) {
    let hull = convex_hull_2d(pts.iter().map(|p| view.project(*p)).collect());
    if hull.len() < 3 {
        return;
    }
    let px: Vec<(f32, f32)> = hull.iter().map(|p| frame.px(*p)).collect();
    if let Some(fill) = fill {
        let mut ipts: Vec<Point<i32>> = px
            .iter()
            .map(|&(x, y)| Point::new(x.round() as i32, y.round() as i32))
            .collect();
        ipts.dedup();
        while ipts.len() > 1 && ipts.first() == ipts.last() {
            ipts.pop();
        }
        if ipts.len() >= 3 {
            draw_polygon_mut(img, &ipts, Rgb(fill));
        }
    }
    let fpts: Vec<Point<f32>> = px.iter().map(|&(x, y)| Point::new(x, y)).collect();
    draw_hollow_polygon_mut(img, &fpts, Rgb(line));
}

/// Renders the two views: `arms` are the arm's placements at the drawn waypoints, `cones`
/// the beam cones to outline (usually that of the first waypoint).
pub fn render(
    scene: &Scene,
    body: &RobotBody,
    arms: &[PlacedBody],
    cones: &[BeamCone],
    sdd_mm: f64,
) -> RgbImage {
    // The region of interest: source, detector plane and the arm, plus a border.
    let mut lo = Vector::new(-150.0, -250.0, -350.0);
    let mut hi = Vector::new(150.0, 250.0, sdd_mm + 150.0);
    for placed in arms {
        for aabb in &placed.aabbs {
            lo = lo.min(aabb.mins);
            hi = hi.max(aabb.maxs);
        }
    }
    let border = 100.0;
    lo -= Vector::splat(border);
    hi += Vector::splat(border);
    let (w, h) = (PANEL_PX.0 as f64, PANEL_PX.1 as f64);
    let span_z = hi.z - lo.z;
    let span_v = (hi.y - lo.y).max(hi.x - lo.x);
    let px_per_mm = (w / span_z).min(h / span_v);
    let side = Frame {
        origin_mm: Point2::new(lo.z, lo.y),
        px_per_mm,
    };
    let top = Frame {
        origin_mm: Point2::new(lo.z, -hi.x),
        px_per_mm,
    };
    let mut out = RgbImage::from_pixel(PANEL_PX.0 * 2, PANEL_PX.1, Rgb([255, 255, 255]));
    for (panel, frame, view) in [(0, &side, View::Side), (1, &top, View::Top)] {
        // Each panel is drawn on its own canvas, so shapes are clipped at its edges.
        let mut img = RgbImage::from_pixel(PANEL_PX.0, PANEL_PX.1, Rgb([255, 255, 255]));
        for (name, shape, pose) in scene.solids() {
            // Walls and other large obstacles are outlined only: seen face-on they would
            // cover the whole panel.
            let (fill, line) = match name {
                "source" => (Some([250, 200, 200]), [180, 0, 0]),
                "detector" => (Some([200, 210, 250]), [0, 40, 180]),
                "table" => (Some([225, 205, 175]), [120, 80, 30]),
                _ => (None, [150, 150, 150]),
            };
            draw_outline(
                &mut img,
                frame,
                view,
                &silhouette_points(&**shape, pose),
                fill,
                line,
            );
        }
        for (_, points) in scene.clouds() {
            // Every point would be slow and unreadable for 50k; a stride keeps the shape.
            let stride = (points.len() / 20_000).max(1);
            for p in points.iter().step_by(stride) {
                let (x, y) = frame.px(view.project(Vector::new(p[0], p[1], p[2])));
                if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
                    img.put_pixel(x as u32, y as u32, Rgb([90, 90, 90]));
                }
            }
        }
        for cone in cones {
            let mut pts = vec![Vector::ZERO];
            pts.extend(
                cone.footprint_mm
                    .iter()
                    .map(|p| Vector::new(p.x, p.y, sdd_mm)),
            );
            draw_outline(&mut img, frame, view, &pts, None, [230, 170, 0]);
        }
        for (k, placed) in arms.iter().enumerate() {
            let colour = ARM_COLOURS[k % ARM_COLOURS.len()];
            for i in 0..body.len() {
                let pts = silhouette_points(&**body.shape(i), &placed.poses[i]);
                draw_outline(&mut img, frame, view, &pts, None, colour);
            }
        }
        // The focal spot.
        let (x, y) = frame.px(view.project(Vector::ZERO));
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), 4, Rgb([220, 0, 0]));
        image::imageops::replace(&mut out, &img, panel * PANEL_PX.0 as i64, 0);
    }
    // Panel separator.
    draw_line_segment_mut(
        &mut out,
        (w as f32, 0.0),
        (w as f32, h as f32),
        Rgb([0, 0, 0]),
    );
    out
}

/// The preview of a plan: the arm at up to four evenly spaced waypoints and the beam cone
/// of the first.
pub fn plan_preview(
    plan: &super::planner::Plan,
    robot: &super::planner::PlacedRobot,
    scene: &Scene,
    holder_cylinder_mm: (f64, f64),
) -> crate::Result<RgbImage> {
    let n = plan.waypoints.len();
    let mut picks: Vec<usize> = (0..4.min(n)).map(|k| k * n / 4.min(n).max(1)).collect();
    picks.dedup();
    let arms: Vec<PlacedBody> = picks
        .iter()
        .map(|&k| robot.place(&super::JointVector::from(plan.waypoints[k].joints_rad)))
        .collect();
    let first = crate::geometry::Pose::from_json(&plan.waypoints[0].pose);
    let cone = BeamCone::new(
        &first,
        holder_cylinder_mm.0 / 2.0,
        holder_cylinder_mm.1,
        plan.setup.sdd_mm,
    )?;
    Ok(render(
        scene,
        &robot.body,
        &arms,
        &[cone],
        plan.setup.sdd_mm,
    ))
}
