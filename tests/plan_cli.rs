//! `robct plan` end to end: the real binary on small trajectories.

use std::path::Path;
use std::process::Command;

fn robct() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robct"))
}

#[test]
fn plan_writes_plan_json_and_preview() {
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("circle.json");
    std::fs::write(&traj, r#"{"kind": "circle", "count": 36}"#).unwrap();
    let out = dir.path().join("plan.json");
    let png = dir.path().join("plan.png");
    let run = robct()
        .args(["--quiet", "plan", "--trajectory"])
        .arg(&traj)
        .arg("--out")
        .arg(&out)
        .arg("--preview")
        .arg(&png)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("planned 36 of 36") && stdout.contains("min clearance"),
        "{stdout}"
    );
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(plan["format"], "robct-plan");
    assert_eq!(plan["waypoints"].as_array().unwrap().len(), 36);
    assert_eq!(
        plan["waypoints"][0]["joints_rad"].as_array().unwrap().len(),
        7
    );
    assert!(plan["setup"]["robot"]["base_pose"]["t_mm"].is_array());
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn unplannable_trajectory_fails_listing_waypoints_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("far.json");
    // The second pose is 2 m away from the robot: unreachable.
    std::fs::write(
        &traj,
        r#"{"kind": "orientations", "poses": [
            {"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]},
            {"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 2400]}]}"#,
    )
    .unwrap();
    let out = dir.path().join("plan.json");
    let run = robct()
        .args(["--quiet", "plan", "--trajectory"])
        .arg(&traj)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains("far.json") && stderr.contains("waypoint 1: unreachable"),
        "{stderr}"
    );
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temp files left"
    );
    // With --skip-unreachable the rest is planned and the dropped one is named.
    let run = robct()
        .args(["--quiet", "plan", "--skip-unreachable", "--trajectory"])
        .arg(&traj)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("dropped 1") && stdout.contains("waypoint 1"),
        "{stdout}"
    );
    assert!(out.exists());
}

#[test]
fn bad_trajectory_names_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("bad.json");
    std::fs::write(
        &traj,
        r#"{"kind": "circle", "count": 10, "range_deg": 720}"#,
    )
    .unwrap();
    let run = robct()
        .args(["plan", "--trajectory"])
        .arg(&traj)
        .arg("--out")
        .arg(dir.path().join("p.json"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains("bad.json") && stderr.contains("range_deg"),
        "{stderr}"
    );
    assert!(!Path::new(&dir.path().join("p.json")).exists());
}
