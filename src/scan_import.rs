//! `robct scan --import`: a lab's own acquisition — a folder of TIFF frames (sorted by file
//! name) and one joint reading per frame — written as a scan directory. scan.json gets the
//! nominal pose of each frame from forward kinematics of the setup's robot,
//! `base_pose ∘ FK_flange(q) ∘ holder_in_flange` ([`crate::robot::nominal`]), held at its
//! grasp's mount when the multi-grasp plan the frames were taken with is given.
//!
//! Beside `sim` (which simulates a scan) on top of `robot` and `io`: the file parsers it
//! uses are in `io` ([`crate::io::joints`]), the kinematics in `robot`.

use crate::error::{Error, Result};
use crate::geometry::{Pose, Setup};
use crate::io::joints::read_joints;
use crate::io::manifest::{relative_path, HolderRef, ScanFrame, ScanManifest, ValuesKind};
use crate::io::tiff::read_tiff_frame;
use crate::io::{read_json, write_json};
use crate::robot::multigrasp::waypoint_passes;
use crate::robot::planner::Plan;
use crate::robot::{JointVector, RobotModel};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

/// What to import and where to write it.
#[derive(Debug, Clone)]
pub struct ImportSpec {
    /// The folder of TIFF frames.
    pub frames_dir: PathBuf,
    /// The recorded joint readings (CSV or JSON, [`crate::io::joints`]), one per frame.
    pub joints: PathBuf,
    /// The multi-grasp plan the frames were taken with, in its waypoint order.
    pub passes: Option<PathBuf>,
    /// What the frames hold.
    pub values: ValuesKind,
    /// The open-beam frame (left out of the frames when it is in their folder).
    pub flat: Option<PathBuf>,
    /// The dark frame (likewise).
    pub dark: Option<PathBuf>,
    /// The lab, its robot giving the nominal poses.
    pub setup: Setup,
    /// The holder scan.json names.
    pub holder: HolderRef,
    /// The scan directory to write scan.json into.
    pub out: PathBuf,
    /// Replace an existing scan.json.
    pub force: bool,
    /// Other input files of the command, which scan.json must never replace.
    pub inputs: Vec<PathBuf>,
}

/// What an import wrote.
#[derive(Debug, Clone)]
pub struct ImportOutput {
    /// The scan.json written.
    pub manifest_path: PathBuf,
    /// Frames listed in it.
    pub frames: usize,
    /// Frames that cannot be read (listed all the same: calibrate marks them failed with
    /// the reason), each with its index and reason.
    pub unreadable: Vec<String>,
    /// Warnings for the user: joint readings just outside a limit, unreadable frames.
    pub warnings: Vec<String>,
}

/// How far (rad, 1°) a recorded joint may lie outside its limit — encoder noise at a
/// limit — before the reading is refused as impossible for the robot.
const JOINT_LIMIT_TOLERANCE_RAD: f64 = 0.0175;

