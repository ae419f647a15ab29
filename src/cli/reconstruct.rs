//! `robct reconstruct [--calibration calibration.json] --out vol.raw [--size N[,NY,NZ]]
//! [--voxel-mm S] ...`: reads the frames a calibration lists, reconstructs them with the
//! calibrated poses, writes `vol.raw` + `vol.mhd` and three centre-slice PNGs. Without
//! `--size`, `--voxel-mm` or `--bin` the volume is chosen from the scan
//! ([`crate::recon::plan_volume`]) and the choice is printed.

use super::Context;
use crate::geometry::{BeamKind, Pose, ProjectionGeometry, VolumeGrid};
use crate::io::manifest::{CalibFrame, LoadedCalibration, LoadedScan, ValuesKind};
use crate::projections;
use crate::recon::{
    self, ReconstructOptions, SolverKind, SolverOptions, VolumePlan, VolumeRequest,
};
use anyhow::{bail, Context as _};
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
    /// Solver iterations (CG steps for tv; default: 40 for tv, 50 for cg and nonneg).
    #[arg(long, allow_negative_numbers = true)]
    pub iterations: Option<i64>,
    /// Tikhonov weight λ on ‖x‖² (mm²; cg and nonneg).
    #[arg(long, allow_negative_numbers = true)]
    pub lambda: Option<f64>,
    /// Gradient (Laplacian) Tikhonov weight γ on ‖∇x‖² (cg; RTK's gamma).
    #[arg(long, allow_negative_numbers = true)]
    pub gamma: Option<f64>,
    /// TV weight as a multiple of the automatic one, chosen from the measured noise and the
    /// data's scale (tv; default 1).
    #[arg(long, allow_negative_numbers = true)]
    pub tv_weight: Option<f64>,
    /// Statistical weights: the counts (inverse variances) or none (default: counts when
    /// the scan's values are counts).
    #[arg(long, value_enum)]
    pub weights: Option<WeightsArg>,
    /// Stop early when the gradient norm falls to this fraction of its start.
    #[arg(long, default_value_t = 1e-6)]
    pub tolerance: f64,
    /// Beam model.
    #[arg(long, value_enum, default_value_t = GeometryArg::Cone)]
    pub geometry: GeometryArg,
    /// Solver: TV with x >= 0 and an automatic weight (default), CG with λ/γ Tikhonov,
    /// projected gradient with x >= 0, or FDK (near-circular scans).
    #[arg(long, value_enum, default_value_t = SolverArg::Tv)]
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
    /// Total variation with x >= 0 (ADMM), weight from the noise and the data scale.
    Tv,
    /// CGLS (Tikhonov-regularised weighted least squares).
    Cg,
    /// Non-negative projected gradient.
    Nonneg,
    /// Feldkamp filtered back projection.
    Fdk,
}

/// `--weights`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WeightsArg {
    /// W = counts above dark, the inverse variance of each line integral.
    Counts,
    /// Unweighted least squares.
    None,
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
    projections::check_frame_size(&calibration, &scan)?;
    let frames = projections::ok_frames(&calibration)?;
    let solver = match args.solver {
        SolverArg::Tv => SolverKind::TotalVariation,
        SolverArg::Cg => SolverKind::ConjugateGradient,
        SolverArg::Nonneg => SolverKind::NonNegative,
        SolverArg::Fdk => SolverKind::Fdk,
    };
    let solver_options = solver_options(args, solver)?;
    let use_weights = use_weights(args, &scan, solver)?;
    let volume_plan = plan_the_volume(
        ctx,
        args,
        &calibration,
        &frames,
        threads,
        solver,
        solver_options.iterations,
    )?;
    let (size, voxel_mm, bin) = (
        volume_plan.choice.size,
        volume_plan.choice.voxel_mm,
        volume_plan.choice.bin,
    );
    let grid = VolumeGrid::centred(size, voxel_mm, args.center_mm)?;
    let binned_setup = projections::binned_setup(setup, bin)?;
    let setup = &binned_setup;
    let pixels = setup.detector.cols * setup.detector.rows;
    let plan_lines = recon::JosephProjector::plan_lines_bound(
        setup.detector.cols,
        setup.detector.rows,
        frames.len(),
    );
    let needed = recon::memory_needed_bytes(
        &grid,
        pixels * frames.len(),
        plan_lines,
        solver,
        use_weights,
        solver_options.gamma > 0.0,
    );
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
    let geometries: Vec<ProjectionGeometry> = frames
        .iter()
        .map(|f| ProjectionGeometry::from_pose(setup, &Pose::from_json(&f.pose), kind))
        .collect();

    for warning in recon::coverage(&geometries, &grid).check(&grid)? {
        eprintln!("{warning}");
    }
    let data = projections::read_projections(
        ctx.quiet,
        &scan,
        &frames,
        geometries,
        pixels,
        bin,
        use_weights,
    )?;
    let options = ReconstructOptions {
        solver,
        solver_options,
        tv_weight: args.tv_weight.unwrap_or(1.0),
        weights: use_weights.then_some(data.weights),
        ..ReconstructOptions::default()
    };
    let (result, seconds) = solve(ctx, &data.geometries, grid, data.projections, &options)?;
    write_outputs(
        ctx,
        args,
        &result,
        data.geometries.len(),
        use_weights,
        (seconds, needed),
    )?;
    Ok(if data.unreadable.is_empty() {
        ExitCode::SUCCESS
    } else {
        super::frames_failed()
    })
}

