//! The volume `robct reconstruct` picks when it is not told one: the holder's interior
//! cylinder, padded, on voxels matched to the detector pixel at the isocentre
//! (pixel · source–object / source–detector · binning), with the frames binned just enough
//! that the reconstruction fits a memory and a time budget.

use super::{memory_needed_bytes, JosephProjector, SolverKind};
use crate::error::{Error, Result};
use crate::geometry::{Detector, VolumeGrid};
use crate::holder::Cylinder;

/// Wall-clock time an automatic volume aims at (s): a first look in about a minute.
pub const TIME_TARGET_S: f64 = 60.0;

/// Joseph ray–voxel updates per second and thread that the time estimate assumes (forward
/// and back projection averaged; `robct bench --case B1` measures 1.7–2.0e9 forward and
/// 1.15–1.3e9 back on 2 threads of an AVX2 EPYC, and loaded machines get less).
pub const UPDATES_PER_THREAD_S: f64 = 0.6e9;

/// Share of the available memory an automatic volume may plan to use.
const MEMORY_SHARE: f64 = 0.5;

/// Voxels added on each side of the holder's extent, so the outermost tube voxels are not
/// on the volume's edge.
const PAD_VOXELS: usize = 2;

/// What the user asked for (each `None` is chosen here) and what the run will be.
#[derive(Debug, Clone, Copy)]
pub struct VolumeRequest {
    /// `--size`.
    pub size: Option<[usize; 3]>,
    /// `--voxel-mm`.
    pub voxel_mm: Option<f64>,
    /// `--bin`.
    pub bin: Option<usize>,
    /// Solver iterations.
    pub iterations: usize,
    /// Worker threads.
    pub threads: usize,
    /// Frames that will be reconstructed.
    pub frames: usize,
    /// Memory available to the process (bytes), where known.
    pub available_bytes: Option<u128>,
    /// The solver (its vectors count towards memory).
    pub solver: SolverKind,
}

/// The volume and binning of one candidate, with its cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VolumeChoice {
    /// Detector binning B (B × B pixel blocks averaged).
    pub bin: usize,
    /// Voxel counts.
    pub size: [usize; 3],
    /// Voxel size (mm).
    pub voxel_mm: f64,
    /// Estimated solver time (s) at [`UPDATES_PER_THREAD_S`].
    pub estimated_s: f64,
    /// Estimated peak memory (bytes), as [`memory_needed_bytes`] counts it.
    pub memory_bytes: u128,
}

/// The chosen volume and how it was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VolumePlan {
    /// What will be reconstructed.
    pub choice: VolumeChoice,
    /// The median source–object distance of the frames (mm).
    pub source_object_mm: f64,
    /// The voxel matched to one unbinned pixel at the isocentre (mm).
    pub matched_voxel_mm: f64,
    /// Whether the binning was chosen here (no `--bin`, no `--voxel-mm`).
    pub bin_chosen: bool,
    /// Whether the size was chosen here (no `--size`).
    pub size_chosen: bool,
    /// The next finer binning that was refused for time or memory, if any.
    pub refused_finer: Option<VolumeChoice>,
}

/// Voxel counts that cover the holder's interior cylinder padded by its tube wall (the tube
/// is in every frame, so it must lie inside the volume) and [`PAD_VOXELS`] on each side.
pub fn holder_volume_size(cylinder: &Cylinder, voxel_mm: f64) -> [usize; 3] {
    let across = (cylinder.outer_diameter_mm / voxel_mm).ceil() as usize + 2 * PAD_VOXELS;
    let along = (cylinder.height_mm / voxel_mm).ceil() as usize + 2 * PAD_VOXELS;
    [across, across, along]
}

/// The voxel of one detector pixel (the finer pitch) at the source–object distance.
pub fn matched_voxel_mm(detector: &Detector, sdd_mm: f64, source_object_mm: f64) -> f64 {
    detector.pixel_mm[0].min(detector.pixel_mm[1]) * source_object_mm / sdd_mm
}

