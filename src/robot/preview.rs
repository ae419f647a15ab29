//! A picture of a plan before it runs: orthographic side and top views of the whole lab
//! (source, detector, table, walls, point clouds, the shaded beam cone) and close-ups of
//! the arm, with the arm's links filled and drawn far to near at a few waypoints in
//! distinct colours, labels, a legend and scale bars.
//!
//! Side view: seen from +x, the beam (+z) runs to the right and +y (down, the detector's
//! row direction) points down the image. Top view: seen from above, +z to the right and
//! +x down the image. All panels of a row share one scale.

use super::occlusion::{convex_hull_2d, BeamCone};
use super::scene::{PlacedBody, RobotBody, Scene};
use crate::figure::{
    self, draw_label, draw_text, fill_polygon, scale_bar, Anchor, Colour, Legend, Marker, BLACK,
    SERIES, WHITE,
};
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_hollow_polygon_mut};
use imageproc::point::Point;
use nalgebra::Point2;
use parry3d_f64::math::{Pose as PPose, Vector};
use parry3d_f64::shape::Shape;

/// Width of one panel (px).
const PANEL_W_PX: u32 = 900;
/// Heights of the whole-lab and the close-up rows (px).
const ROW_H_PX: [u32; 2] = [430, 600];
/// Room for the title above the panels (px).
const TITLE_H_PX: u32 = 40;
const TEXT_PX: f32 = 15.0;
/// The beam cone's colour.
const CONE: Colour = [255, 190, 0];
const FOCAL_SPOT: Colour = [220, 0, 0];

/// The two views: (horizontal, vertical) image axes as source-frame coordinates.
#[derive(Clone, Copy)]
enum View {
    /// Seen from +x: z right, y down.
    Side,
    /// Seen from above (−y): z right, x down.
    Top,
}

impl View {
    fn project(self, p: Vector) -> Point2<f64> {
        match self {
            View::Side => Point2::new(p.z, p.y),
            View::Top => Point2::new(p.z, p.x),
        }
    }

    /// How near `p` is to the viewer (larger is nearer): what is drawn last.
    fn nearness(self, p: Vector) -> f64 {
        match self {
            View::Side => p.x,
            View::Top => -p.y,
        }
    }

    fn name(self) -> &'static str {
        match self {
            View::Side => "side view, from +x",
            View::Top => "top view, from above",
        }
    }

    fn axes(self) -> &'static str {
        match self {
            View::Side => "z (beam) →, y (down) ↓",
            View::Top => "z (beam) →, x ↓",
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
    /// The frame that fits the view of the box [lo, hi] centred into a `w` × `h` panel,
    /// at `px_per_mm`.
    fn centred(view: View, lo: Vector, hi: Vector, (w, h): (u32, u32), px_per_mm: f64) -> Frame {
        let (a, b) = (view.project(lo), view.project(hi));
        let centre = Point2::new((a.x + b.x) / 2.0, (a.y + b.y) / 2.0);
        Frame {
            origin_mm: Point2::new(
                centre.x - w as f64 / 2.0 / px_per_mm,
                centre.y - h as f64 / 2.0 / px_per_mm,
            ),
            px_per_mm,
        }
    }

    /// The largest scale at which both views of [lo, hi] fit a `w` × `h` panel.
    fn fitting_scale(lo: Vector, hi: Vector, (w, h): (u32, u32)) -> f64 {
        let span = hi - lo;
        let across = span.z;
        let down = span.y.max(span.x);
        (w as f64 / across).min(h as f64 / down)
    }

    fn px(&self, p: Point2<f64>) -> (f32, f32) {
        (
            ((p.x - self.origin_mm.x) * self.px_per_mm) as f32,
            ((p.y - self.origin_mm.y) * self.px_per_mm) as f32,
        )
    }
}

/// The outline of `pts` seen in `view`, in panel pixels (convex hull).
fn outline_px(frame: &Frame, view: View, pts: &[Vector]) -> Vec<(f32, f32)> {
    let hull = convex_hull_2d(pts.iter().map(|p| view.project(*p)).collect());
    hull.iter().map(|p| frame.px(*p)).collect()
}

/// Fills (translucent, with `fill`) and outlines a silhouette.
fn draw_silhouette(
    img: &mut RgbImage,
    px: &[(f32, f32)],
    fill: Option<(Colour, f32)>,
    line: Colour,
) {
    if px.len() < 3 {
        return;
    }
    if let Some((colour, alpha)) = fill {
        fill_polygon(img, px, colour, alpha);
    }
    let pts: Vec<Point<f32>> = px.iter().map(|&(x, y)| Point::new(x, y)).collect();
    draw_hollow_polygon_mut(img, &pts, Rgb(line));
}

/// Darker shade of a colour for outlines.
fn darker(c: Colour) -> Colour {
    c.map(|v| (v as f32 * 0.6) as u8)
}

