//! The reports' JSON keys are a contract (scripts and tests read `robct bench --json`):
//! each report is serialised and its key paths compared with those `robct bench --json`
//! printed before the reports were typed.

use super::calibrate::{
    CalibrateReport, CostReport, FitScores, HolderAsBuiltReport, HolderAsBuiltScores,
};
use super::projector::{PaperEstimate, ProjectorCase};
use super::*;

/// Every key path of `value`: object keys joined by dots, the first element of an array of
/// objects as `[]`.
fn key_paths(value: &serde_json::Value) -> Vec<String> {
    fn walk(value: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
        match value {
            serde_json::Value::Object(map) => {
                for (key, v) in map {
                    let path = if prefix.is_empty() {
                        key.clone()
                    } else {
                        format!("{prefix}.{key}")
                    };
                    out.push(path.clone());
                    walk(v, &path, out);
                }
            }
            serde_json::Value::Array(items) => {
                if let Some(first @ serde_json::Value::Object(_)) = items.first() {
                    walk(first, &format!("{prefix}[]"), out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(value, "", &mut out);
    out.sort();
    out
}

/// `expected` (space-separated paths, each under `prefix.` where one is given) against
/// the report's paths.
fn assert_keys(report: &BenchReport, prefix: &str, expected: &str) {
    let mut want: Vec<String> = ["case", "threads", "peak_rss_mb"]
        .iter()
        .map(|k| k.to_string())
        .collect();
    if !prefix.is_empty() {
        want.push(prefix.to_string());
    }
    want.extend(expected.split_whitespace().map(|p| match prefix {
        "" => p.to_string(),
        _ => format!("{prefix}.{p}"),
    }));
    want.sort();
    let got = key_paths(&report.to_json().unwrap());
    assert_eq!(got, want, "{}", report.case);
}

const PROJECTOR_KEYS: &str = "back_cpu_s_per_pass back_s_per_pass back_updates_per_s \
    cg_cpu_s_per_iteration cg_s_per_iteration cpu_features cpu_share forward_cpu_s_per_pass \
    forward_s_per_pass forward_updates_per_s kernel_rays kernel_rays.back_avx2 \
    kernel_rays.back_avx512 kernel_rays.back_scalar kernel_rays.forward_avx2 \
    kernel_rays.forward_avx512 kernel_rays.forward_scalar kernel_rays.setup_avx2 \
    kernel_rays.setup_avx512 kernel_rays.setup_scalar kernels_ran ray_setup_s_per_pass rays \
    rays.groups rays.mean_planes rays.mixed_groups rays.rays_hitting rays.rays_per_axis \
    rays.setup_s simd updates_per_pass";

/// B1 shrunk to 16³ voxels and 4 views of 16² pixels: the same report in milliseconds.
fn tiny_projector_report() -> BenchReport {
    let case = ProjectorCase {
        detector_px: 16,
        pixel_mm: 27.0,
        frames: 4,
        voxels: 16,
        voxel_mm: 5.0,
        repetitions: 1,
        cg_iterations: 1,
        ..ProjectorCase::b1()
    };
    let timings = case.run().unwrap();
    let report = ProjectorReport::new(&timings, peak_rss_mb().unwrap_or(f64::NAN));
    BenchReport::new(Case::B1, CaseReport::Projector(report))
}

#[test]
fn projector_report_keeps_its_keys_and_lists_every_figure_once() {
    let report = tiny_projector_report();
    assert_keys(&report, "", PROJECTOR_KEYS);
    let json = report.to_json().unwrap();
    let CaseReport::Projector(projector) = &report.body else {
        unreachable!()
    };
    // The text report's figures are the JSON's numbers, unit for unit.
    let figures = projector.figures();
    for f in &figures {
        let value = &json[f.name];
        match value.as_f64() {
            Some(v) => assert_eq!(v, f.value, "{}", f.name),
            None => assert!(value.is_null() && f.value.is_nan(), "{}: {value}", f.name),
        }
    }
    let text = report.text().unwrap();
    let fields = projector.fields().unwrap();
    assert_eq!(text.lines().count(), figures.len() + fields.len(), "{text}");
    assert!(text.starts_with("updates_per_pass"), "{text}");
    let names: Vec<&str> = fields.iter().map(|(name, _)| *name).collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(
        names, sorted,
        "the text lists the further fields in key order"
    );
    assert!(
        fields.iter().all(|(_, value)| !value.is_null()),
        "{fields:?}"
    );
    // The path serialises under its own name, as the hand-built JSON wrote it.
    assert_eq!(json["simd"], projector.simd.name());
    // Views × pixels × voxels along the driving axis.
    assert_eq!(projector.updates_per_pass, (4 * 16 * 16 * 16) as f64);
}

#[test]
fn paper_report_keeps_its_keys() {
    let estimate = PaperEstimate {
        simd: SimdPath::Scalar,
        measured_frames: [4, 8],
        forward_s_per_frame: 1.0,
        back_s_per_frame: 1.0,
        fixed_s_per_pass: 0.0,
        volume_axpy_s: 0.1,
        projection_axpy_s: 0.1,
        forward_s_per_pass: 1000.0,
        back_s_per_pass: 1000.0,
        cg_s_per_iteration: 2000.0,
        threads: 2,
        peak_memory_bytes: 3_000_000_000,
        peak_memory_default_bytes: 9_000_000_000,
    };
    let report = BenchReport::new(
        Case::Paper,
        CaseReport::Results {
            results: CaseResults::Paper(PaperReport::new(estimate)),
            peak_rss_mb: Some(1.0),
        },
    );
    assert_keys(
        &report,
        "results",
        "back_s_per_frame back_s_per_pass cg_s_per_iteration cpu_features fixed_s_per_pass \
         forward_s_per_frame forward_s_per_pass measured_frames peak_memory_bytes \
         peak_memory_default_bytes peak_memory_default_gb peak_memory_gb projection_axpy_s \
         simd threads volume_axpy_s",
    );
    let json = report.to_json().unwrap();
    assert_eq!(json["results"]["peak_memory_default_gb"], 9.0);
    assert_eq!(json["results"]["peak_memory_bytes"], 3_000_000_000u64);
}

#[test]
fn quality_report_keeps_its_keys() {
    let poses = quality::near_circle_poses(12, 11);
    let mut heard = 0;
    let results = quality::quality_case(false, &poses, 16, &mut |_| heard += 1).unwrap();
    assert_eq!(heard, quality::standard_methods().len());
    let report = BenchReport::new(
        Case::B1q,
        CaseReport::Results {
            results: CaseResults::Quality(results),
            peak_rss_mb: peak_rss_mb(),
        },
    );
    assert_keys(
        &report,
        "results",
        "cpu_features methods methods[].chosen methods[].cpu_seconds methods[].flags \
         methods[].name methods[].psnr_db methods[].seconds noise_sigma trajectory voxel_mm \
         voxels",
    );
}

const COST_KEYS: &[&str] = &[
    "detect_cpu_ms_per_frame",
    "detect_ms_per_frame",
    "fit_cpu_ms_per_frame",
    "fit_ms_per_frame",
    "frames",
    "frames_ok",
    "median_um",
    "p95_um",
];

const FIT_SCORE_KEYS: &[&str] = &[
    "aligned_median_um",
    "aligned_p95_um",
    "all_fits_raw_median_um",
    "all_fits_raw_p95_um",
    "cad_gauge_median_um",
    "cad_gauge_p95_um",
    "frames_ok",
    "raw_median_um",
    "raw_p95_um",
];

#[test]
fn calibrate_report_keeps_its_keys_scored_or_failed() {
    let cost = CostReport {
        detect_ms_per_frame: 18.0,
        fit_ms_per_frame: 11.0,
        detect_cpu_ms_per_frame: None,
        fit_cpu_ms_per_frame: Some(11.0),
        median_um: 4.0,
        p95_um: 10.0,
        frames_ok: 12,
        frames: 12,
    };
    let scores = FitScores {
        all_fits_raw_median_um: 5.0,
        all_fits_raw_p95_um: 9.0,
        frames_ok: 36,
        raw_median_um: 5.0,
        raw_p95_um: 9.0,
        aligned_median_um: 3.0,
        aligned_p95_um: 6.0,
        cad_gauge_median_um: 2.0,
        cad_gauge_p95_um: f64::NAN,
    };
    let scored = HolderAsBuiltReport::Scored(Box::new(HolderAsBuiltScores {
        frames: 36,
        sphere_sigma_mm: 0.06,
        blur_px: 0.6,
        refine_s: 1.0,
        refine_threads: 2,
        refinement_applied: true,
        chi2_per_dof: 1.1,
        sphere_displacement_median_mm: 0.05,
        cad_holder: scores.clone(),
        refined_holder: scores,
    }));
    let failed = HolderAsBuiltReport::Failed {
        error: "not refined: too few frames".into(),
    };
    let mut expected: Vec<String> = vec!["spheres".into(), "helix".into()];
    for cost in ["spheres", "helix"] {
        expected.extend(COST_KEYS.iter().map(|k| format!("{cost}.{k}")));
    }
    for (holder, holder_keys) in [
        (
            scored,
            vec![
                "blur_px",
                "cad_holder",
                "chi2_per_dof",
                "frames",
                "refine_s",
                "refine_threads",
                "refined_holder",
                "refinement_applied",
                "sphere_displacement_median_mm",
                "sphere_sigma_mm",
            ],
        ),
        (failed, vec!["error"]),
    ] {
        let mut expected = expected.clone();
        expected.push("holder_as_built".into());
        expected.extend(holder_keys.iter().map(|k| format!("holder_as_built.{k}")));
        if holder_keys.len() > 1 {
            for fits in ["cad_holder", "refined_holder"] {
                expected.extend(
                    FIT_SCORE_KEYS
                        .iter()
                        .map(|k| format!("holder_as_built.{fits}.{k}")),
                );
            }
        }
        let report = BenchReport::new(
            Case::Calibrate,
            CaseReport::Results {
                results: CaseResults::Calibrate(CalibrateReport {
                    spheres: cost.clone(),
                    helix: cost.clone(),
                    holder_as_built: holder,
                }),
                peak_rss_mb: Some(1.0),
            },
        );
        assert_keys(&report, "results", &expected.join(" "));
        // Unknown numbers are null, as the hand-built JSON had them.
        let json = report.to_json().unwrap();
        assert!(json["results"]["spheres"]["detect_cpu_ms_per_frame"].is_null());
    }
}

#[test]
fn robot_and_render_reports_keep_their_keys() {
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let run_case = |case: Case, count: usize| {
        let options = BenchOptions {
            simd: None,
            count: Some(count),
        };
        one_thread
            .install(|| run(case, &options, &mut |_| {}))
            .unwrap()
    };
    let seed = "max_us mean_iterations median_us p95_us restarts solutions_within_limits \
                success_rate worst_orientation_error_rad worst_position_error_mm";
    let mut ik = "case nearby_seed neutral_seed poses robot tolerance tolerance.orientation_rad \
                  tolerance.position_mm unreachable unreachable.median_us unreachable.poses"
        .to_string();
    for s in ["nearby_seed", "neutral_seed"] {
        for k in seed.split_whitespace() {
            ik += &format!(" {s}.{k}");
        }
    }
    assert_keys(&run_case(Case::Ik, 20), "results", &ik);
    let mut collision =
        "case cloud_points configurations lab lab_obstacles lab_plus_50k_cloud robot_shapes \
         self_pairs"
            .to_string();
    for scene in ["lab", "lab_plus_50k_cloud"] {
        for check in ["check", "fk_and_check"] {
            collision += &format!(" {scene}.{check}");
            for k in ["colliding_configurations", "max_us", "median_us", "p95_us"] {
                collision += &format!(" {scene}.{check}.{k}");
            }
        }
    }
    let report = run_case(Case::Collision, 2);
    assert_keys(&report, "results", &collision);
    assert_eq!(report.threads, 1);
    assert_keys(
        &run_case(Case::Plan, 20),
        "results",
        "case min_clearance_mm motion_time_s plan_s planned reconfigurations rrt_segments \
         segments setup_s threads waypoints",
    );
    let render = run_case(Case::Render, 1);
    assert_keys(
        &render,
        "results",
        "case checksum cols frames frames_per_second rows seconds seconds_per_frame threads",
    );
    let CaseReport::Results {
        results: CaseResults::Render(r),
        ..
    } = &render.body
    else {
        panic!("render gave {:?}", render.body)
    };
    assert!(r.checksum > 0 && r.frames == 1, "{r:?}");
}

#[test]
fn a_failed_plan_keeps_the_failure_keys() {
    let failed = robot_scene::PlanReport::Failed {
        case: "plan",
        waypoints: 5,
        error: "unreachable".into(),
        plan_s: 0.1,
    };
    let report = BenchReport::new(
        Case::Plan,
        CaseReport::Results {
            results: CaseResults::Plan(failed),
            peak_rss_mb: Some(1.0),
        },
    );
    assert_keys(&report, "results", "case error plan_s waypoints");
}

#[test]
fn counts_outside_a_cases_range_are_refused_and_absent_counts_take_the_default() {
    for case in Case::ALL {
        let Some((default, max)) = case.count_range() else {
            assert_eq!(case.count(Some(7)).unwrap(), 0, "{case:?}");
            continue;
        };
        assert_eq!(case.count(None).unwrap(), default, "{case:?}");
        assert_eq!(case.count(Some(max)).unwrap(), max, "{case:?}");
        for bad in [0, max + 1] {
            let message = case.count(Some(bad)).unwrap_err().to_string();
            assert!(
                message.contains("--count") && message.contains(case.name()),
                "{message}"
            );
        }
    }
}
