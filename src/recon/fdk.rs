//! Feldkamp (FDK) reconstruction for near-circular cone-beam scans, with each frame's own
//! calibrated geometry: cosine weighting, a ramp filter along the detector rows, and a
//! voxel-driven weighted back projection through each frame's projective map.
//!
//! For frame i with source s, detector normal n̂ (towards the detector), source–detector
//! distance D and source–rotation-centre depth R, the filtered projection is
//! `g = ramp_u'(p · D / |pixel − s|)` in the detector's coordinates scaled to the rotation
//! centre (pitch Δu · R / D), and `f(x) = ½ Σ_i Δβ_i (R / U_i(x))² g_i(proj_i(x))` with
//! `U_i(x) = (x − s) · n̂` (Kak & Slaney, ch. 3.6). The angles β_i and their spacings Δβ_i
//! come from a circle fitted to the source positions, so uneven or perturbed sampling
//! is weighted correctly; a trajectory far from a circle is refused.

use crate::error::{Error, Result};
use crate::geometry::{Beam, ProjectionGeometry, Volume, VolumeGrid};
use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use std::f64::consts::{PI, TAU};

/// A circle fitted to the frames' source positions.
#[derive(Debug, Clone, PartialEq)]
pub struct CircleFit {
    /// Centre of the circle (mm, volume frame).
    pub centre_mm: Point3<f64>,
    /// Unit normal of the circle's plane (the rotation axis).
    pub axis: Vector3<f64>,
    /// Radius (mm).
    pub radius_mm: f64,
    /// RMS distance of the sources from the plane (mm).
    pub plane_rms_mm: f64,
    /// RMS deviation of the sources' in-plane distance from the radius (mm).
    pub radius_rms_mm: f64,
    /// The angle each frame's source sits at about the axis (rad).
    pub angles_rad: Vec<f64>,
    /// The angular weight Δβ of each frame (rad; they sum to 2π).
    pub spacing_rad: Vec<f64>,
    /// The largest gap between neighbouring angles (rad).
    pub largest_gap_rad: f64,
}

/// How far from a circle a trajectory may be before FDK warns, and before it refuses:
/// out-of-plane and radius RMS as fractions of the radius, and the largest angular gap.
const WARN_FRACTION: f64 = 0.01;
const REFUSE_FRACTION: f64 = 0.05;
const REFUSE_GAP_RAD: f64 = 30.0 * PI / 180.0;

impl CircleFit {
    /// Fits the circle to the sources of cone-beam `geometries`.
    pub fn fit(geometries: &[ProjectionGeometry]) -> Result<CircleFit> {
        let sources: Vec<Point3<f64>> = geometries
            .iter()
            .enumerate()
            .map(|(i, g)| match g.beam {
                Beam::Cone { source_mm } => Ok(source_mm),
                Beam::Parallel { .. } => Err(Error::invalid(format!(
                    "FDK: frame {i} is a parallel beam; FDK needs cone-beam geometry"
                ))),
            })
            .collect::<Result<_>>()?;
        if sources.len() < 8 {
            return Err(Error::invalid(format!(
                "FDK: {} frames are too few for a circular scan",
                sources.len()
            )));
        }
        let count = sources.len() as f64;
        let mean = sources.iter().map(|p| p.coords).sum::<Vector3<f64>>() / count;
        let covariance = sources.iter().fold(Matrix3::zeros(), |acc, p| {
            let d = p.coords - mean;
            acc + d * d.transpose()
        }) / count;
        let eigen = covariance.symmetric_eigen();
        let order = {
            let mut idx = [0, 1, 2];
            idx.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
            idx
        };
        let axis = eigen.eigenvectors.column(order[0]).into_owned();
        let e1 = eigen.eigenvectors.column(order[2]).into_owned();
        let e2 = axis.cross(&e1);
        let plane_rms_mm = eigen.eigenvalues[order[0]].max(0.0).sqrt();
        // Kåsa fit in the plane: x² + y² = 2 a x + 2 b y + c.
        let planar: Vec<(f64, f64)> = sources
            .iter()
            .map(|p| ((p.coords - mean).dot(&e1), (p.coords - mean).dot(&e2)))
            .collect();
        let mut normal = Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        for &(x, y) in &planar {
            let row = Vector3::new(2.0 * x, 2.0 * y, 1.0);
            normal += row * row.transpose();
            rhs += row * (x * x + y * y);
        }
        let solution = normal
            .lu()
            .solve(&rhs)
            .ok_or_else(|| Error::invalid("FDK: the source positions do not span a circle"))?;
        let (a, b) = (solution[0], solution[1]);
        let radius_mm = (solution[2] + a * a + b * b).max(0.0).sqrt();
        let centre_mm = Point3::from(mean + e1 * a + e2 * b);
        let radius_rms_mm = (planar
            .iter()
            .map(|&(x, y)| ((x - a).hypot(y - b) - radius_mm).powi(2))
            .sum::<f64>()
            / count)
            .sqrt();
        let angles_rad: Vec<f64> = planar.iter().map(|&(x, y)| (y - b).atan2(x - a)).collect();
        let mut sorted: Vec<(f64, usize)> = angles_rad.iter().copied().zip(0..).collect::<Vec<_>>();
        sorted.sort_by(|p, q| p.0.total_cmp(&q.0));
        let k = sorted.len();
        let gap = |i: usize| {
            let next = sorted[(i + 1) % k].0 + if i + 1 == k { TAU } else { 0.0 };
            next - sorted[i].0
        };
        let mut spacing_rad = vec![0.0; k];
        let mut largest_gap_rad: f64 = 0.0;
        for i in 0..k {
            let before = gap((i + k - 1) % k);
            let after = gap(i);
            largest_gap_rad = largest_gap_rad.max(after);
            spacing_rad[sorted[i].1] = 0.5 * (before + after);
        }
        Ok(CircleFit {
            centre_mm,
            axis,
            radius_mm,
            plane_rms_mm,
            radius_rms_mm,
            angles_rad,
            spacing_rad,
            largest_gap_rad,
        })
    }

