//! `holder.json`: sphere centres of the holder's 3D model, its cylinder and materials.

use crate::error::{Error, Result};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The largest holder dimension robct accepts (mm).
const MAX_HOLDER_MM: f64 = 1e4;
/// The most spheres a holder may list.
const MAX_SPHERES: usize = 10_000;

/// The PLA cylinder that carries the spheres (holder frame: axis w, centred on the origin).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cylinder {
    /// Inner diameter (mm); the sample sits inside.
    pub inner_diameter_mm: f64,
    /// Outer diameter (mm).
    pub outer_diameter_mm: f64,
    /// Height along w (mm), centred on w = 0.
    pub height_mm: f64,
    /// Material name (informational).
    #[serde(default)]
    pub material: Option<String>,
}

/// Linear attenuation per mm of the holder's materials, for simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HolderAttenuation {
    /// The spheres.
    pub aluminium: f64,
    /// The cylinder.
    #[serde(rename = "PLA")]
    pub pla: f64,
}

/// The calibration holder as `holder.json` describes it (docs/formats.md "holder.json").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Holder {
    /// Human-readable name.
    #[serde(default)]
    pub name: Option<String>,
    /// Sphere diameter (mm).
    pub sphere_diameter_mm: f64,
    /// The PLA cylinder.
    pub cylinder: Cylinder,
    /// Attenuation for simulation.
    pub attenuation_per_mm: HolderAttenuation,
    /// Sphere centres in the holder frame (mm), in helix order.
    pub spheres_mm: Vec<[f64; 3]>,
    /// Grasp features (robct's extension, `docs/plan.md`): where the hand may hold the
    /// holder, each with its own mount; empty = the built-in stem and side grasps.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub grasps: Vec<super::Grasp>,
    /// A holder refined from a scan ("as built"): each centre's standard deviation per
    /// axis (mm); zero for a sphere that kept its CAD position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spheres_std_mm: Option<Vec<[f64; 3]>>,
    /// A holder refined from a scan: the scan.json it came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_scan: Option<String>,
    /// Other fields of the file (units, design helix, notes), kept when robct rewrites it.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Holder {
    /// The reference holder shipped with robct (`assets/holder.json`).
    pub fn builtin() -> Holder {
        const TEXT: &str = include_str!("../../assets/holder.json");
        Holder::from_json_str(TEXT, Path::new("assets/holder.json"))
            .expect("the built-in holder.json is valid")
    }

    /// Parses and checks `holder.json` text; `path` names the file in messages.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Holder> {
        let holder: Holder = serde_json::from_str(text)
            .map_err(|e| Error::file(path, format!("not a valid holder description: {e}")))?;
        holder.validate(path)?;
        Ok(holder)
    }

    /// Reads and checks a `holder.json`.
    pub fn load(path: &Path) -> Result<Holder> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Holder::from_json_str(&text, path)
    }

    fn validate(&self, path: &Path) -> Result<()> {
        if self.spheres_mm.is_empty() {
            return Err(Error::file(
                path,
                "spheres_mm is empty: a holder needs spheres",
            ));
        }
        if self.spheres_mm.len() > MAX_SPHERES {
            return Err(Error::file(
                path,
                format!(
                    "spheres_mm lists {} spheres, more than {MAX_SPHERES}",
                    self.spheres_mm.len()
                ),
            ));
        }
        if let Some(i) = self
            .spheres_mm
            .iter()
            .position(|s| !s.iter().all(|x| x.is_finite()))
        {
            return Err(Error::file(path, format!("spheres_mm[{i}] is not finite")));
        }
        super::grasp::validate_grasps(&self.grasps, path)?;
        if let Some(std) = &self.spheres_std_mm {
            if std.len() != self.spheres_mm.len() {
                return Err(Error::file(
                    path,
                    format!(
                        "spheres_std_mm has {} entries, spheres_mm {}",
                        std.len(),
                        self.spheres_mm.len()
                    ),
                ));
            }
        }
        let c = &self.cylinder;
        if !(c.inner_diameter_mm > 0.0
            && c.outer_diameter_mm > c.inner_diameter_mm
            && c.outer_diameter_mm <= MAX_HOLDER_MM
            && c.height_mm > 0.0
            && c.height_mm <= MAX_HOLDER_MM)
        {
            return Err(Error::file(
                path,
                format!("cylinder needs 0 < inner_diameter_mm < outer_diameter_mm ≤ {MAX_HOLDER_MM} and 0 < height_mm ≤ {MAX_HOLDER_MM}"),
            ));
        }
        let d = self.sphere_diameter_mm;
        if !(d > 0.0 && d < c.outer_diameter_mm) {
            return Err(Error::file(
                path,
                format!(
                    "sphere_diameter_mm must be positive and smaller than the cylinder's outer diameter {} mm (got {d})",
                    c.outer_diameter_mm
                ),
            ));
        }
        if let Some((i, j, gap)) = self.overlapping_spheres() {
            return Err(Error::file(
                path,
                format!(
                    "spheres_mm[{i}] and spheres_mm[{j}] are {gap:.3} mm apart, less than the sphere diameter {d} mm: solid spheres cannot overlap"
                ),
            ));
        }
        let a = &self.attenuation_per_mm;
        if !(a.aluminium >= 0.0 && a.aluminium.is_finite() && a.pla >= 0.0 && a.pla.is_finite()) {
            return Err(Error::file(
                path,
                "attenuation_per_mm must be finite and ≥ 0",
            ));
        }
        Ok(())
    }

    /// The first pair of spheres closer than one diameter (indices and centre distance).
    fn overlapping_spheres(&self) -> Option<(usize, usize, f64)> {
        let s = &self.spheres_mm;
        (0..s.len()).find_map(|i| {
            (i + 1..s.len()).find_map(|j| {
                let gap = (0..3)
                    .map(|k| (s[i][k] - s[j][k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                (gap < self.sphere_diameter_mm).then_some((i, j, gap))
            })
        })
    }

    /// Sphere centres as points (mm, holder frame).
    pub fn sphere_centres(&self) -> Vec<Point3<f64>> {
        self.spheres_mm.iter().map(|&s| Point3::from(s)).collect()
    }

    /// Sphere radius (mm).
    pub fn sphere_radius_mm(&self) -> f64 {
        self.sphere_diameter_mm / 2.0
    }

    /// This holder with its spheres moved to `spheres_mm` as built (with their standard
    /// deviations), recording the scan they were refined from.
    pub fn as_built(
        &self,
        spheres_mm: &[Point3<f64>],
        spheres_std_mm: &[[f64; 3]],
        source_scan: &str,
    ) -> Holder {
        let mut h = self.clone();
        h.spheres_mm = spheres_mm.iter().map(|p| [p.x, p.y, p.z]).collect();
        h.spheres_std_mm = Some(spheres_std_mm.to_vec());
        h.source_scan = Some(source_scan.to_string());
        h.name = Some(format!(
            "{} (as built)",
            self.name
                .as_deref()
                .unwrap_or("holder")
                .trim_end_matches(" (as built)")
        ));
        h
    }

    /// A copy with every sphere moved by N(0, σ²) per axis (seeded): a simulated holder
    /// as built, for a 3D-printed holder with hand-pressed spheres.
    pub fn perturbed(&self, sigma_mm: f64, seed: u64) -> Result<Holder> {
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let normal = rand_distr::Normal::new(0.0, sigma_mm)
            .map_err(|_| Error::invalid(format!("holder error {sigma_mm} mm: must be ≥ 0")))?;
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x401d_e12b_u64);
        let mut h = self.clone();
        for s in &mut h.spheres_mm {
            for x in s.iter_mut() {
                *x += normal.sample(&mut rng);
            }
        }
        Ok(h)
    }

    /// Per-sphere displacement (mm) from `other` (same sphere order), or an error when the
    /// two holders have different numbers of spheres.
    pub fn displacements_mm(&self, other: &Holder) -> Result<Vec<[f64; 3]>> {
        if self.spheres_mm.len() != other.spheres_mm.len() {
            return Err(Error::invalid(format!(
                "the holders have {} and {} spheres",
                self.spheres_mm.len(),
                other.spheres_mm.len()
            )));
        }
        Ok(self
            .spheres_mm
            .iter()
            .zip(&other.spheres_mm)
            .map(|(a, b)| [b[0] - a[0], b[1] - a[1], b[2] - a[2]])
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_holder_has_50_spheres() {
        let h = Holder::builtin();
        assert_eq!(h.spheres_mm.len(), 50);
        assert!((h.sphere_radius_mm() - 0.339).abs() < 1e-12);
    }

    #[test]
    fn as_built_holder_round_trips_with_its_std_and_keeps_other_fields() {
        let cad = Holder::builtin();
        let moved = cad.perturbed(0.06, 3).unwrap();
        let d = cad.displacements_mm(&moved).unwrap();
        let rms = (d.iter().flatten().map(|x| x * x).sum::<f64>() / 150.0).sqrt();
        assert!((rms - 0.06).abs() < 0.015, "{rms}");
        let built = cad.as_built(
            &moved.sphere_centres(),
            &vec![[0.002; 3]; 50],
            "scan/scan.json",
        );
        let text = serde_json::to_string(&built).unwrap();
        let back = Holder::from_json_str(&text, Path::new("as_built.json")).unwrap();
        let moved_back = built.displacements_mm(&back).unwrap();
        assert!(moved_back.iter().flatten().all(|d| d.abs() < 1e-12));
        assert_eq!(back.spheres_std_mm, built.spheres_std_mm);
        assert!(
            back.extra.contains_key("design_helix"),
            "{:?}",
            back.extra.keys()
        );
        assert_eq!(back.source_scan.as_deref(), Some("scan/scan.json"));
        let mut bad = built.clone();
        bad.spheres_std_mm = Some(vec![[0.0; 3]; 3]);
        let err = Holder::from_json_str(&serde_json::to_string(&bad).unwrap(), Path::new("b.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("spheres_std_mm"), "{err}");
    }

    #[test]
    fn holder_without_spheres_is_refused() {
        let text = r#"{"sphere_diameter_mm": 0.678,
            "cylinder": {"inner_diameter_mm": 35, "outer_diameter_mm": 40, "height_mm": 56},
            "attenuation_per_mm": {"aluminium": 0.9, "PLA": 0.09}, "spheres_mm": []}"#;
        let err = Holder::from_json_str(text, Path::new("h.json"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("h.json") && err.contains("spheres_mm"),
            "{err}"
        );
    }
}