/// Whether the least squares are weighted by the counts: `--weights`, else whenever the
/// scan holds counts and the solver takes weights.
fn use_weights(
    args: &ReconstructArgs,
    scan: &LoadedScan,
    solver: SolverKind,
) -> anyhow::Result<bool> {
    Ok(match (args.weights, scan.values) {
        (Some(WeightsArg::Counts), ValuesKind::Counts) if solver == SolverKind::Fdk => {
            bail!("--weights counts: FDK takes no weights; use --solver tv or cg")
        }
        (Some(WeightsArg::Counts), ValuesKind::Counts) => true,
        (Some(WeightsArg::Counts), other) => bail!(
            "--weights counts: {} holds {} values, not counts; use --weights none",
            scan.path.display(),
            other.as_str()
        ),
        (None, ValuesKind::Counts) => solver != SolverKind::Fdk,
        (_, _) => false,
    })
}

/// Runs the solver with a progress bar (its residual as the message) and times it; the
/// projections are freed when it returns. Prints the warnings among the choice's reasons.
fn solve(
    ctx: &Context,
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    projections: Vec<f32>,
    options: &ReconstructOptions,
) -> anyhow::Result<(recon::Reconstruction, f64)> {
    let bar = crate::progress::bar(
        options.solver_options.iterations as u64,
        "reconstruct",
        ctx.quiet,
    );
    let started = std::time::Instant::now();
    let result =
        recon::reconstruct_with_progress(geometries, grid, &projections, options, &mut |report| {
            bar.set_position(report.iteration as u64);
            bar.set_message(format!("residual {:.4e}", report.relative_residual));
        })?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    drop(projections);
    for reason in &result.choice.reasons {
        if let Some(warning) = reason.strip_prefix("warning: ") {
            eprintln!("warning: {warning}");
        }
    }
    Ok((result, seconds))
}

