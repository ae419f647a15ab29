//! Regression tests of the hostile-input defects (issue: no crash, no lost input, no silent
//! empty volume), each through the real binary on a tiny scan or a hand-made file.
//! Exit codes: 0 ok, 1 some frames failed (results written), 2 usage, 3 error (nothing
//! usable written).

mod hostile;
use hostile::*;
use serde_json::json;

#[test]
fn a_tiff_bomb_fails_only_its_frame_in_calibrate_reconstruct_and_import() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 3);
    std::fs::write(scan.join("frame_0001.tif"), tiff_bomb(1_000_000, 1_000_000)).unwrap();

    let cal = dir.path().join("cal_out.json");
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--out")
        .arg(&cal)
        .args(["--threads", "1"])
        .output()
        .unwrap();
    assert_code(&run, 1);
    let status = statuses(&cal);
    assert_eq!(status.len(), 3);
    assert!(
        status[1].starts_with("failed") && status[1].contains("1000000 × 1000000"),
        "{status:?}"
    );

    let hand = calibration(dir.path(), &scan, |_| {});
    let vol = dir.path().join("vol.raw");
    let run = reconstruct(&hand, &vol, &[]);
    assert_code(&run, 1);
    assert!(stderr(&run).contains("frame_0001.tif"), "{}", stderr(&run));
    assert!(dir.path().join("vol.mhd").exists());

    let imported = dir.path().join("imported");
    let binned = write(
        dir.path(),
        "binned.json",
        r#"{"sdd_mm": 2160, "detector": {"cols": 80, "rows": 80,
        "pixel_mm": [1.2, 1.2], "principal_px": [39.5, 39.5]}, "robot": {"base_pose":
        {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 600, 400]}, "holder_in_flange":
        {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 0, 100]}}}"#,
    );
    let run = robct()
        .args(["scan", "--import"])
        .arg(&scan)
        .arg("--joints")
        .arg(write(
            dir.path(),
            "joints3.csv",
            &"0,0,0,-1.5,0,1.5,0.7\n".repeat(3),
        ))
        .arg("--setup")
        .arg(&binned)
        .arg("--flat")
        .arg(scan.join("flat.tif"))
        .arg("--dark")
        .arg(scan.join("dark.tif"))
        .arg("--out")
        .arg(&imported)
        .output()
        .unwrap();
    assert_code(&run, 1);
    assert!(
        stderr(&run).contains("frame 1") && stderr(&run).contains("1000000"),
        "{}",
        stderr(&run)
    );
    assert_eq!(statuses_of_scan(&imported), 3);
}

fn statuses_of_scan(scan: &std::path::Path) -> usize {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scan.join("scan.json")).unwrap()).unwrap();
    v["frames"].as_array().unwrap().len()
}

#[test]
fn a_huge_detector_a_huge_sdd_and_absurd_detector_numbers_are_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let poses = poses(dir.path(), 2);
    let cases = [
        (
            r#"{"sdd_mm": 2160, "detector": {"cols": 100000, "rows": 100000, "pixel_mm": [0.1, 0.1], "principal_px": [50000, 50000]}}"#,
            "100000",
        ),
        (
            r#"{"sdd_mm": 1e308, "detector": {"cols": 80, "rows": 80, "pixel_mm": [0.6, 0.6], "principal_px": [40, 40]}}"#,
            "sdd_mm",
        ),
        (
            r#"{"sdd_mm": 2160, "detector": {"cols": 80, "rows": 80, "pixel_mm": [1e308, 0.6], "principal_px": [40, 40]}}"#,
            "pixel_mm",
        ),
        (
            r#"{"sdd_mm": 2160, "detector": {"cols": 80, "rows": 80, "pixel_mm": [0.6, 0.6], "principal_px": [1e308, 40]}}"#,
            "principal_px",
        ),
    ];
    for (i, (setup, needle)) in cases.iter().enumerate() {
        let setup = write(dir.path(), &format!("setup{i}.json"), setup);
        let out = dir.path().join(format!("scan{i}"));
        let run = robct()
            .arg("scan")
            .arg("--poses")
            .arg(&poses)
            .arg("--setup")
            .arg(&setup)
            .arg("--out")
            .arg(&out)
            .args(["--phantom", "none"])
            .output()
            .unwrap();
        assert_code(&run, 3);
        assert!(stderr(&run).contains(needle), "{needle}: {}", stderr(&run));
        assert!(!out.join("scan.json").exists());
    }
}