/// Estimated seconds of `iterations` solver iterations: each is one forward and one back
/// projection, a Joseph pass costing one update per volume slice crossed by each ray that
/// meets the volume (the volume's magnified footprint, at most the detector).
fn estimated_seconds(
    detector: &Detector,
    sdd_mm: f64,
    source_object_mm: f64,
    size: [usize; 3],
    voxel_mm: f64,
    request: &VolumeRequest,
) -> f64 {
    let magnification = sdd_mm / source_object_mm;
    let across_mm = (size[0].max(size[1]) as f64) * voxel_mm * std::f64::consts::SQRT_2;
    let footprint_cols =
        (across_mm * magnification / detector.pixel_mm[0]).min(detector.cols as f64);
    let along_mm = size[2] as f64 * voxel_mm;
    let footprint_rows =
        (along_mm * magnification / detector.pixel_mm[1]).min(detector.rows as f64);
    let slices = size[0].max(size[1]) as f64;
    let updates = 2.0
        * request.iterations as f64
        * request.frames as f64
        * footprint_cols
        * footprint_rows
        * slices;
    updates / (UPDATES_PER_THREAD_S * request.threads.max(1) as f64)
}

/// Chooses the volume for `reconstruct`. `detector` is the frames' detector (before
/// `--bin`), `cylinder` the holder's. Explicit values are kept; the binning is chosen only
/// when neither `--bin` nor `--voxel-mm` is given: the finest whose estimate fits
/// [`TIME_TARGET_S`] and half the available memory (or, failing all, the coarsest tried).
pub fn plan_volume(
    detector: &Detector,
    sdd_mm: f64,
    source_object_mm: f64,
    cylinder: &Cylinder,
    request: &VolumeRequest,
) -> Result<VolumePlan> {
    if !(source_object_mm > 0.0 && source_object_mm.is_finite()) {
        return Err(Error::invalid(format!(
            "the frames' source–object distance is {source_object_mm} mm; give --size and --voxel-mm"
        )));
    }
    let matched = matched_voxel_mm(detector, sdd_mm, source_object_mm);
    let candidate = |bin: usize| -> Result<VolumeChoice> {
        let voxel_mm = request.voxel_mm.unwrap_or(matched * bin as f64);
        let size = request
            .size
            .unwrap_or_else(|| holder_volume_size(cylinder, voxel_mm));
        let binned = detector.binned(bin);
        let grid = VolumeGrid::centred(size, voxel_mm, [0.0; 3])?;
        let pixels = binned.cols * binned.rows * request.frames;
        Ok(VolumeChoice {
            bin,
            size,
            voxel_mm,
            estimated_s: estimated_seconds(
                &binned,
                sdd_mm,
                source_object_mm,
                size,
                voxel_mm,
                request,
            ),
            memory_bytes: memory_needed_bytes(
                &grid,
                pixels,
                JosephProjector::plan_lines_bound(binned.cols, binned.rows, request.frames),
                request.solver,
                // The counts' weights, which the iterative solvers use by default.
                true,
                // The request does not say whether CG gets a gradient term: count it.
                true,
            ),
        })
    };
    let bin_chosen = request.bin.is_none() && request.voxel_mm.is_none();
    let mut refused_finer = None;
    let choice = if bin_chosen {
        let memory_budget = request
            .available_bytes
            .map(|b| (b as f64 * MEMORY_SHARE) as u128);
        let fits = |c: &VolumeChoice| {
            c.estimated_s <= TIME_TARGET_S && memory_budget.is_none_or(|m| c.memory_bytes <= m)
        };
        let max_bin = (detector.cols.min(detector.rows) / 16).max(1);
        let bins = (1..=max_bin)
            .filter(|b| detector.cols.is_multiple_of(*b) && detector.rows.is_multiple_of(*b));
        let mut chosen = None;
        for bin in bins {
            let c = candidate(bin)?;
            let ok = fits(&c);
            chosen = Some(c);
            if ok {
                break;
            }
            refused_finer = Some(c);
        }
        let chosen = chosen.expect("bin 1 always divides the detector");
        if refused_finer == Some(chosen) {
            // Nothing fits: the coarsest tried is reported, with no finer alternative.
            refused_finer = None;
        }
        chosen
    } else {
        candidate(request.bin.unwrap_or(1))?
    };
    Ok(VolumePlan {
        choice,
        source_object_mm,
        matched_voxel_mm: matched,
        bin_chosen,
        size_chosen: request.size.is_none(),
        refused_finer,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::holder::Holder;

    fn request(frames: usize) -> VolumeRequest {
        VolumeRequest {
            size: None,
            voxel_mm: None,
            bin: None,
            iterations: 50,
            threads: 2,
            frames,
            available_bytes: Some(8 << 30),
            solver: SolverKind::ConjugateGradient,
        }
    }

    #[test]
    fn voxel_is_the_pixel_at_the_isocentre_times_the_binning() {
        let holder = Holder::builtin();
        let plan = plan_volume(
            &Detector::paper(),
            2160.0,
            400.0,
            &holder.cylinder,
            &request(8),
        )
        .unwrap();
        let c = plan.choice;
        assert!((plan.matched_voxel_mm - 0.6 * 400.0 / 2160.0).abs() < 1e-12);
        assert!((c.voxel_mm - plan.matched_voxel_mm * c.bin as f64).abs() < 1e-12);
        // The holder's 40 mm tube and 56 mm height are inside, with the padding.
        assert!(c.size[0] as f64 * c.voxel_mm >= 40.0 + 4.0 * c.voxel_mm - 1e-9);
        assert!(c.size[2] as f64 * c.voxel_mm >= 56.0 + 4.0 * c.voxel_mm - 1e-9);
        assert!(c.estimated_s <= TIME_TARGET_S);
    }

    #[test]
    fn more_frames_need_a_coarser_binning_and_a_finer_one_is_named() {
        let holder = Holder::builtin();
        let few = plan_volume(
            &Detector::paper(),
            2160.0,
            400.0,
            &holder.cylinder,
            &request(8),
        )
        .unwrap();
        let many = plan_volume(
            &Detector::paper(),
            2160.0,
            400.0,
            &holder.cylinder,
            &request(360),
        )
        .unwrap();
        assert!(many.choice.bin > few.choice.bin, "{few:?} {many:?}");
        let finer = many.refused_finer.expect("a finer binning was refused");
        assert!(finer.bin < many.choice.bin && finer.estimated_s > TIME_TARGET_S);
    }

    #[test]
    fn explicit_values_are_kept() {
        let holder = Holder::builtin();
        let mut r = request(360);
        r.size = Some([10, 20, 30]);
        r.voxel_mm = Some(0.25);
        let plan = plan_volume(&Detector::paper(), 2160.0, 400.0, &holder.cylinder, &r).unwrap();
        assert_eq!(plan.choice.size, [10, 20, 30]);
        assert_eq!((plan.choice.voxel_mm, plan.choice.bin), (0.25, 1));
        assert!(!plan.bin_chosen && !plan.size_chosen);
    }

    #[test]
    fn little_memory_forces_a_coarser_binning() {
        let holder = Holder::builtin();
        let mut r = request(8);
        let roomy = plan_volume(&Detector::paper(), 2160.0, 400.0, &holder.cylinder, &r).unwrap();
        r.available_bytes = Some(roomy.choice.memory_bytes); // half of it is the budget
        let tight = plan_volume(&Detector::paper(), 2160.0, 400.0, &holder.cylinder, &r).unwrap();
        assert!(tight.choice.bin > roomy.choice.bin);
        assert!(tight.choice.memory_bytes * 2 <= roomy.choice.memory_bytes);
    }
}