/// Writes vol.json, the volume and its slice previews (old previews removed first: killed
/// after the volume, none is left showing the old one) and prints the summary.
fn write_outputs(
    ctx: &Context,
    args: &ReconstructArgs,
    result: &recon::Reconstruction,
    frames: usize,
    use_weights: bool,
    (seconds, estimated_bytes): (f64, u128),
) -> anyhow::Result<()> {
    for old in crate::io::png::slice_preview_paths(&args.out) {
        std::fs::remove_file(&old)
            .or_else(|e| match e.kind() {
                std::io::ErrorKind::NotFound => Ok(()),
                _ => Err(e),
            })
            .with_context(|| format!("cannot replace {}", old.display()))?;
    }
    let memory = (estimated_bytes, crate::io::peak_resident_bytes());
    let sidecar = write_choice(&args.out, &result.choice, use_weights, seconds, memory)?;
    crate::io::mhd::write_volume(&args.out, &result.volume)?;
    let previews = crate::io::png::write_slice_previews(&args.out, &result.volume, None)?;
    let iterations = result.history.last().map_or(0, |last| last.iteration);
    let residual = result.history.last().map_or(String::new(), |last| {
        format!(": relative residual {:.4e}", last.relative_residual)
    });
    let mut summary = format!(
        "reconstructed {frames} frames in {iterations} iterations, {seconds:.1} s{residual}; method {}",
        result.choice.summary()
    );
    for reason in &result.choice.reasons {
        summary.push_str(&format!("\n  {reason}"));
    }
    summary.push_str(&format!(
        "\nwrote {}, {} and {} previews",
        args.out.display(),
        sidecar.display(),
        previews.len()
    ));
    crate::progress::info(ctx.quiet, summary);
    Ok(())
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
    let sidecar = out.with_extension("json");
    outputs.push((sidecar.as_path(), "--out (method record)"));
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

/// The volume and binning: the flags given, the rest chosen from the scan and printed.
fn plan_the_volume(
    ctx: &Context,
    args: &ReconstructArgs,
    calibration: &LoadedCalibration,
    frames: &[&CalibFrame],
    threads: usize,
    solver: SolverKind,
    iterations: usize,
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
        iterations,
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

/// The solver options from the flags, refusing values outside their domain and flags
/// the chosen solver does not use, each naming the flag.
fn solver_options(args: &ReconstructArgs, solver: SolverKind) -> anyhow::Result<SolverOptions> {
    let iterations = match args.iterations {
        Some(n) if n < 1 => bail!("--iterations must be at least 1 (got {n})"),
        Some(n) => usize::try_from(n)?,
        None => solver.default_iterations(),
    };
    for (flag, value) in [
        ("--lambda", args.lambda),
        ("--gamma", args.gamma),
        ("--tv-weight", args.tv_weight),
    ] {
        if let Some(v) = value {
            if !(v >= 0.0 && v.is_finite()) {
                bail!("{flag} must be a finite number >= 0 (got {v})");
            }
        }
    }
    if matches!(args.tv_weight, Some(v) if v == 0.0) {
        bail!("--tv-weight must be > 0 (for no regularisation use --solver cg)");
    }
    let name = |s: SolverKind| match s {
        SolverKind::TotalVariation => "tv",
        SolverKind::ConjugateGradient => "cg",
        SolverKind::NonNegative => "nonneg",
        SolverKind::Fdk => "fdk",
    };
    let allowed: &[SolverKind] = &[SolverKind::ConjugateGradient, SolverKind::NonNegative];
    let misplaced = [
        ("--lambda", args.lambda.is_some(), allowed),
        (
            "--gamma",
            args.gamma.is_some(),
            &[SolverKind::ConjugateGradient][..],
        ),
        (
            "--tv-weight",
            args.tv_weight.is_some(),
            &[SolverKind::TotalVariation][..],
        ),
        (
            "--iterations",
            args.iterations.is_some(),
            &[
                SolverKind::TotalVariation,
                SolverKind::ConjugateGradient,
                SolverKind::NonNegative,
            ][..],
        ),
    ];
    for (flag, given, solvers) in misplaced {
        if given && !solvers.contains(&solver) {
            let names: Vec<&str> = solvers.iter().map(|&s| name(s)).collect();
            bail!(
                "{flag} applies to --solver {}, not --solver {}",
                names.join(" or "),
                name(solver)
            );
        }
    }
    Ok(SolverOptions {
        iterations,
        tolerance: args.tolerance,
        lambda: args.lambda.unwrap_or(0.0),
        gamma: args.gamma.unwrap_or(0.0),
        volume_shape: None,
    })
}

/// Writes `vol.json` beside the volume: the method, its parameters and why they were
/// chosen, and the time taken.
fn write_choice(
    out: &std::path::Path,
    choice: &recon::Choice,
    weighted: bool,
    seconds: f64,
    (estimated_bytes, peak_bytes): (u128, Option<u128>),
) -> anyhow::Result<PathBuf> {
    let mb = |bytes: u128| bytes as f64 / (1u64 << 20) as f64;
    let path = out.with_extension("json");
    let parameters: serde_json::Map<String, serde_json::Value> = choice
        .parameters
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::json!(v)))
        .collect();
    let json = serde_json::json!({
        "method": choice.method,
        "parameters": parameters,
        "weights": if weighted { "counts" } else { "none" },
        "reasons": choice.reasons,
        "seconds": seconds,
        // What the refusal check estimated, and what the process held at its peak.
        "memory_mb": {"estimated": mb(estimated_bytes), "peak_resident": peak_bytes.map(mb)},
    });
    crate::io::write_json(&path, &json)?;
    Ok(path)
}
