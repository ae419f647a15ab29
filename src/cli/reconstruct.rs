//! `robct reconstruct [--calibration calibration.json] --out vol.raw [--size N[,NY,NZ]]
//! [--voxel-mm S] ...`: reads the frames a calibration lists, reconstructs them with the
//! calibrated poses, writes `vol.raw` + `vol.mhd` and three centre-slice PNGs. Without
//! `--size`, `--voxel-mm` or `--bin` the volume is chosen from the scan
//! ([`crate::recon::plan_volume`]) and the choice is printed.

use super::Context;
use crate::geometry::{BeamKind, Pose, ProjectionGeometry, VolumeGrid};
use crate::io::frames::FrameReader;
use crate::io::manifest::{CalibFrame, LoadedCalibration, LoadedScan};
use crate::recon::{
    self, ReconstructOptions, SolverKind, SolverOptions, VolumePlan, VolumeRequest,
};
use anyhow::{bail, Context as _};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `robct reconstruct`.
#[derive(Debug, clap::Args)]
pub struct ReconstructArgs {
    /// calibration.json (its `scan` field names the scan.json whose frames are read); the
    /// default is where `robct calibrate` writes it.
    #[arg(long, default_value = "calibration.json")]
    pub calibration: PathBuf,
    /// Output volume `vol.raw` (the header `vol.mhd` and the slice PNGs go beside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Voxel counts: N (a cube) or NX,NY,NZ (default: the holder's interior cylinder padded
    /// by its tube wall and 2 voxels).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<[usize; 3]>,
    /// Voxel size (mm) (default: the pixel at the isocentre, pitch · source–object /
    /// source–detector, times the binning).
    #[arg(long)]
    pub voxel_mm: Option<f64>,
    /// Centre of the volume in the holder frame (mm), x,y,z.
    #[arg(long, value_parser = parse_centre, default_value = "0,0,0")]
    pub center_mm: [f64; 3],
    /// Solver iterations.
    #[arg(long, default_value_t = 50)]
    pub iterations: usize,
    /// Tikhonov weight λ (mm²).
    #[arg(long, default_value_t = 0.0)]
    pub lambda: f64,
    /// Stop early when the gradient norm falls to this fraction of its start.
    #[arg(long, default_value_t = 1e-6)]
    pub tolerance: f64,
    /// Beam model.
    #[arg(long, value_enum, default_value_t = GeometryArg::Cone)]
    pub geometry: GeometryArg,
    /// Solver: conjugate gradients, or projected gradient with x >= 0.
    #[arg(long, value_enum, default_value_t = SolverArg::Cg)]
    pub solver: SolverArg,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Average B × B blocks of line integrals before reconstructing (a coarser, faster
    /// detector; the principal point and pitch follow the binning rule of docs/formats.md).
    /// Default: 1 when --voxel-mm is given, else the finest binning whose reconstruction
    /// takes about a minute and half the free memory at most.
    #[arg(long)]
    pub bin: Option<usize>,
}

/// `--geometry`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GeometryArg {
    /// Rays from the focal spot.
    Cone,
    /// Parallel rays along the central ray.
    Parallel,
}

/// `--solver`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverArg {
    /// CGLS (Tikhonov-regularised weighted least squares).
    Cg,
    /// Non-negative projected gradient.
    Nonneg,
}

fn parse_size(text: &str) -> Result<[usize; 3], String> {
    let parts: Result<Vec<usize>, _> = text.split(',').map(|p| p.trim().parse()).collect();
    match *parts.map_err(|e| format!("{e}"))?.as_slice() {
        [n] if n > 0 => Ok([n; 3]),
        [x, y, z] if x > 0 && y > 0 && z > 0 => Ok([x, y, z]),
        _ => Err(format!(
            "\"{text}\": expected N or NX,NY,NZ of positive voxel counts"
        )),
    }
}

fn parse_centre(text: &str) -> Result<[f64; 3], String> {
    let parts: Result<Vec<f64>, _> = text.split(',').map(|p| p.trim().parse()).collect();
    match *parts.map_err(|e| format!("{e}"))?.as_slice() {
        [x, y, z] if [x, y, z].iter().all(|v| v.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("\"{text}\": expected x,y,z in mm")),
    }
}

/// Runs `robct reconstruct`.
pub fn run(ctx: &Context, args: ReconstructArgs) -> anyhow::Result<ExitCode> {
    let (pool, threads) = super::thread_pool(args.threads)?;
    pool.install(|| reconstruct(ctx, &args, threads))
}

