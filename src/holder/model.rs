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

/// The calibration holder as `holder.json` describes it (FORMATS.md "holder.json").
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
