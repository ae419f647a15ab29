use super::*;
use crate::calib::score::{interior_grid, quantile, raw_and_aligned_um, truth_in_cad_gauge};
use crate::geometry::Setup;
use crate::holder::Holder;
use rand::{rngs::SmallRng, SeedableRng};
use rand_distr::{Distribution, Normal};

#[test]
fn sphere_jacobian_matches_finite_differences() {
    let camera = Camera::new(&Setup::paper());
    let pose = Pose::from_rz_ry_rx(0.3, -0.2, 1.4, Vector3::new(3.0, -2.0, 410.0));
    let p = Vector3::new(18.0, -4.0, 12.0);
    let uv = Vector2::new(300.0, 200.0);
    let (_, jp, js) = residual_and_jacobians(&camera, &pose, &p, &uv);
    let h = 1e-6;
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = h;
        let fd = (residual_and_jacobians(&camera, &pose, &(p + d), &uv).0
            - residual_and_jacobians(&camera, &pose, &(p - d), &uv).0)
            / (2.0 * h);
        assert!((fd - js.column(k)).norm() < 1e-6, "sphere {k}");
    }
    for k in 0..6 {
        let mut s = Vector6::zeros();
        s[k] = h;
        let at = |s: Vector6<f64>| {
            let q = increment(
                &pose,
                &Vector3::new(s[0], s[1], s[2]),
                &Vector3::new(s[3], s[4], s[5]),
            );
            residual_and_jacobians(&camera, &q, &p, &uv).0
        };
        let fd = (at(s) - at(-s)) / (2.0 * h);
        assert!((fd - jp.column(k)).norm() < 1e-5, "pose {k}");
    }
}

/// Nominal poses of `n` frames about the holder axis, tilted by ±`tilt_deg`
/// (sinusoidally over the turn), turning through `range_deg`.
fn circle(n: usize, tilt_deg: f64, range_deg: f64) -> Vec<Pose> {
    (0..n)
        .map(|k| {
            let theta = (range_deg * k as f64 / n as f64).to_radians();
            let tilt = tilt_deg.to_radians() * (std::f64::consts::TAU * k as f64 / n as f64).sin();
            Pose::from_rz_ry_rx(
                0.0,
                theta,
                90f64.to_radians() + tilt,
                Vector3::new(0.0, 0.0, 400.0),
            )
        })
        .collect()
}

/// Exact projections of `spheres` at `poses` with Gaussian centre noise.
fn observe(spheres: &[Point3<f64>], poses: &[Pose], noise_px: f64) -> Vec<HolderFrame> {
    let camera = Camera::new(&Setup::paper());
    let mut rng = SmallRng::seed_from_u64(9);
    let noise = Normal::new(0.0, noise_px).unwrap();
    let err = Normal::new(0.0, 0.3).unwrap();
    poses
        .iter()
        .map(|pose| {
            let observations = spheres
                .iter()
                .enumerate()
                .map(|(sphere, p)| SphereObservation {
                    sphere,
                    uv_px: camera.project(&pose.apply(p).coords)
                        + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)),
                })
                .collect();
            // Start each frame from a pose that is off, as a CAD fit would be.
            let mut e = || err.sample(&mut rng);
            let start = increment(
                pose,
                &Vector3::new(e(), e(), e()).map(|x: f64| x.to_radians()),
                &Vector3::new(e(), e(), e()),
            );
            HolderFrame {
                pose: start,
                observations,
            }
        })
        .collect()
}

/// The default refinement of `frames` from the CAD spheres, on the paper's camera.
fn refine_from_cad(cad: &[Point3<f64>], frames: &[HolderFrame]) -> HolderRefinement {
    let camera = Camera::new(&Setup::paper());
    refine_holder(&camera, cad, cad, frames, &HolderRefineOptions::default()).unwrap()
}

/// A simulated scan of a holder as built: its CAD and true spheres, true poses and views.
struct AsBuiltScan {
    cad: Vec<Point3<f64>>,
    built: Vec<Point3<f64>>,
    truth: Vec<Pose>,
    frames: Vec<HolderFrame>,
}

/// The CAD spheres, a holder as built (N(0, 0.06 mm), seed 4), the true poses of a 24-frame
/// circle tilted ±20° and their views with 0.04 px centre noise.
fn as_built_scan() -> AsBuiltScan {
    let cad = Holder::builtin().sphere_centres();
    let built = Holder::builtin()
        .perturbed(0.06, 4)
        .unwrap()
        .sphere_centres();
    let truth = circle(24, 20.0, 360.0);
    let frames = observe(&built, &truth, 0.04);
    AsBuiltScan {
        cad,
        built,
        truth,
        frames,
    }
}