/// Writes scan.json for a folder of real frames and their joint readings; `bar` counts
/// the frames checked. Nothing is written when the frames, readings, plan or setup are
/// inconsistent, or when no frame can be read.
pub fn import_scan(spec: &ImportSpec, bar: &ProgressBar) -> Result<ImportOutput> {
    let files = frame_files(&spec.frames_dir, [&spec.flat, &spec.dark])?;
    let joints = read_joints(&spec.joints)?;
    if joints.len() != files.len() {
        return Err(Error::invalid(format!(
            "{} has {} joint readings but {} holds {} frames (name its flat and dark frames with --flat and --dark)",
            spec.joints.display(),
            joints.len(),
            spec.frames_dir.display(),
            files.len()
        )));
    }
    let what = spec.joints.display().to_string();
    let mut warnings = check_joint_limits(&robot_model(&spec.setup)?, &joints, &what)?;
    let passes = match &spec.passes {
        Some(path) => grasp_passes(path, &spec.joints, joints.len())?,
        None => vec![None; joints.len()],
    };
    let mounts: Vec<Option<Pose>> = passes
        .iter()
        .map(|p| p.as_ref().map(|(_, _, mount)| *mount))
        .collect();
    let poses = poses_from_joints_in_grasps(&spec.setup, &joints, &mounts, &what)?;
    let manifest_path = spec.out.join("scan.json");
    let mut inputs = spec.inputs.clone();
    inputs.extend(files.iter().cloned());
    crate::io::outputs::check_not_inputs(&[(&manifest_path, "--out")], &inputs)?;
    let unreadable = unreadable_frames(spec, &files, bar)?;
    warnings.extend(unreadable.iter().cloned());
    std::fs::create_dir_all(&spec.out).map_err(|e| Error::io(&spec.out, e))?;
    if manifest_path.exists() && !spec.force {
        return Err(Error::file(
            &manifest_path,
            "a scan is already here; pass --force to overwrite it",
        ));
    }
    let rel = |p: &Path| relative_path(p, &spec.out);
    let manifest = ScanManifest {
        setup: spec.setup.clone(),
        holder: spec.holder.clone(),
        values: spec.values.as_str().to_string(),
        flat: spec.flat.as_deref().map(rel),
        dark: spec.dark.as_deref().map(rel),
        frames: files
            .iter()
            .zip(&poses)
            .zip(&joints)
            .zip(&passes)
            .map(|(((f, p), q), pass)| ScanFrame {
                file: rel(f),
                pose: Some(p.to_json()),
                joints_rad: Some(q.to_vec()),
                grasp: pass.as_ref().map(|p| p.0.clone()),
                pass: pass.as_ref().map(|p| p.1),
            })
            .collect(),
    };
    write_json(&manifest_path, &manifest)?;
    Ok(ImportOutput {
        manifest_path,
        frames: files.len(),
        unreadable,
        warnings,
    })
}

/// The `.tif`/`.tiff` files of `dir` sorted by name, without the flat and dark frames.
fn frame_files(dir: &Path, skip: [&Option<PathBuf>; 2]) -> Result<Vec<PathBuf>> {
    let skip: Vec<PathBuf> = skip
        .into_iter()
        .flatten()
        .filter_map(|p| std::fs::canonicalize(p).ok())
        .collect();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
        })
        .filter(|p| std::fs::canonicalize(p).map_or(true, |c| !skip.contains(&c)))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::file(dir, "no .tif frames in this folder"));
    }
    Ok(files)
}

/// Reads a plan.json.
pub fn load_plan(path: &Path) -> Result<Plan> {
    read_json(path, "plan (robct plan's plan.json)")
}

/// Each reading's grasp, pass and mount from the plan at `path`, which must have one
/// waypoint per reading.
fn grasp_passes(
    path: &Path,
    joints_path: &Path,
    readings: usize,
) -> Result<Vec<Option<(String, usize, Pose)>>> {
    let plan = load_plan(path)?;
    if plan.waypoints.len() != readings {
        return Err(Error::invalid(format!(
            "{} has {} waypoints but {} has {readings} joint readings (the frames must be the plan's waypoints, in order)",
            path.display(),
            plan.waypoints.len(),
            joints_path.display(),
        )));
    }
    waypoint_passes(&plan).map_err(|e| Error::file(path, e.to_string()))
}

/// Refuses an unreadable flat or dark frame; lists each frame that cannot be read (a
/// frame fails only itself) and refuses when none can.
fn unreadable_frames(
    spec: &ImportSpec,
    files: &[PathBuf],
    bar: &ProgressBar,
) -> Result<Vec<String>> {
    bar.set_length(files.len() as u64);
    let d = &spec.setup.detector;
    for f in spec.flat.iter().chain(spec.dark.iter()) {
        read_tiff_frame(f, Some((d.cols, d.rows)))?;
    }
    let mut unreadable = Vec::new();
    for (i, f) in files.iter().enumerate() {
        if let Err(e) = read_tiff_frame(f, Some((d.cols, d.rows))) {
            unreadable.push(format!("frame {i}: {e}"));
        }
        bar.inc(1);
    }
    if unreadable.len() == files.len() {
        return Err(Error::invalid(format!(
            "no frame of {} can be read: {}",
            spec.frames_dir.display(),
            unreadable.join("; ")
        )));
    }
    Ok(unreadable)
}

