//! Which kernel path the projector takes, what the CPU offers, and how many rays each
//! kernel handled.

use super::{AtomicU64, Ordering};
use crate::error::{Error, Result};

/// A family of projector kernels. `Avx512` includes the AVX2 kernels (for groups the
/// sixteen-lane kernels cannot take), `Avx2` the scalar ones (for what the eight-lane
/// kernels cannot take).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SimdPath {
    /// One ray at a time (every CPU, and the reference of the others).
    Scalar,
    /// Eight rays in AVX2 lanes: ray setup, forward and back projection.
    Avx2,
    /// Ray setup in AVX-512 f64 lanes, sixteen rays per forward and back kernel.
    Avx512,
}

impl SimdPath {
    /// The environment variable that forces a path: `scalar`, `avx2` or `avx512`.
    pub const ENV: &'static str = "ROBCT_SIMD";

    /// All paths, slowest first.
    pub const ALL: [SimdPath; 3] = [SimdPath::Scalar, SimdPath::Avx2, SimdPath::Avx512];

    /// The path's name as `ROBCT_SIMD` and `--simd` spell it.
    pub fn name(self) -> &'static str {
        match self {
            SimdPath::Scalar => "scalar",
            SimdPath::Avx2 => "avx2",
            SimdPath::Avx512 => "avx512",
        }
    }

    /// The path called `name` (case-insensitive).
    pub fn from_name(name: &str) -> Result<Self> {
        SimdPath::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(name.trim()))
            .ok_or_else(|| {
                Error::invalid(format!(
                    "unknown SIMD path \"{name}\", expected scalar, avx2 or avx512"
                ))
            })
    }

    /// Whether this CPU runs the path.
    pub fn is_available(self) -> bool {
        match self {
            SimdPath::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("popcnt")
            }
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("popcnt")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The fastest path this CPU runs.
    pub fn best_available() -> Self {
        *SimdPath::ALL
            .iter()
            .rev()
            .find(|p| p.is_available())
            .unwrap_or(&SimdPath::Scalar)
    }

    /// An error naming the path and the CPU's features where the CPU cannot run it.
    pub fn check(self) -> Result<()> {
        if self.is_available() {
            return Ok(());
        }
        Err(Error::invalid(format!(
            "SIMD path {} is not supported by this CPU (it has: {}); use one of: {}",
            self.name(),
            cpu_features().join(" "),
            SimdPath::ALL
                .iter()
                .filter(|p| p.is_available())
                .map(|p| p.name())
                .collect::<Vec<_>>()
                .join(", ")
        )))
    }

    /// The path `ROBCT_SIMD` forces (an error if unknown or not supported here), else the
    /// fastest this CPU runs.
    pub fn from_env() -> Result<Self> {
        match std::env::var(SimdPath::ENV) {
            Ok(name) if !name.trim().is_empty() => {
                let path = SimdPath::from_name(&name)
                    .map_err(|e| Error::invalid(format!("{}: {e}", SimdPath::ENV)))?;
                path.check()
                    .map_err(|e| Error::invalid(format!("{}={name}: {e}", SimdPath::ENV)))?;
                Ok(path)
            }
            _ => Ok(SimdPath::best_available()),
        }
    }
}

/// The CPU features the projector's paths depend on that this CPU has.
pub fn cpu_features() -> Vec<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut features = Vec::new();
        macro_rules! probe {
            ($($name:tt),*) => {
                $(if std::arch::is_x86_feature_detected!($name) {
                    features.push($name);
                })*
            };
        }
        probe!("sse4.1", "popcnt", "avx", "avx2", "fma", "avx512f", "avx512vl", "avx512bw");
        features
    }
    #[cfg(target_arch = "aarch64")]
    {
        vec!["neon"]
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        Vec::new()
    }
}

/// Rays handled per kernel: set up, forward- and back-projected. (A back projection
/// sets up a ray once for its plan and once per slab it reaches.)
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct KernelCounts {
    pub setup_scalar: u64,
    pub setup_avx2: u64,
    pub setup_avx512: u64,
    pub forward_scalar: u64,
    pub forward_avx2: u64,
    pub forward_avx512: u64,
    pub back_scalar: u64,
    pub back_avx2: u64,
    pub back_avx512: u64,
}

impl KernelCounts {
    /// The names of the kernels that handled any ray (`forward_avx2`, …).
    pub fn ran(&self) -> Vec<&'static str> {
        let all = [
            ("setup_scalar", self.setup_scalar),
            ("setup_avx2", self.setup_avx2),
            ("setup_avx512", self.setup_avx512),
            ("forward_scalar", self.forward_scalar),
            ("forward_avx2", self.forward_avx2),
            ("forward_avx512", self.forward_avx512),
            ("back_scalar", self.back_scalar),
            ("back_avx2", self.back_avx2),
            ("back_avx512", self.back_avx512),
        ];
        all.iter().filter(|k| k.1 > 0).map(|k| k.0).collect()
    }
}

/// Index of each counter of [`KernelCounts`] in a tally.
#[derive(Debug, Clone, Copy)]
pub(super) enum Kernel {
    SetupScalar,
    SetupAvx2,
    SetupAvx512,
    ForwardScalar,
    ForwardAvx2,
    ForwardAvx512,
    BackScalar,
    BackAvx2,
    BackAvx512,
}

impl Kernel {
    /// Number of counters.
    pub(super) const COUNT: usize = 9;

    /// The vector setup of `path`.
    pub(super) fn setup(path: SimdPath) -> Kernel {
        match path {
            SimdPath::Scalar => Kernel::SetupScalar,
            SimdPath::Avx2 => Kernel::SetupAvx2,
            SimdPath::Avx512 => Kernel::SetupAvx512,
        }
    }
}

/// Shared counters, added to once per detector row or slab.
#[derive(Debug, Default)]
pub(super) struct Tally([AtomicU64; Kernel::COUNT]);

impl Tally {
    pub(super) fn add(&self, local: &[u64; Kernel::COUNT]) {
        for (total, &n) in self.0.iter().zip(local) {
            if n > 0 {
                total.fetch_add(n, Ordering::Relaxed);
            }
        }
    }

    pub(super) fn counts(&self) -> KernelCounts {
        let c = |k: Kernel| self.0[k as usize].load(Ordering::Relaxed);
        KernelCounts {
            setup_scalar: c(Kernel::SetupScalar),
            setup_avx2: c(Kernel::SetupAvx2),
            setup_avx512: c(Kernel::SetupAvx512),
            forward_scalar: c(Kernel::ForwardScalar),
            forward_avx2: c(Kernel::ForwardAvx2),
            forward_avx512: c(Kernel::ForwardAvx512),
            back_scalar: c(Kernel::BackScalar),
            back_avx2: c(Kernel::BackAvx2),
            back_avx512: c(Kernel::BackAvx512),
        }
    }
}
