//! PNG output: windowed grayscale, centre slices of volumes and their labelled previews.

use crate::error::{Error, Result};
use crate::geometry::Volume;
use image::{GrayImage, ImageFormat, RgbImage};
use std::path::{Path, PathBuf};

/// A display window [lo, hi] from the `p_lo` and `p_hi` percentiles (0..=100) of the
/// finite values; a flat image gets a window of width 1 around its value.
pub fn percentile_window(values: &[f32], p_lo: f64, p_hi: f64) -> (f32, f32) {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    let pick = |p: f64| v[((p / 100.0) * (v.len() - 1) as f64).round() as usize];
    let (lo, hi) = (pick(p_lo), pick(p_hi));
    if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, lo + 0.5)
    }
}

/// Maps values to 8-bit gray in the window [lo, hi].
pub fn to_gray(cols: usize, rows: usize, values: &[f32], lo: f32, hi: f32) -> GrayImage {
    let scale = 255.0 / (hi - lo);
    GrayImage::from_fn(cols as u32, rows as u32, |c, r| {
        let v = values[r as usize * cols + c as usize];
        image::Luma([((v - lo) * scale).clamp(0.0, 255.0) as u8])
    })
}

fn save(
    path: &Path,
    write: impl FnOnce(&mut std::io::Cursor<Vec<u8>>) -> image::ImageResult<()>,
) -> Result<()> {
    let mut buf = std::io::Cursor::new(Vec::new());
    write(&mut buf).map_err(|e| Error::file(path, format!("cannot encode PNG: {e}")))?;
    super::atomic_write_bytes(path, buf.get_ref())
}

/// Writes an RGB image (e.g. an overlay) as PNG atomically.
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<()> {
    save(path, |b| img.write_to(b, ImageFormat::Png))
}

/// The three centre slices of a volume: (xy at the middle z, xz at the middle y, yz at the
/// middle x), each as (width, height, values) with the first named axis along the width.
pub fn centre_slices(volume: &Volume) -> [(usize, usize, Vec<f32>); 3] {
    let [nx, ny, nz] = volume.grid.size;
    let g = &volume.grid;
    let at = |i, j, k| volume.data[g.index(i, j, k)];
    let (cx, cy, cz) = (nx / 2, ny / 2, nz / 2);
    let xy = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| at(i, j, cz))
        .collect();
    let xz = (0..nz)
        .flat_map(|k| (0..nx).map(move |i| (i, k)))
        .map(|(i, k)| at(i, cy, k))
        .collect();
    let yz = (0..nz)
        .flat_map(|k| (0..ny).map(move |j| (j, k)))
        .map(|(j, k)| at(cx, j, k))
        .collect();
    [(nx, ny, xy), (nx, nz, xz), (ny, nz, yz)]
}

/// Writes `<stem>_xy.png`, `<stem>_xz.png`, `<stem>_yz.png` beside `out` (e.g. `vol.raw` →
/// `vol_xy.png`), each a labelled figure (file, plane and its position, axis directions,
/// scale bar, grey window), all with one window (0.5 and 99.5 percentiles of the volume,
/// or `window`).
pub fn write_slice_previews(
    out: &Path,
    volume: &Volume,
    window: Option<(f32, f32)>,
) -> Result<Vec<PathBuf>> {
    let note = if window.is_some() {
        ""
    } else {
        ", 0.5–99.5 percentiles of the volume"
    };
    let (lo, hi) = window.unwrap_or_else(|| percentile_window(&volume.data, 0.5, 99.5));
    let name = out
        .file_name()
        .map_or_else(|| "vol".into(), |s| s.to_string_lossy().into_owned());
    let [nx, ny, nz] = volume.grid.size;
    let [vx, vy, vz] = volume.grid.voxel_mm;
    let title = format!("{name}: {nx} × {ny} × {nz} voxels of {vx} × {vy} × {vz} mm");
    let paths = slice_preview_paths(out);
    for (view, path) in crate::figure::slices::centre_views(volume)
        .into_iter()
        .zip(&paths)
    {
        debug_assert!(path
            .to_string_lossy()
            .ends_with(&format!("_{}.png", view.plane)));
        let img = crate::figure::slices::slice_figure(&view, &title, (lo, hi), note);
        write_rgb_png(path, &img)?;
    }
    Ok(paths.to_vec())
}

/// The xy, xz and yz preview paths [`write_slice_previews`] writes for volume `out`.
pub fn slice_preview_paths(out: &Path) -> [PathBuf; 3] {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "vol".into());
    let dir = out.parent().unwrap_or(Path::new(""));
    ["xy", "xz", "yz"].map(|name| dir.join(format!("{stem}_{name}.png")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VolumeGrid;

    #[test]
    fn slices_pick_the_middle_planes() {
        let grid = VolumeGrid::centred([4, 3, 2], 1.0, [0.0; 3]).unwrap();
        let mut vol = Volume::zeros(grid);
        for k in 0..2 {
            for j in 0..3 {
                for i in 0..4 {
                    vol.data[grid.index(i, j, k)] = (100 * k + 10 * j + i) as f32;
                }
            }
        }
        let [xy, xz, yz] = centre_slices(&vol);
        assert_eq!((xy.0, xy.1), (4, 3));
        assert_eq!(xy.2[4 + 2], 112.0);
        assert_eq!(xz.2[4 + 3], 113.0);
        assert_eq!(yz.2[3 + 2], 122.0);
        let dir = tempfile::tempdir().unwrap();
        let files = write_slice_previews(&dir.path().join("vol.raw"), &vol, None).unwrap();
        assert!(files.iter().all(|f| f.exists()));
        assert!(dir.path().join("vol_yz.png").exists());
    }
}
