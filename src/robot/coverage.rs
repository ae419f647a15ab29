//! The sphere of viewing directions a plan covers: what a dark-field user checks before a
//! scan. Each view's beam direction in the holder frame, on two equal-area (Lambert
//! azimuthal) discs — left the hemisphere towards +w (the stem end), right towards −w,
//! both seen from outside with u to the right — as a filled dot in its grasp's colour, or,
//! if no grasp reaches it, a cross in the colour of the reason. Rings mark 30° and 60°
//! from the pole; the disc rim is the equator. The legend row below the discs shows each
//! grasp's dot and each reason's cross in order ([`CoverageLegend`] gives their names, for
//! labels).

use super::planner::Plan;
use crate::geometry::Pose;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_hollow_circle_mut, draw_line_segment_mut};
use nalgebra::Vector3;

/// Colours of the grasps, in `plan.grasps` order (one-grasp plans use the first).
pub const GRASP_COLOURS: [[u8; 3]; 4] =
    [[30, 110, 220], [40, 160, 60], [230, 140, 0], [150, 60, 200]];

/// Classes of reasons a view is not planned, with their colours.
pub const REASON_CLASSES: [(&str, [u8; 3]); 4] = [
    ("beam occluded", [220, 30, 30]),
    ("collision", [0, 0, 0]),
    ("unreachable or joint-limited", [120, 120, 120]),
    ("no joint path", [200, 0, 200]),
];

/// Disc radius and margins (px).
const DISC_PX: i32 = 260;
const MARGIN_PX: i32 = 30;
const LEGEND_PX: i32 = 60;

/// The class (index into [`REASON_CLASSES`]) of a `dropped[].reason`: the first class it
/// names, in the order a grasp's checks run.
pub fn reason_class(reason: &str) -> usize {
    if reason.contains("occluded") {
        0
    } else if reason.contains("collision") {
        1
    } else if reason.contains("no joint path") || reason.contains("can be planned") {
        3
    } else {
        2
    }
}

/// What the legend row shows, left to right: grasp names, then reason classes.
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageLegend {
    /// (grasp name, views planned in it).
    pub grasps: Vec<(String, usize)>,
    /// (reason class, views not planned for it).
    pub unreachable: Vec<(&'static str, usize)>,
}

/// Views per grasp and unplanned views per reason class.
pub fn coverage_legend(plan: &Plan) -> CoverageLegend {
    let names: Vec<String> = if plan.grasps.is_empty() {
        vec!["one grasp".to_string()]
    } else {
        plan.grasps.iter().map(|g| g.name.clone()).collect()
    };
    let grasps = names
        .iter()
        .enumerate()
        .map(|(k, n)| {
            let count = plan
                .waypoints
                .iter()
                .filter(|w| grasp_slot(plan, w.grasp.as_deref()) == k)
                .count();
            (n.clone(), count)
        })
        .collect();
    let unreachable = REASON_CLASSES
        .iter()
        .enumerate()
        .map(|(c, (name, _))| {
            let n = plan
                .dropped
                .iter()
                .filter(|r| reason_class(&r.reason) == c)
                .count();
            (*name, n)
        })
        .collect();
    CoverageLegend {
        grasps,
        unreachable,
    }
}

fn grasp_slot(plan: &Plan, grasp: Option<&str>) -> usize {
    grasp
        .and_then(|g| plan.grasps.iter().position(|x| x.name == g))
        .unwrap_or(0)
}

/// The beam direction through the holder centre, in the holder frame, at `pose`.
pub fn view_direction(pose: &Pose) -> Vector3<f64> {
    let beam = pose.translation_mm().normalize();
    pose.rotation().inverse() * beam
}

/// Image position of direction `d` (holder frame, unit) on the discs.
fn disc_position(d: &Vector3<f64>) -> (f32, f32) {
    let (pole, disc) = if d.z >= 0.0 { (1.0, 0) } else { (-1.0, 1) };
    let theta = (d.z * pole).clamp(-1.0, 1.0).acos();
    let r = DISC_PX as f64 * (theta / 2.0).sin() / std::f64::consts::FRAC_PI_4.sin();
    let phi = d.y.atan2(d.x);
    // Seen from outside: on the −w disc the v axis is mirrored.
    let cx = (MARGIN_PX + DISC_PX + disc * (2 * DISC_PX + MARGIN_PX)) as f64;
    let cy = (MARGIN_PX + DISC_PX) as f64;
    (
        (cx + r * phi.cos()) as f32,
        (cy - pole * r * phi.sin()) as f32,
    )
}

/// Draws the coverage figure of `plan` (module docs).
pub fn coverage_figure(plan: &Plan) -> RgbImage {
    let width = (3 * MARGIN_PX + 4 * DISC_PX) as u32;
    let height = (2 * MARGIN_PX + 2 * DISC_PX + LEGEND_PX) as u32;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let grid = Rgb([190, 190, 190]);
    for disc in 0..2 {
        let centre = (
            MARGIN_PX + DISC_PX + disc * (2 * DISC_PX + MARGIN_PX),
            MARGIN_PX + DISC_PX,
        );
        for ring_deg in [30.0f64, 60.0, 90.0] {
            let r = DISC_PX as f64 * (ring_deg.to_radians() / 2.0).sin()
                / std::f64::consts::FRAC_PI_4.sin();
            draw_hollow_circle_mut(&mut img, centre, r.round() as i32, grid);
        }
        let (cx, cy) = (centre.0 as f32, centre.1 as f32);
        let r = DISC_PX as f32;
        draw_line_segment_mut(&mut img, (cx - r, cy), (cx + r, cy), grid);
        draw_line_segment_mut(&mut img, (cx, cy - r), (cx, cy + r), grid);
    }
    let targets = plan.trajectory.poses();
    for w in &plan.waypoints {
        let (x, y) = disc_position(&view_direction(&Pose::from_json(&w.target)));
        let colour = GRASP_COLOURS[grasp_slot(plan, w.grasp.as_deref()) % GRASP_COLOURS.len()];
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), 6, Rgb(colour));
    }
    for r in &plan.dropped {
        let Some(target) = targets.get(r.index) else {
            continue;
        };
        let (x, y) = disc_position(&view_direction(target));
        draw_cross(&mut img, x, y, REASON_CLASSES[reason_class(&r.reason)].1);
    }
    // Legend: grasp dots, then reason crosses, evenly spaced.
    let legend = coverage_legend(plan);
    let y = (2 * MARGIN_PX + 2 * DISC_PX + LEGEND_PX / 2) as f32;
    let slots = legend.grasps.len() + REASON_CLASSES.len();
    let step = width as f32 / slots as f32;
    for k in 0..legend.grasps.len() {
        let x = step * (k as f32 + 0.5);
        let colour = GRASP_COLOURS[k % GRASP_COLOURS.len()];
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), 9, Rgb(colour));
    }
    for (c, (_, colour)) in REASON_CLASSES.iter().enumerate() {
        let x = step * ((legend.grasps.len() + c) as f32 + 0.5);
        draw_cross(&mut img, x, y, *colour);
    }
    img
}

fn draw_cross(img: &mut RgbImage, x: f32, y: f32, colour: [u8; 3]) {
    for d in [-1.0f32, 0.0, 1.0] {
        draw_line_segment_mut(
            img,
            (x - 6.0 + d, y - 6.0),
            (x + 6.0 + d, y + 6.0),
            Rgb(colour),
        );
        draw_line_segment_mut(
            img,
            (x - 6.0 + d, y + 6.0),
            (x + 6.0 + d, y - 6.0),
            Rgb(colour),
        );
    }
}
