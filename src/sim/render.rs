//! The X-ray renderer: noiseless transmission images of the holder and its sample.
//!
//! Per frame and pixel (cone beam from the focal spot, FORMATS.md geometry):
//! - the PLA tube: exact chord through the hollow cylinder × μ_PLA;
//! - the aluminium spheres: exact chord × (μ_Al − μ_PLA) for spheres embedded in the wall
//!   (they displace PLA; a sphere whose centre lies outside the wall counts μ_Al);
//! - the sample: exact ellipsoid chords for an [`AnalyticPhantom`].
//!
//! The detector integrates intensity over a pixel, so sharp parts are supersampled:
//! the holder (6-px spheres, tube edges) with `supersample²` rays per pixel, averaging
//! `exp(-p)`; the smooth sample with `sample_supersample²` rays (default 1). Tube pixels
//! that no sphere touches and whose line integral barely varies over centre and corners
//! (no silhouette or rim inside) use the centre-and-corners rule instead of every ray.
//! Only pixels inside a part's projected bounding box trace rays for it. The pixel
//! transmission is `T = T_sample × T_holder`, then an optional Gaussian blur and B × B
//! binning.

use super::chord::{sphere_chord, tube_chord, unit_sphere_chord_scaled};
use super::detector::{binned, blurred};
use super::phantom::{AnalyticPhantom, Sample};
use crate::error::{Error, Result};
use crate::geometry::{BeamKind, Detector, Pose, ProjectionGeometry, Setup, Volume, VolumeGrid};
use crate::holder::Holder;
use crate::io::Image;
use crate::recon::{JosephProjector, LinearOperator};
use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

/// How finely the renderer integrates and what the detector does to the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Rays per pixel along each axis for the holder (≥ 1; 3 gives 3 × 3).
    pub supersample: usize,
    /// Rays per pixel along each axis for the sample (≥ 1).
    pub sample_supersample: usize,
    /// Gaussian blur σ in pixels of the setup's (unbinned) detector, for focal spot and
    /// scintillator together; 0 = none.
    pub blur_sigma_px: f64,
    /// Bin the rendered image `bin × bin` (1 = no binning); the frames then have the
    /// detector [`Detector::binned`] gives.
    pub bin: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 3,
            sample_supersample: 1,
            blur_sigma_px: 0.0,
            bin: 1,
        }
    }
}

/// Largest spread of the tube's line integral over a pixel's centre and corners for which
/// the pixel counts as smooth (no silhouette or rim inside it): 0.01 ≈ 0.1 mm of PLA.
const SMOOTH_LINE_INTEGRAL_SPREAD: f64 = 0.01;

/// One holder sphere as the renderer sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SphereSolid {
    centre: Point3<f64>,
    radius_mm: f64,
    /// Attenuation added to what is already there (μ_Al − μ_PLA inside the wall).
    excess_attenuation_per_mm: f64,
}

/// The holder's solids in the holder frame.
#[derive(Debug, Clone, PartialEq)]
struct HolderSolids {
    inner_radius_mm: f64,
    outer_radius_mm: f64,
    half_height_mm: f64,
    pla_per_mm: f64,
    spheres: Vec<SphereSolid>,
}

/// Renders frames of a holder (optional) carrying a sample.
///
/// ```no_run
/// # use robct::{geometry::{Pose, PoseJson, Setup}, holder::Holder};
/// # use robct::sim::{Renderer, RenderOptions, Sample, AnalyticPhantom};
/// let renderer = Renderer::new(Some(&Holder::builtin()),
///     Sample::Analytic(AnalyticPhantom::walnut()), RenderOptions::default()).unwrap();
/// let pose = Pose::from_json(&PoseJson { rz_ry_rx_deg: [0.0, 0.0, 90.0], t_mm: [0.0, 0.0, 400.0] });
/// let transmission = renderer.transmission(&Setup::paper(), &pose).unwrap();
/// let line_integrals = renderer.line_integrals(&Setup::paper(), &pose).unwrap();
/// ```
#[derive(Debug, Clone)]
pub struct Renderer {
    holder: Option<HolderSolids>,
    sample: Sample,
    options: RenderOptions,
}

