//! Frames of a scan as line integrals: counts with flat and dark, transmission, or line
//! integrals as stored (docs/formats.md "The scan directory").

use super::manifest::{LoadedScan, ValuesKind};
use super::tiff::read_tiff_frame;
use crate::error::{Error, Result};
use crate::geometry::Image;
use std::path::Path;

/// A frame converted to line integrals, with the number of pixels that had to be clamped
/// (counts at or below dark, transmission at or below zero).
#[derive(Debug, Clone)]
pub struct LineIntegrals {
    /// The line integrals (dimensionless: ∫ μ dl).
    pub image: Image,
    /// Pixels clamped because they carried no signal.
    pub clamped: usize,
}

/// Counts clamped pixels over frames read in parallel, for the warning docs/formats.md asks for.
#[derive(Debug, Default)]
pub struct ClampedTally {
    pixels: std::sync::atomic::AtomicUsize,
    frames: std::sync::atomic::AtomicUsize,
}

impl ClampedTally {
    /// Adds one frame's clamped-pixel count.
    pub fn add(&self, clamped: usize) {
        use std::sync::atomic::Ordering::Relaxed;
        if clamped > 0 {
            self.pixels.fetch_add(clamped, Relaxed);
            self.frames.fetch_add(1, Relaxed);
        }
    }

    /// The warning to print, if any pixel was clamped.
    pub fn warning(&self) -> Option<String> {
        use std::sync::atomic::Ordering::Relaxed;
        let (pixels, frames) = (self.pixels.load(Relaxed), self.frames.load(Relaxed));
        (pixels > 0).then(|| {
            format!(
                "warning: {pixels} pixels in {frames} frames carried no signal and were clamped"
            )
        })
    }
}

/// Reads the frames of one scan as line integrals, with its flat and dark loaded once.
#[derive(Debug, Clone)]
pub struct FrameReader {
    cols: usize,
    rows: usize,
    values: ValuesKind,
    flat: Option<Image>,
    dark: Option<Image>,
}

/// The smallest signal (counts above dark, or transmission) a pixel may carry; below it
/// the pixel is clamped rather than turned into an infinite line integral.
const MIN_COUNTS: f32 = 0.5;
const MIN_TRANSMISSION: f32 = 1e-6;

/// Percentile of a frame's pixels taken as its open-beam level when no flat is given.
const OPEN_BEAM_PERCENTILE: f64 = 99.5;

/// A frame with more than this share of its pixels clamped carries no usable signal: it
/// fails with that reason instead of going on to a misleading one (no spheres found).
const MAX_CLAMPED_SHARE: f64 = 0.95;

/// Reads a TIFF of the detector's size, refusing 8-bit samples: frames are 16-bit unsigned
/// or 32-bit float (docs/formats.md), and an 8-bit export has lost the counts' dynamic range.
fn read_detector_tiff(path: &Path, cols: usize, rows: usize) -> Result<Image> {
    let frame = read_tiff_frame(path, Some((cols, rows)))?;
    if frame.bits_per_sample == 8 {
        return Err(Error::file(
            path,
            "8-bit TIFF: frames must be 16-bit unsigned or 32-bit float (an 8-bit export has lost the counts)",
        ));
    }
    Ok(frame.image)
}

fn check_frame(
    path: &Path,
    image: &Image,
    cols: usize,
    rows: usize,
    values: ValuesKind,
) -> Result<()> {
    if image.cols != cols || image.rows != rows {
        return Err(Error::file(
            path,
            format!(
                "frame is {} × {} pixels; the setup's detector is {cols} × {rows}",
                image.cols, image.rows
            ),
        ));
    }
    let non_negative = values != ValuesKind::LineIntegral;
    if let Some(i) = image
        .data
        .iter()
        .position(|&v| !v.is_finite() || (non_negative && v < 0.0))
    {
        return Err(Error::file(
            path,
            format!(
                "pixel (col {}, row {}) is {}; {} must be finite{}",
                i % cols,
                i / cols,
                image.data[i],
                values.as_str(),
                if non_negative { " and ≥ 0" } else { "" }
            ),
        ));
    }
    Ok(())
}

