//! `robct bench --case NAME [--json] [--threads T]`: speed figures of one named case.
//!
//! Each case is one arm of the `match` in [`run_case`] that calls its module's benchmark
//! and returns a list of [`Figure`]s; add a case by adding an arm (and its name to
//! [`CASES`]).

use super::Context;
use anyhow::bail;
use std::process::ExitCode;

/// Arguments of `robct bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The case to run (B1, B2: projector and CG on the standard cone-beam scans; B1S:
    /// B1 on a full-sphere trajectory; B1Q, B1SQ: PSNR and time of each reconstruction
    /// method on B1's near-circle and full-sphere scans; paper: the paper's size,
    /// extrapolated).
    #[arg(long)]
    pub case: String,
    /// Projector kernels (scalar, avx2, avx512; default: the best this CPU runs, or
    /// ROBCT_SIMD). An error where the CPU lacks them.
    #[arg(long)]
    pub simd: Option<String>,
    /// Print exactly one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Problem size where a case has one (ik: number of poses; paper: frames measured,
    /// default 4, and twice as many; B1Q, B1SQ: voxels per axis, default 128).
    #[arg(long)]
    pub count: Option<usize>,
}

/// The cases `run_case` knows.
pub const CASES: &[&str] = &[
    "B1",
    "B1S",
    "B1Q",
    "B1SQ",
    "B2",
    "paper",
    "calibrate",
    "collision",
    "ik",
    "plan",
    "render",
];

/// One measured number with its unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// JSON key, with the unit in the name (`forward_s_per_pass`).
    pub name: &'static str,
    /// The value.
    pub value: f64,
    /// Unit for the text output.
    pub unit: &'static str,
}

impl Figure {
    /// A figure.
    pub fn new(name: &'static str, value: f64, unit: &'static str) -> Self {
        Figure { name, value, unit }
    }
}