/// What the preview shows: the scene, the arm at the drawn waypoints, the beam cones.
pub struct PreviewScene<'a> {
    /// The lab.
    pub scene: &'a Scene,
    /// The robot's collision body.
    pub body: &'a RobotBody,
    /// The arm's placements at the drawn waypoints.
    pub arms: &'a [PlacedBody],
    /// Legend text of each drawn waypoint.
    pub arm_labels: &'a [String],
    /// Beam cones to shade (usually that of the first drawn waypoint).
    pub cones: &'a [BeamCone],
    /// Source–detector distance (mm).
    pub sdd_mm: f64,
}

/// Draws one panel of `view` through `frame`; `overview` says which row it is.
fn draw_panel(
    p: &PreviewScene,
    view: View,
    frame: &Frame,
    size: (u32, u32),
    overview: bool,
) -> RgbImage {
    let mut img = RgbImage::from_pixel(size.0, size.1, Rgb(WHITE));
    let mut labels: Vec<(String, (f32, f32))> = Vec::new();
    for (name, shape, pose) in p.scene.solids() {
        // Walls and other large obstacles are outlined only: seen face-on they would
        // cover the whole panel.
        let (fill, line, label) = match name {
            "source" => (Some(([250, 190, 190], 1.0)), [180, 0, 0], "X-ray source"),
            "detector" => (Some(([190, 205, 250], 1.0)), [0, 40, 180], "detector"),
            "table" => (Some(([225, 205, 175], 1.0)), [120, 80, 30], "table"),
            other => (None, [150, 150, 150], other),
        };
        let px = outline_px(frame, view, &silhouette_points(&**shape, pose));
        draw_silhouette(&mut img, &px, fill, line);
        if let Some(top) = label_point(&px, size) {
            labels.push((label.to_string(), top));
        }
    }
    for (_, points) in p.scene.clouds() {
        // Every point would be slow and unreadable for 50k; a stride keeps the shape.
        let stride = (points.len() / 20_000).max(1);
        for q in points.iter().step_by(stride) {
            let (x, y) = frame.px(view.project(Vector::new(q[0], q[1], q[2])));
            figure::blend_pixel(&mut img, x as i32, y as i32, [90, 90, 90], 1.0);
        }
    }
    for cone in p.cones {
        let mut pts = vec![Vector::ZERO];
        pts.extend(
            cone.footprint_mm
                .iter()
                .map(|q| Vector::new(q.x, q.y, p.sdd_mm)),
        );
        let px = outline_px(frame, view, &pts);
        draw_silhouette(&mut img, &px, Some((CONE, 0.3)), [200, 140, 0]);
    }
    // Every link of every drawn arm, far to near, so nearer links cover farther ones.
    let mut links: Vec<(f64, usize, usize)> = Vec::new();
    for (k, placed) in p.arms.iter().enumerate() {
        for i in 0..p.body.len() {
            let centre = placed.aabbs[i].center();
            links.push((view.nearness(centre), k, i));
        }
    }
    links.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, k, i) in links {
        let colour = SERIES[k % SERIES.len()];
        let pts = silhouette_points(&**p.body.shape(i), &p.arms[k].poses[i]);
        draw_silhouette(
            &mut img,
            &outline_px(frame, view, &pts),
            Some((colour, 0.55)),
            darker(colour),
        );
    }
    let (x, y) = frame.px(view.project(Vector::ZERO));
    draw_filled_circle_mut(&mut img, (x as i32, y as i32), 4, Rgb(FOCAL_SPOT));
    for (text, (x, y)) in labels {
        let at = (x as i32, y as i32 - 3);
        let size = TEXT_PX - 1.0;
        draw_label(
            &mut img,
            &text,
            at,
            Anchor::BottomCentre,
            size,
            BLACK,
            WHITE,
            0.75,
        );
    }
    let what = if overview {
        "whole lab"
    } else {
        "close-up of the arm"
    };
    draw_text(
        &mut img,
        &format!("{} — {what}", view.name()),
        (8, 6),
        Anchor::TopLeft,
        TEXT_PX + 1.0,
        BLACK,
    );
    draw_text(
        &mut img,
        view.axes(),
        (8, size.1 as i32 - 8),
        Anchor::BottomLeft,
        TEXT_PX - 1.0,
        BLACK,
    );
    let bar_at = (size.0 as i32 - 20 - (size.0 / 5) as i32, size.1 as i32 - 14);
    scale_bar(
        &mut img,
        bar_at,
        frame.px_per_mm,
        size.0 / 5,
        TEXT_PX - 1.0,
        BLACK,
    );
    img
}

