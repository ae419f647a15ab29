//! Beer–Lambert to detector counts: open-beam dose, Poisson photon noise, dark offset,
//! and the flat and dark frames a scan records.
//!
//! A pixel of transmission T reads `dark + Poisson(dose × T)` counts (u16, saturating).
//! Every random draw comes from a generator seeded by (seed, stream, frame, row), so the
//! output depends on the seed only, never on the thread count or on the frame order.

use crate::error::{Error, Result};
use crate::geometry::Image;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Poisson};
use rayon::prelude::*;

/// The exposure of every frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    /// Mean open-beam counts per pixel above the dark level (the dose), > 0.
    pub open_beam_counts: f64,
    /// Constant dark offset (counts), ≥ 0.
    pub dark_counts: f64,
    /// How many open-beam frames the recorded flat averages (≥ 1): a lab averages many,
    /// so the flat is far less noisy than a frame.
    pub flat_average: usize,
}

impl Default for Exposure {
    fn default() -> Self {
        Exposure {
            open_beam_counts: 20000.0,
            dark_counts: 100.0,
            flat_average: 16,
        }
    }
}

/// Which random stream a draw belongs to (frames, flat), so they never share numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoiseStream {
    /// Frame `index` of the scan.
    Frame(u64),
    /// The flat (open-beam) frame.
    Flat,
}

impl Exposure {
    /// Checks dose > 0, dark ≥ 0, and that the open beam fits a u16 without saturating.
    pub fn validate(&self) -> Result<()> {
        if !(self.open_beam_counts > 0.0 && self.open_beam_counts.is_finite()) {
            return Err(Error::invalid(format!(
                "dose (open-beam counts) must be positive (got {})",
                self.open_beam_counts
            )));
        }
        if !(self.dark_counts >= 0.0 && self.dark_counts.is_finite()) {
            return Err(Error::invalid(format!(
                "dark offset must be non-negative counts (got {})",
                self.dark_counts
            )));
        }
        let peak = self.open_beam_counts + self.dark_counts + 6.0 * self.open_beam_counts.sqrt();
        if peak > u16::MAX as f64 {
            return Err(Error::invalid(format!(
                "dose {} + dark {} would saturate 16-bit frames (at most {} counts)",
                self.open_beam_counts,
                self.dark_counts,
                u16::MAX
            )));
        }
        if self.flat_average == 0 {
            return Err(Error::invalid("the flat must average at least one frame"));
        }
        Ok(())
    }

    /// Noisy counts of a transmission image: `dark + Poisson(dose × T)` per pixel.
    pub fn counts(&self, transmission: &Image, seed: u64, stream: NoiseStream) -> Vec<u16> {
        let cols = transmission.cols;
        let mut out = vec![0u16; transmission.data.len()];
        out.par_chunks_mut(cols)
            .enumerate()
            .for_each(|(row, line)| {
                let mut rng = row_rng(seed, stream, row);
                for (o, &t) in line
                    .iter_mut()
                    .zip(&transmission.data[row * cols..(row + 1) * cols])
                {
                    let photons = poisson(self.open_beam_counts * t.max(0.0) as f64, &mut rng);
                    *o = to_u16(self.dark_counts + photons);
                }
            });
        out
    }

    /// The recorded flat: the mean of `flat_average` open-beam frames, rounded.
    pub fn flat(&self, cols: usize, rows: usize, seed: u64) -> Vec<u16> {
        let n = self.flat_average as f64;
        let mut out = vec![0u16; cols * rows];
        out.par_chunks_mut(cols)
            .enumerate()
            .for_each(|(row, line)| {
                let mut rng = row_rng(seed, NoiseStream::Flat, row);
                for o in line.iter_mut() {
                    // The sum of n Poisson(dose) draws is Poisson(n × dose).
                    *o =
                        to_u16(self.dark_counts + poisson(n * self.open_beam_counts, &mut rng) / n);
                }
            });
        out
    }