fn reconstruct(ctx: &Context, args: &ReconstructArgs, threads: usize) -> anyhow::Result<ExitCode> {
    let calibration = LoadedCalibration::load(&args.calibration)?;
    let scan = LoadedScan::load(&calibration.scan_path())
        .with_context(|| format!("{}: field \"scan\"", calibration.path.display()))?;
    if args.bin == Some(0) {
        bail!("--bin must be at least 1");
    }
    check_outputs(&args.out, &calibration, &scan)?;
    let setup = &calibration.manifest.setup;
    let scan_detector = &scan.manifest.setup.detector;
    if (setup.detector.cols, setup.detector.rows) != (scan_detector.cols, scan_detector.rows) {
        bail!(
            "{}: setup.detector is {} × {} but the scan's frames ({}) are {} × {}",
            calibration.path.display(),
            setup.detector.cols,
            setup.detector.rows,
            scan.path.display(),
            scan_detector.cols,
            scan_detector.rows
        );
    }
    let frames: Vec<_> = calibration
        .manifest
        .frames
        .iter()
        .filter(|f| f.is_ok())
        .collect();
    let skipped = calibration.manifest.frames.len() - frames.len();
    if skipped > 0 {
        eprintln!(
            "warning: skipping {skipped} of {} frames whose status is not \"ok\" ({})",
            calibration.manifest.frames.len(),
            calibration.path.display()
        );
    }
    if frames.is_empty() {
        bail!(
            "{}: no frame has status \"ok\"; nothing to reconstruct",
            calibration.path.display()
        );
    }
    let solver = match args.solver {
        SolverArg::Cg => SolverKind::ConjugateGradient,
        SolverArg::Nonneg => SolverKind::NonNegative,
    };
    let volume_plan = plan_the_volume(ctx, args, &calibration, &frames, threads, solver)?;
    let (size, voxel_mm, bin) = (
        volume_plan.choice.size,
        volume_plan.choice.voxel_mm,
        volume_plan.choice.bin,
    );
    let grid = VolumeGrid::centred(size, voxel_mm, args.center_mm)?;
    let mut binned_setup = setup.clone();
    if bin > 1 {
        let d = &setup.detector;
        if !d.cols.is_multiple_of(bin) || !d.rows.is_multiple_of(bin) {
            bail!(
                "--bin {}: the detector's {} × {} pixels are not a multiple of it",
                bin,
                d.cols,
                d.rows
            );
        }
        binned_setup.detector = d.binned(bin);
    }
    let setup = &binned_setup;
    let pixels = setup.detector.cols * setup.detector.rows;
    let rows = setup.detector.rows * frames.len();
    let needed = recon::memory_needed_bytes(&grid, pixels * frames.len(), rows, solver);
    if let Some(available) = crate::io::available_memory_bytes() {
        if needed > available {
            bail!(
                "volume {:?}: the reconstruction needs about {} MB ({} frames of {} × {}) \
                 but only {} MB are available; use fewer voxels or a coarser detector binning",
                size,
                needed >> 20,
                frames.len(),
                setup.detector.cols,
                setup.detector.rows,
                available >> 20
            );
        }
    }
    let kind = match args.geometry {
        GeometryArg::Cone => BeamKind::Cone,
        GeometryArg::Parallel => BeamKind::Parallel,
    };
    let mut geometries: Vec<ProjectionGeometry> = frames
        .iter()
        .map(|f| ProjectionGeometry::from_pose(setup, &Pose::from_json(&f.pose), kind))
        .collect();

    for warning in recon::coverage(&geometries, &grid).check(&grid)? {
        eprintln!("{warning}");
    }
    let reader = FrameReader::new(&scan)?;
    let reading = crate::progress::bar(frames.len() as u64, "reading", ctx.quiet);
    let mut projections = vec![0.0f32; pixels * frames.len()];
    let clamped = crate::io::frames::ClampedTally::default();
    let read: Vec<crate::Result<()>> = projections
        .par_chunks_mut(pixels)
        .zip(frames.par_iter())
        .map(|(out, frame)| {
            let line = reader.read_counted(&scan.dir.join(&frame.file), &clamped)?;
            let image = crate::sim::binned(&line.image, bin)?;
            out.copy_from_slice(&image.data);
            reading.inc(1);
            Ok(())
        })
        .collect();
    reading.finish_and_clear();
    if let Some(warning) = clamped.warning() {
        eprintln!("{warning}");
    }
    let unreadable = drop_unreadable(&read, &mut projections, pixels, &mut geometries)?;
    for problem in &unreadable {
        eprintln!("warning: skipping a frame that cannot be used: {problem}");
    }

    let options = ReconstructOptions {
        solver,
        solver_options: SolverOptions {
            iterations: args.iterations,
            tolerance: args.tolerance,
            lambda: args.lambda,
        },
        weights: None,
    };
    let bar = crate::progress::bar(args.iterations as u64, "reconstruct", ctx.quiet);
    let (volume, history) = recon::reconstruct_with_progress(
        &geometries,
        grid,
        &projections,
        &options,
        &mut |report| {
            bar.set_position(report.iteration as u64);
            bar.set_message(format!("residual {:.4e}", report.relative_residual));
        },
    )?;
    bar.finish_and_clear();
    drop(projections);
    // Old previews go first: killed after the volume, none is left showing the old one.
    for old in crate::io::png::slice_preview_paths(&args.out) {
        std::fs::remove_file(&old)
            .or_else(|e| match e.kind() {
                std::io::ErrorKind::NotFound => Ok(()),
                _ => Err(e),
            })
            .with_context(|| format!("cannot replace {}", old.display()))?;
    }
    crate::io::mhd::write_volume(&args.out, &volume)?;
    let previews = crate::io::png::write_slice_previews(&args.out, &volume, None)?;
    if let Some(last) = history.last() {
        crate::progress::info(
            ctx.quiet,
            format!(
                "reconstructed {} frames in {} iterations: relative residual {:.4e}; wrote {} and {} previews",
                geometries.len(),
                last.iteration,
                last.relative_residual,
                args.out.display(),
                previews.len()
            ),
        );
    }
    Ok(if unreadable.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

/// Refuses outputs that are folders, in missing folders, or inputs (calibration.json,
/// scan.json, frames, ...), before anything is read.
fn check_outputs(
    out: &Path,
    calibration: &LoadedCalibration,
    scan: &LoadedScan,
) -> anyhow::Result<()> {
    let (mhd, raw) = crate::io::mhd::volume_paths(out);
    let previews = crate::io::png::slice_preview_paths(out);
    let mut outputs = vec![(raw.as_path(), "--out"), (mhd.as_path(), "--out (header)")];
    outputs.extend(previews.iter().map(|p| (p.as_path(), "--out (preview)")));
    let mut inputs = scan.input_files();
    inputs.push(calibration.path.clone());
    // A folder given as --out would otherwise become `r.raw` beside it.
    let outputs = [(out, "--out")]
        .into_iter()
        .chain(outputs)
        .collect::<Vec<_>>();
    crate::io::outputs::check_file_outputs(&outputs, &inputs)?;
    Ok(())
}

/// Removes the frames that could not be read (one failed frame fails only itself) from
/// the projections and geometries; their reasons, or an error when none is left.
fn drop_unreadable(
    read: &[crate::Result<()>],
    projections: &mut Vec<f32>,
    pixels: usize,
    geometries: &mut Vec<ProjectionGeometry>,
) -> anyhow::Result<Vec<String>> {
    let mut problems = Vec::new();
    let mut kept = 0;
    for (i, result) in read.iter().enumerate() {
        match result {
            Ok(()) => {
                projections.copy_within(i * pixels..(i + 1) * pixels, kept * pixels);
                geometries[kept] = geometries[i];
                kept += 1;
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    if kept == 0 {
        bail!("no frame could be read: {}", problems.join("; "));
    }
    projections.truncate(kept * pixels);
    geometries.truncate(kept);
    Ok(problems)
}

/// The volume and binning: the flags given, the rest chosen from the scan and printed.
fn plan_the_volume(
    ctx: &Context,
    args: &ReconstructArgs,
    calibration: &LoadedCalibration,
    frames: &[&CalibFrame],
    threads: usize,
    solver: SolverKind,
) -> anyhow::Result<VolumePlan> {
    let setup = &calibration.manifest.setup;
    // The holder sizes the volume only when --size is not given (a pose list from another
    // tool need not name a holder file that exists).
    let holder = match args.size {
        Some(_) => crate::holder::Holder::builtin(),
        None => calibration
            .manifest
            .holder
            .load(&calibration.dir)
            .with_context(|| format!("{}: field \"holder\"", calibration.path.display()))?,
    };
    let mut distances: Vec<f64> = frames
        .iter()
        .map(|f| Pose::from_json(&f.pose).translation_mm().norm())
        .collect();
    distances.sort_by(f64::total_cmp);
    let request = VolumeRequest {
        size: args.size,
        voxel_mm: args.voxel_mm,
        bin: args.bin,
        iterations: args.iterations,
        threads,
        frames: frames.len(),
        available_bytes: crate::io::available_memory_bytes(),
        solver,
    };
    let plan = recon::plan_volume(
        &setup.detector,
        setup.sdd_mm,
        distances[distances.len() / 2],
        &holder.cylinder,
        &request,
    )?;
    if plan.size_chosen || plan.bin_chosen {
        let c = &plan.choice;
        crate::progress::info(
            ctx.quiet,
            format!(
                "volume {} × {} × {} voxels of {:.4} mm (holder ∅{} mm × {} mm with its wall and 2 voxels; \
                 voxel = {} mm pixel × {:.1} / {} mm × bin {}), frames binned {} × {}: about {:.0} s (idle machine) and {} MB on {} threads",
                c.size[0], c.size[1], c.size[2], c.voxel_mm,
                holder.cylinder.inner_diameter_mm, holder.cylinder.height_mm,
                setup.detector.pixel_mm[0].min(setup.detector.pixel_mm[1]),
                plan.source_object_mm, setup.sdd_mm, c.bin, c.bin, c.bin,
                c.estimated_s, c.memory_bytes >> 20, threads
            ),
        );
    }
    if let Some(finer) = plan.refused_finer {
        crate::progress::info(
            ctx.quiet,
            format!(
                "  capped at about {:.0} s / half the free memory; for finer voxels ask for them: --bin {} \
                 ({:.4} mm voxels, about {:.0} s, {} MB), or --size and --voxel-mm",
                recon::TIME_TARGET_S,
                finer.bin,
                finer.voxel_mm,
                finer.estimated_s,
                finer.memory_bytes >> 20
            ),
        );
    }
    Ok(plan)
}