/// Where to label a silhouette: the middle of its top edge, if the shape is in the
/// panel and smaller than it (walls seen face-on are not labelled).
fn label_point(px: &[(f32, f32)], (w, h): (u32, u32)) -> Option<(f32, f32)> {
    if px.len() < 3 {
        return None;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for &(x, y) in px {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let inside = x0 >= 0.0 && x1 <= w as f32 && y0 >= 48.0 && y1 <= h as f32;
    inside.then_some(((x0 + x1) / 2.0, y0))
}

/// Renders the preview: a title, the whole lab (side and top) and close-ups of the arm
/// (side and top), with a legend of the drawn waypoints.
pub fn render(p: &PreviewScene, title: &str) -> RgbImage {
    // The whole lab: source, detector plane and the arm, plus a border.
    let mut lo = Vector::new(-150.0, -250.0, -350.0);
    let mut hi = Vector::new(150.0, 250.0, p.sdd_mm + 150.0);
    let (mut arm_lo, mut arm_hi) = (Vector::splat(f64::MAX), Vector::splat(f64::MIN));
    for placed in p.arms {
        for aabb in &placed.aabbs {
            (arm_lo, arm_hi) = (arm_lo.min(aabb.mins), arm_hi.max(aabb.maxs));
        }
    }
    if p.arms.is_empty() {
        (arm_lo, arm_hi) = (Vector::splat(-300.0), Vector::splat(300.0));
    }
    (lo, hi) = (
        lo.min(arm_lo) - Vector::splat(100.0),
        hi.max(arm_hi) + Vector::splat(100.0),
    );
    let (arm_lo, arm_hi) = (arm_lo - Vector::splat(60.0), arm_hi + Vector::splat(60.0));
    let mut legend = Legend::new(TEXT_PX - 1.0);
    for (k, label) in p.arm_labels.iter().enumerate() {
        legend = legend.entry(Marker::Patch, SERIES[k % SERIES.len()], label.as_str());
    }
    let cone_label = "X-ray cone to the holder's detector footprint";
    legend = legend.entry(Marker::Patch, CONE, cone_label).entry(
        Marker::Dot,
        FOCAL_SPOT,
        "focal spot (source-frame origin)",
    );
    let width = 2 * PANEL_W_PX;
    let panels_h = TITLE_H_PX + ROW_H_PX[0] + ROW_H_PX[1];
    let height = panels_h + legend.size().1 + 16;
    let mut out = RgbImage::from_pixel(width, height, Rgb(WHITE));
    draw_text(&mut out, title, (10, 9), Anchor::TopLeft, 19.0, BLACK);
    let mut y = TITLE_H_PX;
    for (row, (lo, hi)) in [(lo, hi), (arm_lo, arm_hi)].into_iter().enumerate() {
        let size = (PANEL_W_PX, ROW_H_PX[row]);
        let scale = Frame::fitting_scale(lo, hi, (size.0 - 20, size.1 - 60));
        for (col, view) in [View::Side, View::Top].into_iter().enumerate() {
            let frame = Frame::centred(view, lo, hi, size, scale);
            let panel = draw_panel(p, view, &frame, size, row == 0);
            image::imageops::replace(&mut out, &panel, (col as u32 * PANEL_W_PX) as i64, y as i64);
        }
        y += ROW_H_PX[row];
    }
    let grey = [90, 90, 90];
    for x in [PANEL_W_PX - 1, PANEL_W_PX] {
        let (top, bottom) = (TITLE_H_PX as f32, panels_h as f32);
        figure::draw_line(&mut out, (x as f32, top), (x as f32, bottom), grey, 1, None);
    }
    for y in [TITLE_H_PX, TITLE_H_PX + ROW_H_PX[0], panels_h] {
        figure::draw_line(
            &mut out,
            (0.0, y as f32),
            (width as f32, y as f32),
            grey,
            1,
            None,
        );
    }
    legend.draw(&mut out, (10, panels_h as i32 + 8));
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
    if n == 0 {
        return Err(crate::Error::Invalid(
            "the plan has no waypoints to preview".into(),
        ));
    }
    let mut picks: Vec<usize> = (0..4.min(n)).map(|k| k * n / 4.min(n).max(1)).collect();
    picks.dedup();
    let arms: Vec<PlacedBody> = picks
        .iter()
        .map(|&k| robot.place(&super::JointVector::from(plan.waypoints[k].joints_rad)))
        .collect();
    let labels: Vec<String> = picks
        .iter()
        .map(|&k| {
            let w = &plan.waypoints[k];
            format!(
                "waypoint {} (planned {} of {n}), clearance {:.0} mm",
                w.index,
                k + 1,
                w.clearance_mm
            )
        })
        .collect();
    let first = crate::geometry::Pose::from_json(&plan.waypoints[0].pose);
    let cone = BeamCone::new(
        &first,
        holder_cylinder_mm.0 / 2.0,
        holder_cylinder_mm.1,
        plan.setup.sdd_mm,
    )?;
    let s = &plan.summary;
    let title = format!(
        "Plan preview: {} of {} waypoints ({}), motion {:.1} s, min clearance {:.1} mm ({}) at waypoint {}",
        s.planned_waypoints,
        s.trajectory_waypoints,
        plan.trajectory.kind(),
        s.motion_time_s,
        s.min_clearance_mm,
        s.min_clearance_between,
        s.min_clearance_index
    );
    let preview = PreviewScene {
        scene,
        body: &robot.body,
        arms: &arms,
        arm_labels: &labels,
        cones: &[cone],
        sdd_mm: plan.setup.sdd_mm,
    };
    Ok(render(&preview, &title))
}
