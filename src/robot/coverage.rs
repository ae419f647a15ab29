//! The sphere of viewing directions a plan covers: what a dark-field user checks before a
//! scan. Each view's beam direction in the holder frame, on two equal-area (Lambert
//! azimuthal) discs — left the hemisphere towards +w (the stem end), right towards −w,
//! both seen from outside with u to the right, each captioned with its half and its u and
//! v axes — as a filled dot in its grasp's colour, or, if no grasp reaches it, a cross in
//! the colour of the reason. Rings mark 30° and 60° from the pole; the disc rim is the
//! equator. A title gives the planned and trajectory views and the grasps; two legends
//! below the discs name each grasp and each reason with its view count ([`CoverageLegend`]
//! gives the names and counts).

use super::planner::Plan;
use crate::figure::{draw_text, text_size, Anchor, Legend, Marker, Rect, BLACK, GREY};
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

/// Layout (px): disc radius, outer margin, gap between the discs, and the tops of the
/// discs and of the legends (title, subtitle and disc captions sit above the discs).
const DISC_PX: i32 = 260;
const MARGIN_PX: i32 = 40;
const GAP_PX: i32 = 70;
const DISC_TOP_PX: i32 = 136;
const LEGEND_TOP_PX: i32 = DISC_TOP_PX + 2 * DISC_PX + 36;
/// Rings drawn, in degrees from the pole (90° is the rim, the equator).
const RINGS_DEG: [f64; 3] = [30.0, 60.0, 90.0];
/// Text sizes (px).
const TITLE_TEXT_PX: f32 = 22.0;
const TEXT_PX: f32 = 15.0;
const SMALL_TEXT_PX: f32 = 13.0;
/// Radius of a planned view's dot (px).
const DOT_PX: i32 = 6;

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

/// Centre (px) of disc 0 (+w) or 1 (−w).
fn disc_centre(disc: i32) -> (i32, i32) {
    (
        MARGIN_PX + DISC_PX + disc * (2 * DISC_PX + GAP_PX),
        DISC_TOP_PX + DISC_PX,
    )
}

/// Radius (px) of the ring `polar_deg` from the pole (90° is the rim, the equator).
fn ring_px(polar_deg: f64) -> f64 {
    DISC_PX as f64 * (polar_deg.to_radians() / 2.0).sin() / std::f64::consts::FRAC_PI_4.sin()
}

/// Image position of direction `d` (holder frame, unit) on the discs.
fn disc_position(d: &Vector3<f64>) -> (f32, f32) {
    let (pole, disc) = if d.z >= 0.0 { (1.0, 0) } else { (-1.0, 1) };
    let theta = (d.z * pole).clamp(-1.0, 1.0).acos().to_degrees();
    let r = ring_px(theta);
    let phi = d.y.atan2(d.x);
    // Seen from outside: on the −w disc the v axis is mirrored.
    let (cx, cy) = disc_centre(disc);
    (
        (cx as f64 + r * phi.cos()) as f32,
        (cy as f64 - pole * r * phi.sin()) as f32,
    )
}

/// Where the coverage figure's text went: for callers that add to the figure, and for
/// checking that every label is inked where it should be.
#[derive(Debug, Clone)]
pub struct CoverageLayout {
    /// The title line.
    pub title: Rect,
    /// Each disc's caption naming its hemisphere (+w, −w).
    pub captions: [Rect; 2],
    /// The grasp legend and the unreachable-reason legend, as drawn.
    pub legends: [(Legend, Rect); 2],
}

/// Draws the coverage figure of `plan` (module docs).
pub fn coverage_figure(plan: &Plan) -> RgbImage {
    coverage_figure_with_layout(plan).0
}

