//! `robct reconstruct --calibration calibration.json --out vol.raw --size N[,NY,NZ]
//! --voxel-mm S ...`: reads the frames a calibration lists, reconstructs them with the
//! calibrated poses, writes `vol.raw` + `vol.mhd` and three centre-slice PNGs.

use super::Context;
use crate::geometry::{BeamKind, Pose, ProjectionGeometry, VolumeGrid};
use crate::io::frames::FrameReader;
use crate::io::manifest::{LoadedCalibration, LoadedScan};
use crate::recon::{self, ReconstructOptions, SolverKind, SolverOptions};
use anyhow::{bail, Context as _};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `robct reconstruct`.
#[derive(Debug, clap::Args)]
pub struct ReconstructArgs {
    /// calibration.json (its `scan` field names the scan.json whose frames are read).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Output volume `vol.raw` (the header `vol.mhd` and the slice PNGs go beside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Voxel counts: N (a cube) or NX,NY,NZ.
    #[arg(long, value_parser = parse_size)]
    pub size: [usize; 3],
    /// Voxel size (mm).
    #[arg(long)]
    pub voxel_mm: f64,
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
    /// detector; the principal point and pitch follow FORMATS.md's binning rule).
    #[arg(long, default_value_t = 1)]
    pub bin: usize,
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
    if args.bin == 0 {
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
    let grid = VolumeGrid::centred(args.size, args.voxel_mm, args.center_mm)?;
    let solver = match args.solver {
        SolverArg::Cg => SolverKind::ConjugateGradient,
        SolverArg::Nonneg => SolverKind::NonNegative,
    };
    let mut binned_setup = setup.clone();
    if args.bin > 1 {
        let d = &setup.detector;
        if !d.cols.is_multiple_of(args.bin) || !d.rows.is_multiple_of(args.bin) {
            bail!(
                "--bin {}: the detector's {} × {} pixels are not a multiple of it",
                args.bin,
                d.cols,
                d.rows
            );
        }
        binned_setup.detector = d.binned(args.bin);
    }
    let setup = &binned_setup;
    let pixels = setup.detector.cols * setup.detector.rows;
    let needed = recon::memory_needed_bytes(&grid, pixels * frames.len(), threads, solver);
    if let Some(available) = crate::io::available_memory_bytes() {
        if needed > available {
            bail!(
                "--size {:?}: the reconstruction needs about {} MB ({} frames of {} × {}, {} threads) \
                 but only {} MB are available; use fewer voxels, a coarser detector binning or fewer threads",
                args.size,
                needed >> 20,
                frames.len(),
                setup.detector.cols,
                setup.detector.rows,
                threads,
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
            let image = crate::sim::binned(&line.image, args.bin)?;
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
