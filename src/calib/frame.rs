//! One frame from line integrals to pose: detection, then the pose fit.

use super::camera::Camera;
use super::detect::refine_detection;
use super::detect::{detect_spheres, DetectOptions, Detections, Region};
use super::fit::{fit_frame, fit_spheres, Cost, FitOptions, FrameFit, HolderModel};
use super::tube::{Tube, TubeView};
use crate::geometry::Image;
use crate::geometry::Pose;
use crate::holder::{fit_helix, Holder};

impl HolderModel {
    /// The model of `holder`: its sphere centres and the helix fitted through them.
    pub fn new(holder: &Holder) -> Self {
        let spheres_mm = holder.sphere_centres();
        HolderModel {
            helix: fit_helix(&spheres_mm).ok().map(|f| f.helix),
            spheres_mm,
            sphere_radius_mm: holder.sphere_radius_mm(),
            tube: Some(Tube {
                inner_radius_mm: holder.cylinder.inner_diameter_mm / 2.0,
                outer_radius_mm: holder.cylinder.outer_diameter_mm / 2.0,
                half_height_mm: holder.cylinder.height_mm / 2.0,
            }),
        }
    }
}

/// Options of a frame's calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameOptions {
    /// Apply the paper's 5 × 5 median before detection.
    pub median: bool,
    /// After a first pose fit, refit the matched spheres with the projected tube as a
    /// known background and fit the pose again (sphere cost only).
    pub tube_refinement: bool,
    /// The pose fit.
    pub fit: FitOptions,
}

impl Default for FrameOptions {
    fn default() -> Self {
        FrameOptions {
            median: false,
            tube_refinement: true,
            fit: FitOptions::default(),
        }
    }
}

/// Rays per pixel axis for the tube background (its inner tangent is a square-root ridge).
const TUBE_SAMPLES: usize = 4;

/// Detects the spheres of one line-integral frame and fits its pose from `nominal`.
pub fn calibrate_frame(
    line_integrals: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    options: &FrameOptions,
) -> (Detections, FrameFit) {
    let mut detections = detect_frame(line_integrals, camera, holder, nominal, options.median);
    let fit = fit_detections(
        line_integrals,
        camera,
        holder,
        nominal,
        &mut detections,
        options,
    );
    (detections, fit)
}

/// The pose fit of a frame's detections; with tube refinement, the matched detections
/// are refitted over the projected tube and replaced in `detections`.
pub fn fit_detections(
    line_integrals: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    detections: &mut Detections,
    options: &FrameOptions,
) -> FrameFit {
    let fit = fit_frame(camera, holder, nominal, &detections.spheres, &options.fit);
    let refine = options.tube_refinement && options.fit.cost == Cost::Spheres;
    let (Some(tube), true, false) = (holder.tube, refine, fit.matches.is_empty()) else {
        return fit;
    };
    let pose = fit.fitted;
    let r0 = expected_radius_px(camera, holder, nominal);
    let positions: Vec<(usize, usize)> = detections
        .spheres
        .iter()
        .map(|d| {
            (
                d.col.round().max(0.0) as usize,
                d.row.round().max(0.0) as usize,
            )
        })
        .collect();
    let view = TubeView::new(tube, camera, &pose);
    for &(_, j) in &fit.matches {
        let d = detections.spheres[j];
        let known = WindowTube::new(&view, d.col.round() as isize, d.row.round() as isize, r0);
        let known = |c: usize, r: usize| known.at(c, r);
        let others: Vec<(usize, usize)> = positions
            .iter()
            .enumerate()
            .filter(|&(k, p)| {
                k != j && (p.0 as f64 - d.col).abs() < 12.0 && (p.1 as f64 - d.row).abs() < 12.0
            })
            .map(|(_, p)| *p)
            .collect();
        if let Some(refined) = refine_detection(
            line_integrals,
            &d,
            r0,
            &others,
            detections.noise_sigma,
            &known,
        ) {
            detections.spheres[j] = refined;
        }
    }
    fit_spheres(
        camera,
        holder,
        nominal,
        &detections.spheres,
        &options.fit,
        Some(&pose),
    )
}

