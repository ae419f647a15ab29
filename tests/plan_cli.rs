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
        .arg("--gltf")
        .arg(dir.path().join("plan.glb"))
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
    // The preview carries a title and a legend with one colour patch per drawn waypoint
    // (the first four series colours of robct's figures).
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.width(), 1800);
    let title_ink = (0..img.width())
        .flat_map(|x| (8..30).map(move |y| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y)[0] < 100)
        .count();
    assert!(title_ink > 200, "no title ({title_ink} dark pixels)");
    for colour in [[0, 114, 178], [213, 94, 0], [0, 158, 115], [204, 121, 167]] {
        let patch = img.pixels().filter(|p| p.0 == colour).count();
        assert!(patch >= 64, "no legend patch of {colour:?} ({patch} px)");
    }
    check_glb(&dir.path().join("plan.glb"), &plan);
}

/// The .glb is a well-formed glTF 2.0 container whose accessors lie inside its buffer,
/// whose animation runs over the plan's motion time with increasing key times, and whose
/// holder node sits where plan.json's forward kinematics put the holder (source frame, mm).
fn check_glb(path: &Path, plan: &serde_json::Value) {
    let bytes = std::fs::read(path).unwrap();
    let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!((word(4), word(8)), (2, bytes.len()));
    let json_len = word(12);
    assert_eq!(&bytes[16..20], b"JSON");
    let doc: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
    let bin = &bytes[bin_at + 8..bin_at + 8 + word(bin_at)];
    let views = doc["bufferViews"].as_array().unwrap();
    for a in doc["accessors"].as_array().unwrap() {
        let v = &views[a["bufferView"].as_u64().unwrap() as usize];
        let comps = match a["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC3" => 3,
            _ => 4,
        };
        let end = v["byteOffset"].as_u64().unwrap() + v["byteLength"].as_u64().unwrap();
        assert!(end as usize <= bin.len());
        assert_eq!(
            v["byteLength"].as_u64().unwrap(),
            a["count"].as_u64().unwrap() * comps * 4
        );
    }
    let floats = |accessor: u64| -> Vec<f32> {
        let a = &doc["accessors"][accessor as usize];
        let v = &views[a["bufferView"].as_u64().unwrap() as usize];
        let (at, len) = (
            v["byteOffset"].as_u64().unwrap() as usize,
            v["byteLength"].as_u64().unwrap() as usize,
        );
        bin[at..at + len]
            .chunks(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    let anim = &doc["animations"][0];
    let times = floats(anim["samplers"][0]["input"].as_u64().unwrap());
    assert!(times.windows(2).all(|w| w[1] > w[0]));
    let motion_s = plan["summary"]["motion_time_s"].as_f64().unwrap() as f32;
    assert!(
        (times.last().unwrap() - motion_s).abs() < 0.05 * motion_s,
        "{} vs {motion_s}",
        times.last().unwrap()
    );
    let nodes = doc["nodes"].as_array().unwrap();
    let holder = nodes
        .iter()
        .position(|n| n["name"].as_str().unwrap().contains("holder"))
        .expect("a holder node");
    assert!(nodes[holder]["mesh"].is_u64());
    let expected = &plan["waypoints"][0]["pose"]["t_mm"];
    for k in 0..3 {
        let got = nodes[holder]["translation"][k].as_f64().unwrap();
        assert!(
            (got - expected[k].as_f64().unwrap()).abs() < 1e-3,
            "holder node at {got} vs {expected}"
        );
    }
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
