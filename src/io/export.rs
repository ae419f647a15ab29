//! Geometry exports for other reconstruction tools.
//!
//! * ASTRA `cone_vec`: per frame 12 numbers in mm, holder frame: source, detector centre,
//!   u (one column step), v (one row step).
//! * RTK `ThreeDCircularProjectionGeometry` XML. RTK builds its per-projection parameters
//!   from `AddProjection(source, detector, rowVector, columnVector)`; this module does the
//!   same conversion itself: the detector orientation matrix with rows (r, c, n = r × c)
//!   is decomposed into ZXY Euler angles (whose negatives are RTK's gantry, out-of-plane
//!   and in-plane angles), `SID = n·S`, `SDD = n·(S − D)`, source offsets `(S·r, S·c)` and
//!   projection offsets `(D·r, D·c)`. RTK's row 0 is at the bottom of the image (robct
//!   row `rows − 1 − j`), so its column vector is −v; the detector position is the
//!   detector centre, i.e. RTK projections must carry a centred origin
//!   (−(N − 1)/2 × spacing per axis).
//!
//! RTK's world can be the holder frame ([`RtkFrame::Holder`], exact for any trajectory) or
//! the holder frame re-expressed as (x, y, z) = (u, w, −v) ([`RtkFrame::AxisY`]): a circle
//! about the holder axis w then turns about RTK's y, which RTK's FDK (its angular-gap
//! weights and short-scan logic) assumes. Both are exact; they differ only in which axes
//! RTK's volume has.

use crate::geometry::{Beam, BeamKind, Pose, ProjectionGeometry, Setup};
use nalgebra::{Matrix3, Matrix3x4, Matrix4};
use std::fmt::Write;

/// One ASTRA `cone_vec` row per pose: source, detector centre, u, v (mm, holder frame).
pub fn astra_rows(setup: &Setup, poses: &[Pose]) -> Vec<[f64; 12]> {
    poses
        .iter()
        .map(|pose| {
            let g = ProjectionGeometry::from_pose(setup, pose, BeamKind::Cone);
            let Beam::Cone { source_mm } = g.beam else {
                unreachable!("cone geometry requested")
            };
            let d = g.detector_centre_mm();
            [
                source_mm.x,
                source_mm.y,
                source_mm.z,
                d.x,
                d.y,
                d.z,
                g.u_mm.x,
                g.u_mm.y,
                g.u_mm.z,
                g.v_mm.x,
                g.v_mm.y,
                g.v_mm.z,
            ]
        })
        .collect()
}

/// ASTRA `cone_vec` rows as text, one frame per line.
pub fn astra_text(setup: &Setup, poses: &[Pose]) -> String {
    let mut out = String::new();
    for row in astra_rows(setup, poses) {
        let line: Vec<String> = row.iter().map(|v| format!("{v:.9}")).collect();
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    out
}

/// RTK's nine parameters of one projection (angles in radians in [0, 2π), mm) and its
/// 3 × 4 matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtkProjection {
    pub gantry_rad: f64,
    pub out_of_plane_rad: f64,
    pub in_plane_rad: f64,
    pub source_to_isocenter_mm: f64,
    pub source_to_detector_mm: f64,
    pub source_offset_mm: [f64; 2],
    pub projection_offset_mm: [f64; 2],
    pub matrix: Matrix3x4<f64>,
}

fn wrap_2pi(a: f64) -> f64 {
    a.rem_euclid(std::f64::consts::TAU)
}

fn rot_x(a: f64) -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, a.cos(), -a.sin(), 0.0, a.sin(), a.cos())
}
fn rot_y(a: f64) -> Matrix3<f64> {
    Matrix3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos())
}
fn rot_z(a: f64) -> Matrix3<f64> {
    Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
}

/// The world RTK's geometry is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtkFrame {
    /// The holder frame (u, v, w), as every other robct file.
    Holder,
    /// (x, y, z) = (u, w, −v): the holder axis is RTK's y, the axis RTK's FDK expects a
    /// circular scan to turn about. A right-handed rotation of the holder frame.
    AxisY,
}