    /// The dark frame: the constant dark offset.
    pub fn dark(&self, cols: usize, rows: usize) -> Vec<u16> {
        vec![to_u16(self.dark_counts); cols * rows]
    }
}

/// A Poisson draw of mean `lambda` (0 for λ ≤ 0, where `Poisson::new` refuses).
pub fn poisson(lambda: f64, rng: &mut StdRng) -> f64 {
    match Poisson::new(lambda) {
        Ok(p) => p.sample(rng),
        Err(_) => 0.0,
    }
}

fn to_u16(counts: f64) -> u16 {
    counts.round().clamp(0.0, u16::MAX as f64) as u16
}

/// The generator of one image row of one stream.
fn row_rng(seed: u64, stream: NoiseStream, row: usize) -> StdRng {
    let stream_id = match stream {
        NoiseStream::Frame(i) => i,
        NoiseStream::Flat => u64::MAX,
    };
    StdRng::seed_from_u64(mix(mix(mix(seed) ^ stream_id) ^ row as u64))
}

/// SplitMix64's finaliser: spreads nearby integers over the whole 64-bit range.
pub(crate) fn mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean_var(x: &[u16], offset: f64) -> (f64, f64) {
        let n = x.len() as f64;
        let mean = x.iter().map(|&v| v as f64 - offset).sum::<f64>() / n;
        let var = x
            .iter()
            .map(|&v| (v as f64 - offset - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        (mean, var)
    }

    #[test]
    fn counts_have_poisson_mean_and_variance() {
        let exposure = Exposure {
            open_beam_counts: 5000.0,
            dark_counts: 50.0,
            flat_average: 4,
        };
        for t in [1.0f32, 0.3, 0.002] {
            let img = Image::filled(200, 200, t);
            let counts = exposure.counts(&img, 7, NoiseStream::Frame(3));
            let (mean, var) = mean_var(&counts, 50.0);
            let lambda = 5000.0 * t as f64;
            // 40 000 draws: the mean is within 5 standard errors, the variance within 5 %
            // (plus the rounding's 1/12 for tiny λ).
            assert!(
                (mean - lambda).abs() < 5.0 * (lambda / 40000.0).sqrt(),
                "T {t}: mean {mean}"
            );
            assert!(
                (var - lambda).abs() < 0.05 * lambda + 0.1,
                "T {t}: var {var} vs {lambda}"
            );
        }
        let flat = exposure.flat(200, 200, 7);
        let (mean, var) = mean_var(&flat, 50.0);
        assert!((mean - 5000.0).abs() < 1.0 && (var - 5000.0 / 4.0).abs() < 0.05 * 1250.0 + 0.1);
    }

    #[test]
    fn zero_transmission_and_zero_dose_pixels_read_the_dark_level() {
        let exposure = Exposure::default();
        let counts = exposure.counts(&Image::filled(10, 10, 0.0), 1, NoiseStream::Frame(0));
        assert!(counts.iter().all(|&c| c == 100));
    }

    #[test]
    fn noise_depends_on_seed_and_frame_only() {
        let e = Exposure::default();
        let img = Image::filled(64, 64, 0.5);
        let a = e.counts(&img, 11, NoiseStream::Frame(2));
        let b = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| e.counts(&img, 11, NoiseStream::Frame(2)));
        assert_eq!(a, b);
        assert_ne!(a, e.counts(&img, 11, NoiseStream::Frame(3)));
        assert_ne!(a, e.counts(&img, 12, NoiseStream::Frame(2)));
    }

    #[test]
    fn bad_exposures_are_refused() {
        for dose in [0.0, -5.0, f64::NAN, 70000.0] {
            let e = Exposure {
                open_beam_counts: dose,
                ..Exposure::default()
            };
            assert!(e.validate().is_err(), "dose {dose}");
        }
        assert!(Exposure::default().validate().is_ok());
    }
}
