//! The speed and quality cases of `robct bench`, one module per subsystem timed: the
//! projector and CG ([`projector`], reported by [`projector_report`]), the reconstruction
//! methods' PSNR ([`quality`]), calibration ([`calibrate`]), the renderer ([`render`]),
//! IK ([`robot`]), and the collision scene and planner ([`robot_scene`]).
//!
//! [`run`] runs one [`Case`] on the current rayon pool and returns a typed
//! [`BenchReport`]; its JSON keys are the contract `robct bench --json` keeps.

pub mod calibrate;
pub mod projector;
pub mod projector_report;
pub mod quality;
pub mod render;
pub mod robot;
pub mod robot_scene;

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::recon::SimdPath;
pub use projector_report::{Figure, PaperReport, ProjectorReport};

/// A case of `robct bench`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Projector and CG on the 128³ standard cone-beam circle.
    B1,
    /// B1 on a full-sphere trajectory.
    B1s,
    /// PSNR and time of each reconstruction method on B1's near circle.
    B1q,
    /// The same on the full sphere.
    B1sq,
    /// Projector and CG on the 256³ standard cone-beam circle.
    B2,
    /// The paper's size, extrapolated from a measured fraction of its frames.
    Paper,
    /// Detection and fitting per frame, and the holder as built.
    Calibrate,
    /// Collision checks of single configurations.
    Collision,
    /// Inverse kinematics of the holder pose.
    Ik,
    /// Planning the paper's circle.
    Plan,
    /// Rendering noisy frames.
    Render,
}

impl Case {
    /// Every case, in the order `robct bench --help` lists them.
    pub const ALL: [Case; 11] = [
        Case::B1,
        Case::B1s,
        Case::B1q,
        Case::B1sq,
        Case::B2,
        Case::Paper,
        Case::Calibrate,
        Case::Collision,
        Case::Ik,
        Case::Plan,
        Case::Render,
    ];

    /// The name `--case` takes and the report carries.
    pub fn name(self) -> &'static str {
        match self {
            Case::B1 => "B1",
            Case::B1s => "B1S",
            Case::B1q => "B1Q",
            Case::B1sq => "B1SQ",
            Case::B2 => "B2",
            Case::Paper => "paper",
            Case::Calibrate => "calibrate",
            Case::Collision => "collision",
            Case::Ik => "ik",
            Case::Plan => "plan",
            Case::Render => "render",
        }
    }

    /// The case's problem size when `--count` is absent, and the largest it takes; `None`
    /// for the projector cases, whose sizes are fixed.
    pub fn count_range(self) -> Option<(usize, usize)> {
        match self {
            Case::B1 | Case::B1s | Case::B2 => None,
            Case::B1q | Case::B1sq => Some((128, 256)),
            Case::Paper => Some((4, 500)),
            Case::Calibrate => Some((12, 1000)),
            Case::Collision => Some((360, 100_000)),
            Case::Ik => Some((2000, 1_000_000)),
            Case::Plan => Some((1000, 100_000)),
            Case::Render => Some((8, 1000)),
        }
    }

    /// `count` (the default where `None`), refused outside 1..=max — a count of 0 has no
    /// statistics and a huge one would exhaust memory before timing anything. The
    /// projector cases take no count: 0, unused.
    fn count(self, count: Option<usize>) -> Result<usize> {
        let Some((default, max)) = self.count_range() else {
            return Ok(0);
        };
        let n = count.unwrap_or(default);
        if !(1..=max).contains(&n) {
            return Err(Error::invalid(format!(
                "--count {n}: bench --case {} takes 1 to {max}",
                self.name()
            )));
        }
        Ok(n)
    }
}

/// What a case is run with beyond its name.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BenchOptions {
    /// Projector kernels (the projector's default where `None`).
    pub simd: Option<SimdPath>,
    /// Problem size where the case has one (see [`Case::count_range`]).
    pub count: Option<usize>,
}

/// One case's report: its name, the threads it ran on, and what it measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    /// The case's name ([`Case::name`]).
    pub case: &'static str,
    /// Threads of the pool the case ran on.
    pub threads: usize,
    /// What it measured.
    #[serde(flatten)]
    pub body: CaseReport,
}

/// The two shapes of report: the projector cases' flat figures (at the top level), or a
/// structured report under `results`.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(untagged)]
pub enum CaseReport {
    /// B1, B1S, B2.
    Projector(ProjectorReport),
    /// Every other case.
    Results {
        /// The case's own report.
        results: CaseResults,
        /// Peak resident memory, MB; absent where unknown.
        #[serde(skip_serializing_if = "Option::is_none")]
        peak_rss_mb: Option<f64>,
    },
}