impl HolderSolids {
    /// Chord (mm) of the ray `o + s d` through the PLA tube.
    #[inline]
    fn tube_chord(&self, o: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        tube_chord(
            o,
            d,
            self.inner_radius_mm,
            self.outer_radius_mm,
            self.half_height_mm,
        )
    }
}

/// A part's footprint on the detector: inclusive pixel ranges, or nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Footprint {
    cols: (usize, usize),
    rows: (usize, usize),
}

impl Footprint {
    fn contains(&self, col: usize, row: usize) -> bool {
        (self.cols.0..=self.cols.1).contains(&col) && (self.rows.0..=self.rows.1).contains(&row)
    }
}

/// An analytic phantom part prepared for one frame: the source in unit-sphere space and
/// the map of ray directions into it.
struct FramePart {
    source_unit: Vector3<f64>,
    to_unit: Matrix3<f64>,
    attenuation_per_mm: f64,
}

impl Renderer {
    /// A renderer for `holder` (None: the sample alone) carrying `sample`.
    pub fn new(holder: Option<&Holder>, sample: Sample, options: RenderOptions) -> Result<Self> {
        if options.supersample == 0 || options.sample_supersample == 0 || options.bin == 0 {
            return Err(Error::invalid(
                "supersample, sample supersample and bin must be at least 1",
            ));
        }
        if !(options.blur_sigma_px >= 0.0 && options.blur_sigma_px.is_finite()) {
            return Err(Error::invalid(format!(
                "blur sigma must be a non-negative number of pixels (got {})",
                options.blur_sigma_px
            )));
        }
        let holder = holder.map(|h| {
            let c = &h.cylinder;
            let (ri, ro, hh) = (
                c.inner_diameter_mm / 2.0,
                c.outer_diameter_mm / 2.0,
                c.height_mm / 2.0,
            );
            let mu = h.attenuation_per_mm;
            let spheres = h
                .sphere_centres()
                .into_iter()
                .map(|centre| {
                    let radial = centre.x.hypot(centre.y);
                    let in_wall = radial >= ri && radial <= ro && centre.z.abs() <= hh;
                    SphereSolid {
                        centre,
                        radius_mm: h.sphere_radius_mm(),
                        excess_attenuation_per_mm: if in_wall {
                            mu.aluminium - mu.pla
                        } else {
                            mu.aluminium
                        },
                    }
                })
                .collect();
            HolderSolids {
                inner_radius_mm: ri,
                outer_radius_mm: ro,
                half_height_mm: hh,
                pla_per_mm: mu.pla,
                spheres,
            }
        });
        Ok(Renderer {
            holder,
            sample,
            options,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &RenderOptions {
        &self.options
    }

    /// The detector of the frames this renderer returns for `setup` (binned by `bin`).
    pub fn output_detector(&self, setup: &Setup) -> Detector {
        setup.detector.binned(self.options.bin)
    }

    /// Noiseless transmission `I / I0` per pixel of the output detector, for the holder
    /// at `pose` (holder → source frame).
    ///
    /// Errors when the holder or sample reaches behind the focal spot, when it misses the
    /// detector entirely, or when the detector size is not a multiple of `bin`.
    pub fn transmission(&self, setup: &Setup, pose: &Pose) -> Result<Image> {
        self.check_pose(setup, pose)?;
        let d = &setup.detector;
        if !d.cols.is_multiple_of(self.options.bin) || !d.rows.is_multiple_of(self.options.bin) {
            return Err(Error::invalid(format!(
                "detector {} × {} is not a multiple of the binning {}",
                d.cols, d.rows, self.options.bin
            )));
        }
        let image = self.render_unbinned(setup, pose)?;
        binned(
            &blurred(&image, self.options.blur_sigma_px),
            self.options.bin,
        )
    }

    /// Noiseless line integrals `-ln T` of [`Self::transmission`].
    pub fn line_integrals(&self, setup: &Setup, pose: &Pose) -> Result<Image> {
        let mut image = self.transmission(setup, pose)?;
        image
            .data
            .iter_mut()
            .for_each(|t| *t = -(t.max(f32::MIN_POSITIVE)).ln());
        Ok(image)
    }

    /// The corners of the boxes holding the holder and the sample (holder frame, mm).
    fn scene_corners(&self) -> Vec<Point3<f64>> {
        let mut boxes = Vec::new();
        if let Some(h) = &self.holder {
            let r = h.outer_radius_mm;
            boxes.push((
                Point3::new(-r, -r, -h.half_height_mm),
                Point3::new(r, r, h.half_height_mm),
            ));
        }
        match &self.sample {
            Sample::Analytic(p) => boxes.push(p.bounds_mm()),
            Sample::Voxels(v) => boxes.push(volume_bounds_mm(&v.grid)),
            Sample::Empty => {}
        }
        boxes
            .iter()
            .flat_map(|(lo, hi)| box_corners(lo, hi))
            .collect()
    }

    /// Checks that the scene lies in front of the source and touches the detector.
    pub fn check_pose(&self, setup: &Setup, pose: &Pose) -> Result<()> {
        let corners = self.scene_corners();
        if corners.is_empty() {
            return Ok(());
        }
        let min_z = corners
            .iter()
            .map(|c| pose.apply(c).z)
            .fold(f64::INFINITY, f64::min);
        if min_z.is_nan() || min_z <= 0.0 {
            return Err(Error::invalid(format!(
                "the holder reaches behind the X-ray source (its nearest point is at z = {min_z:.1} mm; \
                 the source is at z = 0 and the detector at z = {} mm)",
                setup.sdd_mm
            )));
        }
        let max_z = corners
            .iter()
            .map(|c| pose.apply(c).z)
            .fold(f64::NEG_INFINITY, f64::max);
        if max_z >= setup.sdd_mm {
            return Err(Error::invalid(format!(
                "the holder reaches behind the detector (its farthest point is at z = {max_z:.1} mm; \
                 the detector is at z = {} mm)",
                setup.sdd_mm
            )));
        }
        let g = ProjectionGeometry::from_pose(setup, pose, BeamKind::Cone);
        if footprint(&g, &corners, 0.0).is_none() {
            return Err(Error::invalid(
                "the holder projects entirely off the detector",
            ));
        }
        Ok(())
    }

    /// The transmission image on the setup's own detector, before blur and binning.
    fn render_unbinned(&self, setup: &Setup, pose: &Pose) -> Result<Image> {
        self.render_unbinned_with(setup, pose, self.options.supersample > 1)
    }

    /// [`Self::render_unbinned`]; `adaptive` integrates tube pixels whose line integral
    /// varies by at most [`SMOOTH_LINE_INTEGRAL_SPREAD`] over centre and corners with the
    /// centre-and-corners rule instead of the full `supersample²` rays (pixels a sphere
    /// touches always get every ray).
    fn render_unbinned_with(&self, setup: &Setup, pose: &Pose, adaptive: bool) -> Result<Image> {
        let g = ProjectionGeometry::from_pose(setup, pose, BeamKind::Cone);
        let (cols, rows) = (g.cols, g.rows);
        let source = pose.inverse().apply(&Point3::origin());
        // Direction of the ray to pixel (c, r): base + c u + r v (not normalised).
        let base = g.detector_origin_mm - source;
        let (u, v) = (g.u_mm, g.v_mm);

        let holder_fp = self.holder.as_ref().and_then(|h| {
            let r = h.outer_radius_mm;
            let corners = box_corners(
                &Point3::new(-r, -r, -h.half_height_mm),
                &Point3::new(r, r, h.half_height_mm),
            );
            footprint(&g, &corners, 0.5)
        });
        let sphere_fps: Vec<(usize, Footprint)> = self
            .holder
            .iter()
            .flat_map(|h| h.spheres.iter().enumerate())
            .filter_map(|(i, s)| {
                let e = Vector3::repeat(s.radius_mm);
                footprint(&g, &box_corners(&(s.centre - e), &(s.centre + e)), 0.5).map(|f| (i, f))
            })
            .collect();
        let (sample_fp, parts) = match &self.sample {
            Sample::Analytic(p) => {
                let (lo, hi) = p.bounds_mm();
                (
                    footprint(&g, &box_corners(&lo, &hi), 0.5),
                    frame_parts(p, &source),
                )
            }
            Sample::Empty | Sample::Voxels(_) => (None, Vec::new()),
        };
        let voxel_transmission = match &self.sample {
            Sample::Voxels(volume) => Some(voxel_sample_transmission(
                volume,
                &g,
                self.options.sample_supersample,
            )?),
            _ => None,
        };

        let offsets =
            |n: usize| -> Vec<f64> { (0..n).map(|i| (i as f64 + 0.5) / n as f64 - 0.5).collect() };
        let holder_offsets = offsets(self.options.supersample);
        let sample_offsets = offsets(self.options.sample_supersample);

        let mut data = vec![1.0f32; cols * rows];
        data.par_chunks_mut(cols)
            .enumerate()
            .for_each(|(row, out)| {
                let row_spheres: Vec<&(usize, Footprint)> = sphere_fps
                    .iter()
                    .filter(|(_, f)| (f.rows.0..=f.rows.1).contains(&row))
                    .collect();
                let mut local: Vec<usize> = Vec::with_capacity(8);
                // Tube line integrals at the pixel corners above and below this row.
                let corner_line = |dr: f64| -> Vec<f64> {
                    match (&self.holder, holder_fp) {
                        (Some(h), Some(fp))
                            if adaptive && (fp.rows.0..=fp.rows.1).contains(&row) =>
                        {
                            (fp.cols.0..=fp.cols.1 + 1)
                                .map(|c| {
                                    let d = base + u * (c as f64 - 0.5) + v * (row as f64 + dr);
                                    h.pla_per_mm * h.tube_chord(&source, &d)
                                })
                                .collect()
                        }
                        _ => Vec::new(),
                    }
                };
                let (top, bottom) = (corner_line(-0.5), corner_line(0.5));
                for (col, o) in out.iter_mut().enumerate() {
                    let mut t = voxel_transmission
                        .as_ref()
                        .map_or(1.0, |v| v[row * cols + col] as f64);
                    if sample_fp.is_some_and(|f| f.contains(col, row)) {
                        let mut sum = 0.0;
                        for &dr in &sample_offsets {
                            for &dc in &sample_offsets {
                                let d = base + u * (col as f64 + dc) + v * (row as f64 + dr);
                                sum += (-sample_line_integral(&parts, &d)).exp();
                            }
                        }
                        t *= sum / (sample_offsets.len() * sample_offsets.len()) as f64;
                    }
                    if let (Some(h), Some(fp)) = (&self.holder, holder_fp) {
                        if fp.contains(col, row) {
                            local.clear();
                            local.extend(
                                row_spheres
                                    .iter()
                                    .filter(|(_, f)| (f.cols.0..=f.cols.1).contains(&col))
                                    .map(|(i, _)| *i),
                            );
                            let tube = |dc: f64, dr: f64| {
                                let d = base + u * (col as f64 + dc) + v * (row as f64 + dr);
                                (d, h.pla_per_mm * h.tube_chord(&source, &d))
                            };
                            let smooth = if adaptive && local.is_empty() {
                                let (_, centre) = tube(0.0, 0.0);
                                let k = col - fp.cols.0;
                                let corners = [top[k], top[k + 1], bottom[k], bottom[k + 1]];
                                let (lo, hi) = corners
                                    .iter()
                                    .fold((centre, centre), |(lo, hi), &c| (lo.min(c), hi.max(c)));
                                // Pixel mean of a smooth function: 2/3 centre + 1/3 corner
                                // mean (exact up to the fourth-order terms).
                                (hi - lo <= SMOOTH_LINE_INTEGRAL_SPREAD).then(|| {
                                    let corner_mean = corners.iter().sum::<f64>() / 4.0;
                                    (-(2.0 * centre + corner_mean) / 3.0).exp()
                                })
                            } else {
                                None
                            };
                            t *= smooth.unwrap_or_else(|| {
                                let mut sum = 0.0;
                                for &dr in &holder_offsets {
                                    for &dc in &holder_offsets {
                                        let (d, mut p) = tube(dc, dr);
                                        for &i in &local {
                                            let s = &h.spheres[i];
                                            p += s.excess_attenuation_per_mm
                                                * sphere_chord(&source, &d, &s.centre, s.radius_mm);
                                        }
                                        sum += (-p).exp();
                                    }
                                }
                                sum / (holder_offsets.len() * holder_offsets.len()) as f64
                            });
                        }
                    }
                    *o = t as f32;
                }
            });
        Ok(Image { cols, rows, data })
    }
}

/// The transmission of a voxel sample at every pixel of `g`: Joseph line integrals
/// (the recon forward projector) on a detector `sub` times finer, `exp(-p)` averaged over
/// each pixel's `sub × sub` rays.
fn voxel_sample_transmission(
    volume: &Volume,
    g: &ProjectionGeometry,
    sub: usize,
) -> Result<Vec<f32>> {
    let s = sub as f64;
    let fine = ProjectionGeometry {
        detector_origin_mm: g.detector_origin_mm + (g.u_mm + g.v_mm) * (0.5 / s - 0.5),
        u_mm: g.u_mm / s,
        v_mm: g.v_mm / s,
        cols: g.cols * sub,
        rows: g.rows * sub,
        ..*g
    };
    let projector = JosephProjector::new(&[fine], volume.grid)?;
    let mut line_integrals = vec![0.0f32; fine.cols * fine.rows];
    projector.forward(&volume.data, &mut line_integrals);
    let transmission = Image {
        cols: fine.cols,
        rows: fine.rows,
        data: line_integrals.iter().map(|p| (-p).exp()).collect(),
    };
    Ok(binned(&transmission, sub)?.data)
}

/// The box [min, max] (mm) covered by the voxels of `grid` (voxel centres ± half a voxel).
fn volume_bounds_mm(grid: &VolumeGrid) -> (Point3<f64>, Point3<f64>) {
    let lo = Point3::from(std::array::from_fn(|a| {
        grid.origin_mm[a] - 0.5 * grid.voxel_mm[a]
    }));
    let hi = Point3::from(std::array::from_fn(|a| {
        grid.origin_mm[a] + (grid.size[a] as f64 - 0.5) * grid.voxel_mm[a]
    }));
    (lo, hi)
}

/// The analytic parts with the frame's source mapped into each part's unit-sphere space.
fn frame_parts(p: &AnalyticPhantom, source: &Point3<f64>) -> Vec<FramePart> {
    p.parts
        .iter()
        .map(|e| FramePart {
            source_unit: e.shape.to_unit * (source - e.shape.centre),
            to_unit: e.shape.to_unit,
            attenuation_per_mm: e.attenuation_per_mm,
        })
        .collect()
}

/// Line integral of the sample along the ray from the source with direction `d`.
#[inline]
fn sample_line_integral(parts: &[FramePart], d: &Vector3<f64>) -> f64 {
    let d_norm = d.norm();
    parts
        .iter()
        .map(|p| {
            p.attenuation_per_mm
                * unit_sphere_chord_scaled(&p.source_unit, &(p.to_unit * d), d_norm)
        })
        .sum()
}

/// The eight corners of the box [lo, hi].
fn box_corners(lo: &Point3<f64>, hi: &Point3<f64>) -> [Point3<f64>; 8] {
    std::array::from_fn(|k| {
        Point3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        )
    })
}

/// The pixels whose area (± 0.5 px about the centre, plus `margin_px`) can meet the
/// projection of the convex hull of `corners`; None when it misses the detector or a
/// corner lies behind the source.
fn footprint(g: &ProjectionGeometry, corners: &[Point3<f64>], margin_px: f64) -> Option<Footprint> {
    let (mut c0, mut c1, mut r0, mut r1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in corners {
        let (c, r) = g.project(p)?;
        c0 = c0.min(c);
        c1 = c1.max(c);
        r0 = r0.min(r);
        r1 = r1.max(r);
    }
    let (lo_c, hi_c) = (
        (c0 - 0.5 - margin_px).floor(),
        (c1 + 0.5 + margin_px).ceil(),
    );
    let (lo_r, hi_r) = (
        (r0 - 0.5 - margin_px).floor(),
        (r1 + 0.5 + margin_px).ceil(),
    );
    let (maxc, maxr) = (g.cols as f64 - 1.0, g.rows as f64 - 1.0);
    if hi_c < 0.0 || hi_r < 0.0 || lo_c > maxc || lo_r > maxr {
        return None;
    }
    Some(Footprint {
        cols: (lo_c.max(0.0) as usize, hi_c.min(maxc) as usize),
        rows: (lo_r.max(0.0) as usize, hi_r.min(maxr) as usize),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PoseJson;
    use std::path::Path;

    /// A holder of the reference size with the given spheres and PLA attenuation.
    fn holder(spheres: &[[f64; 3]], pla: f64) -> Holder {
        let text = serde_json::json!({
            "sphere_diameter_mm": 0.678,
            "cylinder": {"inner_diameter_mm": 35.0, "outer_diameter_mm": 40.0, "height_mm": 56.0},
            "attenuation_per_mm": {"aluminium": 0.9, "PLA": pla},
            "spheres_mm": spheres,
        });
        Holder::from_json_str(&text.to_string(), Path::new("test-holder.json")).unwrap()
    }

    fn pose(rz_ry_rx_deg: [f64; 3], t_mm: [f64; 3]) -> Pose {
        Pose::from_json(&PoseJson { rz_ry_rx_deg, t_mm })
    }

    fn small_setup(size: usize, principal: [f64; 2]) -> Setup {
        let mut s = Setup::paper();
        s.detector = Detector {
            cols: size,
            rows: size,
            pixel_mm: [0.6, 0.6],
            principal_px: principal,
        };
        s
    }

    #[test]
    fn line_integral_through_sphere_centre_is_mu_times_diameter() {
        let mut setup = Setup::paper();
        setup.detector.principal_px = [360.0, 360.0];
        let options = RenderOptions {
            supersample: 1,
            ..RenderOptions::default()
        };
        let r = Renderer::new(
            Some(&holder(&[[0.0, 0.0, 0.0]], 0.09)),
            Sample::Empty,
            options,
        )
        .unwrap();
        let img = r
            .line_integrals(&setup, &pose([0.0, 0.0, 90.0], [0.0, 0.0, 400.0]))
            .unwrap();
        // The central ray crosses the sphere through its centre and the 2.5 mm wall twice.
        let expected = 0.9 * 0.678 + 0.09 * 5.0;
        assert!(
            (img.at(360, 360) as f64 - expected).abs() < 1e-5,
            "{}",
            img.at(360, 360)
        );
        // Far outside the holder the beam is open.
        assert_eq!(img.at(5, 5), 0.0);
    }

    #[test]
    fn sphere_blob_centroid_matches_formats_projection() {
        let setup = small_setup(121, [60.0, 60.0]);
        let mut worst: f64 = 0.0;
        for (k, centre) in [
            [0.0, 0.0, 0.0],
            [0.0137, -0.0291, 3.1],
            [0.071, 0.033, -2.0],
            [-0.05, 0.09, 4.0],
        ]
        .into_iter()
        .enumerate()
        {
            let r = Renderer::new(
                Some(&holder(&[centre], 0.0)),
                Sample::Empty,
                RenderOptions::default(),
            )
            .unwrap();
            let p = pose([3.0 * k as f64, -5.0, 17.0], [0.2, -0.1, 400.0]);
            let img = r.line_integrals(&setup, &p).unwrap();
            let (mut sw, mut sc, mut sr) = (0.0, 0.0, 0.0);
            for row in 0..img.rows {
                for col in 0..img.cols {
                    let w = img.at(col, row) as f64;
                    sw += w;
                    sc += w * col as f64;
                    sr += w * row as f64;
                }
            }
            let expected = setup.project(&p, &Point3::from(centre));
            let err = (sc / sw - expected.x).hypot(sr / sw - expected.y);
            worst = worst.max(err);
        }
        assert!(worst < 0.03, "centroid off by {worst} px");
    }

    #[test]
    fn walnut_in_holder_renders_plausible_attenuation() {
        let r = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Analytic(AnalyticPhantom::walnut()),
            RenderOptions::default(),
        )
        .unwrap();
        let mut setup = Setup::paper();
        setup.detector.principal_px = [360.0, 360.0];
        let p = pose([0.0, 0.0, 90.0], [0.0, 0.0, 400.0]);
        let img = r.line_integrals(&setup, &p).unwrap();
        // Centre ray: tube wall twice + walnut along v through the middle.
        let walnut = AnalyticPhantom::walnut();
        let source = p.inverse().apply(&Point3::origin());
        let expected = 0.09 * 5.0 + walnut.line_integral(&source, &(Point3::origin() - source));
        assert!(
            (img.at(360, 360) as f64 - expected).abs() < 2e-3,
            "{} vs {expected}",
            img.at(360, 360)
        );
        assert!(img.data.iter().all(|v| v.is_finite() && *v >= 0.0));
    }

    #[test]
    fn adaptive_tube_integration_is_as_good_as_full_supersampling() {
        let r = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Empty,
            RenderOptions::default(),
        )
        .unwrap();
        let fine = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Empty,
            RenderOptions {
                supersample: 9,
                ..RenderOptions::default()
            },
        )
        .unwrap();
        let mut setup = small_setup(300, [149.5, 149.5]);
        setup.detector.pixel_mm = [1.0, 1.0];
        for p in [
            pose([0.0, 0.0, 90.0], [0.0, 0.0, 400.0]),
            pose([20.0, 35.0, 60.0], [3.0, -2.0, 420.0]),
        ] {
            let reference = fine.render_unbinned_with(&setup, &p, false).unwrap();
            let worst = |img: &Image| {
                img.data
                    .iter()
                    .zip(&reference.data)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
            };
            let adaptive = worst(&r.render_unbinned_with(&setup, &p, true).unwrap());
            let full = worst(&r.render_unbinned_with(&setup, &p, false).unwrap());
            assert!(
                adaptive <= full.max(1e-3),
                "adaptive {adaptive}, full 3 × 3 {full}"
            );
        }
    }

    #[test]
    fn voxel_sample_through_joseph_agrees_with_the_analytic_walnut() {
        let walnut = AnalyticPhantom::walnut();
        let grid = VolumeGrid::centred([112, 104, 124], 0.25, [0.0, 0.0, 0.0]).unwrap();
        let volume = walnut.voxelise(&grid, 2);
        let setup = small_setup(200, [99.5, 99.5]);
        let p = pose([10.0, 30.0, 80.0], [0.5, -0.3, 400.0]);
        let render = |sample| {
            Renderer::new(None, sample, RenderOptions::default())
                .unwrap()
                .line_integrals(&setup, &p)
                .unwrap()
        };
        let exact = render(Sample::Analytic(walnut));
        let voxels = render(Sample::Voxels(volume));
        let n = exact.data.len() as f64;
        let mean_exact = exact.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let mean_abs_diff = exact
            .data
            .iter()
            .zip(&voxels.data)
            .map(|(a, b)| (a - b).abs() as f64)
            .sum::<f64>()
            / n;
        assert!(mean_exact > 0.3, "{mean_exact}");
        assert!(
            mean_abs_diff < 0.02 * mean_exact,
            "{mean_abs_diff} vs mean {mean_exact}"
        );
        let centre = (exact.at(100, 100) - voxels.at(100, 100)).abs();
        assert!(
            centre < 0.01 * exact.at(100, 100),
            "centre differs by {centre}"
        );
    }

    #[test]
    fn holder_behind_source_or_off_detector_is_an_error() {
        let r = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Empty,
            RenderOptions::default(),
        )
        .unwrap();
        let setup = Setup::paper();
        let behind = r.transmission(&setup, &pose([0.0, 0.0, 90.0], [0.0, 0.0, 10.0]));
        assert!(behind.unwrap_err().to_string().contains("behind"));
        let off = r.transmission(&setup, &pose([0.0, 0.0, 90.0], [500.0, 0.0, 400.0]));
        assert!(off.unwrap_err().to_string().contains("off the detector"));
    }

    #[test]
    fn binning_renders_the_binned_detector() {
        let r = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Empty,
            RenderOptions {
                bin: 4,
                supersample: 1,
                ..RenderOptions::default()
            },
        )
        .unwrap();
        let mut setup = Setup::paper();
        setup.detector = Detector {
            cols: 720,
            rows: 720,
            pixel_mm: [0.15, 0.15],
            principal_px: [359.5, 359.5],
        };
        let p = pose([0.0, 0.0, 90.0], [0.0, 0.0, 1600.0]);
        let img = r.transmission(&setup, &p).unwrap();
        assert_eq!((img.cols, img.rows), (180, 180));
        // The binned image equals a rendering on the binned detector up to pixel
        // integration: compare a smooth region of the tube wall.
        let coarse = Renderer::new(
            Some(&Holder::builtin()),
            Sample::Empty,
            RenderOptions::default(),
        )
        .unwrap()
        .transmission(
            &Setup {
                detector: r.output_detector(&setup),
                ..setup.clone()
            },
            &p,
        )
        .unwrap();
        let (c, row) = (90 + 38, 90);
        assert!(
            (img.at(c, row) - coarse.at(c, row)).abs() < 2e-3,
            "{} vs {}",
            img.at(c, row),
            coarse.at(c, row)
        );
    }
}