#[test]
fn outputs_equal_to_inputs_are_refused_and_the_inputs_kept() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 2);
    let manifest = std::fs::read(scan.join("scan.json")).unwrap();
    for target in ["scan.json", "./frame_0000.tif", "../scan/flat.tif"] {
        let run = robct()
            .arg("calibrate")
            .arg(&scan)
            .arg("--out")
            .arg(scan.join(target))
            .output()
            .unwrap();
        assert_code(&run, 3);
        assert!(
            stderr(&run).contains("destroy the input"),
            "{}",
            stderr(&run)
        );
    }
    assert_eq!(std::fs::read(scan.join("scan.json")).unwrap(), manifest);
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--export")
        .arg("rtk")
        .arg(scan.join("dark.tif"))
        .output()
        .unwrap();
    assert_code(&run, 3);

    let t = write(dir.path(), "t.json", r#"{"kind": "circle", "count": 4}"#);
    let before = std::fs::read(&t).unwrap();
    let run = robct()
        .arg("plan")
        .arg("--trajectory")
        .arg(&t)
        .arg("--out")
        .arg(dir.path().join("sub/../t.json"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    let run = robct()
        .arg("plan")
        .arg("--trajectory")
        .arg(&t)
        .arg("--out")
        .arg(&t)
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert_eq!(std::fs::read(&t).unwrap(), before);

    let cal = calibration(dir.path(), &scan, |_| {});
    let cal_text = std::fs::read(&cal).unwrap();
    for out in [cal.clone(), scan.join("scan.json")] {
        let run = reconstruct(&cal, &out, &[]);
        assert_code(&run, 3);
    }
    assert_eq!(std::fs::read(&cal).unwrap(), cal_text);
    assert_eq!(std::fs::read(scan.join("scan.json")).unwrap(), manifest);
}

#[test]
fn reconstruct_refuses_empty_or_corrupt_volumes_and_impossible_poses() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 3);
    let cal = calibration(dir.path(), &scan, |_| {});
    let vol = dir.path().join("vol.raw");
    for (flags, needle) in [
        (&["--center-mm", "1000,0,0"][..], "outside every"),
        (&["--voxel-mm", "1e-300"][..], "voxel size"),
        (&["--voxel-mm", "1e308"][..], "voxel size"),
    ] {
        let run = reconstruct(&cal, &vol, flags);
        assert_code(&run, 3);
        assert!(stderr(&run).contains(needle), "{flags:?}: {}", stderr(&run));
        assert!(!vol.exists() && !dir.path().join("vol.mhd").exists());
    }
    // Half the volume outside the beam: written, with a warning.
    let run = reconstruct(
        &cal,
        &vol,
        &["--center-mm", "0,0,40", "--size", "16", "--voxel-mm", "5"],
    );
    assert_code(&run, 0);
    assert!(
        stderr(&run).contains("of the volume lies inside"),
        "{}",
        stderr(&run)
    );
    let header = std::fs::read_to_string(dir.path().join("vol.mhd")).unwrap();
    assert!(
        !header.contains("inf") && !header.contains("NaN"),
        "{header}"
    );

    let folder = dir.path().join("r");
    std::fs::create_dir(&folder).unwrap();
    let run = reconstruct(&cal, &folder, &[]);
    assert_code(&run, 3);
    assert!(stderr(&run).contains("folder"), "{}", stderr(&run));
    assert!(!dir.path().join("r.raw").exists());
    let run = reconstruct(
        &cal,
        std::path::Path::new(&format!("{}/", dir.path().join("q").display())),
        &[],
    );
    assert_code(&run, 3);

    for (z, needle) in [(0.0, "source"), (5000.0, "detector")] {
        let bad = calibration(dir.path(), &scan, |frames| {
            frames[1]["pose"]["t_mm"] = json!([0.0, 0.0, z]);
        });
        let run = reconstruct(&bad, &dir.path().join("bad.raw"), &[]);
        assert_code(&run, 3);
        assert!(
            stderr(&run).contains("frames[1]") && stderr(&run).contains(needle),
            "{}",
            stderr(&run)
        );
    }
    // A failed frame keeps any nominal pose; it is skipped, not refused.
    let failed = calibration(dir.path(), &scan, |frames| {
        frames[1]["pose"]["t_mm"] = json!([0.0, 0.0, 0.0]);
        frames[1]["status"] = json!("failed: no spheres");
    });
    assert_code(&reconstruct(&failed, &dir.path().join("ok.raw"), &[]), 0);
}