/// The nominal holder pose of each joint reading: `base_pose ∘ FK_flange(q) ∘
/// holder_in_flange` with the setup's robot (its URDF, or the built-in Panda).
pub fn poses_from_joints(setup: &Setup, joints: &[[f64; 7]], what: &str) -> Result<Vec<Pose>> {
    poses_from_joints_in_grasps(setup, joints, &vec![None; joints.len()], what)
}

/// [`poses_from_joints`] with reading i held at `mounts[i]` (a grasp's holder_in_flange)
/// where given, else at the setup's.
fn poses_from_joints_in_grasps(
    setup: &Setup,
    joints: &[[f64; 7]],
    mounts: &[Option<Pose>],
    what: &str,
) -> Result<Vec<Pose>> {
    let robot = setup.robot.as_ref().ok_or_else(|| {
        Error::invalid(format!("{what}: the setup has no \"robot\" (base_pose, holder_in_flange) for forward kinematics"))
    })?;
    let readings: Vec<&[f64]> = joints.iter().map(|q| q.as_slice()).collect();
    crate::robot::nominal::holder_poses_in_grasps(robot, &readings, mounts, what)
}

/// The setup's robot model: its URDF, or the built-in Panda.
fn robot_model(setup: &Setup) -> Result<RobotModel> {
    match setup.robot.as_ref() {
        Some(robot) => RobotModel::for_setup(robot),
        None => Ok(RobotModel::builtin_panda()),
    }
}