impl RtkFrame {
    /// The pose of the holder frame in this frame: `p_rtk = R · p_holder`.
    pub fn from_holder(self) -> Pose {
        match self {
            RtkFrame::Holder => Pose::identity(),
            RtkFrame::AxisY => Pose::new(
                nalgebra::UnitQuaternion::from_rotation_matrix(
                    &nalgebra::Rotation3::from_matrix_unchecked(Matrix3::new(
                        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0,
                    )),
                ),
                nalgebra::Vector3::zeros(),
            ),
        }
    }
}

/// The RTK projection of one frame from its source S, detector centre D, row direction r
/// (robct's u) and column direction c (−v, RTK's bottom-up rows), all in the holder frame.
pub fn rtk_projection(setup: &Setup, pose: &Pose) -> RtkProjection {
    rtk_projection_in(setup, pose, RtkFrame::Holder)
}

/// [`rtk_projection`] with RTK's world in `frame`: the frame's pose is
/// `pose ∘ frame⁻¹` (holder → source composed with RTK world → holder).
pub fn rtk_projection_in(setup: &Setup, pose: &Pose, frame: RtkFrame) -> RtkProjection {
    let pose = pose.compose(&frame.from_holder().inverse());
    let g = ProjectionGeometry::from_pose(setup, &pose, BeamKind::Cone);
    let Beam::Cone { source_mm } = g.beam else {
        unreachable!("cone geometry requested")
    };
    let s = source_mm.coords;
    let d = g.detector_centre_mm().coords;
    let r = g.u_mm.normalize();
    let c = -g.v_mm.normalize();
    let n = r.cross(&c);
    let m = Matrix3::from_rows(&[r.transpose(), c.transpose(), n.transpose()]);
    // ZXY Euler angles of m = Rz(z) Rx(x) Ry(y).
    let x = m[(2, 1)].clamp(-1.0, 1.0).asin();
    let (y, z) = if x.cos().abs() > 1e-5 {
        ((-m[(2, 0)]).atan2(m[(2, 2)]), (-m[(0, 1)]).atan2(m[(1, 1)]))
    } else {
        (m[(1, 0)].atan2(m[(0, 0)]), 0.0)
    };
    let (gantry, out_of_plane, in_plane) = (-y, -x, -z);
    let sid = n.dot(&s);
    let sdd = n.dot(&(s - d));
    let (sx, sy) = (s.dot(&r), s.dot(&c));
    let (px, py) = (d.dot(&r), d.dot(&c));
    // RTK's matrix: T(sx − px, sy − py) · Mag(−sdd, −sid) · T(−sx, −sy, 0) · M_R with
    // M_R = Rz(−in_plane) Rx(−out_of_plane) Ry(−gantry).
    let rotation = rot_z(-in_plane) * rot_x(-out_of_plane) * rot_y(-gantry);
    let mut m_r = Matrix4::identity();
    m_r.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
    let mut source_shift = Matrix4::identity();
    source_shift[(0, 3)] = -sx;
    source_shift[(1, 3)] = -sy;
    let magnification = Matrix3x4::new(
        -sdd, 0.0, 0.0, 0.0, 0.0, -sdd, 0.0, 0.0, 0.0, 0.0, 1.0, -sid,
    );
    let offset = Matrix3::new(1.0, 0.0, sx - px, 0.0, 1.0, sy - py, 0.0, 0.0, 1.0);
    RtkProjection {
        gantry_rad: wrap_2pi(gantry),
        out_of_plane_rad: wrap_2pi(out_of_plane),
        in_plane_rad: wrap_2pi(in_plane),
        source_to_isocenter_mm: sid,
        source_to_detector_mm: sdd,
        source_offset_mm: [sx, sy],
        projection_offset_mm: [px, py],
        matrix: offset * magnification * source_shift * m_r,
    }
}

/// RTK's geometry XML for `poses` in the holder frame, every parameter per projection.
pub fn rtk_xml(setup: &Setup, poses: &[Pose]) -> String {
    rtk_xml_in(setup, poses, RtkFrame::Holder)
}