#[test]
fn scan_force_replaces_the_whole_scan_and_removes_dead_leftovers() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 4);
    std::fs::write(scan.join("notes.txt"), "mine").unwrap();
    let dead = dir.path().join(".scan.partial-2147483632");
    std::fs::create_dir(&dead).unwrap();
    std::fs::write(dead.join("frame_0000.tif"), "half").unwrap();
    let run = scan_command(dir.path(), &scan, 2, &["--force", "--seed", "9"])
        .output()
        .unwrap();
    assert_code(&run, 0);
    let mut names: Vec<String> = std::fs::read_dir(&scan)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "dark.tif",
            "flat.tif",
            "frame_0000.tif",
            "frame_0001.tif",
            "notes.txt",
            "scan.json",
            "truth.json"
        ]
    );
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scan.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth.as_object().unwrap().len(), 2);
    let hidden: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
}

#[test]
fn bench_counts_out_of_range_are_errors_not_panics() {
    for count in ["0", "1000000000000"] {
        let run = robct()
            .args(["bench", "--case", "ik", "--count", count])
            .output()
            .unwrap();
        assert_code(&run, 3);
        assert!(stderr(&run).contains("--count"), "{}", stderr(&run));
    }
}

#[test]
fn nonsense_holders_poses_phantoms_and_joints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let builtin: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("assets/holder.json").unwrap()).unwrap();
    let mut same = builtin.clone();
    same["spheres_mm"] = json!(vec![[1.0, 2.0, 3.0]; 50]);
    let mut huge = builtin.clone();
    huge["sphere_diameter_mm"] = json!(1e308);
    for (name, holder, needle) in [
        ("same.json", same, "overlap"),
        ("huge.json", huge, "sphere_diameter_mm"),
    ] {
        let path = write(dir.path(), name, &holder.to_string());
        let run = robct()
            .arg("holder")
            .arg("--holder")
            .arg(&path)
            .output()
            .unwrap();
        assert_code(&run, 3);
        assert!(
            stderr(&run).contains(needle) && stderr(&run).contains(name),
            "{}",
            stderr(&run)
        );
    }

    let behind = write(
        dir.path(),
        "behind.json",
        r#"{"poses": [{"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 3000]}]}"#,
    );
    let run = robct()
        .arg("scan")
        .arg("--poses")
        .arg(&behind)
        .arg("--out")
        .arg(dir.path().join("s1"))
        .args(["--phantom", "none", "--bin", "4"])
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(
        stderr(&run).contains("behind the detector"),
        "{}",
        stderr(&run)
    );

    write(dir.path(), "vol.mhd", "ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementSpacing = 0 0 0\nElementType = MET_FLOAT\nElementDataFile = vol.raw\n");
    std::fs::write(dir.path().join("vol.raw"), [0u8; 32]).unwrap();
    let run = robct()
        .arg("scan")
        .arg("--poses")
        .arg(poses(dir.path(), 1))
        .arg("--out")
        .arg(dir.path().join("s2"))
        .args(["--bin", "4", "--phantom"])
        .arg(dir.path().join("vol.mhd"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(stderr(&run).contains("ElementSpacing"), "{}", stderr(&run));

    // Joint readings in degrees: refused by index, nothing written.
    let scan = tiny_scan(dir.path(), 2);
    let joints = write(
        dir.path(),
        "deg.csv",
        "0,0,0,-90,0,90,45\n0,10,0,-90,0,90,45\n",
    );
    let setup = write(
        dir.path(),
        "lab.json",
        r#"{"sdd_mm": 2160, "detector": {"cols": 80, "rows": 80,
        "pixel_mm": [1.2, 1.2], "principal_px": [39.5, 39.5]}, "robot": {"base_pose":
        {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 600, 400]}, "holder_in_flange":
        {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 0, 100]}}}"#,
    );
    let out = dir.path().join("imported");
    let run = robct()
        .args(["scan", "--import"])
        .arg(&scan)
        .arg("--joints")
        .arg(&joints)
        .arg("--setup")
        .arg(&setup)
        .arg("--flat")
        .arg(scan.join("flat.tif"))
        .arg("--dark")
        .arg(scan.join("dark.tif"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(
        stderr(&run).contains("reading 1 (frame 0)") && stderr(&run).contains("degrees"),
        "{}",
        stderr(&run)
    );
    assert!(!out.join("scan.json").exists());
}

#[test]
fn bad_counts_get_the_right_reason_and_the_clamped_warning() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 2);
    let frame = robct::io::tiff::read_tiff(&scan.join("frame_0000.tif")).unwrap();

    // An 8-bit frame.
    {
        let file = std::fs::File::create(scan.join("frame_0001.tif")).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(file)).unwrap();
        let bytes: Vec<u8> = frame.data.iter().map(|&v| (v / 256.0) as u8).collect();
        enc.write_image::<tiff::encoder::colortype::Gray8>(80, 80, &bytes)
            .unwrap();
    }
    let cal = dir.path().join("c.json");
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--out")
        .arg(&cal)
        .output()
        .unwrap();
    assert_code(&run, 1);
    assert!(statuses(&cal)[1].contains("8-bit"), "{:?}", statuses(&cal));

    // A dark above every pixel of frame 1 (but below the flat): clamped, named as such.
    let mut bright = frame.clone();
    bright.data.iter_mut().for_each(|v| *v = 60000.0);
    robct::io::tiff::write_tiff_u16(&scan.join("flat.tif"), &bright).unwrap();
    let mut dark = frame.clone();
    dark.data.iter_mut().for_each(|v| *v = 50000.0);
    robct::io::tiff::write_tiff_u16(&scan.join("dark.tif"), &dark).unwrap();
    robct::io::tiff::write_tiff_u16(&scan.join("frame_0001.tif"), &frame).unwrap();
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--out")
        .arg(&cal)
        .output()
        .unwrap();
    assert_code(&run, 1);
    assert!(
        statuses(&cal)[1].contains("at or below the dark frame"),
        "{:?}",
        statuses(&cal)
    );
    assert!(
        stderr(&run).contains("carried no signal and were clamped"),
        "{}",
        stderr(&run)
    );

    // dark = flat: no open beam at all, nothing to calibrate.
    robct::io::tiff::write_tiff_u16(&scan.join("dark.tif"), &bright).unwrap();
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--out")
        .arg(dir.path().join("d.json"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(stderr(&run).contains("no open beam"), "{}", stderr(&run));
}

#[test]
fn missing_folders_and_files_give_one_clear_error_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 2);
    let cal = dir.path().join("c.json");
    let run = robct()
        .arg("calibrate")
        .arg(&scan)
        .arg("--out")
        .arg(&cal)
        .arg("--export")
        .arg("astra")
        .arg(dir.path().join("nowhere/v.txt"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(
        stderr(&run).contains("nowhere") && stderr(&run).contains("does not exist"),
        "{}",
        stderr(&run)
    );
    assert!(!cal.exists());

    let run = robct()
        .arg("holder")
        .arg("--holder")
        .arg(dir.path().join("holder.json"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert_eq!(
        stderr(&run).matches("No such file").count(),
        1,
        "{}",
        stderr(&run)
    );

    let t = write(dir.path(), "t.json", r#"{"kind": "circle", "count": 4}"#);
    let plan = dir.path().join("plan.json");
    let run = robct()
        .arg("plan")
        .arg("--trajectory")
        .arg(&t)
        .arg("--out")
        .arg(&plan)
        .arg("--preview")
        .arg(dir.path().join("missing/p.png"))
        .output()
        .unwrap();
    assert_code(&run, 3);
    assert!(!plan.exists());
}