/// The tube over one fit window: one ray per pixel where the chord is smooth, and
/// [`TUBE_SAMPLES`]² rays where its discrete Laplacian shows a ridge or an edge (the
/// centre value of a smooth pixel differs from its average by ~Laplacian / 24).
struct WindowTube<'a> {
    view: &'a TubeView<'a>,
    origin: (isize, isize),
    size: usize,
    centre_values: Vec<f64>,
}

/// Laplacian (mm of chord) below which one ray per pixel is exact enough.
const SMOOTH_LAPLACIAN_MM: f64 = 0.01;

impl<'a> WindowTube<'a> {
    fn new(view: &'a TubeView<'a>, col: isize, row: isize, r0: f64) -> Self {
        // One pixel wider than the fit window, so every window pixel has neighbours.
        let half = (r0 + 2.5).ceil() as isize + 1;
        let size = (2 * half + 1) as usize;
        let origin = (col - half, row - half);
        let centre_values = (0..size * size)
            .map(|k| {
                let c = origin.0 + (k % size) as isize;
                let r = origin.1 + (k / size) as isize;
                view.pixel_chord_mm(c as f64, r as f64, 1)
            })
            .collect();
        WindowTube {
            view,
            origin,
            size,
            centre_values,
        }
    }

    fn at(&self, c: usize, r: usize) -> f64 {
        let i = c as isize - self.origin.0;
        let j = r as isize - self.origin.1;
        let n = self.size as isize;
        if i >= 1 && j >= 1 && i < n - 1 && j < n - 1 {
            let v = |a: isize, b: isize| self.centre_values[(b * n + a) as usize];
            let laplacian = v(i - 1, j) + v(i + 1, j) + v(i, j - 1) + v(i, j + 1) - 4.0 * v(i, j);
            if laplacian.abs() < SMOOTH_LAPLACIAN_MM {
                return v(i, j);
            }
        }
        self.view.pixel_chord_mm(c as f64, r as f64, TUBE_SAMPLES)
    }
}

fn expected_radius_px(camera: &Camera, holder: &HolderModel, nominal: &Pose) -> f64 {
    holder.sphere_radius_mm * camera.px_per_mm_at(nominal.translation_mm().z.max(1.0))
}

/// Detection alone, with the sphere radius expected at the nominal depth.
pub fn detect_frame(
    line_integrals: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
    median: bool,
) -> Detections {
    let mut options = DetectOptions::new(
        expected_radius_px(camera, holder, nominal),
        holder.spheres_mm.len(),
    );
    options.median = median;
    options.region = search_region(line_integrals, camera, holder, nominal);
    detect_spheres(line_integrals, &options)
}

/// Nominal pose error (mm at the holder) the search region allows for: several times the
/// robot's typical error, as rotations move the far spheres by a few mm too.
const SEARCH_MARGIN_MM: f64 = 8.0;

/// The rectangle the spheres can project into when the true pose is within
/// [`SEARCH_MARGIN_MM`] of `nominal`, plus the filters' reach; `None` (whole image) when
/// some sphere is behind the source.
fn search_region(
    image: &Image,
    camera: &Camera,
    holder: &HolderModel,
    nominal: &Pose,
) -> Option<Region> {
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    let mut nearest_z_mm = f64::INFINITY;
    for p in &holder.spheres_mm {
        let q = nominal.apply(p).coords;
        if q.z <= 1.0 {
            return None;
        }
        nearest_z_mm = nearest_z_mm.min(q.z);
        let uv = camera.project(&q);
        lo = (lo.0.min(uv.x), lo.1.min(uv.y));
        hi = (hi.0.max(uv.x), hi.1.max(uv.y));
    }
    if holder.spheres_mm.is_empty() {
        return None;
    }
    // Top-hat opening (2 × its half width), blur and maxima window, fit window: all a few
    // sphere radii; 20 px covers them at the paper's ~3 px radius.
    let r_px = expected_radius_px(camera, holder, nominal);
    let margin_px = SEARCH_MARGIN_MM * camera.px_per_mm_at(nearest_z_mm) + 6.0 * r_px + 20.0;
    let clip = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
    let (col0, row0) = (
        clip(lo.0 - margin_px, image.cols),
        clip(lo.1 - margin_px, image.rows),
    );
    let (col1, row1) = (
        clip(hi.0 + margin_px + 1.0, image.cols),
        clip(hi.1 + margin_px + 1.0, image.rows),
    );
    Some(Region {
        col0,
        row0,
        cols: col1 - col0,
        rows: row1 - row0,
    })
}
