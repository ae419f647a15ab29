//! `robct scan`: a simulated acquisition written as a scan directory.
//!
//! The nominal poses come from a pose list (`--poses poses.json`):
//! `{"poses": [{"rz_ry_rx_deg": [a, b, c], "t_mm": [x, y, z], "joints_rad": [...]}, ...]}`
//! (holder → source poses in FORMATS.md's convention; `joints_rad` optional, copied into
//! scan.json).

use crate::cli::Context;
use crate::geometry::{Pose, PoseJson, Setup};
use crate::holder::Holder;
use crate::io::manifest::{relative_path, HolderRef};
use crate::progress;
use crate::sim::{
    simulate_scan, AnalyticPhantom, Exposure, NominalFrame, PlacementModel, PoseError,
    RenderOptions, Sample, ScanSpec,
};
use anyhow::{bail, Context as _};
use nalgebra::Vector3;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Simulate an acquisition: render every frame of the holder (and sample) at its true
/// pose (nominal pose plus the robot's placement error), add photon noise, and write
/// frame_NNNN.tif, flat.tif, dark.tif, truth.json and scan.json.
#[derive(Debug, clap::Args)]
pub struct ScanArgs {
    /// Nominal holder poses: {"poses": [{"rz_ry_rx_deg": [..], "t_mm": [..]}, ...]}.
    #[arg(long, value_name = "poses.json")]
    pub poses: PathBuf,
    /// Output scan directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The lab (default: the paper's: 720 × 720 of 0.6 mm, sdd 2160 mm). Its detector is
    /// the physical one; with --bin the frames (and scan.json) get the binned detector.
    #[arg(long, value_name = "setup.json")]
    pub setup: Option<PathBuf>,
    /// The holder (default: the built-in reference holder, written inline into scan.json).
    #[arg(long, value_name = "holder.json")]
    pub holder: Option<PathBuf>,
    /// The sample: "walnut" (analytic), "none", or a MetaImage volume (.mhd, attenuation
    /// per mm, placed in the holder frame by its Offset).
    #[arg(long, default_value = "walnut", value_name = "walnut|none|vol.mhd")]
    pub phantom: String,
    /// Open-beam counts per pixel above dark (the dose).
    #[arg(long, default_value_t = 20000.0)]
    pub dose: f64,
    /// Dark offset (counts).
    #[arg(long, default_value_t = 100.0)]
    pub dark: f64,
    /// σ of the per-frame placement error, translation per holder axis (mm).
    #[arg(long, default_value_t = 0.5)]
    pub error_mm: f64,
    /// σ of the per-frame placement error, rotation per holder axis (degrees).
    #[arg(long, default_value_t = 0.5)]
    pub error_deg: f64,
    /// Systematic placement error shared by all frames, translation "x,y,z" (mm, holder axes).
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', num_args = 3)]
    pub systematic_mm: Option<Vec<f64>>,
    /// Systematic placement error, rotation vector "x,y,z" (degrees, holder axes).
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', num_args = 3)]
    pub systematic_deg: Option<Vec<f64>>,
    /// Seed of placement errors and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Bin frames B × B (the setup's principal point and pitch change as FORMATS.md says).
    #[arg(long, default_value_t = 1)]
    pub bin: usize,
    /// Rays per pixel along each axis for the holder (spheres, tube edges).
    #[arg(long, default_value_t = 3)]
    pub supersample: usize,
    /// Rays per pixel along each axis for the sample.
    #[arg(long, default_value_t = 1)]
    pub sample_supersample: usize,
    /// Gaussian blur σ (pixels of the unbinned detector) for focal spot and detector.
    #[arg(long, default_value_t = 0.0)]
    pub blur_px: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Overwrite an existing scan in --out.
    #[arg(long)]
    pub force: bool,
}