/// The coverage figure of `plan` and where its text went.
pub fn coverage_figure_with_layout(plan: &Plan) -> (RgbImage, CoverageLayout) {
    let legend = coverage_legend(plan);
    let [grasp_legend, reason_legend] = legends(plan, &legend);
    let legend_h = grasp_legend.size().1.max(reason_legend.size().1) as i32;
    let width = (2 * MARGIN_PX + 4 * DISC_PX + GAP_PX) as u32;
    let height = (LEGEND_TOP_PX + 24 + legend_h + 16) as u32;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let title = draw_text(
        &mut img,
        &title(plan, &legend),
        (MARGIN_PX, 10),
        Anchor::TopLeft,
        TITLE_TEXT_PX,
        BLACK,
    );
    let explanations = [
        "Each view's beam direction in the holder frame (u, v, w), on an equal-area (Lambert) \
         projection of each half of the sphere, both seen from outside with +u to the right.",
        "Rings: 30° and 60° from the pole; rim: the equator (w = 0). Dot: planned, in its \
         grasp's colour. Cross: no grasp reaches the view, in the colour of the reason.",
    ];
    for (k, line) in explanations.iter().enumerate() {
        let at = (MARGIN_PX, 44 + 19 * k as i32);
        draw_text(&mut img, line, at, Anchor::TopLeft, SMALL_TEXT_PX, GREY);
    }
    let captions = [0, 1].map(|disc| draw_disc_grid(&mut img, disc));
    let marks = view_marks(plan);
    let positions: Vec<(f32, f32)> = marks.iter().map(|m| m.0).collect();
    draw_ring_labels(&mut img, &positions);
    for (at, marker, colour) in marks {
        draw_view_mark(&mut img, at, marker, colour);
    }
    let x_right = disc_centre(1).0 - DISC_PX;
    let grasps_heading = format!("Planned: {}, by grasp", views(plan.waypoints.len()));
    let reasons_heading = format!("Not planned: {}, by reason", views(plan.dropped.len()));
    let grasp_rect = draw_legend(&mut img, &grasps_heading, &grasp_legend, MARGIN_PX);
    let reason_rect = draw_legend(&mut img, &reasons_heading, &reason_legend, x_right);
    // The legend's own markers are smaller than the discs'; draw the discs' symbols
    // over them so each entry shows exactly what the discs show.
    for k in 0..legend.grasps.len() {
        let (x, y) = grasp_legend.marker_centre(grasp_rect, k);
        let colour = GRASP_COLOURS[k % GRASP_COLOURS.len()];
        draw_view_mark(&mut img, (x as f32, y as f32), Marker::Dot, colour);
    }
    for (c, (_, colour)) in REASON_CLASSES.iter().enumerate() {
        let (x, y) = reason_legend.marker_centre(reason_rect, c);
        draw_view_mark(&mut img, (x as f32, y as f32), Marker::XMark, *colour);
    }
    let legends = [(grasp_legend, grasp_rect), (reason_legend, reason_rect)];
    let layout = CoverageLayout {
        title,
        captions,
        legends,
    };
    (img, layout)
}

/// "Viewing directions: N of M planned over K grasps".
fn title(plan: &Plan, legend: &CoverageLegend) -> String {
    let grasps = legend.grasps.len();
    format!(
        "Viewing directions: {} of {} planned over {grasps} grasp{}",
        plan.waypoints.len(),
        plan.summary.trajectory_waypoints,
        if grasps == 1 { "" } else { "s" },
    )
}

/// "1 view", "12 views".
fn views(n: usize) -> String {
    format!("{n} view{}", if n == 1 { "" } else { "s" })
}

/// The grasp legend (each grasp's colour, name and views) and the reason legend (each
/// reason's colour and unplanned views).
fn legends(plan: &Plan, legend: &CoverageLegend) -> [Legend; 2] {
    let mut grasps = Legend::new(TEXT_PX);
    for (k, (name, n)) in legend.grasps.iter().enumerate() {
        // A one-grasp plan has no grasp names, only the setup's mount.
        let label = if plan.grasps.is_empty() {
            format!("{name}: {}", views(*n))
        } else {
            format!("grasp \"{name}\": {}", views(*n))
        };
        grasps = grasps.entry(Marker::Dot, GRASP_COLOURS[k % GRASP_COLOURS.len()], label);
    }
    let mut reasons = Legend::new(TEXT_PX);
    for ((name, n), (_, colour)) in legend.unreachable.iter().zip(REASON_CLASSES) {
        reasons = reasons.entry(Marker::XMark, colour, format!("{name}: {}", views(*n)));
    }
    [grasps, reasons]
}