#[test]
fn a_holder_as_built_is_recovered_in_the_cad_gauge() {
    let AsBuiltScan {
        cad,
        built,
        truth,
        frames,
    } = as_built_scan();
    check_support(&frames, &HolderRefineOptions::default()).unwrap();
    let camera = Camera::new(&Setup::paper());
    let r = refine_from_cad(&cad, &frames);
    // The truth expressed in the frame the CAD model pins; the refined spheres and
    // poses must land there.
    let gauge = truth_in_cad_gauge(&cad, &built, &truth);
    let src: Vec<Vector3<f64>> = cad.iter().map(|p| p.coords).collect();
    let dst: Vec<Vector3<f64>> = built.iter().map(|p| p.coords).collect();
    let (scale, s) = crate::calib::score::similarity_fit(&src, &dst, true);
    let sphere_err_um: Vec<f64> = r
        .spheres_mm
        .iter()
        .zip(&built)
        .map(|(p, b)| {
            let expected = s.inverse().apply(b).coords / scale;
            (p.coords - expected).norm() * 1000.0
        })
        .collect();
    let grid = interior_grid();
    let (in_gauge, _) = raw_and_aligned_um(&camera, &grid, &r.poses, &gauge);
    let std_um = r
        .spheres_std_mm
        .iter()
        .map(|s| Vector3::from(*s).norm() * 1000.0);
    let max_std_um = std_um.fold(0.0, f64::max);
    eprintln!(
        "spheres {:.2} µm median / {:.2} max from truth (std ≤ {max_std_um:.2}); poses {:.2} µm median, {:.2} p95 in the gauge; chi2/dof {:.0}; rms {:.3} -> {:.3} px; {} steps",
        quantile(&sphere_err_um, 0.5),
        quantile(&sphere_err_um, 1.0),
        quantile(&in_gauge, 0.5),
        quantile(&in_gauge, 0.95),
        r.chi2_per_dof,
        r.rms_before_px,
        r.rms_after_px,
        r.iterations
    );
    assert!(r.refined.iter().all(|&f| f));
    assert!(quantile(&sphere_err_um, 1.0) < 6.0 * max_std_um.max(0.5));
    assert!(quantile(&sphere_err_um, 0.5) < 3.0, "{sphere_err_um:?}");
    // The same views of a perfect holder: the per-frame noise floor (mostly depth,
    // which one frame knows only from its magnification).
    let perfect = refine_holder(
        &camera,
        &cad,
        &cad,
        &observe(&cad, &truth, 0.04),
        &HolderRefineOptions::default(),
    )
    .unwrap();
    let (floor, _) = raw_and_aligned_um(&camera, &grid, &perfect.poses, &truth);
    eprintln!(
        "perfect holder, same views: {:.2} µm median, {:.2} p95",
        quantile(&floor, 0.5),
        quantile(&floor, 0.95)
    );
    assert!(quantile(&in_gauge, 0.5) < 1.3 * quantile(&floor, 0.5) + 1.0);
    assert!(quantile(&in_gauge, 0.95) < 1.3 * quantile(&floor, 0.95) + 2.0);
    assert!(r.chi2_per_dof > 50.0);
    assert!(r.rms_after_px < 0.07 && r.rms_before_px > 0.2);
}

#[test]
fn a_perfect_holder_is_left_unchanged_within_noise() {
    let cad = Holder::builtin().sphere_centres();
    let truth = circle(24, 20.0, 360.0);
    let frames = observe(&cad, &truth, 0.04);
    let r = refine_from_cad(&cad, &frames);
    let d = r.displacements_mm(&cad);
    eprintln!(
        "perfect holder: chi2/dof {:.2}, displacement median {:.2} µm, max {:.2} µm",
        r.chi2_per_dof,
        quantile(&d, 0.5) * 1000.0,
        quantile(&d, 1.0) * 1000.0
    );
    assert!(r.chi2_per_dof < 2.0, "{}", r.chi2_per_dof);
    for (i, (m, s)) in d.iter().zip(&r.spheres_std_mm).enumerate() {
        assert!(*m < 5.0 * Vector3::from(*s).norm(), "sphere {i}: {m} mm");
    }
}

#[test]
fn short_or_alike_views_are_refused_and_a_plain_circle_is_not_degenerate() {
    let cad = Holder::builtin().sphere_centres();
    let options = HolderRefineOptions::default();
    let short = observe(&cad, &circle(3, 20.0, 360.0), 0.04);
    let e = check_support(&short, &options).unwrap_err().to_string();
    assert!(e.contains("too short") && e.contains("3 frames"), "{e}");
    let alike = observe(&cad, &circle(12, 2.0, 20.0), 0.04);
    let e = check_support(&alike, &options).unwrap_err().to_string();
    assert!(e.contains("too alike"), "{e}");
    // Views about one axis with no tilt triangulate every sphere as well: the
    // axis coordinate is seen in every view, the other two from the turn.
    let built = Holder::builtin()
        .perturbed(0.06, 5)
        .unwrap()
        .sphere_centres();
    let flat = circle(24, 0.0, 360.0);
    let frames = observe(&built, &flat, 0.04);
    check_support(&frames, &options).unwrap();
    let camera = Camera::new(&Setup::paper());
    let r = refine_holder(&camera, &cad, &cad, &frames, &options).unwrap();
    let gauge = truth_in_cad_gauge(&cad, &built, &flat);
    let (in_gauge, _) = raw_and_aligned_um(&camera, &interior_grid(), &r.poses, &gauge);
    eprintln!(
        "no tilt: poses {:.2} µm median in the gauge",
        quantile(&in_gauge, 0.5)
    );
    assert!(quantile(&in_gauge, 0.5) < 12.0);
    assert!(r
        .spheres_std_mm
        .iter()
        .all(|s| Vector3::from(*s).norm() < 0.005));
    // Sixteen views within 10° of one direction leave the depth of every sphere
    // poorly determined: refused by the standard deviations, not refined into noise.
    let narrow = observe(&built, &circle(16, 1.0, 10.0), 0.04);
    let loose = HolderRefineOptions {
        min_spread_rad: 0.0,
        ..options
    };
    let e = refine_holder(&camera, &cad, &cad, &narrow, &loose)
        .unwrap_err()
        .to_string();
    assert!(e.contains("do not determine"), "{e}");
}

