//! Tests of the renderer against exact chords, the formats' projection and finer rendering.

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
fn binning_is_the_block_mean_and_traces_the_binned_detectors_rays() {
    // One ray per unbinned pixel, binned 4 × 4: the 16 rays of a binned pixel are exactly
    // the rays a 4 × 4-supersampled rendering on the binned detector (pitch × 4, principal
    // point moved as docs/formats.md says) traces, so every pixel must agree with it. The
    // renderer supersamples holder and sample separately (T = mean T_sample × mean
    // T_holder), so each is checked alone.
    let bin = 4;
    let mut setup = Setup::paper();
    setup.detector = Detector {
        cols: 720,
        rows: 720,
        pixel_mm: [0.15, 0.15],
        principal_px: [359.5, 363.0],
    };
    let p = pose([10.0, 5.0, 90.0], [0.3, -0.2, 1600.0]);
    for (part, holder, sample) in [
        ("holder", Some(Holder::builtin()), Sample::Empty),
        ("walnut", None, Sample::Analytic(AnalyticPhantom::walnut())),
    ] {
        let renderer = |supersample, bin| {
            let options = RenderOptions {
                supersample,
                sample_supersample: supersample,
                bin,
                ..RenderOptions::default()
            };
            Renderer::new(holder.as_ref(), sample.clone(), options).unwrap()
        };
        let binned_renderer = renderer(1, bin);
        let img = binned_renderer.transmission(&setup, &p).unwrap();
        assert_eq!((img.cols, img.rows), (180, 180));
        let unbinned = renderer(1, 1).transmission(&setup, &p).unwrap();
        let coarse_setup = Setup {
            detector: binned_renderer.output_detector(&setup),
            ..setup.clone()
        };
        let coarse = renderer(bin, 1)
            .render_unbinned_with(&coarse_setup, &p, false)
            .unwrap();
        let (mut worst_block, mut worst_coarse) = (0.0f64, 0.0f64);
        for row in 0..img.rows {
            for col in 0..img.cols {
                let block_mean = (0..bin * bin)
                    .map(|k| unbinned.at(col * bin + k % bin, row * bin + k / bin) as f64)
                    .sum::<f64>()
                    / (bin * bin) as f64;
                let value = img.at(col, row) as f64;
                worst_block = worst_block.max((value - block_mean).abs());
                worst_coarse = worst_coarse.max((value - coarse.at(col, row) as f64).abs());
            }
        }
        assert!(
            worst_block < 1e-6,
            "{part}: binned vs block mean {worst_block}"
        );
        assert!(
            worst_coarse < 1e-6,
            "{part}: binned vs binned detector {worst_coarse}"
        );
        // Not vacuous: the part covers a good share of the frame, and not all of it.
        let darkest = img.data.iter().fold(1.0f32, |a, &b| a.min(b));
        let covered = img.data.iter().filter(|&&t| t < 0.999).count();
        assert!(darkest < 0.9, "{part}: darkest binned pixel {darkest}");
        assert!(
            covered > 1000 && covered < img.data.len() - 1000,
            "{part}: {covered} covered pixels"
        );
    }
}