/// Draws `heading` and `legend` under it, left edge at `x`, below the discs; returns the
/// legend's box.
fn draw_legend(img: &mut RgbImage, heading: &str, legend: &Legend, x: i32) -> Rect {
    draw_text(
        img,
        heading,
        (x, LEGEND_TOP_PX),
        Anchor::TopLeft,
        TEXT_PX,
        BLACK,
    );
    legend.draw(img, (x, LEGEND_TOP_PX + 24))
}

/// Draws disc `disc`'s rings, axes and their labels, and its caption above it; returns the
/// caption's box.
fn draw_disc_grid(img: &mut RgbImage, disc: i32) -> Rect {
    let grid = Rgb([190, 190, 190]);
    let centre = disc_centre(disc);
    let (cx, cy) = (centre.0 as f32, centre.1 as f32);
    for ring_deg in RINGS_DEG {
        draw_hollow_circle_mut(img, centre, ring_px(ring_deg).round() as i32, grid);
    }
    let r = DISC_PX as f32;
    draw_line_segment_mut(img, (cx - r, cy), (cx + r, cy), grid);
    draw_line_segment_mut(img, (cx, cy - r), (cx, cy + r), grid);
    let right = (centre.0 + DISC_PX + 4, centre.1);
    draw_text(img, "+u", right, Anchor::Left, TEXT_PX, BLACK);
    // Seen from outside with +u to the right, +v points up on the +w half, down on −w.
    let (v_at, v_anchor) = if disc == 0 {
        ((centre.0, DISC_TOP_PX - 3), Anchor::BottomCentre)
    } else {
        ((centre.0, DISC_TOP_PX + 2 * DISC_PX + 3), Anchor::TopCentre)
    };
    draw_text(img, "+v", v_at, v_anchor, TEXT_PX, BLACK);
    let caption = if disc == 0 {
        "+w half (towards the stem end), +w pole at the centre"
    } else {
        "−w half (away from the stem end), −w pole at the centre"
    };
    let at = (centre.0, DISC_TOP_PX - 46);
    draw_text(img, caption, at, Anchor::TopCentre, TEXT_PX, BLACK)
}

/// Labels each ring of each disc with its angle from the pole, at the spot off the axes
/// that the fewest views cover (the first such spot, so the figure is deterministic). Drawn under the views: a view is
/// never hidden by a label (the subtitle names the rings too).
fn draw_ring_labels(img: &mut RgbImage, views: &[(f32, f32)]) {
    let covering = |rect: Rect| {
        let pad = DOT_PX as f32;
        views
            .iter()
            .filter(|(x, y)| {
                *x > rect.x as f32 - pad
                    && *x < rect.right() as f32 + pad
                    && *y > rect.y as f32 - pad
                    && *y < rect.bottom() as f32 + pad
            })
            .count()
    };
    // Candidate spots: 20°…70° into each quadrant, just outside the ring.
    let spots: Vec<(f64, Anchor)> = [
        (Anchor::BottomRight, 180.0),
        (Anchor::BottomLeft, 90.0),
        (Anchor::TopRight, 270.0),
        (Anchor::TopLeft, 0.0),
    ]
    .into_iter()
    .flat_map(|(anchor, from_deg)| (2..=7).map(move |k| (from_deg - 10.0 * k as f64, anchor)))
    .collect();
    for disc in 0..2 {
        let centre = disc_centre(disc);
        for ring_deg in RINGS_DEG {
            let label = format!("{ring_deg}°");
            let (w, h) = text_size(SMALL_TEXT_PX, &label);
            let r = ring_px(ring_deg);
            let (_, at, anchor) = spots
                .iter()
                .map(|&(angle_deg, anchor)| {
                    let (sin, cos) = angle_deg.to_radians().sin_cos();
                    let at = (
                        centre.0 + (r * cos).round() as i32,
                        centre.1 - (r * sin).round() as i32,
                    );
                    let (x, y) = anchor.top_left(at.0, at.1, w, h);
                    (covering(Rect::new(x, y, w, h)), at, anchor)
                })
                .min_by_key(|p| p.0)
                .expect("candidate spots");
            draw_text(img, &label, at, anchor, SMALL_TEXT_PX, GREY);
        }
    }
}