/// The structured reports, one per case (B1Q and B1SQ share one).
#[derive(Debug, Clone, serde::Serialize)]
#[serde(untagged)]
pub enum CaseResults {
    /// `paper`.
    Paper(PaperReport),
    /// B1Q, B1SQ.
    Quality(quality::QualityReport),
    /// `calibrate`.
    Calibrate(calibrate::CalibrateReport),
    /// `collision`.
    Collision(robot_scene::CollisionReport),
    /// `ik`.
    Ik(robot::IkReport),
    /// `plan`.
    Plan(robot_scene::PlanReport),
    /// `render`.
    Render(render::RenderReport),
}

/// Runs `case` on the current rayon pool; `on_method` hears each method's score of the
/// quality cases as it comes (they take minutes).
pub fn run(
    case: Case,
    options: &BenchOptions,
    on_method: &mut dyn FnMut(&quality::MethodScore),
) -> Result<BenchReport> {
    use projector::ProjectorCase;
    let count = case.count(options.count)?;
    let results = match case {
        Case::B1 | Case::B1s | Case::B2 => {
            let timings = match case {
                Case::B1 => ProjectorCase::b1().run_with(None, options.simd)?,
                Case::B2 => ProjectorCase::b2().run_with(None, options.simd)?,
                _ => {
                    let poses = sphere_poses("B1S trajectory")?;
                    ProjectorCase::b1s().run_with(Some(&poses), options.simd)?
                }
            };
            let report = ProjectorReport::new(&timings, peak_rss_mb().unwrap_or(f64::NAN));
            return Ok(BenchReport::new(case, CaseReport::Projector(report)));
        }
        Case::B1q | Case::B1sq => {
            let poses = match case {
                Case::B1sq => sphere_poses("B1SQ trajectory")?,
                _ => quality::near_circle_poses(180, 11),
            };
            CaseResults::Quality(quality::quality_case(
                case == Case::B1sq,
                &poses,
                count,
                on_method,
            )?)
        }
        Case::Paper => CaseResults::Paper(PaperReport::new(projector::paper_estimate(
            count,
            options.simd,
        )?)),
        Case::Calibrate => CaseResults::Calibrate(calibrate::calibrate(count)),
        Case::Collision => CaseResults::Collision(robot_scene::collision(count)),
        Case::Ik => CaseResults::Ik(robot::ik(count)),
        Case::Plan => CaseResults::Plan(robot_scene::plan(count)),
        Case::Render => CaseResults::Render(render::render(count)?),
    };
    let body = CaseReport::Results {
        results,
        peak_rss_mb: peak_rss_mb(),
    };
    Ok(BenchReport::new(case, body))
}

/// The nominal poses `robct plan` gives a full-sphere trajectory of 180 views; `label`
/// names it in an error.
fn sphere_poses(label: &str) -> Result<Vec<Pose>> {
    let sphere = crate::robot::trajectory::Trajectory::from_json_str(
        r#"{"kind": "sphere", "count": 180}"#,
        std::path::Path::new(label),
    )?;
    Ok(sphere.poses())
}

impl BenchReport {
    fn new(case: Case, body: CaseReport) -> Self {
        BenchReport {
            case: case.name(),
            threads: rayon::current_num_threads(),
            body,
        }
    }

    /// The report as one JSON object (non-finite numbers as null), keys sorted.
    pub fn to_json(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self).map_err(|e| Error::invalid(format!("bench report as JSON: {e}")))
    }

    /// The report for a person, line by line: the projector cases' figures with units,
    /// then their further fields; the other cases' report as indented JSON.
    pub fn text(&self) -> Result<String> {
        let CaseReport::Projector(report) = &self.body else {
            let json = serde_json::to_string_pretty(&self.to_json()?)
                .map_err(|e| Error::invalid(format!("bench report as JSON: {e}")))?;
            return Ok(json + "\n");
        };
        let mut text = String::new();
        for f in report.figures() {
            text += &format!("{:<24} {:>12.4e} {}\n", f.name, f.value, f.unit);
        }
        for (key, value) in report.fields()? {
            text += &format!("{key:<24} {value}\n");
        }
        Ok(text)
    }
}

/// Peak resident memory of this process (VmHWM in /proc/self/status), MB; `None` where
/// the file does not exist (not Linux).
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[cfg(test)]
mod tests;
