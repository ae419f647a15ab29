//! `robct holder`: the helix fitted to the holder's spheres, its STL mesh, and the
//! sphere-by-sphere comparison of two holders (`--compare cad.json as_built.json`).

use crate::cli::Context;
use crate::geometry::Pose;
use crate::holder::{
    fit_helix, holder_grasps, write_grip_variant_stl, write_holder_stl, GraspedBase, Holder,
};
use crate::progress;
use anyhow::Context as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// Fit the sphere helix (paper eq. 1) and optionally write the holder mesh as STL.
#[derive(Debug, clap::Args)]
pub struct HolderArgs {
    /// The holder description (default: the built-in reference holder).
    #[arg(long, value_name = "holder.json")]
    pub holder: Option<PathBuf>,
    /// Write the holder mesh (notched tube, lid, grasped stem; mm, holder frame) as
    /// binary STL to this file.
    #[arg(long, value_name = "FILE.stl")]
    pub stl: Option<PathBuf>,
    /// Print the fit as a JSON object.
    #[arg(long)]
    pub json: bool,
    /// With --stl: write the multi-grasp variant (every grip of the holder's grasps, e.g.
    /// the built-in side stems) instead of the stem-only holder.
    #[arg(long, requires = "stl")]
    pub grasps: bool,
    /// Compare two holders sphere by sphere (e.g. the CAD model and the holder as built
    /// that `robct calibrate` wrote): prints each sphere's displacement, with the
    /// second holder's standard deviation where it has one.
    #[arg(long, num_args = 2, value_names = ["CAD.json", "AS_BUILT.json"], conflicts_with_all = ["holder", "stl"])]
    pub compare: Option<Vec<PathBuf>>,
}

/// `robct holder --compare a.json b.json`.
fn compare(a_path: &std::path::Path, b_path: &std::path::Path, json: bool) -> anyhow::Result<()> {
    let a = Holder::load(a_path)?;
    let b = Holder::load(b_path)?;
    let d = a
        .displacements_mm(&b)
        .with_context(|| format!("comparing {} with {}", a_path.display(), b_path.display()))?;
    let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let norms: Vec<f64> = d.iter().map(norm).collect();
    let std: Option<Vec<f64>> = b
        .spheres_std_mm
        .as_ref()
        .map(|s| s.iter().map(norm).collect());
    let median = crate::calib::score::quantile(&norms, 0.5);
    let (max_i, max) = norms
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |m, (i, v)| if v > m.1 { (i, v) } else { m });
    if json {
        let value = serde_json::json!({
            "spheres": d.iter().enumerate().map(|(i, v)| serde_json::json!({
                "index": i, "displacement_mm": v, "distance_mm": norms[i],
                "std_mm": std.as_ref().map(|s| s[i]),
            })).collect::<Vec<_>>(),
            "median_mm": median, "max_mm": max, "max_index": max_i,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!(
        "sphere displacements from {} to {} (mm, holder frame):",
        a_path.display(),
        b_path.display()
    );
    println!("sphere       du        dv        dw   distance   std");
    for (i, v) in d.iter().enumerate() {
        let s = std
            .as_ref()
            .map_or("-".to_string(), |s| format!("{:.4}", s[i]));
        println!(
            "{i:>6} {:>9.4} {:>9.4} {:>9.4} {:>10.4} {s:>7}",
            v[0], v[1], v[2], norms[i]
        );
    }
    println!(
        "median {:.1} µm, max {:.1} µm (sphere {max_i}), RMS {:.1} µm",
        median * 1000.0,
        max * 1000.0,
        (norms.iter().map(|x| x * x).sum::<f64>() / norms.len().max(1) as f64).sqrt() * 1000.0
    );
    Ok(())
}

/// Runs `robct holder`.
pub fn run(ctx: &Context, args: HolderArgs) -> anyhow::Result<ExitCode> {
    if let Some(pair) = &args.compare {
        compare(&pair[0], &pair[1], args.json)?;
        return Ok(ExitCode::SUCCESS);
    }
    let holder = match &args.holder {
        Some(path) => Holder::load(path)?,
        None => Holder::builtin(),
    };
    if let Some(stl) = &args.stl {
        let inputs: Vec<PathBuf> = args.holder.iter().cloned().collect();
        crate::io::outputs::check_file_outputs(&[(stl, "--stl")], &inputs)?;
    }
    let fit = fit_helix(&holder.sphere_centres()).context("fitting the sphere helix")?;
    let h = &fit.helix;
    if args.json {
        let value = serde_json::json!({
            "r_mm": h.r_mm,
            "rho_rad_per_mm": h.rho_rad_per_mm,
            "phi_rad": h.phi_rad,
            "w_range_mm": h.w_range_mm,
            "rms_residual_um": fit.rms_mm * 1000.0,
            "max_residual_um": fit.max_mm * 1000.0,
            "spheres": holder.spheres_mm.len(),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!(
            "helix fit of {} spheres (point(w) = (r cos(rho w + phi), r sin(rho w + phi), w)):",
            holder.spheres_mm.len()
        );
        println!("  r        {:.4} mm", h.r_mm);
        println!(
            "  rho      {:.5} rad/mm ({:.3} mm per turn)",
            h.rho_rad_per_mm,
            2.0 * std::f64::consts::PI / h.rho_rad_per_mm.abs()
        );
        println!(
            "  phi      {:.5} rad ({:.2} deg)",
            h.phi_rad,
            h.phi_rad.to_degrees()
        );
        println!(
            "  w range  [{:.3}, {:.3}] mm",
            h.w_range_mm[0], h.w_range_mm[1]
        );
        println!(
            "  residual RMS {:.1} um, max {:.1} um (spheres off the ideal curve)",
            fit.rms_mm * 1000.0,
            fit.max_mm * 1000.0
        );
    }
    if let Some(path) = &args.stl {
        let mesh = if args.grasps {
            let mount = Pose::from_json(&crate::geometry::PAPER_HOLDER_IN_FLANGE);
            write_grip_variant_stl(path, &holder, &holder_grasps(&holder, &mount))?
        } else {
            write_holder_stl(path, &holder, &GraspedBase::default())?
        };
        progress::info(
            ctx.quiet,
            format!(
                "wrote {} ({} triangles)",
                path.display(),
                mesh.triangles.len()
            ),
        );
    }
    Ok(ExitCode::SUCCESS)
}