/// Where each view goes on the discs and how it is drawn: planned ones as a dot in
/// their grasp's colour, unplanned ones as a cross in their reason's colour.
fn view_marks(plan: &Plan) -> Vec<((f32, f32), Marker, [u8; 3])> {
    let targets = plan.trajectory.poses();
    let planned = plan.waypoints.iter().map(|w| {
        let at = disc_position(&view_direction(&Pose::from_json(&w.target)));
        let colour = GRASP_COLOURS[grasp_slot(plan, w.grasp.as_deref()) % GRASP_COLOURS.len()];
        (at, Marker::Dot, colour)
    });
    let unplanned = plan.dropped.iter().filter_map(|r| {
        let at = disc_position(&view_direction(targets.get(r.index)?));
        Some((at, Marker::XMark, REASON_CLASSES[reason_class(&r.reason)].1))
    });
    planned.chain(unplanned).collect()
}

fn draw_view_mark(img: &mut RgbImage, (x, y): (f32, f32), marker: Marker, colour: [u8; 3]) {
    if marker == Marker::Dot {
        draw_filled_circle_mut(img, (x as i32, y as i32), DOT_PX, Rgb(colour));
    } else {
        draw_cross(img, x, y, colour);
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Setup;
    use crate::holder::Grasp;
    use crate::robot::planner::{PlanSummary, PlannedWaypoint, Rejection};
    use crate::robot::trajectory::Trajectory;

    /// 24 sphere views: even ones planned, alternately in grasps "stem" and "side"; odd
    /// ones unplanned, alternately occluded and colliding.
    fn small_plan() -> Plan {
        let trajectory = Trajectory::Sphere {
            count: 24,
            grasp_direction: [0.0, -1.0, 0.0],
            isocentre_mm: crate::robot::trajectory::DEFAULT_ISOCENTRE_MM,
        };
        let poses = trajectory.poses();
        let grasp = |name: &str| Grasp {
            name: name.to_string(),
            holder_in_flange: Pose::identity().to_json(),
            grip: None,
        };
        let waypoints = (0..poses.len())
            .step_by(2)
            .map(|i| PlannedWaypoint {
                index: i,
                joints_rad: [0.0; 7],
                target: poses[i].to_json(),
                pose: poses[i].to_json(),
                clearance_mm: 50.0,
                clearance_link: "link7".into(),
                clearance_obstacle: "tube".into(),
                self_clearance_mm: 50.0,
                grasp: Some(if i % 4 == 0 { "stem" } else { "side" }.to_string()),
            })
            .collect();
        let dropped = (1..poses.len())
            .step_by(2)
            .map(|i| Rejection {
                index: i,
                reason: if i % 4 == 1 {
                    "beam occluded by the arm"
                } else {
                    "collision: link5 / tube"
                }
                .to_string(),
            })
            .collect();
        Plan {
            format: "robct-plan".into(),
            setup: Setup::paper(),
            margin_mm: 10.0,
            summary: PlanSummary {
                trajectory_waypoints: poses.len(),
                planned_waypoints: poses.len() / 2,
                min_clearance_mm: 50.0,
                min_clearance_between: "link7 / tube".into(),
                min_clearance_index: 0,
                motion_time_s: 1.0,
                rrt_segments: 0,
                reconfigurations: 0,
            },
            trajectory,
            waypoints,
            segments: Vec::new(),
            dropped,
            grasps: vec![grasp("stem"), grasp("side")],
            passes: Vec::new(),
        }
    }

    fn is_ink(p: &Rgb<u8>) -> bool {
        p.0.iter().all(|&c| c < 110)
    }

    /// Dark pixels in `rect`, and the columns they span.
    fn ink_in(img: &RgbImage, rect: Rect) -> (usize, u32) {
        let cols: Vec<i32> = (rect.y..rect.bottom())
            .flat_map(|y| (rect.x..rect.right()).map(move |x| (x, y)))
            .filter(|&(x, y)| is_ink(img.get_pixel(x as u32, y as u32)))
            .map(|(x, _)| x)
            .collect();
        let span = cols.iter().max().zip(cols.iter().min()).map(|(a, b)| a - b);
        (cols.len(), span.unwrap_or(0) as u32)
    }

    fn overlap(a: Rect, b: Rect) -> bool {
        a.x < b.right() && b.x < a.right() && a.y < b.bottom() && b.y < a.bottom()
    }

    /// The title (with the plan's counts), each disc's hemisphere caption and every legend
    /// row's label are inked where the layout says, inside the image, clear of the discs
    /// and of each other; and the figure is the same when drawn twice.
    #[test]
    fn coverage_figure_is_labelled() {
        let plan = small_plan();
        let (img, layout) = coverage_figure_with_layout(&plan);
        let title = "Viewing directions: 12 of 24 planned over 2 grasps";
        assert_eq!(
            (layout.title.w, layout.title.h),
            text_size(TITLE_TEXT_PX, title)
        );
        let (ink, span) = ink_in(&img, layout.title);
        assert!(
            ink > 300 && span as f64 > 0.9 * layout.title.w as f64,
            "title: {ink} px over {span}"
        );
        for (disc, caption) in layout.captions.iter().enumerate() {
            let (ink, span) = ink_in(&img, *caption);
            assert!(
                ink > 100 && span as f64 > 0.9 * caption.w as f64,
                "caption {disc}: {ink} px over {span}"
            );
            let centre = disc_centre(disc as i32);
            assert!((caption.x + caption.w as i32 / 2 - centre.0).abs() <= 1);
            assert!(caption.bottom() < DISC_TOP_PX - 16, "{caption:?}");
        }
        let discs = [0, 1].map(|d| {
            let (cx, cy) = disc_centre(d);
            let side = 2 * DISC_PX as u32;
            Rect::new(cx - DISC_PX, cy - DISC_PX, side, side)
        });
        let mut boxes = vec![layout.title, layout.captions[0], layout.captions[1]];
        let rows = [
            ("stem", GRASP_COLOURS[0]),
            ("side", GRASP_COLOURS[1]),
            ("occluded", REASON_CLASSES[0].1),
            ("collision", REASON_CLASSES[1].1),
        ];
        for (k, (what, colour)) in rows.iter().enumerate() {
            let (legend, rect) = &layout.legends[k / 2];
            let (x, y) = legend.marker_centre(*rect, k % 2);
            assert_eq!(img.get_pixel(x as u32, y as u32).0, *colour, "{what}");
            let label = Rect::new(x + 16, y - 4, (rect.right() - x - 18) as u32, 8);
            assert!(ink_in(&img, label).0 > 10, "{what}: no label ink");
        }
        boxes.extend(layout.legends.iter().map(|l| l.1));
        let image = Rect::new(0, 0, img.width(), img.height());
        for (k, b) in boxes.iter().enumerate() {
            assert!(
                image.contains(b.x, b.y) && image.contains(b.right() - 1, b.bottom() - 1),
                "{b:?} leaves the image"
            );
            assert!(discs.iter().all(|d| !overlap(*b, *d)), "{b:?} over a disc");
            assert!(
                boxes[..k].iter().all(|o| !overlap(*b, *o)),
                "{b:?} overlaps"
            );
        }
        assert_eq!(coverage_figure(&plan), img);
    }
}