    /// `Err` when the trajectory is too far from a full circle for FDK; otherwise a
    /// warning text when it is noticeably off one, or `None`.
    pub fn check(&self) -> Result<Option<String>> {
        let plane = self.plane_rms_mm / self.radius_mm;
        let radius = self.radius_rms_mm / self.radius_mm;
        let describe = || {
            format!(
                "the sources lie {:.1} mm RMS off their best-fit plane and {:.1} mm RMS off a \
                 circle of radius {:.1} mm, with a largest angular gap of {:.1}°",
                self.plane_rms_mm,
                self.radius_rms_mm,
                self.radius_mm,
                self.largest_gap_rad.to_degrees()
            )
        };
        if plane > REFUSE_FRACTION
            || radius > REFUSE_FRACTION
            || self.largest_gap_rad > REFUSE_GAP_RAD
        {
            return Err(Error::invalid(format!(
                "FDK needs a near-circular full scan, but {}; use --solver tv or cg",
                describe()
            )));
        }
        let mean_gap = TAU / self.angles_rad.len() as f64;
        if plane > WARN_FRACTION || radius > WARN_FRACTION || self.largest_gap_rad > 3.0 * mean_gap
        {
            return Ok(Some(format!(
                "FDK assumes a circle but {}; expect cone-beam artefacts",
                describe()
            )));
        }
        Ok(None)
    }
}

/// In-place iterative radix-2 FFT of `re`/`im` (length a power of two); `inverse` uses
/// the conjugate twiddles and divides by the length.
fn fft(re: &mut [f64], im: &mut [f64], inverse: bool) {
    let n = re.len();
    let mut j = 0;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            re.swap(i, j);
            im.swap(i, j);
        }
    }
    let sign = if inverse { 1.0 } else { -1.0 };
    let mut len = 2;
    while len <= n {
        let angle = sign * TAU / len as f64;
        let (w_im, w_re) = angle.sin_cos();
        for start in (0..n).step_by(len) {
            let (mut c_re, mut c_im) = (1.0, 0.0);
            for k in 0..len / 2 {
                let (a, b) = (start + k, start + k + len / 2);
                let t_re = re[b] * c_re - im[b] * c_im;
                let t_im = re[b] * c_im + im[b] * c_re;
                re[b] = re[a] - t_re;
                im[b] = im[a] - t_im;
                re[a] += t_re;
                im[a] += t_im;
                let next = c_re * w_re - c_im * w_im;
                c_im = c_re * w_im + c_im * w_re;
                c_re = next;
            }
        }
        len <<= 1;
    }
    if inverse {
        let scale = 1.0 / n as f64;
        re.iter_mut().for_each(|v| *v *= scale);
        im.iter_mut().for_each(|v| *v *= scale);
    }
}

