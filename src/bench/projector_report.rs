//! The reports of the projector cases: B1, B1S and B2's flat figures with units, and the
//! paper's extrapolation.

use super::projector::{PaperEstimate, ProjectorTimings};
use crate::error::{Error, Result};
use crate::recon::{cpu_features, KernelCounts, RayCensus, SimdPath};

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

/// What B1, B1S or B2 measured (see [`ProjectorTimings`]), plus the CPU and the peak
/// memory. Unknown numbers (NaN) serialise as null.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProjectorReport {
    /// Ray-voxel updates per pass.
    pub updates_per_pass: f64,
    /// Forward updates per second.
    pub forward_updates_per_s: f64,
    /// Back-projection updates per second.
    pub back_updates_per_s: f64,
    /// Forward projection, s per pass.
    pub forward_s_per_pass: f64,
    /// Back projection, s per pass.
    pub back_s_per_pass: f64,
    /// One CG iteration, s.
    pub cg_s_per_iteration: f64,
    /// Processor time (all threads) per forward pass, s.
    pub forward_cpu_s_per_pass: f64,
    /// Processor time per back projection pass, s.
    pub back_cpu_s_per_pass: f64,
    /// Processor time per CG iteration, s.
    pub cg_cpu_s_per_iteration: f64,
    /// Processor time / (wall time × threads).
    pub cpu_share: f64,
    /// Ray setup alone, s per pass.
    pub ray_setup_s_per_pass: f64,
    /// Peak resident memory, MB.
    pub peak_rss_mb: f64,
    /// The kernel path the projector took.
    pub simd: SimdPath,
    /// The kernels that handled any ray.
    pub kernels_ran: Vec<&'static str>,
    /// Rays per kernel.
    pub kernel_rays: KernelCounts,
    /// Where the rays go.
    pub rays: RayCensus,
    /// The CPU's vector features.
    pub cpu_features: Vec<&'static str>,
}

impl ProjectorReport {
    /// The report of `t`, with the process's peak memory `peak_rss_mb`.
    pub fn new(t: &ProjectorTimings, peak_rss_mb: f64) -> Self {
        ProjectorReport {
            updates_per_pass: t.updates_per_pass,
            forward_updates_per_s: t.forward_updates_per_s,
            back_updates_per_s: t.back_updates_per_s,
            forward_s_per_pass: t.forward_s_per_pass,
            back_s_per_pass: t.back_s_per_pass,
            cg_s_per_iteration: t.cg_s_per_iteration,
            forward_cpu_s_per_pass: t.forward_cpu_s_per_pass,
            back_cpu_s_per_pass: t.back_cpu_s_per_pass,
            cg_cpu_s_per_iteration: t.cg_cpu_s_per_iteration,
            cpu_share: t.cpu_share,
            ray_setup_s_per_pass: t.rays.setup_s,
            peak_rss_mb,
            simd: t.simd,
            kernels_ran: t.kernels.ran(),
            kernel_rays: t.kernels,
            rays: t.rays,
            cpu_features: cpu_features(),
        }
    }

    /// The numbers with their units, in the order the text report lists them.
    pub fn figures(&self) -> Vec<Figure> {
        let all_threads = "s (all threads)";
        vec![
            Figure::new(
                "updates_per_pass",
                self.updates_per_pass,
                "ray-voxel updates",
            ),
            Figure::new(
                "forward_updates_per_s",
                self.forward_updates_per_s,
                "updates/s",
            ),
            Figure::new("back_updates_per_s", self.back_updates_per_s, "updates/s"),
            Figure::new("forward_s_per_pass", self.forward_s_per_pass, "s"),
            Figure::new("back_s_per_pass", self.back_s_per_pass, "s"),
            Figure::new("cg_s_per_iteration", self.cg_s_per_iteration, "s"),
            Figure::new(
                "forward_cpu_s_per_pass",
                self.forward_cpu_s_per_pass,
                all_threads,
            ),
            Figure::new("back_cpu_s_per_pass", self.back_cpu_s_per_pass, all_threads),
            Figure::new(
                "cg_cpu_s_per_iteration",
                self.cg_cpu_s_per_iteration,
                all_threads,
            ),
            Figure::new("cpu_share", self.cpu_share, "of the threads' cores"),
            Figure::new("ray_setup_s_per_pass", self.ray_setup_s_per_pass, "s"),
            Figure::new("peak_rss_mb", self.peak_rss_mb, "MB"),
        ]
    }

    /// The fields that are not figures, as JSON, in key order (as the text report lists
    /// them).
    pub fn fields(&self) -> Result<Vec<(&'static str, serde_json::Value)>> {
        const FIELDS: [&str; 5] = ["cpu_features", "kernel_rays", "kernels_ran", "rays", "simd"];
        let json = serde_json::to_value(self)
            .map_err(|e| Error::invalid(format!("projector report as JSON: {e}")))?;
        Ok(FIELDS.iter().map(|&key| (key, json[key].clone())).collect())
    }
}

/// The paper's extrapolation ([`PaperEstimate`]) with the CPU and the peak memories in GB.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PaperReport {
    /// What was measured and extrapolated.
    #[serde(flatten)]
    pub estimate: PaperEstimate,
    /// The CPU's vector features.
    pub cpu_features: Vec<&'static str>,
    /// `estimate.peak_memory_bytes` in GB.
    pub peak_memory_gb: f64,
    /// `estimate.peak_memory_default_bytes` in GB.
    pub peak_memory_default_gb: f64,
}

impl PaperReport {
    /// The report of `estimate`.
    pub fn new(estimate: PaperEstimate) -> Self {
        PaperReport {
            estimate,
            cpu_features: cpu_features(),
            peak_memory_gb: estimate.peak_memory_bytes as f64 / 1e9,
            peak_memory_default_gb: estimate.peak_memory_default_bytes as f64 / 1e9,
        }
    }
}
