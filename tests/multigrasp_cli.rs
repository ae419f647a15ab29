//! A multi-grasp scan end to end through the binary: `plan --grasps auto` over views at the
//! equator and along the holder axis (which only a side grip sees), `scan --plan` tags each
//! frame with its grasp and pass, `calibrate` fits every frame and reports each pass, and
//! `scan --import --passes plan.json` gives each real frame the nominal pose of its own
//! grasp's holder_in_flange.

use nalgebra::Vector3;
use robct::geometry::Pose;
use robct::io::manifest::{LoadedCalibration, LoadedScan};
use robct::robot::planner::Plan;
use robct::robot::trajectory::view_pose;

mod common;
use common::{assert_success, robct};

#[test]
fn frames_of_several_grasps_are_tagged_calibrated_per_pass_and_imported_with_their_grasp() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let iso = Vector3::new(0.0, 0.0, 400.0);
    let up = -Vector3::y();
    let views = [
        Vector3::new(1.0, 0.2, 0.0),
        Vector3::new(-0.3, 1.0, 0.1),
        Vector3::new(0.1, 0.05, 1.0),
        Vector3::new(0.05, -0.1, -1.0),
    ];
    let poses: Vec<String> = views
        .iter()
        .map(|v| serde_json::to_string(&view_pose(v, &up, &iso).to_json()).unwrap())
        .collect();
    let trajectory = d.join("views.json");
    std::fs::write(
        &trajectory,
        format!(
            r#"{{"kind": "orientations", "poses": [{}]}}"#,
            poses.join(",")
        ),
    )
    .unwrap();
    let plan_path = d.join("plan.json");
    let out = robct()
        .args(["plan", "--grasps", "auto", "--trajectory"])
        .arg(&trajectory)
        .arg("--out")
        .arg(&plan_path)
        .output()
        .unwrap();
    assert_success(&out);
    let plan: Plan = serde_json::from_str(&std::fs::read_to_string(&plan_path).unwrap()).unwrap();
    assert_eq!(plan.waypoints.len(), 4, "{:?}", plan.dropped);
    assert!(plan.passes.len() >= 2, "{:?}", plan.passes);

    let scan_dir = d.join("scan");
    let out = robct()
        .args(["scan", "--phantom", "none", "--plan"])
        .arg(&plan_path)
        .arg("--out")
        .arg(&scan_dir)
        .output()
        .unwrap();
    assert_success(&out);
    let scan = LoadedScan::load(&scan_dir).unwrap();
    let pass_of = |grasp: &str| 1 + plan.passes.iter().position(|p| p.grasp == grasp).unwrap();
    for (f, w) in scan.manifest.frames.iter().zip(&plan.waypoints) {
        let grasp = w.grasp.as_deref().unwrap();
        assert_eq!(f.grasp.as_deref(), Some(grasp));
        assert_eq!(f.pass, Some(pass_of(grasp)));
    }

    let calibration = d.join("calibration.json");
    let out = robct_loud()
        .arg("calibrate")
        .arg(&scan_dir)
        .arg("--out")
        .arg(&calibration)
        .output()
        .unwrap();
    assert_success(&out);
    let printed =
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout);
    for (k, p) in plan.passes.iter().enumerate() {
        let line = format!(
            "pass {} ({}): {n} frames, {n} ok, 0 failed",
            k + 1,
            p.grasp,
            n = p.indices.len()
        );
        assert!(printed.contains(&line), "{line:?} not in {printed}");
    }
    assert!(printed.contains("all passes: 4 frames, 4 ok"), "{printed}");
    let cal = LoadedCalibration::load(&calibration).unwrap();
    for (f, s) in cal.manifest.frames.iter().zip(&scan.manifest.frames) {
        assert!(f.is_ok(), "{}: {}", f.file, f.status);
        assert_eq!(f.extra["pass"], serde_json::json!(s.pass.unwrap()));
        assert_eq!(
            f.extra["grasp"],
            serde_json::json!(s.grasp.as_deref().unwrap())
        );
    }

    // The same frames as a lab's: joint readings in the plan's order.
    let joints = d.join("joints.csv");
    let rows: Vec<String> = plan
        .waypoints
        .iter()
        .map(|w| {
            w.joints_rad
                .iter()
                .map(|q| format!("{q:.17}"))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    std::fs::write(&joints, rows.join("\n")).unwrap();
    let import = |out_dir: &str, passes: bool| {
        let mut cmd = robct();
        cmd.args(["scan", "--import"])
            .arg(&scan_dir)
            .arg("--joints")
            .arg(&joints)
            .arg("--flat")
            .arg(scan_dir.join("flat.tif"))
            .arg("--dark")
            .arg(scan_dir.join("dark.tif"))
            .arg("--out")
            .arg(d.join(out_dir));
        if passes {
            cmd.arg("--passes").arg(&plan_path);
        }
        assert_success(&cmd.output().unwrap());
        LoadedScan::load(&d.join(out_dir)).unwrap()
    };
    let imported = import("imported", true);
    let plain = import("imported_plain", false);
    for ((f, p), w) in imported
        .manifest
        .frames
        .iter()
        .zip(&plain.manifest.frames)
        .zip(&plan.waypoints)
    {
        let planned = Pose::from_json(&w.pose);
        let (angle, dist) = Pose::from_json(&f.pose.unwrap()).distance_to(&planned);
        assert!(
            angle < 1e-9 && dist < 1e-6,
            "{}: {angle} rad {dist} mm",
            f.file
        );
        assert_eq!(f.grasp, w.grasp);
        // Without the plan every frame is taken as held by the stem: wrong for the others.
        let (_, plain_dist) = Pose::from_json(&p.pose.unwrap()).distance_to(&planned);
        if w.grasp.as_deref() == Some("stem") {
            assert!(plain_dist < 1e-6);
        } else {
            assert!(plain_dist > 10.0, "{}: {plain_dist} mm", f.file);
        }
    }
    // A plan of another length is refused, naming both files.
    std::fs::write(&joints, rows[..3].join("\n")).unwrap();
    let out = robct()
        .args(["scan", "--import"])
        .arg(&scan_dir)
        .arg("--joints")
        .arg(&joints)
        .arg("--passes")
        .arg(&plan_path)
        .arg("--out")
        .arg(d.join("refused"))
        .output()
        .unwrap();
    assert!(!out.status.success());
}

/// The binary without --quiet: the pass lines are what the test reads.
fn robct_loud() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_robct"))
}