impl FrameReader {
    /// Prepares to read the frames of `scan` (loads and checks flat and dark for counts).
    pub fn new(scan: &LoadedScan) -> Result<FrameReader> {
        let d = &scan.manifest.setup.detector;
        let (cols, rows) = (d.cols, d.rows);
        let load = |name: &Option<String>| -> Result<Option<Image>> {
            match name {
                Some(n) if scan.values == ValuesKind::Counts => {
                    let path = scan.dir.join(n);
                    let img = read_detector_tiff(&path, cols, rows)?;
                    check_frame(&path, &img, cols, rows, ValuesKind::Counts)?;
                    Ok(Some(img))
                }
                _ => Ok(None),
            }
        };
        let (flat, dark) = (load(&scan.manifest.flat)?, load(&scan.manifest.dark)?);
        if let (Some(f), Some(d)) = (&flat, &dark) {
            let no_beam = f
                .data
                .iter()
                .zip(&d.data)
                .filter(|(f, d)| **f - **d < MIN_COUNTS)
                .count();
            if no_beam as f64 > MAX_CLAMPED_SHARE * f.data.len() as f64 {
                return Err(Error::file(
                    scan.dir.join(scan.manifest.flat.as_deref().unwrap_or_default()),
                    format!(
                        "the flat is at most half a count above the dark ({}) in {no_beam} of {} pixels: \
                         there is no open beam to divide by (are flat and dark the same frame?)",
                        scan.manifest.dark.as_deref().unwrap_or_default(),
                        f.data.len()
                    ),
                ));
            }
        }
        Ok(FrameReader {
            cols,
            rows,
            values: scan.values,
            flat,
            dark,
        })
    }

    /// Reads the frame at `path` and converts it to line integrals. A frame whose pixels
    /// nearly all carry no signal (at or below dark, or zero transmission) is an error
    /// that says so.
    pub fn read(&self, path: &Path) -> Result<LineIntegrals> {
        self.read_counted(path, &ClampedTally::default())
    }

    /// [`Self::read`], adding the frame's clamped pixels to `tally` (also when there are
    /// so many that the frame fails).
    pub fn read_counted(&self, path: &Path, tally: &ClampedTally) -> Result<LineIntegrals> {
        let image = read_detector_tiff(path, self.cols, self.rows)?;
        check_frame(path, &image, self.cols, self.rows, self.values)?;
        let li = match self.values {
            ValuesKind::Counts => {
                counts_to_line_integrals(&image, self.flat.as_ref(), self.dark.as_ref())
            }
            ValuesKind::Transmission => transmission_to_line_integrals(&image),
            ValuesKind::LineIntegral => LineIntegrals { image, clamped: 0 },
        };
        tally.add(li.clamped);
        let pixels = li.image.data.len();
        if li.clamped as f64 > MAX_CLAMPED_SHARE * pixels as f64 {
            let what = match (self.values, self.dark.is_some()) {
                (ValuesKind::Counts, true) => "at or below the dark frame",
                (ValuesKind::Counts, false) => "without signal",
                _ => "at or below zero transmission",
            };
            return Err(Error::file(
                path,
                format!(
                    "{} of {pixels} pixels are {what} and were clamped: the frame carries no signal",
                    li.clamped
                ),
            ));
        }
        Ok(li)
    }

    /// Reads frame `index` of `scan`.
    pub fn read_frame(&self, scan: &LoadedScan, index: usize) -> Result<LineIntegrals> {
        self.read(&scan.frame_path(index))
    }

    /// Reads frame `index` of `scan`, adding its clamped pixels to `tally`.
    pub fn read_frame_counted(
        &self,
        scan: &LoadedScan,
        index: usize,
        tally: &ClampedTally,
    ) -> Result<LineIntegrals> {
        self.read_counted(&scan.frame_path(index), tally)
    }
}

/// The open-beam level of a frame without a flat: a high percentile of its pixels.
pub fn open_beam_level(image: &Image) -> f32 {
    super::png::percentile_window(&image.data, 0.0, OPEN_BEAM_PERCENTILE).1
}

/// `-ln((I - dark) / (flat - dark))` per pixel. Without a flat the open-beam level is a
/// high percentile of the frame; without a dark it is 0. Pixels whose signal `I - dark`
/// or open beam `flat - dark` is below half a count are clamped and counted.
pub fn counts_to_line_integrals(
    counts: &Image,
    flat: Option<&Image>,
    dark: Option<&Image>,
) -> LineIntegrals {
    let level = if flat.is_none() {
        open_beam_level(counts)
    } else {
        0.0
    };
    let mut clamped = 0;
    let data = counts
        .data
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let d = dark.map_or(0.0, |d| d.data[i]);
            let f = flat.map_or(level, |f| f.data[i]);
            let (mut signal, mut open) = (c - d, f - d);
            if signal < MIN_COUNTS || open < MIN_COUNTS {
                clamped += 1;
                signal = signal.max(MIN_COUNTS);
                open = open.max(MIN_COUNTS);
            }
            -(signal / open).ln()
        })
        .collect();
    LineIntegrals {
        image: Image {
            cols: counts.cols,
            rows: counts.rows,
            data,
        },
        clamped,
    }
}