#[test]
fn detector_jacobian_matches_finite_differences() {
    let base = Camera::new(&Setup::paper());
    let q = Vector3::new(14.0, -9.0, 395.0);
    let camera_at = |g: Vector3<f64>| Camera {
        fu_px: base.fu_px * g[2],
        fv_px: base.fv_px * g[2],
        cx_px: g[0],
        cy_px: g[1],
        ..base
    };
    let at = |g: Vector3<f64>| camera_at(g).project(&q);
    let g = Vector3::new(361.0, 357.5, 1.003);
    let j = detector_jacobian(&camera_at(g), &at(g), g[2]);
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = 1e-6;
        let fd = (at(g + d) - at(g - d)) / 2e-6;
        assert!(
            (fd - j.column(k)).norm() < 1e-5,
            "parameter {k}: {fd} vs {}",
            j.column(k)
        );
    }
}

/// A holder as built seen by a detector whose sdd and principal point are off: refined
/// together, the detector lands within a few standard deviations of the truth and the
/// spheres where the CAD frame sees the true ones. (The principal point is known only
/// to a few px: a shift of the image is nearly a shift of every pose.)
#[test]
fn a_holder_and_a_detector_that_are_both_off_are_refined_together() {
    // The views come from the true detector (`observe` uses the paper's setup); the
    // refinement starts from a setup whose sdd is 8 mm long and principal point 1.5 px off.
    let AsBuiltScan {
        cad, built, frames, ..
    } = as_built_scan();
    let true_camera = Camera::new(&Setup::paper());
    let mut wrong = Setup::paper();
    wrong.sdd_mm += 8.0;
    wrong.detector.principal_px[0] += 1.5;
    wrong.detector.principal_px[1] -= 1.0;
    let camera = Camera::new(&wrong);
    let joint = HolderRefineOptions {
        refine_principal: true,
        refine_sdd: true,
        ..HolderRefineOptions::default()
    };
    let r = refine_holder(&camera, &cad, &cad, &frames, &joint).unwrap();
    let d = r.detector.as_ref().expect("the detector was refined");
    let sdd_mm = wrong.sdd_mm * d.magnification;
    let sdd_std_mm = wrong.sdd_mm * d.magnification_std.unwrap();
    let [cx_std, cy_std] = d.principal_std_px.unwrap();
    eprintln!(
        "joint: sdd {sdd_mm:.3} ± {sdd_std_mm:.3} mm (truth {}), principal ({:.3} ± {cx_std:.3}, {:.3} ± {cy_std:.3}) px (truth {}, {}), change {:.0} σ, rms {:.3} px",
        Setup::paper().sdd_mm,
        d.camera.cx_px,
        d.camera.cy_px,
        true_camera.cx_px,
        true_camera.cy_px,
        d.change_sigma,
        r.rms_after_px
    );
    assert!((sdd_mm - Setup::paper().sdd_mm).abs() < 4.0 * sdd_std_mm + 0.05);
    assert!((d.camera.cx_px - true_camera.cx_px).abs() < 4.0 * cx_std + 0.01);
    assert!((d.camera.cy_px - true_camera.cy_px).abs() < 4.0 * cy_std + 0.01);
    assert!(d.change_sigma > 10.0, "{}", d.change_sigma);
    assert!(r.rms_after_px < 0.07, "{}", r.rms_after_px);

    let src: Vec<Vector3<f64>> = cad.iter().map(|p| p.coords).collect();
    let dst: Vec<Vector3<f64>> = built.iter().map(|p| p.coords).collect();
    let (scale, s) = crate::calib::score::similarity_fit(&src, &dst, true);
    let sphere_err_um = |spheres: &[Point3<f64>]| -> Vec<f64> {
        spheres
            .iter()
            .zip(&built)
            .map(|(p, b)| (p.coords - s.inverse().apply(b).coords / scale).norm() * 1000.0)
            .collect()
    };
    let joint_err = sphere_err_um(&r.spheres_mm);
    eprintln!(
        "spheres vs truth: median {:.2} µm, max {:.2}",
        quantile(&joint_err, 0.5),
        quantile(&joint_err, 1.0)
    );
    assert!(quantile(&joint_err, 0.5) < 3.0, "{joint_err:?}");
}