/// RTK's geometry XML for `poses` with RTK's world in `frame`.
pub fn rtk_xml_in(setup: &Setup, poses: &[Pose], frame: RtkFrame) -> String {
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n<!DOCTYPE RTKGEOMETRY>\n");
    out.push_str(
        "<!-- written by robct: projections need a centred origin and RTK's bottom-up rows \
         (RTK row j = robct row rows-1-j) -->\n",
    );
    out.push_str(match frame {
        RtkFrame::Holder => "<!-- world: the holder frame (x, y, z) = (u, v, w) -->\n",
        RtkFrame::AxisY => {
            "<!-- world: (x, y, z) = (u, w, -v) of the holder frame, so that a circle about \
             the holder axis turns about RTK's y as its FDK expects -->\n"
        }
    });
    out.push_str("<RTKThreeDCircularGeometry version=\"3\">\n");
    for pose in poses {
        let p = rtk_projection_in(setup, pose, frame);
        out.push_str("  <Projection>\n");
        for (name, value) in [
            ("GantryAngle", p.gantry_rad.to_degrees()),
            ("OutOfPlaneAngle", p.out_of_plane_rad.to_degrees()),
            ("InPlaneAngle", p.in_plane_rad.to_degrees()),
            ("SourceToIsocenterDistance", p.source_to_isocenter_mm),
            ("SourceOffsetX", p.source_offset_mm[0]),
            ("SourceOffsetY", p.source_offset_mm[1]),
            ("SourceToDetectorDistance", p.source_to_detector_mm),
            ("ProjectionOffsetX", p.projection_offset_mm[0]),
            ("ProjectionOffsetY", p.projection_offset_mm[1]),
        ] {
            let _ = writeln!(out, "    <{name}>{value:.12}</{name}>");
        }
        out.push_str("    <Matrix>\n");
        for row in 0..3 {
            let values: Vec<String> = (0..4)
                .map(|k| format!("{:.12}", p.matrix[(row, k)]))
                .collect();
            let _ = writeln!(out, "      {}", values.join(" "));
        }
        out.push_str("    </Matrix>\n  </Projection>\n");
    }
    out.push_str("</RTKThreeDCircularGeometry>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PoseJson;
    use nalgebra::{Point3, Vector3};

    fn poses() -> Vec<Pose> {
        [
            [0.0, 0.0, 90.0],
            [30.0, -20.0, 100.0],
            [170.0, 85.0, -40.0],
            [-60.0, 10.0, 0.0],
        ]
        .iter()
        .map(|&a| {
            Pose::from_json(&PoseJson {
                rz_ry_rx_deg: a,
                t_mm: [1.5, -2.0, 403.0],
            })
        })
        .collect()
    }

    #[test]
    fn rtk_matrix_projects_like_robct_with_flipped_rows() {
        let mut setup = Setup::paper();
        setup.detector.principal_px = [352.25, 366.75];
        let d = &setup.detector;
        for pose in poses() {
            let p = rtk_projection(&setup, &pose);
            assert!(p.source_to_isocenter_mm > 0.0 && p.source_to_detector_mm > 0.0);
            assert!((p.source_to_detector_mm - setup.sdd_mm).abs() < 1e-9);
            for x in [
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(10.0, -15.0, 20.0),
                Point3::new(-17.0, 5.0, -25.0),
            ] {
                let expected = setup.project(&pose, &x);
                let h = p.matrix * x.to_homogeneous();
                let (u_mm, v_mm) = (h.x / h.z, h.y / h.z);
                // Centred RTK origin, bottom-up rows.
                let col = u_mm / d.pixel_mm[0] + (d.cols as f64 - 1.0) / 2.0;
                let rtk_row = v_mm / d.pixel_mm[1] + (d.rows as f64 - 1.0) / 2.0;
                let row = d.rows as f64 - 1.0 - rtk_row;
                assert!(
                    (col - expected.x).abs() < 1e-6 && (row - expected.y).abs() < 1e-6,
                    "{col} {row} vs {expected}"
                );
            }
        }
        let xml = rtk_xml(&setup, &poses());
        assert_eq!(xml.matches("<Projection>").count(), 4);
    }

    #[test]
    fn astra_vectors_reproduce_the_projection() {
        let setup = Setup::paper();
        for (pose, row) in poses().iter().zip(astra_rows(&setup, &poses())) {
            let src = Point3::new(row[0], row[1], row[2]);
            let centre = Point3::new(row[3], row[4], row[5]);
            let u = Vector3::new(row[6], row[7], row[8]);
            let v = Vector3::new(row[9], row[10], row[11]);
            assert!((u.norm() - 0.6).abs() < 1e-12 && u.dot(&v).abs() < 1e-9);
            let x = Point3::new(8.0, -3.0, 12.0);
            let px = setup.project(pose, &x);
            // The pixel's point on the detector, and the ray from the source through x.
            let cc = (setup.detector.cols as f64 - 1.0) / 2.0;
            let cr = (setup.detector.rows as f64 - 1.0) / 2.0;
            let hit = centre + u * (px.x - cc) + v * (px.y - cr);
            let ray = (hit - src).normalize();
            let off = (x - src) - ray * (x - src).dot(&ray);
            assert!(off.norm() < 1e-9);
        }
        assert_eq!(astra_text(&setup, &poses()).lines().count(), 4);
    }

    #[test]
    fn axis_y_frame_turns_a_circle_about_rtk_y_with_exact_matrices() {
        let mut setup = Setup::paper();
        setup.detector.principal_px = [352.25, 366.75];
        let d = setup.detector;
        let n = 36;
        let to_rtk = RtkFrame::AxisY.from_holder();
        let mut gantry = Vec::new();
        for i in 0..n {
            let pose =
                crate::recon::circular_pose(i as f64 * std::f64::consts::TAU / n as f64, 400.0);
            let p = rtk_projection_in(&setup, &pose, RtkFrame::AxisY);
            // A pure gantry rotation: no out-of-plane or in-plane angle.
            for a in [p.out_of_plane_rad, p.in_plane_rad] {
                let a = a.min(std::f64::consts::TAU - a);
                assert!(a < 1e-9, "out-of-plane / in-plane {a}");
            }
            gantry.push(p.gantry_rad.to_degrees());
            // Exact: a holder point, expressed in RTK's world, projects where robct puts it.
            for x in [
                Point3::new(10.0, -15.0, 20.0),
                Point3::new(-17.0, 5.0, -25.0),
            ] {
                let expected = setup.project(&pose, &x);
                let h = p.matrix * to_rtk.apply(&x).to_homogeneous();
                let col = h.x / h.z / d.pixel_mm[0] + (d.cols as f64 - 1.0) / 2.0;
                let row =
                    d.rows as f64 - 1.0 - (h.y / h.z / d.pixel_mm[1] + (d.rows as f64 - 1.0) / 2.0);
                assert!((col - expected.x).abs() < 1e-6 && (row - expected.y).abs() < 1e-6);
            }
        }
        // Evenly spaced gantry angles: RTK's angular gaps are all 10°.
        let mut sorted = gantry.clone();
        sorted.sort_by(f64::total_cmp);
        for pair in sorted.windows(2) {
            assert!((pair[1] - pair[0] - 10.0).abs() < 1e-6, "{gantry:?}");
        }
        // In the holder frame the same circle is not a gantry rotation (the defect labs
        // saw: RTK's FDK weighted it wrongly).
        let p = rtk_projection(&setup, &crate::recon::circular_pose(0.3, 400.0));
        let deviation = |a: f64| a.min(std::f64::consts::TAU - a);
        let off = deviation(p.out_of_plane_rad).max(deviation(p.in_plane_rad));
        assert!(off > 0.1, "{p:?}");
        let xml = rtk_xml_in(&setup, &poses(), RtkFrame::AxisY);
        assert!(xml.contains("(u, w, -v)"));
    }
}