/// `-ln(T)` per pixel, clamping T at a small positive value.
pub fn transmission_to_line_integrals(transmission: &Image) -> LineIntegrals {
    let mut clamped = 0;
    let data = transmission
        .data
        .iter()
        .map(|&t| {
            if t < MIN_TRANSMISSION {
                clamped += 1;
            }
            -(t.max(MIN_TRANSMISSION)).ln()
        })
        .collect();
    LineIntegrals {
        image: Image {
            cols: transmission.cols,
            rows: transmission.rows,
            data,
        },
        clamped,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::tiff::write_tiff_u16;

    #[test]
    fn counts_with_flat_and_dark() {
        let mut c = Image::filled(3, 2, 0.0);
        c.data = vec![1100.0, 600.0, 100.0, 50.0, 2100.0, 1100.0];
        let flat = Image::filled(3, 2, 2100.0);
        let dark = Image::filled(3, 2, 100.0);
        let li = counts_to_line_integrals(&c, Some(&flat), Some(&dark));
        assert!((li.image.data[0] - 2.0f32.ln()).abs() < 1e-6);
        assert!((li.image.data[1] - 4.0f32.ln()).abs() < 1e-6);
        assert!(li.image.data[4].abs() < 1e-6);
        assert_eq!(li.clamped, 2);
        assert!(li.image.data.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn without_flat_the_open_beam_is_a_high_percentile() {
        let mut c = Image::filled(100, 10, 1000.0);
        c.data[0] = 250.0;
        let li = counts_to_line_integrals(&c, None, None);
        assert!((li.image.data[0] - 4.0f32.ln()).abs() < 1e-6);
        assert!(li.image.data[1].abs() < 1e-6);
    }

    fn scan_dir(values: &str, frame: &Image) -> (tempfile::TempDir, LoadedScan) {
        let dir = tempfile::tempdir().unwrap();
        write_tiff_u16(&dir.path().join("frame_0000.tif"), frame).unwrap();
        let text = format!(
            r#"{{"setup": {{"sdd_mm": 2160, "detector": {{"cols": 4, "rows": 3,
              "pixel_mm": [0.6, 0.6], "principal_px": [1.5, 1.0]}}}},
              "holder": "holder.json", "values": "{values}",
              "frames": [{{"file": "frame_0000.tif",
                "pose": {{"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]}}}}]}}"#
        );
        std::fs::write(dir.path().join("scan.json"), text).unwrap();
        let scan = LoadedScan::load(dir.path()).unwrap();
        (dir, scan)
    }

    #[test]
    fn wrong_size_and_missing_frames_name_the_file() {
        let (_dir, scan) = scan_dir("counts", &Image::filled(5, 3, 100.0));
        let reader = FrameReader::new(&scan).unwrap();
        let err = reader.read_frame(&scan, 0).unwrap_err().to_string();
        assert!(
            err.contains("frame_0000.tif") && err.contains("4 × 3"),
            "{err}"
        );
        let err = reader
            .read(&scan.dir.join("frame_0009.tif"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("frame_0009.tif"), "{err}");
    }

    #[test]
    fn nan_line_integral_is_refused() {
        let (dir, scan) = scan_dir("line_integral", &Image::filled(4, 3, 1.0));
        let mut f = Image::filled(4, 3, 0.5);
        f.data[5] = f32::NAN;
        crate::io::tiff::write_tiff_f32(&dir.path().join("frame_0000.tif"), &f).unwrap();
        let err = FrameReader::new(&scan)
            .unwrap()
            .read_frame(&scan, 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("col 1, row 1") && err.contains("NaN"), "{err}");
        let mut neg = Image::filled(4, 3, 10.0);
        neg.data[2] = -3.0;
        crate::io::tiff::write_tiff_f32(&dir.path().join("frame_0000.tif"), &neg).unwrap();
        let (_d2, counts_scan) = scan_dir("counts", &Image::filled(4, 3, 10.0));
        let err = FrameReader::new(&counts_scan)
            .unwrap()
            .read(&dir.path().join("frame_0000.tif"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("≥ 0"), "{err}");
    }
}