/// The frequency response of the band-limited ramp of unit sample spacing (Ram-Lak in
/// its spatial form: h[0] = 1/4, h[odd k] = −1/(π k)², 0 otherwise), on `len` points.
fn ramp_response(len: usize) -> Vec<f64> {
    let mut re = vec![0.0; len];
    let mut im = vec![0.0; len];
    re[0] = 0.25;
    for k in (1..len / 2).step_by(2) {
        let h = -1.0 / (PI * k as f64).powi(2);
        re[k] = h;
        re[len - k] = h;
    }
    fft(&mut re, &mut im, false);
    re
}

/// Cosine-weights and ramp-filters one frame in place (rows along u); `scale` turns the
/// unit-spacing ramp into the physical one (1 / virtual pitch).
fn filter_frame(
    g: &ProjectionGeometry,
    source: Point3<f64>,
    data: &mut [f32],
    response: &[f64],
    scale: f64,
) {
    let normal = g.u_mm.cross(&g.v_mm).normalize();
    let depth = (g.detector_origin_mm - source).dot(&normal).abs();
    let len = response.len();
    let mut re = vec![0.0; len];
    let mut im = vec![0.0; len];
    for (row, values) in data.chunks_mut(g.cols).enumerate() {
        re.iter_mut().for_each(|v| *v = 0.0);
        im.iter_mut().for_each(|v| *v = 0.0);
        for (col, &p) in values.iter().enumerate() {
            let pixel = g.pixel_mm(col as f64, row as f64);
            re[col] = p as f64 * depth / (pixel - source).norm();
        }
        fft(&mut re, &mut im, false);
        for k in 0..len {
            re[k] *= response[k];
            im[k] *= response[k];
        }
        fft(&mut re, &mut im, true);
        for (v, &f) in values.iter_mut().zip(&re) {
            *v = (f * scale) as f32;
        }
    }
}

/// A frame's map from a volume point to (col·w, row·w, w), affine in the point, with
/// `w / normal_length` the point's depth from the source along the detector normal.
struct ProjectiveMap {
    rows: [[f64; 4]; 3],
    normal_length: f64,
}

impl ProjectiveMap {
    fn new(g: &ProjectionGeometry, source: Point3<f64>) -> ProjectiveMap {
        let mut n = g.u_mm.cross(&g.v_mm);
        let mut k = (g.detector_origin_mm - source).dot(&n);
        if k < 0.0 {
            n = -n;
            k = -k;
        }
        // Dual basis of (u, v) in the detector plane.
        let (uu, uv, vv) = (
            g.u_mm.dot(&g.u_mm),
            g.u_mm.dot(&g.v_mm),
            g.v_mm.dot(&g.v_mm),
        );
        let det = uu * vv - uv * uv;
        let du = (g.u_mm * vv - g.v_mm * uv) / det;
        let dv = (g.v_mm * uu - g.u_mm * uv) / det;
        let so = source - g.detector_origin_mm;
        // num_c = (s − o)·ũ · n·(x − s) + K ũ·(x − s); likewise r; w = n·(x − s).
        let affine = |a: Vector3<f64>| -> [f64; 4] { [a.x, a.y, a.z, -a.dot(&source.coords)] };
        let c = affine(n * so.dot(&du) + du * k);
        let r = affine(n * so.dot(&dv) + dv * k);
        let w = affine(n);
        ProjectiveMap {
            rows: [c, r, w],
            normal_length: n.norm(),
        }
    }
}

/// Bilinear sample of a frame at fractional (col, row); 0 outside the detector.
#[inline]
fn sample(data: &[f32], cols: usize, rows: usize, col: f64, row: f64) -> f64 {
    if !(col >= 0.0 && row >= 0.0 && col <= (cols - 1) as f64 && row <= (rows - 1) as f64) {
        return 0.0;
    }
    let (c0, r0) = (col.floor() as usize, row.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(cols - 1), (r0 + 1).min(rows - 1));
    let (fc, fr) = (col - c0 as f64, row - r0 as f64);
    let at = |c: usize, r: usize| data[r * cols + c] as f64;
    (at(c0, r0) * (1.0 - fc) + at(c1, r0) * fc) * (1.0 - fr)
        + (at(c0, r1) * (1.0 - fc) + at(c1, r1) * fc) * fr
}

