//! The X-ray renderer: noiseless transmission images of the holder and its sample.
//!
//! Per frame and pixel (cone beam from the focal spot, docs/formats.md geometry):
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
use super::detector::binned;
use super::phantom::{AnalyticPhantom, Sample};
use crate::error::{Error, Result};
use crate::geometry::Image;
use crate::geometry::{BeamKind, Detector, Pose, ProjectionGeometry, Setup, Volume, VolumeGrid};
use crate::holder::Holder;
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

/// The most rays per pixel along an axis (64² = 4096 rays a pixel).
const MAX_SUPERSAMPLE: usize = 64;
/// The widest blur (σ, pixels) — its kernel spans 8 σ.
const MAX_BLUR_PX: f64 = 1000.0;

impl Renderer {
    /// A renderer for `holder` (None: the sample alone) carrying `sample`.
    pub fn new(holder: Option<&Holder>, sample: Sample, options: RenderOptions) -> Result<Self> {
        let rays = 1..=MAX_SUPERSAMPLE;
        if !rays.contains(&options.supersample)
            || !rays.contains(&options.sample_supersample)
            || options.bin == 0
        {
            return Err(Error::invalid(format!(
                "supersample and sample supersample must be 1 to {MAX_SUPERSAMPLE}, bin at least 1"
            )));
        }
        if !(options.blur_sigma_px >= 0.0 && options.blur_sigma_px <= MAX_BLUR_PX) {
            return Err(Error::invalid(format!(
                "blur sigma must be 0 to {MAX_BLUR_PX} pixels (got {})",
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
            &image.gaussian_blurred(self.options.blur_sigma_px),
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
        let tracer = FrameTracer::new(self, setup, pose, adaptive)?;
        let (cols, rows) = (tracer.cols, tracer.rows);
        let mut data = vec![1.0f32; cols * rows];
        data.par_chunks_mut(cols)
            .enumerate()
            .for_each(|(row, out)| tracer.render_row(row, out));
        Ok(Image { cols, rows, data })
    }
}

/// One frame prepared for tracing: the ray geometry, each part's footprint on the
/// detector and the sample's per-frame state, shared read-only by the row workers.
struct FrameTracer<'a> {
    cols: usize,
    rows: usize,
    /// The focal spot in the holder frame.
    source: Point3<f64>,
    /// The ray to pixel (c, r) has direction `base + c u + r v` (not normalised).
    base: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    /// The holder and the pixels its tube can touch.
    holder: Option<(&'a HolderSolids, Footprint)>,
    /// Each sphere (index into the holder's spheres) that reaches the detector, with its
    /// footprint.
    sphere_footprints: Vec<(usize, Footprint)>,
    /// The analytic sample's footprint and its parts mapped for this frame's source.
    sample_footprint: Option<Footprint>,
    sample_parts: Vec<FramePart>,
    /// A voxel sample's transmission at every pixel.
    voxel_transmission: Option<Vec<f32>>,
    /// Sub-pixel ray offsets (pixels) along each axis for the holder and the sample.
    holder_offsets: Vec<f64>,
    sample_offsets: Vec<f64>,
    adaptive: bool,
}

/// `n` ray offsets evenly spread over a pixel, in pixels from its centre.
fn subpixel_offsets(n: usize) -> Vec<f64> {
    (0..n).map(|i| (i as f64 + 0.5) / n as f64 - 0.5).collect()
}

impl<'a> FrameTracer<'a> {
    fn new(renderer: &'a Renderer, setup: &Setup, pose: &Pose, adaptive: bool) -> Result<Self> {
        let g = ProjectionGeometry::from_pose(setup, pose, BeamKind::Cone);
        let source = pose.inverse().apply(&Point3::origin());
        let holder = renderer.holder.as_ref().and_then(|h| {
            let r = h.outer_radius_mm;
            let corners = box_corners(
                &Point3::new(-r, -r, -h.half_height_mm),
                &Point3::new(r, r, h.half_height_mm),
            );
            footprint(&g, &corners, 0.5).map(|fp| (h, fp))
        });
        let sphere_footprints = renderer
            .holder
            .iter()
            .flat_map(|h| h.spheres.iter().enumerate())
            .filter_map(|(i, s)| {
                let e = Vector3::repeat(s.radius_mm);
                footprint(&g, &box_corners(&(s.centre - e), &(s.centre + e)), 0.5).map(|f| (i, f))
            })
            .collect();
        let (sample_footprint, sample_parts) = match &renderer.sample {
            Sample::Analytic(p) => {
                let (lo, hi) = p.bounds_mm();
                (
                    footprint(&g, &box_corners(&lo, &hi), 0.5),
                    frame_parts(p, &source),
                )
            }
            Sample::Empty | Sample::Voxels(_) => (None, Vec::new()),
        };
        let voxel_transmission = match &renderer.sample {
            Sample::Voxels(volume) => Some(voxel_sample_transmission(
                volume,
                &g,
                renderer.options.sample_supersample,
            )?),
            _ => None,
        };
        Ok(FrameTracer {
            cols: g.cols,
            rows: g.rows,
            source,
            base: g.detector_origin_mm - source,
            u: g.u_mm,
            v: g.v_mm,
            holder,
            sphere_footprints,
            sample_footprint,
            sample_parts,
            voxel_transmission,
            holder_offsets: subpixel_offsets(renderer.options.supersample),
            sample_offsets: subpixel_offsets(renderer.options.sample_supersample),
            adaptive,
        })
    }

    /// The direction of the ray to the (fractional) pixel position (col, row).
    #[inline]
    fn ray(&self, col: f64, row: f64) -> Vector3<f64> {
        self.base + self.u * col + self.v * row
    }

    /// Transmission `T = T_voxels × T_sample × T_holder` of every pixel of `row` into `out`.
    fn render_row(&self, row: usize, out: &mut [f32]) {
        let row_spheres: Vec<&(usize, Footprint)> = self
            .sphere_footprints
            .iter()
            .filter(|(_, f)| (f.rows.0..=f.rows.1).contains(&row))
            .collect();
        let mut pixel_spheres: Vec<usize> = Vec::with_capacity(8);
        let (top, bottom) = (
            self.tube_corner_line(row, -0.5),
            self.tube_corner_line(row, 0.5),
        );
        for (col, o) in out.iter_mut().enumerate() {
            let mut t = self
                .voxel_transmission
                .as_ref()
                .map_or(1.0, |v| v[row * self.cols + col] as f64);
            if self.sample_footprint.is_some_and(|f| f.contains(col, row)) {
                t *= self.sample_transmission(col, row);
            }
            if let Some((h, fp)) = self.holder {
                if fp.contains(col, row) {
                    pixel_spheres.clear();
                    pixel_spheres.extend(
                        row_spheres
                            .iter()
                            .filter(|(_, f)| (f.cols.0..=f.cols.1).contains(&col))
                            .map(|(i, _)| *i),
                    );
                    let smooth = if self.adaptive && pixel_spheres.is_empty() {
                        let k = col - fp.cols.0;
                        let corners = [top[k], top[k + 1], bottom[k], bottom[k + 1]];
                        self.smooth_tube_transmission(h, col, row, &corners)
                    } else {
                        None
                    };
                    t *= smooth.unwrap_or_else(|| {
                        self.supersampled_holder_transmission(h, col, row, &pixel_spheres)
                    });
                }
            }
            *o = t as f32;
        }
    }

    /// The analytic sample's transmission over pixel (col, row): `exp(-p)` averaged over
    /// its `sample_supersample²` rays.
    fn sample_transmission(&self, col: usize, row: usize) -> f64 {
        let mut sum = 0.0;
        for &dr in &self.sample_offsets {
            for &dc in &self.sample_offsets {
                let d = self.ray(col as f64 + dc, row as f64 + dr);
                sum += (-sample_line_integral(&self.sample_parts, &d)).exp();
            }
        }
        sum / (self.sample_offsets.len() * self.sample_offsets.len()) as f64
    }

    /// Tube line integrals at the pixel corners `dr` (±0.5) pixels above or below `row`,
    /// one per column boundary of the holder's footprint; empty when the adaptive rule is
    /// off or the row misses the holder.
    fn tube_corner_line(&self, row: usize, dr: f64) -> Vec<f64> {
        match self.holder {
            Some((h, fp)) if self.adaptive && (fp.rows.0..=fp.rows.1).contains(&row) => (fp.cols.0
                ..=fp.cols.1 + 1)
                .map(|c| {
                    let d = self.ray(c as f64 - 0.5, row as f64 + dr);
                    h.pla_per_mm * h.tube_chord(&self.source, &d)
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// The centre-and-corners rule for a tube pixel no sphere touches: 2/3 centre + 1/3
    /// corner mean of the line integral (a smooth function's pixel mean, exact up to the
    /// fourth-order terms), or None when the integral spreads by more than
    /// [`SMOOTH_LINE_INTEGRAL_SPREAD`] over the pixel (a silhouette or rim inside it).
    fn smooth_tube_transmission(
        &self,
        h: &HolderSolids,
        col: usize,
        row: usize,
        corners: &[f64; 4],
    ) -> Option<f64> {
        let centre = h.pla_per_mm * h.tube_chord(&self.source, &self.ray(col as f64, row as f64));
        let (lo, hi) = corners
            .iter()
            .fold((centre, centre), |(lo, hi), &c| (lo.min(c), hi.max(c)));
        (hi - lo <= SMOOTH_LINE_INTEGRAL_SPREAD).then(|| {
            let corner_mean = corners.iter().sum::<f64>() / 4.0;
            (-(2.0 * centre + corner_mean) / 3.0).exp()
        })
    }

    /// The holder's transmission over pixel (col, row): tube and the `spheres` that can
    /// touch it, `exp(-p)` averaged over `supersample²` rays.
    fn supersampled_holder_transmission(
        &self,
        h: &HolderSolids,
        col: usize,
        row: usize,
        spheres: &[usize],
    ) -> f64 {
        let mut sum = 0.0;
        for &dr in &self.holder_offsets {
            for &dc in &self.holder_offsets {
                let d = self.ray(col as f64 + dc, row as f64 + dr);
                let mut p = h.pla_per_mm * h.tube_chord(&self.source, &d);
                for &i in spheres {
                    let s = &h.spheres[i];
                    p += s.excess_attenuation_per_mm
                        * sphere_chord(&self.source, &d, &s.centre, s.radius_mm);
                }
                sum += (-p).exp();
            }
        }
        sum / (self.holder_offsets.len() * self.holder_offsets.len()) as f64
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
mod tests;