/// Runs `robct bench`.
pub fn run(ctx: &Context, args: BenchArgs) -> anyhow::Result<ExitCode> {
    let (pool, threads) = super::thread_pool(args.threads)?;
    if !args.json {
        crate::progress::info(
            ctx.quiet,
            format!("bench {} on {threads} threads", args.case),
        );
    }
    let result = pool.install(|| run_case(&args))?;
    let mut object = serde_json::Map::new();
    object.insert("case".into(), args.case.clone().into());
    object.insert("threads".into(), threads.into());
    match result {
        CaseResult::Figures(mut figures, extra) => {
            figures.push(Figure::new(
                "peak_rss_mb",
                peak_rss_mb().unwrap_or(f64::NAN),
                "MB",
            ));
            if !args.json {
                for f in &figures {
                    println!("{:<24} {:>12.4e} {}", f.name, f.value, f.unit);
                }
                for (key, value) in &extra {
                    println!("{key:<24} {value}");
                }
                return Ok(ExitCode::SUCCESS);
            }
            object.extend(extra);
            for f in &figures {
                let value = serde_json::Number::from_f64(f.value)
                    .map(serde_json::Value::Number)
                    .unwrap_or(serde_json::Value::Null);
                object.insert(f.name.into(), value);
            }
        }
        CaseResult::Json(value) => {
            object.insert("results".into(), value);
            if let Some(mb) = peak_rss_mb() {
                object.insert("peak_rss_mb".into(), mb.into());
            }
        }
    }
    let value = serde_json::Value::Object(object);
    if args.json {
        println!("{value}");
    } else {
        println!("{}", serde_json::to_string_pretty(&value)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// What a case measured: flat figures with units (and further JSON fields), or a
/// structured JSON report.
enum CaseResult {
    Figures(Vec<Figure>, serde_json::Map<String, serde_json::Value>),
    Json(serde_json::Value),
}

/// Runs one case by name.
fn run_case(args: &BenchArgs) -> anyhow::Result<CaseResult> {
    use crate::bench::projector::ProjectorCase;
    let simd = args
        .simd
        .as_deref()
        .map(crate::recon::SimdPath::from_name)
        .transpose()?;
    match args.case.as_str() {
        "B1" | "b1" => projector_case(ProjectorCase::b1(), None, simd),
        "B1S" | "b1s" => {
            // The nominal poses `robct plan` gives a full-sphere trajectory of 180 views.
            let sphere = crate::robot::trajectory::Trajectory::from_json_str(
                r#"{"kind": "sphere", "count": 180}"#,
                std::path::Path::new("B1S trajectory"),
            )?;
            projector_case(ProjectorCase::b1s(), Some(&sphere.poses()), simd)
        }
        "B1Q" | "b1q" => quality_case(false, count(args, 128, 256)?),
        "B1SQ" | "b1sq" => quality_case(true, count(args, 128, 256)?),
        "B2" | "b2" => projector_case(ProjectorCase::b2(), None, simd),
        "paper" => {
            let estimate = crate::bench::projector::paper_estimate(count(args, 4, 500)?, simd)?;
            let mut value = serde_json::to_value(estimate)?;
            value["cpu_features"] = crate::recon::cpu_features().into();
            value["peak_memory_gb"] = (estimate.peak_memory_bytes as f64 / 1e9).into();
            value["peak_memory_default_gb"] =
                (estimate.peak_memory_default_bytes as f64 / 1e9).into();
            Ok(CaseResult::Json(value))
        }
        "calibrate" => Ok(CaseResult::Json(crate::bench::calibrate::calibrate(count(
            args, 12, 1000,
        )?))),
        "ik" => Ok(CaseResult::Json(crate::bench::robot::ik(count(
            args, 2000, 1_000_000,
        )?))),
        "collision" => Ok(CaseResult::Json(crate::bench::robot_scene::collision(
            count(args, 360, 100_000)?,
        ))),
        "plan" => Ok(CaseResult::Json(crate::bench::robot_scene::plan(count(
            args, 1000, 100_000,
        )?))),
        "render" => Ok(CaseResult::Json(crate::bench::render::render(count(
            args, 8, 1000,
        )?)?)),
        other => bail!(
            "unknown bench case \"{other}\", expected one of: {}",
            CASES.join(", ")
        ),
    }
}

/// `--count` for the case (its default when absent), refused outside 1..=`max` — a count
/// of 0 has no statistics and a huge one would exhaust memory before timing anything.
fn count(args: &BenchArgs, default: usize, max: usize) -> anyhow::Result<usize> {
    let n = args.count.unwrap_or(default);
    if !(1..=max).contains(&n) {
        bail!("--count {n}: bench --case {} takes 1 to {max}", args.case);
    }
    Ok(n)
}

fn projector_case(
    case: crate::bench::projector::ProjectorCase,
    poses: Option<&[crate::geometry::Pose]>,
    simd: Option<crate::recon::SimdPath>,
) -> anyhow::Result<CaseResult> {
    let t = case.run_with(poses, simd)?;
    let figures = vec![
        Figure::new("updates_per_pass", t.updates_per_pass, "ray-voxel updates"),
        Figure::new(
            "forward_updates_per_s",
            t.forward_updates_per_s,
            "updates/s",
        ),
        Figure::new("back_updates_per_s", t.back_updates_per_s, "updates/s"),
        Figure::new("forward_s_per_pass", t.forward_s_per_pass, "s"),
        Figure::new("back_s_per_pass", t.back_s_per_pass, "s"),
        Figure::new("cg_s_per_iteration", t.cg_s_per_iteration, "s"),
        Figure::new(
            "forward_cpu_s_per_pass",
            t.forward_cpu_s_per_pass,
            "s (all threads)",
        ),
        Figure::new(
            "back_cpu_s_per_pass",
            t.back_cpu_s_per_pass,
            "s (all threads)",
        ),
        Figure::new(
            "cg_cpu_s_per_iteration",
            t.cg_cpu_s_per_iteration,
            "s (all threads)",
        ),
        Figure::new("cpu_share", t.cpu_share, "of the threads' cores"),
        Figure::new("ray_setup_s_per_pass", t.rays.setup_s, "s"),
    ];
    let mut extra = serde_json::Map::new();
    extra.insert("simd".into(), t.simd.name().into());
    extra.insert("kernels_ran".into(), t.kernels.ran().into());
    extra.insert("kernel_rays".into(), serde_json::to_value(t.kernels)?);
    extra.insert("rays".into(), serde_json::to_value(t.rays)?);
    extra.insert("cpu_features".into(), crate::recon::cpu_features().into());
    Ok(CaseResult::Figures(figures, extra))
}

/// B1's reconstruction quality case on the near circle or the full sphere (the nominal
/// poses `robct plan` gives 180 sphere views), at `voxels` per axis, N(0, 0.005²) noise.
fn quality_case(sphere: bool, voxels: usize) -> anyhow::Result<CaseResult> {
    use crate::bench::quality::{b1_setup, near_circle_poses, score_methods, standard_methods};
    let poses = if sphere {
        crate::robot::trajectory::Trajectory::from_json_str(
            r#"{"kind": "sphere", "count": 180}"#,
            std::path::Path::new("B1SQ trajectory"),
        )?
        .poses()
    } else {
        near_circle_poses(180, 11)
    };
    let voxel_mm = 0.625 * 128.0 / voxels as f64;
    let scan = crate::bench::quality::QualityScan::walnut(
        &b1_setup(voxels),
        &poses,
        voxels,
        voxel_mm,
        0.005,
        5,
    )?;
    let scores = score_methods(&scan, &standard_methods(), &mut |s| {
        eprintln!(
            "{:<16} {:>7.2} dB {:>8.1} s ({:.1} s CPU)  {}",
            s.name, s.psnr_db, s.seconds, s.cpu_seconds, s.chosen
        )
    });
    let mut value = serde_json::json!({
        "trajectory": if sphere { "full sphere (180 Fibonacci views)" } else { "near circle (180 views, 0.3 deg / 0.3 mm wobble)" },
        "voxels": voxels,
        "voxel_mm": voxel_mm,
        "noise_sigma": 0.005,
        "methods": serde_json::to_value(&scores)?,
    });
    value["cpu_features"] = crate::recon::cpu_features().into();
    Ok(CaseResult::Json(value))
}

/// Peak resident memory of this process (VmHWM in /proc/self/status), MB; `None` where
/// the file does not exist (not Linux).
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