/// FDK of `projections` (line integrals, frame-major) taken with cone-beam `geometries`
/// on `grid`. Returns the volume and the fitted circle; fails when the trajectory is
/// far from a full circle (see [`CircleFit::check`]).
pub fn fdk(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: &[f32],
) -> Result<(Volume, CircleFit)> {
    let circle = CircleFit::fit(geometries)?;
    circle.check()?;
    let pixels: usize = geometries.iter().map(|g| g.cols * g.rows).sum();
    if pixels != projections.len() {
        return Err(Error::invalid(format!(
            "FDK: {} projection values for {} frames with {pixels} pixels in all",
            projections.len(),
            geometries.len()
        )));
    }
    let mut offsets = Vec::with_capacity(geometries.len());
    let mut at = 0;
    for g in geometries {
        offsets.push(at);
        at += g.cols * g.rows;
    }
    let mut filtered = projections.to_vec();
    let sources: Vec<Point3<f64>> = geometries
        .iter()
        .map(|g| match g.beam {
            Beam::Cone { source_mm } => source_mm,
            Beam::Parallel { .. } => unreachable!("CircleFit::fit refuses parallel beams"),
        })
        .collect();
    // Per frame: R (source to rotation centre along the normal) and the back-projection
    // factor ½ Δβ R² (the 1/U² is applied per voxel).
    let mut weights = Vec::with_capacity(geometries.len());
    let mut frames: Vec<&mut [f32]> = Vec::with_capacity(geometries.len());
    let mut rest = filtered.as_mut_slice();
    for g in geometries {
        let (head, tail) = rest.split_at_mut(g.cols * g.rows);
        frames.push(head);
        rest = tail;
    }
    for (i, g) in geometries.iter().enumerate() {
        let normal = g.u_mm.cross(&g.v_mm).normalize();
        let d = (g.detector_origin_mm - sources[i]).dot(&normal).abs();
        let r = (circle.centre_mm - sources[i]).dot(&normal).abs();
        weights.push((d, r));
    }
    frames
        .par_iter_mut()
        .zip(geometries.par_iter().zip(sources.par_iter().zip(&weights)))
        .for_each(|(data, (g, (&source, &(d, r))))| {
            let len = (2 * g.cols).next_power_of_two();
            let response = ramp_response(len);
            let virtual_pitch = g.u_mm.norm() * r / d;
            filter_frame(g, source, data, &response, 1.0 / virtual_pitch);
        });
    let maps: Vec<ProjectiveMap> = geometries
        .iter()
        .zip(&sources)
        .map(|(g, &s)| ProjectiveMap::new(g, s))
        .collect();
    let factors: Vec<f64> = weights
        .iter()
        .zip(&circle.spacing_rad)
        .map(|(&(_, r), &dbeta)| 0.5 * dbeta * r * r)
        .collect();
    let [nx, ny, _] = grid.size;
    let mut data = vec![0.0f32; grid.len()];
    data.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slice)| {
            let mut acc = vec![0.0f64; nx * ny];
            for (f, map) in maps.iter().enumerate() {
                let g = &geometries[f];
                let frame = &filtered[offsets[f]..offsets[f] + g.cols * g.rows];
                let [c, r, w] = &map.rows;
                for j in 0..ny {
                    let p = grid.voxel_centre_mm(0, j, k);
                    let at = |row: &[f64; 4]| row[0] * p.x + row[1] * p.y + row[2] * p.z + row[3];
                    let (mut cw, mut rw, mut ww) = (at(c), at(r), at(w));
                    let step = grid.voxel_mm[0];
                    for a in &mut acc[j * nx..(j + 1) * nx] {
                        if ww > 0.0 {
                            let depth = ww / map.normal_length;
                            let value = sample(frame, g.cols, g.rows, cw / ww, rw / ww);
                            *a += factors[f] * value / (depth * depth);
                        }
                        cw += c[0] * step;
                        rw += r[0] * step;
                        ww += w[0] * step;
                    }
                }
            }
            for (s, a) in slice.iter_mut().zip(&acc) {
                *s = *a as f32;
            }
        });
    Ok((Volume { grid, data }, circle))
}