/// One entry of a pose list.
#[derive(Debug, Deserialize)]
struct PoseEntry {
    rz_ry_rx_deg: [f64; 3],
    t_mm: [f64; 3],
    #[serde(default)]
    joints_rad: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct PoseList {
    poses: Vec<PoseEntry>,
}

/// Reads a pose list file into nominal frames.
pub fn load_pose_list(path: &Path) -> anyhow::Result<Vec<NominalFrame>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the pose list {}", path.display()))?;
    let list: PoseList = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a pose list ({{\"poses\": [...]}})", path.display()))?;
    if list.poses.is_empty() {
        bail!("{}: field \"poses\" is empty", path.display());
    }
    list.poses
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let json = PoseJson {
                rz_ry_rx_deg: e.rz_ry_rx_deg,
                t_mm: e.t_mm,
            };
            if !json.is_finite() {
                bail!("{}: poses[{i}] is not finite", path.display());
            }
            if let Some(q) = &e.joints_rad {
                if q.len() != 7 || !q.iter().all(|x| x.is_finite()) {
                    bail!(
                        "{}: poses[{i}].joints_rad must be 7 finite angles",
                        path.display()
                    );
                }
            }
            Ok(NominalFrame {
                pose: Pose::from_json(&json),
                joints_rad: e.joints_rad,
            })
        })
        .collect()
}

/// The sample named by `--phantom`.
pub fn load_phantom(name: &str) -> anyhow::Result<Sample> {
    Ok(match name {
        "walnut" => Sample::Analytic(AnalyticPhantom::walnut()),
        "none" => Sample::Empty,
        path => Sample::Voxels(crate::io::mhd::read_volume(Path::new(path))?),
    })
}

/// Runs `robct scan`.
pub fn run(ctx: &Context, args: ScanArgs) -> anyhow::Result<ExitCode> {
    let frames = load_pose_list(&args.poses)?;
    let setup = match &args.setup {
        Some(p) => Setup::load(p)?,
        None => Setup::paper(),
    };
    let (holder, holder_ref) = match &args.holder {
        Some(p) => {
            let holder = Holder::load(p)?;
            (holder, HolderRef::Path(relative_path(p, &args.out)))
        }
        None => {
            let holder = Holder::builtin();
            (holder.clone(), HolderRef::Inline(Box::new(holder)))
        }
    };
    let sample = load_phantom(&args.phantom)?;
    let vec3 = |v: &Option<Vec<f64>>| {
        v.as_ref()
            .map_or(Vector3::zeros(), |v| Vector3::new(v[0], v[1], v[2]))
    };
    let mut placement = PlacementModel::isotropic(args.error_mm, args.error_deg);
    placement.systematic = PoseError {
        rotation_rad: vec3(&args.systematic_deg).map(f64::to_radians),
        translation_mm: vec3(&args.systematic_mm),
    };
    if !(args.error_mm >= 0.0 && args.error_deg >= 0.0) {
        bail!("--error-mm and --error-deg must be non-negative");
    }
    let spec = ScanSpec {
        setup,
        holder,
        holder_ref,
        sample,
        render: RenderOptions {
            supersample: args.supersample,
            sample_supersample: args.sample_supersample,
            blur_sigma_px: args.blur_px,
            bin: args.bin,
        },
        exposure: Exposure {
            open_beam_counts: args.dose,
            dark_counts: args.dark,
            ..Exposure::default()
        },
        placement,
        seed: args.seed,
    };
    let bar = progress::bar(frames.len() as u64, "scan", ctx.quiet);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("cannot start the worker threads")?;
    let written = pool.install(|| simulate_scan(&spec, &frames, &args.out, args.force, &bar))?;
    bar.finish_and_clear();
    let d = &written.manifest.setup.detector;
    progress::info(
        ctx.quiet,
        format!(
            "wrote {} frames of {} × {} to {} ({})",
            frames.len(),
            d.cols,
            d.rows,
            args.out.display(),
            written.manifest_path.display()
        ),
    );
    Ok(ExitCode::SUCCESS)
}
