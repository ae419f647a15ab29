//! `robct holder`: the helix fitted to the holder's spheres, and its STL mesh.

use crate::cli::Context;
use crate::holder::{fit_helix, write_holder_stl, GraspedBase, Holder};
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
}

/// Runs `robct holder`.
pub fn run(ctx: &Context, args: HolderArgs) -> anyhow::Result<ExitCode> {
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
        let mesh = write_holder_stl(path, &holder, &GraspedBase::default())?;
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