/// Warnings for readings just outside the robot's joint limits; refuses readings the robot
/// cannot have (angles in degrees, another robot's file), naming them by index.
fn check_joint_limits(model: &RobotModel, joints: &[[f64; 7]], what: &str) -> Result<Vec<String>> {
    let mut impossible = Vec::new();
    let mut warnings = Vec::new();
    for (i, q) in joints.iter().enumerate() {
        if let Some((_, excess, text)) = model.limit_excess(&JointVector::from_column_slice(q)) {
            if excess > JOINT_LIMIT_TOLERANCE_RAD {
                impossible.push(format!("reading {} (frame {i}): {text}", i + 1));
            } else {
                warnings.push(format!("{what} reading {} (frame {i}): {text}", i + 1));
            }
        }
    }
    if !impossible.is_empty() {
        let shown = impossible.len().min(5);
        return Err(Error::invalid(format!(
            "{what}: {} of {} readings lie outside the robot's joint limits (angles must be in rad, not degrees): {}{}",
            impossible.len(),
            joints.len(),
            impossible[..shown].join("; "),
            if impossible.len() > shown { "; ..." } else { "" }
        )));
    }
    Ok(warnings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Detector, Image, RobotSetup};
    use crate::holder::Holder;
    use crate::io::manifest::LoadedScan;
    use nalgebra::Vector3;

    #[test]
    fn forward_kinematics_of_zero_joints_is_the_published_flange_pose() {
        // docs/robot.md: q = 0 puts the flange at (88, 0, 926) mm with R = diag(1, -1, -1).
        let identity = Pose::identity().to_json();
        let mut setup = Setup::paper();
        setup.robot = Some(RobotSetup {
            urdf: None,
            base_pose: identity,
            holder_in_flange: identity,
            joint_corrections: Vec::new(),
        });
        let pose = poses_from_joints(&setup, &[[0.0; 7]], "test").unwrap()[0];
        assert!((pose.translation_mm() - Vector3::new(88.0, 0.0, 926.0)).norm() < 1e-6);
        let r = pose.rotation_matrix();
        let expected = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        assert!((r.matrix() - expected).norm() < 1e-9);
        setup.robot = None;
        assert!(poses_from_joints(&setup, &[[0.0; 7]], "test").is_err());
    }

    /// A tiny lab whose robot base and mount are identities, so that the nominal pose of
    /// q = 0 is the published flange pose.
    fn tiny_setup() -> Setup {
        let identity = Pose::identity().to_json();
        Setup {
            sdd_mm: 2160.0,
            detector: Detector {
                cols: 8,
                rows: 6,
                pixel_mm: [1.0, 1.0],
                principal_px: [3.5, 2.5],
            },
            robot: Some(RobotSetup {
                urdf: None,
                base_pose: identity,
                holder_in_flange: identity,
                joint_corrections: Vec::new(),
            }),
            obstacles: Vec::new(),
        }
    }

    fn spec(dir: &Path, joints: &str) -> ImportSpec {
        let frames = dir.join("raw");
        std::fs::create_dir_all(&frames).unwrap();
        let image = Image::filled(8, 6, 1000.0);
        for name in ["b_0001.tif", "a_0000.tif", "flat.tif"] {
            crate::io::tiff::write_tiff_u16(&frames.join(name), &image).unwrap();
        }
        // A frame the detector cannot have: listed, and named as unreadable.
        crate::io::tiff::write_tiff_u16(&frames.join("c_0002.tif"), &Image::filled(4, 4, 1.0))
            .unwrap();
        std::fs::write(frames.join("notes.txt"), "not a frame").unwrap();
        std::fs::write(dir.join("joints.csv"), joints).unwrap();
        ImportSpec {
            frames_dir: frames.clone(),
            joints: dir.join("joints.csv"),
            passes: None,
            values: ValuesKind::Counts,
            flat: Some(frames.join("flat.tif")),
            dark: None,
            setup: tiny_setup(),
            holder: HolderRef::Inline(Box::new(Holder::builtin())),
            out: dir.join("scan"),
            force: false,
            inputs: Vec::new(),
        }
    }

    #[test]
    fn an_import_lists_the_frames_in_order_with_their_forward_kinematics_poses() {
        let dir = tempfile::tempdir().unwrap();
        let spec = spec(
            dir.path(),
            "q1,q2,q3,q4,q5,q6,q7\n0,0,0,-0.06,0,0,0\n0,0,0,-1.5,0,1.5,0.7\n0,0.2,0,-1.5,0,1.5,0.7\n",
        );
        let out = import_scan(&spec, &ProgressBar::hidden()).unwrap();
        assert_eq!(out.frames, 3);
        assert_eq!(out.unreadable.len(), 1);
        assert!(
            out.unreadable[0].starts_with("frame 2: "),
            "{:?}",
            out.unreadable
        );
        let scan = LoadedScan::load(&out.manifest_path).unwrap();
        let files: Vec<&str> = scan
            .manifest
            .frames
            .iter()
            .map(|f| f.file.as_str())
            .collect();
        assert_eq!(
            files,
            [
                "../raw/a_0000.tif",
                "../raw/b_0001.tif",
                "../raw/c_0002.tif"
            ]
        );
        assert_eq!(scan.manifest.flat.as_deref(), Some("../raw/flat.tif"));
        // Each frame has its own reading's pose, in file-name order.
        let readings = [
            [0.0, 0.0, 0.0, -0.06, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.7],
        ];
        let expected = poses_from_joints(&spec.setup, &readings, "test").unwrap();
        for (frame, pose) in scan.manifest.frames.iter().zip(&expected) {
            let (angle, dist) = Pose::from_json(frame.pose.as_ref().unwrap()).distance_to(pose);
            assert!(
                angle < 1e-12 && dist < 1e-9,
                "{}: {angle} rad, {dist} mm",
                frame.file
            );
        }
        assert!(expected[0].distance_to(&expected[1]).1 > 100.0);
        // q4 = -0.06 rad lies 0.01 rad past the Panda's limit: warned about, kept.
        assert!(
            out.warnings
                .iter()
                .any(|w| w.contains("reading 1 (frame 0)")),
            "{:?}",
            out.warnings
        );
        // A second import into the same folder needs --force.
        let again = import_scan(&spec, &ProgressBar::hidden())
            .unwrap_err()
            .to_string();
        assert!(again.contains("--force"), "{again}");
    }

    #[test]
    fn readings_that_do_not_fit_the_frames_or_the_robot_are_refused_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let short = spec(dir.path(), "0,0,0,-1.5,0,1.5,0.7\n");
        let e = import_scan(&short, &ProgressBar::hidden())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1 joint readings") && e.contains("3 frames"),
            "{e}"
        );
        let degrees = spec(dir.path(), &"0,10,0,-90,0,90,45\n".repeat(3));
        let e = import_scan(&degrees, &ProgressBar::hidden())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("reading 1 (frame 0)") && e.contains("degrees"),
            "{e}"
        );
        assert!(!dir.path().join("scan").join("scan.json").exists());
    }
}
