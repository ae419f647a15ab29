//! No partial output: `reconstruct` and `scan --force` killed (SIGKILL) at several points
//! leave either the previous result intact or the new one complete — never a new raw with
//! an old header, never a scan.json listing frames that are missing or left over.

mod hostile;
use hostile::*;
use robct::io::manifest::{load_truth, LoadedScan};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `cmd` and kills it after `delay` (if it is still running); whether it finished.
fn kill_after(mut cmd: Command, delay: Duration) -> bool {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(delay);
    if child.try_wait().unwrap().is_some() {
        return true;
    }
    child.kill().unwrap();
    child.wait().unwrap();
    false
}

/// Kill points spread over a run that takes `full`: early, in the middle, near the end.
fn delays(full: Duration) -> Vec<Duration> {
    [0.0, 0.15, 0.35, 0.55, 0.7, 0.8, 0.9, 0.95, 1.0]
        .iter()
        .map(|f| full.mul_f64(*f))
        .collect()
}

fn reconstruct_command(cal: &Path, out: &Path, size: &str) -> Command {
    let mut c = robct();
    c.arg("reconstruct")
        .arg("--calibration")
        .arg(cal)
        .arg("--out")
        .arg(out)
        .args([
            "--threads",
            "1",
            "--iterations",
            "15",
            "--voxel-mm",
            "0.5",
            "--size",
            size,
        ]);
    c
}

#[test]
fn killed_reconstruct_never_pairs_a_header_with_the_wrong_raw() {
    let dir = tempfile::tempdir().unwrap();
    let scan = tiny_scan(dir.path(), 3);
    let cal = calibration(dir.path(), &scan, |_| {});
    let vol = dir.path().join("vol.raw");
    assert!(reconstruct_command(&cal, &vol, "16")
        .status()
        .unwrap()
        .success());
    let start = Instant::now();
    let mut full = reconstruct_command(&cal, &dir.path().join("timing.raw"), "40");
    assert!(full.status().unwrap().success());
    let full = start.elapsed();
    let mut killed = 0;
    for (k, delay) in delays(full).into_iter().enumerate() {
        // Alternate the sizes so that every kill may meet an old volume of the other size.
        let size = if k % 2 == 0 { "40" } else { "16" };
        killed += usize::from(!kill_after(reconstruct_command(&cal, &vol, size), delay));
        if dir.path().join("vol.mhd").exists() {
            let v = robct::io::mhd::read_volume(&vol)
                .unwrap_or_else(|e| panic!("after a kill at {delay:?}: {e}"));
            assert!(v.grid.size == [16; 3] || v.grid.size == [40; 3]);
        }
    }
    assert!(killed > 0, "no run was interrupted (full run {full:?})");
    assert!(reconstruct_command(&cal, &vol, "40")
        .status()
        .unwrap()
        .success());
    assert_eq!(
        robct::io::mhd::read_volume(&vol).unwrap().grid.size,
        [40; 3]
    );
}

/// Asserts `out` holds one whole scan of 3 or 5 frames: every listed frame readable,
/// truth.json matching, no frame beyond them.
fn assert_whole_scan(out: &Path, when: &str) -> usize {
    let scan = LoadedScan::load(out).unwrap_or_else(|e| panic!("{when}: {e}"));
    let n = scan.manifest.frames.len();
    assert!(n == 3 || n == 5, "{when}: {n} frames");
    let reader = robct::io::frames::FrameReader::new(&scan).unwrap();
    for i in 0..n {
        reader
            .read_frame(&scan, i)
            .unwrap_or_else(|e| panic!("{when}: {e}"));
    }
    let truth = load_truth(&out.join("truth.json")).unwrap();
    assert_eq!(truth.len(), n, "{when}");
    assert!(
        !out.join(robct::sim::frame_file_name(n)).exists(),
        "{when}: a frame beyond {n}"
    );
    n
}

#[test]
fn killed_scan_force_keeps_the_previous_scan_or_writes_the_whole_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let start = Instant::now();
    let out = tiny_scan(dir.path(), 3);
    let full = start.elapsed().mul_f64(5.0 / 3.0);
    let mut killed = 0;
    for delay in delays(full) {
        let cmd = scan_command(dir.path(), &out, 5, &["--force", "--seed", "4"]);
        killed += usize::from(!kill_after(cmd, delay));
        if !out.exists() {
            // Killed between the two renames of the swap: the old scan is parked whole
            // under a hidden name, and the next run puts it back before anything else.
            let parked = std::fs::read_dir(dir.path())
                .unwrap()
                .flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with(".scan.old-"));
            assert!(parked, "killed at {delay:?}: the scan is gone");
            continue;
        }
        assert_whole_scan(&out, &format!("killed at {delay:?}"));
        // Back to the 3-frame scan whenever the 5-frame one got through.
        if LoadedScan::load(&out).unwrap().manifest.frames.len() == 5 {
            let again = scan_command(dir.path(), &out, 3, &["--force"])
                .output()
                .unwrap();
            assert_code(&again, 0);
        }
    }
    assert!(killed > 0, "no scan was interrupted (full run {full:?})");
    let done = scan_command(dir.path(), &out, 5, &["--force"])
        .output()
        .unwrap();
    assert_code(&done, 0);
    assert_eq!(assert_whole_scan(&out, "after a complete run"), 5);
    // The killed runs' staging folders are gone: later runs remove those of dead processes.
    let hidden: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".scan."))
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
}
