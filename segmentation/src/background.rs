//! The per-camera background model and the silhouettes it yields (seed 001, "Initialisation").
//!
//! **Model.** GPCA (see [`crate::glram`]): a frame `A` is explained as
//! `g (M + L Lᵀ (A/g - M) R Rᵀ)`, where `M` is the mean background, `L`, `R` the GLRAM bases
//! of the training frames' variation, and `g` a global gain estimated robustly (median ratio
//! to `M`). The gain term makes the mean image itself part of the linear model, which is what
//! lets a global change of the lighting stay inside it: without it `(g - 1) M`, a full-rank
//! textured image, is far outside any low-rank basis. Two baselines share everything else:
//! the mean image with one global noise level, and a per-pixel Gaussian (mean and standard
//! deviation per pixel); neither compensates gain, as their textbook forms do not.
//!
//! **Training.** The leading frames that do not change beyond the sensor noise (after gain
//! normalisation) are taken as the empty space when there are at least
//! [`BackgroundParams::min_empty_frames`] of them. Otherwise robots are assumed present from
//! the start and the training is robust: a per-pixel temporal median of all training frames
//! (a robot that keeps moving covers any pixel for less than half of them), then every
//! training frame with its moving pixels replaced by the median.
//!
//! **Silhouettes.** Foreground where `|A - Â|` exceeds `k` times the per-pixel residual level
//! learnt in training (never below the sensor noise measured from the data); candidates that
//! are a darker copy of the background (ratio in a shadow band, and a high normalised
//! cross-correlation with its texture or, for colour frames, its chromaticity; for frames
//! whose codec keeps colour differences coarsely, also the chromaticity of the lit colour
//! differences over the darker luma) are shadows, not robots; then opening, closing, hole
//! filling and removal
//! of components too small to be a robot. Every size is relative to the image size, every
//! level to the measured noise.

use crate::glram::{self, Glram};
use image::{GrayImage, Luma};
use imageproc::region_labelling::{Connectivity, connected_components};
use ispace_core::{ChromaImage, LumaImage};
use nalgebra::DMatrix;
use thiserror::Error;

/// Why a background model cannot be trained or used.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum BackgroundError {
    /// No training frames.
    #[error("background training needs at least one frame")]
    NoFrames,
    /// Training frames of different sizes.
    #[error("training frame {index} is {found:?}, the first is {expected:?}")]
    SizeMismatch {
        /// Index of the offending frame.
        index: usize,
        /// Its size.
        found: (u32, u32),
        /// The first frame's size.
        expected: (u32, u32),
    },
}

/// Which model explains the background.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BackgroundMethod {
    /// GPCA with gain compensation (the product's model).
    Gpca,
    /// Baseline: the mean image, one global noise level, no gain compensation.
    MeanImage,
    /// Baseline: per-pixel mean and standard deviation, no gain compensation.
    Gaussian,
}

impl BackgroundMethod {
    /// Every method, product first.
    pub const ALL: [BackgroundMethod; 3] =
        [BackgroundMethod::Gpca, BackgroundMethod::MeanImage, BackgroundMethod::Gaussian];

    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            BackgroundMethod::Gpca => "gpca",
            BackgroundMethod::MeanImage => "mean-image",
            BackgroundMethod::Gaussian => "gaussian",
        }
    }
}

/// Knobs of the background model. Levels are in units of the measured noise, sizes relative
/// to the image, so the defaults hold across cameras, resolutions and codecs.
#[derive(Debug, Clone, PartialEq)]
pub struct BackgroundParams {
    /// The model.
    pub method: BackgroundMethod,
    /// GLRAM row rank l1.
    pub row_rank: usize,
    /// GLRAM column rank l2.
    pub col_rank: usize,
    /// GLRAM alternations.
    pub rounds: usize,
    /// Foreground threshold, in per-pixel residual standard deviations.
    pub threshold_sigmas: f32,
    /// Hysteresis: weaker candidates above this many sigmas count when connected to strong
    /// ones (recovers robot pixels whose brightness is close to the floor's).
    pub weak_threshold_sigmas: f32,
    /// Leading static frames needed to train on the empty space.
    pub min_empty_frames: usize,
    /// Fraction of the image that a coherent change (the changed pixels that survive a 3x3
    /// erosion) may cover in a frame that still counts as static.
    pub static_fraction: f32,
    /// Shadow band: a shadowed pixel keeps between these fractions of the background.
    pub shadow_ratio: (f32, f32),
    /// Minimum normalised cross-correlation with the background texture for a shadow.
    pub shadow_ncc: f32,
    /// Running-average rate of the slow update of the mean, per frame (background pixels).
    pub update_rate: f32,
    /// The update is applied every this many frames, at this many times the rate: the same
    /// time constant for a quarter of the work.
    pub update_stride: usize,
    /// Smallest silhouette component kept, as a fraction of the image area.
    pub min_component_fraction: f32,
}

impl Default for BackgroundParams {
    fn default() -> Self {
        Self {
            method: BackgroundMethod::Gpca,
            row_rank: 8,
            col_rank: 8,
            rounds: 3,
            threshold_sigmas: 4.0,
            weak_threshold_sigmas: 2.5,
            min_empty_frames: 5,
            static_fraction: 0.001,
            shadow_ratio: (0.25, 0.93),
            shadow_ncc: 0.6,
            update_rate: 0.02,
            update_stride: 4,
            min_component_fraction: 4e-4,
        }
    }
}

impl BackgroundParams {
    /// The same parameters with another method.
    pub fn with_method(mut self, method: BackgroundMethod) -> Self {
        self.method = method;
        self
    }
}

/// How a model was trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainingMode {
    /// On this many leading frames detected as the empty space.
    EmptyFrames(usize),
    /// Robustly, on this many frames with moving pixels replaced by the temporal median.
    Robust(usize),
}

/// One camera's foreground.
#[derive(Debug, Clone, PartialEq)]
pub struct Silhouette {
    /// 255 where a robot is, 0 elsewhere.
    pub mask: GrayImage,
    /// Fraction of the image that is foreground after clean-up.
    pub foreground_fraction: f32,
    /// Estimated global light gain relative to the model (1 for the baselines).
    pub gain: f32,
    /// Candidate pixels explained away as shadows.
    pub shadow_pixels: usize,
    /// Their indices (row-major).
    pub shadows: Vec<u32>,
    /// Indices (row-major) of every pixel the model did not explain as background (shadows
    /// and all candidates, kept or cleaned away): the slow update must not learn them.
    pub unexplained: Vec<u32>,
}

/// Reusable buffers of [`BackgroundModel::segment_with`]. Keeping one per camera avoids
/// allocating (and page-faulting in) several megabytes per frame.
#[derive(Debug, Default, Clone)]
pub struct SegmentScratch {
    expected: Vec<f32>,
    candidate: Vec<u8>,
    /// The pixels over the weak level's bound, row-major.
    marked: Vec<u32>,
    erosion: ErosionScratch,
}

#[derive(Debug, Default, Clone)]
struct ErosionScratch {
    horizontal: Vec<bool>,
    eroded: Vec<bool>,
    row_any: Vec<bool>,
    counts: Vec<u32>,
}

/// A trained per-camera background model.
#[derive(Debug, Clone)]
pub struct BackgroundModel {
    params: BackgroundParams,
    width: u32,
    height: u32,
    mean: Vec<f32>,
    basis: Option<Glram>,
    /// The basis's coefficients of `mean`, kept in step with it: a frame's centring folds
    /// into its coefficients instead of a pass over the image.
    mean_coefficients: Option<DMatrix<f32>>,
    /// 1 / (per-pixel residual sigma): the threshold test multiplies instead of dividing.
    inv_sigma: Vec<f32>,
    noise_sigma: f32,
    training: TrainingMode,
    /// Frames seen by [`BackgroundModel::update`] since the last applied update.
    pending_updates: usize,
    /// The background's chromaticity, when colour training frames were given.
    chroma: Option<ChromaModel>,
}

/// The background's chromaticity: per-pixel median over the training frames, and the
/// chromaticity noise measured between them (chroma units, 0..=255).
#[derive(Debug, Clone)]
struct ChromaModel {
    median: Vec<[u8; 2]>,
    noise: f32,
}

impl ChromaModel {
    /// Pixel `i`'s chromaticity in `frame` minus the background's (chroma units).
    fn delta(&self, frame: &ChromaImage, i: usize) -> [f32; 2] {
        let (m, f) = (self.median[i], frame.rg(i));
        [f32::from(f[0]) - f32::from(m[0]), f32::from(f[1]) - f32::from(m[1])]
    }
}

/// Most training frames the GPCA subspaces are fitted to.
const GLRAM_FRAMES: usize = 20;

/// Most colour frames the chromaticity median is taken over.
const CHROMA_TRAINING_FRAMES: usize = 15;
/// A shadowed pixel's chromaticity stays within this many chroma noise levels of the
/// background's (scaled up as the shadow darkens: chromaticity noise grows as the signal falls).
const CHROMA_SIGMAS: f32 = 4.0;
/// Largest chromaticity tolerance (chroma units of 1/255) the shadow test may use: about a
/// quarter of the difference between a saturated colour and grey.
const CHROMA_MAX_TOLERANCE: f32 = 16.0;
/// A pixel next to a robot's silhouette whose chromaticity differs from the background's by
/// more than this many chroma noise levels is the robot's, whatever its brightness.
const CHROMA_FOREGROUND_SIGMAS: f32 = 8.0;
/// Least brightness, in sensor noise levels, at which a pixel's chromaticity is trusted.
const CHROMA_MIN_LEVEL_SIGMAS: f32 = 10.0;

/// Which frames of a sequence of `total` frames to train on: the first
/// [`LEADING_TRAINING_FRAMES`] in a row (where an empty start shows itself), then frames
/// spread evenly over the rest, [`MAX_TRAINING_FRAMES`] in all. Spreading matters for a
/// robot present from the start: the temporal median needs every pixel to be free of robots
/// in more than half of the frames, which a short window of a slow robot does not give.
pub fn training_indices(total: usize) -> Vec<usize> {
    let leading = total.min(LEADING_TRAINING_FRAMES);
    let mut indices: Vec<usize> = (0..leading).collect();
    let rest = total - leading;
    let spread = MAX_TRAINING_FRAMES.saturating_sub(leading).min(rest);
    for k in 0..spread {
        indices.push(leading + (k * rest) / spread.max(1));
    }
    indices
}

/// Contiguous leading frames in [`training_indices`].
pub const LEADING_TRAINING_FRAMES: usize = 12;

/// Most frames [`training_indices`] selects (bounds memory: 60 grey 640x480 frames are 74 MB).
pub const MAX_TRAINING_FRAMES: usize = 60;

/// Noise floor: 8-bit quantisation (1/255/sqrt(12)) doubled, so clean renders still have a
/// sane threshold.
const MIN_NOISE: f32 = 2.0 / 255.0 / 3.464;

/// Pixels below this level carry no usable ratio for gain estimation.
const GAIN_MIN_LEVEL: f32 = 0.04;

/// Subsampling stride of the gain estimate: a median of 1/7 of the pixels (44 k at 640x480,
/// 11 k at 320x240) is exact to well below the noise; 7 is odd so the samples do not line up
/// with image columns.
const GAIN_STRIDE: usize = 7;

fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let middle = values.len() / 2;
    Some(*values.select_nth_unstable_by(middle, f32::total_cmp).1)
}

/// Robust global gain of `frame` relative to `reference`: the median ratio over pixels bright
/// enough to have one. Robots are a minority of pixels, so they do not move the median.
pub fn gain(frame: &[f32], reference: &[f32]) -> f32 {
    let mut ratios: Vec<f32> = frame
        .iter()
        .zip(reference)
        .step_by(GAIN_STRIDE)
        .filter(|(_, r)| **r > GAIN_MIN_LEVEL)
        .map(|(f, r)| f / r)
        .collect();
    median(&mut ratios).filter(|g| g.is_finite() && *g > 0.0).unwrap_or(1.0)
}

/// Sensor noise standard deviation from two frames of the same static scene, robust to the
/// few pixels where something moved: the mean of the smallest nine tenths of their absolute
/// differences over 0.657 (its value for a half-normal), over sqrt(2). The median absolute
/// deviation, the usual robust choice, fails on compressed frames: the codec quantises the
/// differences to a few grey levels, so their median is 0 or 1 level whatever the spread of
/// the rest (on JPEG renders it gave 0.6 of the spread, and every leading frame then looked
/// changed).
pub fn noise_from_pair(a: &[f32], b: &[f32]) -> f32 {
    let mut d: Vec<f32> = a.iter().zip(b).step_by(2).map(|(x, y)| (x - y).abs()).collect();
    if d.is_empty() {
        return MIN_NOISE;
    }
    let kept = (d.len() * 9 / 10).max(1);
    // The `kept` smallest differences: those before the (kept - 1)-th and itself.
    let (smaller, largest_kept, _) = d.select_nth_unstable_by(kept - 1, f32::total_cmp);
    let mean = (smaller.iter().sum::<f32>() + *largest_kept) / kept as f32;
    (mean / TRIMMED_HALF_NORMAL_MEAN / std::f32::consts::SQRT_2).max(MIN_NOISE)
}

/// The mean of the smallest 90 % of |z| for a standard normal z.
const TRIMMED_HALF_NORMAL_MEAN: f32 = 0.657;

/// How `frame` differs from `reference` (both gain-normalised), in pixels changed by more
/// than `level`: all of them, and those that survive a 3x3 erosion (coherent change).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FrameChange {
    changed: usize,
    coherent: usize,
}

fn frame_change(frame: &[f32], reference: &[f32], width: usize, level: f32) -> FrameChange {
    if width == 0 || frame.len() != reference.len() {
        return FrameChange { changed: frame.len(), coherent: frame.len() };
    }
    let changed: Vec<bool> = frame.iter().zip(reference).map(|(a, b)| (a - b).abs() > level).collect();
    // 3x3 erosion, separable: a pixel survives when its row triple and the triples above
    // and below are all changed. Border pixels never survive.
    let row_triples: Vec<bool> = (0..frame.len())
        .map(|i| {
            let x = i % width;
            x > 0 && x + 1 < width && changed[i - 1] && changed[i] && changed[i + 1]
        })
        .collect();
    let coherent = (width..frame.len().saturating_sub(width))
        .filter(|&i| row_triples[i - width] && row_triples[i] && row_triples[i + width])
        .count();
    FrameChange { changed: changed.iter().filter(|c| **c).count(), coherent }
}

/// Whether a frame whose difference to the first frame is `change` shows the first frame's
/// scene, given the first pair's `first` change: the frames agree with a noise model measured
/// from the data. Noise, a codec's artefacts included, changes pixels here and there and the
/// same number of them whatever the time between the frames; a robot that moves changes a
/// connected patch, and ever more pixels as it goes. So the frame is static when the coherent
/// change (what survives the erosion) covers less than `static_fraction` of the image and the
/// changed pixels are no more than the first pair's, within four standard deviations of a
/// count and `static_fraction` of the image (a slow robot's outline moves by less than the
/// erosion's width per frame, but its changed pixels grow from frame to frame).
fn is_static(change: FrameChange, first: FrameChange, pixels: usize, params: &BackgroundParams) -> bool {
    let coherent_ok = (change.coherent as f32) < params.static_fraction * pixels as f32;
    let allowed = first.changed as f32 + 4.0 * (first.changed as f32).sqrt() + params.static_fraction * pixels as f32;
    coherent_ok && (change.changed as f32) <= allowed
}

/// Stride of the pixel sample that [`is_frozen`] compares: a live sensor's noise shows in
/// every pixel, so one in 7 is as telling as all of them.
pub const FROZEN_SAMPLE_STRIDE: usize = 7;

/// Every [`FROZEN_SAMPLE_STRIDE`]-th pixel of a frame, for [`is_frozen`].
pub fn frozen_sample(frame: &[f32]) -> Vec<f32> {
    frame.iter().step_by(FROZEN_SAMPLE_STRIDE).copied().collect()
}

/// Whether a camera's frame is frozen: no pixel changed at all beyond a tenth of the noise
/// on average (a live sensor always shows its noise). Works on whole frames or on samples.
pub fn is_frozen(previous: &[f32], current: &[f32], noise_sigma: f32) -> bool {
    let n = current.len().max(1) as f32;
    let mean_change = previous.iter().zip(current).map(|(a, b)| (a - b).abs()).sum::<f32>() / n;
    mean_change < 0.1 * noise_sigma
}

/// Box filter of radius `r` over a row-major image (separable, edge-clamped).
fn box_blur(data: &[f32], width: usize, height: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0.0; data.len()];
    for y in 0..height {
        let row = &data[y * width..(y + 1) * width];
        for x in 0..width {
            let (lo, hi) = (x.saturating_sub(r), (x + r).min(width - 1));
            tmp[y * width + x] = row[lo..=hi].iter().sum::<f32>() / (hi - lo + 1) as f32;
        }
    }
    let mut out = vec![0.0; data.len()];
    for x in 0..width {
        for y in 0..height {
            let (lo, hi) = (y.saturating_sub(r), (y + r).min(height - 1));
            out[y * width + x] = (lo..=hi).map(|yy| tmp[yy * width + x]).sum::<f32>() / (hi - lo + 1) as f32;
        }
    }
    out
}

/// The gain-normalised frames, the sensor noise from the first two, and how many leading
/// frames show the scene of the first one unchanged beyond that noise.
fn leading_static_frames(frames: &[&LumaImage], params: &BackgroundParams) -> (Vec<Vec<f32>>, f32, usize) {
    let Some(first) = frames.first() else { return (Vec::new(), MIN_NOISE, 0) };
    let reference = first.as_raw();
    let normalised: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| {
            let g = gain(f.as_raw(), reference);
            f.as_raw().iter().map(|v| v / g).collect()
        })
        .collect();
    let noise_sigma = if normalised.len() > 1 { noise_from_pair(&normalised[0], &normalised[1]) } else { MIN_NOISE };
    let width = first.width() as usize;
    let level = params.threshold_sigmas * std::f32::consts::SQRT_2 * noise_sigma;
    let pixels = reference.len();
    let mut static_prefix = 1;
    let mut first_change = None;
    while let Some(frame) = normalised.get(static_prefix) {
        let change = frame_change(frame, &normalised[0], width, level);
        if !is_static(change, *first_change.get_or_insert(change), pixels, params) {
            break;
        }
        static_prefix += 1;
    }
    (normalised, noise_sigma, static_prefix)
}

/// The standard deviation of Gaussian noise from absolute deviations of integer-quantised
/// values (chroma units), robust to a tenth of outliers (a robot crossing a training frame):
/// the mean of the deviations below their 90th percentile, which is 0.657 sigma for a
/// half-normal. The median absolute deviation, the usual robust choice, is itself an integer
/// on such data and jumps by a factor of two between noise levels of 1 and 2 units.
fn quantised_noise_sigma(histogram: &[u64; 256]) -> f32 {
    let total: u64 = histogram.iter().sum();
    if total == 0 {
        return 0.0;
    }
    // The smallest `cut + 1` deviations: ties at the cut belong with the values below it (on
    // integer data the cut is an integer that many deviations share).
    let mut wanted = (total * 9 / 10).min(total - 1) + 1;
    let kept = wanted;
    let mut sum = 0u64;
    for (value, &count) in histogram.iter().enumerate() {
        let take = count.min(wanted);
        sum += take * value as u64;
        wanted -= take;
        if wanted == 0 {
            break;
        }
    }
    sum as f32 / kept as f32 / 0.657
}

/// The chromaticity (0..=255 units) of a pixel of chromaticity `rg` and luma `lit` whose
/// luma drops to `dark` while its colour differences stay: BT.601 Cb and Cr of the lit colour,
/// recombined with the darker luma and clipped to the displayable range, as a decoder does.
fn kept_colour_differences(rg: [u8; 2], lit: f32, dark: f32) -> [f32; 2] {
    let (r, g) = (f32::from(rg[0]) / 255.0, f32::from(rg[1]) / 255.0);
    let b = (1.0 - r - g).max(0.0);
    let luma_per_sum = 0.299 * r + 0.587 * g + 0.114 * b;
    if luma_per_sum <= 0.0 {
        return [f32::from(rg[0]), f32::from(rg[1])];
    }
    let scale = lit / luma_per_sum;
    let (red, blue) = (r * scale, b * scale);
    let (cb, cr) = (0.564 * (blue - lit), 0.713 * (red - lit));
    let red = (dark + 1.403 * cr).max(0.0);
    let green = (dark - 0.344 * cb - 0.714 * cr).max(0.0);
    let blue = (dark + 1.773 * cb).max(0.0);
    let sum = red + green + blue;
    if sum <= 0.0 {
        return [85.0, 85.0];
    }
    [255.0 * red / sum, 255.0 * green / sum]
}

/// Distance from `p` to the segment from the origin to `q`, in the shadow test's metric (the
/// sum of absolute differences): the minimum of a convex piecewise-linear function of the
/// position on the segment, found at an end or where one coordinate's difference vanishes.
fn distance_to_segment(p: [f32; 2], q: [f32; 2]) -> f32 {
    let at = |t: f32| (p[0] - t * q[0]).abs() + (p[1] - t * q[1]).abs();
    let mut best = at(0.0).min(at(1.0));
    for k in 0..2 {
        if q[k] != 0.0 {
            best = best.min(at((p[k] / q[k]).clamp(0.0, 1.0)));
        }
    }
    best
}

/// Pixels per block of the silhouette's search for marked pixels (see
/// [`BackgroundModel::segment_colour`]): a vector register's worth of bytes.
const SCAN_BLOCK: usize = 32;

/// Pixels whose medians are sorted side by side: the compare-exchanges run on this many
/// lanes at once (a vector register's worth of bytes, twice).
const MEDIAN_LANES: usize = 64;

/// Per pixel, the median chromaticity over `frames` (the upper median for an even count):
/// each block of [`MEDIAN_LANES`] pixels is sorted across the frames by a sorting network,
/// whose compare-exchanges are a `min` and a `max` on whole lanes, so the sort runs on
/// vectors (a per-pixel sort of 12 bytes cost 90-120 ms per 640x480 camera).
fn chroma_medians(frames: &[&&ChromaImage], pixels: usize) -> Vec<[u8; 2]> {
    let n = frames.len();
    let half = n / 2;
    let network = sorting_network(n);
    // Per frame one block: red chromaticities in the first half, green in the second.
    let mut lanes = vec![[0u8; 2 * MEDIAN_LANES]; n];
    let mut median = Vec::with_capacity(pixels);
    for start in (0..pixels).step_by(MEDIAN_LANES) {
        let count = MEDIAN_LANES.min(pixels - start);
        for (frame, block) in frames.iter().zip(lanes.iter_mut()) {
            let (red, green) = block.split_at_mut(MEDIAN_LANES);
            frame.rg_into(start, &mut red[..count], &mut green[..count]);
        }
        sort_lanes(&mut lanes, &network);
        let (red, green) = lanes[half].split_at(MEDIAN_LANES);
        median.extend(red.iter().zip(green).take(count).map(|(&r, &g)| [r, g]));
    }
    median
}

/// Pixels whose temporal medians are sorted side by side: eight 4-lane `f32` vectors, enough
/// independent `min`/`max` to keep the units busy (16 lanes measured 53 ms per camera, 32
/// lanes 32 ms, 64 no faster).
const VALUE_LANES: usize = 32;

/// Per pixel, the median of its values over `frames` (the upper median for an even count, as
/// [`median`]): blocks of [`VALUE_LANES`] pixels sorted across the frames by a sorting
/// network on whole lanes (a compare-exchange is a vector `min` and `max`). A per-pixel
/// selection over the 60 frames of a robust training cost 100 ms per 640x480 camera, this
/// 32 ms.
fn temporal_medians(frames: &[Vec<f32>], pixels: usize) -> Vec<f32> {
    let n = frames.len();
    if n == 0 {
        return vec![0.0; pixels];
    }
    let network = sorting_network(n);
    let mut lanes = vec![[0.0f32; VALUE_LANES]; n];
    let mut medians = Vec::with_capacity(pixels);
    for start in (0..pixels).step_by(VALUE_LANES) {
        let count = VALUE_LANES.min(pixels - start);
        for (frame, lane) in frames.iter().zip(lanes.iter_mut()) {
            lane[..count].copy_from_slice(&frame[start..start + count]);
        }
        sort_lanes(&mut lanes, &network);
        medians.extend_from_slice(&lanes[n / 2][..count]);
    }
    medians
}

/// Batcher's odd-even merge sort of `n` elements as its compare-exchanges `(i, j)`, `i < j`,
/// in order (any `n`): about `n log²n / 4` of them, 500 for 60 frames where odd-even
/// transposition needs 1800.
fn sorting_network(n: usize) -> Vec<(usize, usize)> {
    let mut network = Vec::new();
    let mut p = 1;
    while p < n {
        let mut k = p;
        while k >= 1 {
            let mut j = k % p;
            while j + k < n {
                for i in 0..k.min(n - j - k) {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) {
                        network.push((i + j, i + j + k));
                    }
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
    }
    network
}

/// Sorts every lane across the blocks by the compare-exchanges of `network`
/// ([`sorting_network`]).
fn sort_lanes<T: PartialOrd + Copy, const N: usize>(lanes: &mut [[T; N]], network: &[(usize, usize)]) {
    for &(i, j) in network {
        let (low, high) = lanes.split_at_mut(j);
        compare_exchange(&mut low[i], &mut high[0]);
    }
}

/// Lane-wise `(min, max)` of two blocks: indexed loops over fixed-size arrays, which the
/// compiler turns into a few vector `min`/`max` instructions (iterator adaptors such as
/// `flatten` keep it from doing so). Comparisons rather than `f32::min`/`max`, which also
/// order NaNs at the cost of a blend per lane; the values sorted here are finite.
#[inline]
fn compare_exchange<T: PartialOrd + Copy, const N: usize>(low: &mut [T; N], high: &mut [T; N]) {
    for k in 0..N {
        let (a, b) = (low[k], high[k]);
        low[k] = if a < b { a } else { b };
        high[k] = if a > b { a } else { b };
    }
}

/// Whether a camera's first frames, in order, begin with the empty space (the test
/// [`BackgroundModel::train`] applies): then training needs only them, and the frames spread
/// over the rest of the sequence that a robust training takes need not be decoded at all.
pub fn shows_empty_start(frames: &[&LumaImage], params: &BackgroundParams) -> bool {
    leading_static_frames(frames, params).2 >= params.min_empty_frames
}

impl BackgroundModel {
    /// Trains a model on the first frames of one camera, deciding by itself whether they
    /// show the empty space (see the module documentation).
    pub fn train(frames: &[&LumaImage], params: BackgroundParams) -> Result<Self, BackgroundError> {
        Self::train_as(frames, params, false)
    }

    /// Trains a model on frames the user says show the empty space (a clip of the empty room,
    /// or a recording's frames up to a time): no detection, no robust training; the model is
    /// the paper's GPCA of exactly these frames.
    pub fn train_on_empty(frames: &[&LumaImage], params: BackgroundParams) -> Result<Self, BackgroundError> {
        Self::train_as(frames, params, true)
    }

    fn train_as(frames: &[&LumaImage], params: BackgroundParams, known_empty: bool) -> Result<Self, BackgroundError> {
        let first = frames.first().ok_or(BackgroundError::NoFrames)?;
        let (width, height) = first.dimensions();
        for (index, f) in frames.iter().enumerate() {
            if f.dimensions() != (width, height) {
                return Err(BackgroundError::SizeMismatch { index, found: f.dimensions(), expected: (width, height) });
            }
        }
        let (w, h) = (width as usize, height as usize);
        let pixels = w * h;
        let (normalised, noise_sigma, detected_prefix) = leading_static_frames(frames, &params);
        let static_prefix = if known_empty { normalised.len() } else { detected_prefix };
        let (training, mode): (Vec<Vec<f32>>, TrainingMode) = if known_empty || static_prefix >= params.min_empty_frames
        {
            (normalised.into_iter().take(static_prefix).collect(), TrainingMode::EmptyFrames(static_prefix))
        } else {
            let temporal_median = temporal_medians(&normalised, pixels);
            // Moving pixels, generously: the weak threshold, dilated, so that no robot edge
            // survives into the training frames (GLRAM would learn it as a "variation" and
            // paint ghost robots into every reconstruction).
            let weak_level = params.weak_threshold_sigmas * std::f32::consts::SQRT_2 * noise_sigma;
            let radius = (morphology_radius(w.min(h)) * 3) as u8;
            let inpainted = normalised
                .iter()
                .map(|f| {
                    let moving = GrayImage::from_fn(width, height, |x, y| {
                        let i = y as usize * w + x as usize;
                        Luma([if (f[i] - temporal_median[i]).abs() > weak_level { 255 } else { 0 }])
                    });
                    let moving = crate::morphology::dilate_square(&moving, usize::from(radius));
                    f.iter()
                        .zip(&temporal_median)
                        .zip(moving.as_raw())
                        .map(|((v, m), busy)| if *busy != 0 { *m } else { *v })
                        .collect()
                })
                .collect();
            (inpainted, TrainingMode::Robust(normalised.len()))
        };
        let n = training.len() as f32;
        let mut mean = vec![0.0f32; pixels];
        for f in &training {
            for (m, v) in mean.iter_mut().zip(f) {
                *m += v / n;
            }
        }
        // Centred in place: the training frames are this function's own copies.
        let mut centred = training;
        for f in &mut centred {
            for (v, m) in f.iter_mut().zip(&mean) {
                *v -= m;
            }
        }
        let basis = if params.method == BackgroundMethod::Gpca && centred.len() > 1 {
            // The subspaces come from at most GLRAM_FRAMES of them, spread evenly (the fit's
            // cost grows with the frames; the illumination modes it learns need far fewer
            // than the robust training's 60); the residual levels below use all of them.
            let step = centred.len().div_ceil(GLRAM_FRAMES).max(1);
            let refs: Vec<&[f32]> = centred.iter().step_by(step).map(Vec::as_slice).collect();
            glram::fit(&refs, h, w, params.row_rank, params.col_rank, params.rounds)
        } else {
            None
        };
        // Residual level per pixel from the training frames.
        let mut sum_sq = vec![0.0f32; pixels];
        let mut projected = vec![0.0f32; pixels];
        for d in &centred {
            match &basis {
                Some(b) => b.project(d, h, w, &mut projected),
                None => projected.fill(0.0),
            }
            for ((s, v), p) in sum_sq.iter_mut().zip(d).zip(&projected) {
                *s += (v - p) * (v - p);
            }
        }
        let denominator = (n - 1.0).max(1.0);
        let per_pixel: Vec<f32> = sum_sq.iter().map(|s| (s / denominator).sqrt()).collect();
        let sigma = match params.method {
            BackgroundMethod::MeanImage => vec![noise_sigma; pixels],
            BackgroundMethod::Gaussian => per_pixel.iter().map(|s| s.max(MIN_NOISE)).collect(),
            // A few training frames give a noisy per-pixel level: smooth it, and never go
            // below the measured sensor noise.
            BackgroundMethod::Gpca => {
                let radius = (w.min(h) / 120).max(1);
                box_blur(&per_pixel, w, h, radius).into_iter().map(|s| s.max(noise_sigma)).collect()
            }
        };
        let inv_sigma = sigma.iter().map(|s| 1.0 / s).collect();
        let mean_coefficients = basis.as_ref().map(|b| b.coefficients(&mean, h, w));
        Ok(Self {
            params,
            width,
            height,
            mean,
            basis,
            mean_coefficients,
            inv_sigma,
            noise_sigma,
            training: mode,
            pending_updates: 0,
            chroma: None,
        })
    }

    /// How the model was trained.
    pub fn training(&self) -> TrainingMode {
        self.training
    }

    /// The sensor noise measured in training (fraction of full scale).
    pub fn noise_sigma(&self) -> f32 {
        self.noise_sigma
    }

    /// The parameters.
    pub fn params(&self) -> &BackgroundParams {
        &self.params
    }

    /// The image size the model was trained on.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The expected background for `frame` and the estimated gain.
    pub fn expected(&self, frame: &LumaImage) -> (Vec<f32>, f32) {
        let mut scratch = SegmentScratch::default();
        let g = self.expected_into(frame, &mut scratch);
        (scratch.expected, g)
    }

    /// The expected background into `scratch.expected`; returns the gain.
    fn expected_into(&self, frame: &LumaImage, scratch: &mut SegmentScratch) -> f32 {
        let (w, h) = (self.width as usize, self.height as usize);
        let a = frame.as_raw();
        scratch.expected.resize(a.len(), 0.0);
        match (&self.basis, self.params.method) {
            (Some(basis), BackgroundMethod::Gpca) => {
                // g (M + L Lᵀ (A / g - M) R Rᵀ), the centred frame's coefficients as A's over
                // g less the mean's: no centred copy of the frame, and the reconstruction
                // added onto the mean inside the product.
                let g = gain(a, &self.mean);
                let mut q = basis.coefficients(a, h, w) / g;
                if let Some(mean_q) = &self.mean_coefficients {
                    q -= mean_q;
                }
                scratch.expected.copy_from_slice(&self.mean);
                basis.reconstruct_into(&q, h, w, g, g, &mut scratch.expected);
                g
            }
            (None, BackgroundMethod::Gpca) => {
                let g = gain(a, &self.mean);
                for (e, m) in scratch.expected.iter_mut().zip(&self.mean) {
                    *e = g * m;
                }
                g
            }
            _ => {
                scratch.expected.copy_from_slice(&self.mean);
                1.0
            }
        }
    }

    /// Learns the background's chromaticity from colour training frames (those of
    /// [`Self::train`]; frames of another size are ignored): the per-pixel median, robust to
    /// robots present in fewer than half of them, and the chromaticity noise from the spread
    /// about it (median absolute deviation). With it, the shadow test also accepts a darker
    /// pixel whose colour is the background's, which is what decides where a shadow is too
    /// dark for the texture correlation to rise above the sensor noise.
    pub fn learn_chroma(&mut self, frames: &[&ChromaImage]) {
        let frames: Vec<&&ChromaImage> =
            frames.iter().filter(|f| f.dimensions() == (self.width, self.height)).collect();
        if frames.is_empty() {
            return;
        }
        // At most CHROMA_TRAINING_FRAMES of them, spread evenly (they are spread over the
        // sequence already): enough for a median robust to a robot present in fewer than half.
        let step = frames.len().div_ceil(CHROMA_TRAINING_FRAMES).max(1);
        let frames: Vec<&&ChromaImage> = frames.into_iter().step_by(step).collect();
        let pixels = (self.width * self.height) as usize;
        let median = chroma_medians(&frames, pixels);
        // Chromaticity noise over a sample of pixels, both channels, every frame.
        let mut histogram = [0u64; 256];
        for p in (0..pixels).step_by(7) {
            let m = median[p];
            for f in &frames {
                let v = f.rg(p);
                for k in 0..2 {
                    histogram[usize::from(v[k].abs_diff(m[k]))] += 1;
                }
            }
        }
        let noise = quantised_noise_sigma(&histogram).max(1.0);
        self.chroma = Some(ChromaModel { median, noise });
    }

    /// The silhouette of the robots in `frame`. A frame of another size gives an error.
    pub fn segment(&self, frame: &LumaImage) -> Result<Silhouette, BackgroundError> {
        self.segment_with(frame, &mut SegmentScratch::default())
    }

    /// [`Self::segment`] with reusable buffers.
    pub fn segment_with(&self, frame: &LumaImage, scratch: &mut SegmentScratch) -> Result<Silhouette, BackgroundError> {
        self.segment_colour(frame, None, scratch)
    }

    /// [`Self::segment_with`] with the frame's chromaticity, used when the model has learnt
    /// the background's (see [`Self::learn_chroma`]): by the shadow test, and to grow the
    /// silhouette into pixels of the floor's brightness but another colour.
    pub fn segment_colour(
        &self,
        frame: &LumaImage,
        chroma: Option<&ChromaImage>,
        scratch: &mut SegmentScratch,
    ) -> Result<Silhouette, BackgroundError> {
        if frame.dimensions() != (self.width, self.height) {
            return Err(BackgroundError::SizeMismatch {
                index: 0,
                found: frame.dimensions(),
                expected: (self.width, self.height),
            });
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let g = self.expected_into(frame, scratch);
        let expected = &scratch.expected;
        let inv_g = 1.0 / g;
        let a = frame.as_raw();
        let (strong, weak) = (self.params.threshold_sigmas, self.params.weak_threshold_sigmas);
        // UNTESTED: background by brightness, WEAK: weak candidate, TESTED: background by
        // brightness and colour, SHADOW: a shadow, 255: strong candidate.
        const UNTESTED: u8 = 0;
        const WEAK: u8 = 1;
        const TESTED: u8 = 2;
        const SHADOW: u8 = 3;
        let candidate = &mut scratch.candidate;
        let marked = &mut scratch.marked;
        candidate.clear();
        candidate.resize(w * h, 0);
        let mut shadow_pixels = 0;
        let mut shadows = Vec::new();
        let mut unexplained = Vec::new();
        let (lo, hi) = self.params.shadow_ratio;
        let colour = match (&self.chroma, chroma) {
            (Some(model), Some(frame)) if frame.dimensions() == (self.width, self.height) => Some((model, frame)),
            _ => None,
        };
        let mut seeds = Vec::new();
        // Most pixels are background: a branch-free pass (vectorised) marks those over the
        // weak level, and only they take the tests below, found by skipping unmarked blocks
        // with an OR over each. The mark's bound is a hair below the exact test so that
        // rounding never skips a pixel that test would take.
        let scan_level = weak * g * (1.0 - 1e-5);
        for ((out, v), (e, s)) in candidate.iter_mut().zip(a).zip(expected.iter().zip(&self.inv_sigma)) {
            *out = u8::from((v - e).abs() * s > scan_level);
        }
        marked.clear();
        for (block, outs) in candidate.chunks(SCAN_BLOCK).enumerate() {
            if outs.iter().fold(0u8, |any, &v| any | v) != 0 {
                let start = block * SCAN_BLOCK;
                marked.extend(outs.iter().enumerate().filter(|(_, m)| **m != 0).map(|(k, _)| (start + k) as u32));
            }
        }
        for &i in marked.iter() {
            let i = i as usize;
            let out = &mut candidate[i];
            *out = UNTESTED;
            let residual = a[i] - expected[i];
            let level = residual.abs() * self.inv_sigma[i] * inv_g;
            if level <= weak {
                continue;
            }
            unexplained.push(i as u32);
            let ratio = a[i] / expected[i].max(1e-4);
            // Chromaticity means nothing in near-black pixels (a robot's unlit face): there
            // it is noise over a tiny sum, so only pixels well above the noise may pass on it.
            let same_colour = |ratio: f32| {
                a[i] > CHROMA_MIN_LEVEL_SIGMAS * self.noise_sigma * g
                    && colour.is_some_and(|(model, frame)| {
                        // The 3x3 window's mean chromaticity difference: a third of a single
                        // pixel's noise, which is what separates a shadow (its scatter grows
                        // as it darkens) from a robot of another colour.
                        let (x, y) = (i % w, i / w);
                        let (mut dr, mut dg, mut n) = (0.0f32, 0.0f32, 0.0f32);
                        for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                            for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                                let [r, gr] = model.delta(frame, yy * w + xx);
                                dr += r;
                                dg += gr;
                                n += 1.0;
                            }
                        }
                        let (dr, dg) = (dr / n, dg / n);
                        let distance = dr.abs() + dg.abs();
                        // Where the chromaticity noise itself reaches the colour differences
                        // that tell a robot from the floor, the test abstains.
                        let tolerance = CHROMA_SIGMAS * model.noise / (n.sqrt() * ratio.max(lo));
                        if tolerance > CHROMA_MAX_TOLERANCE {
                            return false;
                        }
                        if distance <= tolerance {
                            return true;
                        }
                        // A codec that keeps colour differences coarsely may leave a shadow
                        // with the lit floor's: its chromaticity then lies between the
                        // floor's and that of the floor's Cb and Cr over the shadow's luma.
                        if !frame.coarse_colour() {
                            return false;
                        }
                        let m = model.median[i];
                        let kept = kept_colour_differences(m, expected[i], a[i]);
                        let far = [kept[0] - f32::from(m[0]), kept[1] - f32::from(m[1])];
                        distance_to_segment([dr, dg], far) <= tolerance
                    })
            };
            if residual < 0.0
                && ratio >= lo
                && ratio <= hi
                && (ncc(a, expected, w, h, i) >= self.params.shadow_ncc || same_colour(ratio))
            {
                shadow_pixels += 1;
                shadows.push(i as u32);
                // Explained: the colour growth below must not take it back (a shadow's rim
                // pixels carry some of the robot's colour).
                *out = SHADOW;
                continue;
            }
            if level > strong {
                *out = 255;
                seeds.push(i);
            } else {
                *out = WEAK;
            }
        }
        // Grow the strong candidates through 8-connected weak ones and, in colour, through
        // pixels whose brightness matches the background's but whose colour does not (a
        // robot's face that happens to have the floor's luminance). The colour test runs only
        // on the pixels the growth reaches, so it costs what the robots' outlines cost.
        let data = candidate.as_mut_slice();
        let colour_differs = |j: usize| {
            let Some((model, frame)) = colour else { return false };
            if a[j] <= CHROMA_MIN_LEVEL_SIGMAS * self.noise_sigma * g
                || expected[j] <= CHROMA_MIN_LEVEL_SIGMAS * self.noise_sigma * g
            {
                return false;
            }
            // Every pixel of the 3x3 window must differ: a pixel on a robot's outline mixes
            // the robot's colour into the floor's and would grow the silhouette by its rim.
            let (x, y) = (j % w, j / w);
            if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                return false;
            }
            [j - w - 1, j - w, j - w + 1, j - 1, j, j + 1, j + w - 1, j + w, j + w + 1].iter().all(|&k| {
                let [dr, dg] = model.delta(frame, k);
                let distance = dr.abs() + dg.abs();
                // Chromaticity noise grows as the pixel darkens below the typical background.
                let darkening = (expected[k] / a[k].max(1e-4)).max(1.0);
                distance > CHROMA_FOREGROUND_SIGMAS * model.noise * darkening
            })
        };
        while let Some(i) = seeds.pop() {
            let (x, y) = (i % w, i / w);
            for (dx, dy) in [(-1i64, -1i64), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if data[j] == WEAK {
                    data[j] = 255;
                    seeds.push(j);
                } else if data[j] == UNTESTED {
                    if colour_differs(j) {
                        data[j] = 255;
                        seeds.push(j);
                        unexplained.push(j as u32);
                    } else {
                        data[j] = TESTED;
                    }
                }
            }
        }
        for v in data.iter_mut() {
            // Branch-free, so that it vectorises.
            *v = u8::from(*v == 255).wrapping_neg();
        }
        let mask = clean_up(candidate, w, h, self.params.min_component_fraction, &mut scratch.erosion);
        let foreground: usize = mask.as_raw().iter().map(|&v| usize::from(v != 0)).sum();
        Ok(Silhouette {
            foreground_fraction: foreground as f32 / (w * h) as f32,
            mask,
            gain: g,
            shadow_pixels,
            shadows,
            unexplained,
        })
    }

    /// Slow update of the mean on pixels outside the silhouette (dilated by the clean-up
    /// radius), so gradual changes of the room are absorbed but robots are not.
    pub fn update(&mut self, frame: &LumaImage, silhouette: &Silhouette) {
        if frame.dimensions() != (self.width, self.height) || silhouette.mask.dimensions() != frame.dimensions() {
            return;
        }
        self.pending_updates += 1;
        let stride = self.params.update_stride.max(1);
        if self.pending_updates < stride {
            return;
        }
        self.pending_updates = 0;
        self.learn_mean(frame, silhouette, stride);
        let (w, h) = (self.width as usize, self.height as usize);
        self.mean_coefficients = self.basis.as_ref().map(|b| b.coefficients(&self.mean, h, w));
    }

    /// The slow update's step, standing for `stride` frames: the mean moves towards the frame
    /// where it shows background.
    fn learn_mean(&mut self, frame: &LumaImage, silhouette: &Silhouette, stride: usize) {
        let (w, h) = (self.width as usize, self.height as usize);
        let radius = morphology_radius(w.min(h)) * 2;
        // Guard band around the robots: the silhouette dilated by `radius`, computed on the
        // silhouette's bounding box only.
        let mask = silhouette.mask.as_raw();
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        for (i, v) in mask.iter().enumerate() {
            if *v != 0 {
                let (x, y) = (i % w, i / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
        }
        let guard = (x0 <= x1).then(|| {
            let (gx0, gy0) = (x0.saturating_sub(radius), y0.saturating_sub(radius));
            let (gx1, gy1) = ((x1 + radius).min(w - 1), (y1 + radius).min(h - 1));
            let crop = image::imageops::crop_imm(
                &silhouette.mask,
                gx0 as u32,
                gy0 as u32,
                (gx1 - gx0 + 1) as u32,
                (gy1 - gy0 + 1) as u32,
            )
            .to_image();
            (gx0, gy0, crate::morphology::dilate_square(&crop, radius))
        });
        let rate = (self.params.update_rate * stride as f32).min(1.0);
        let g = silhouette.gain;
        // Only what looked like background is learnt: a shadow (or a candidate the clean-up
        // removed, such as a shadow's edge) baked into the mean would leave, once gone, a
        // patch of floor that shows up as foreground.
        let mut in_shadow = vec![false; w * h];
        for &i in &silhouette.unexplained {
            if let Some(flag) = in_shadow.get_mut(i as usize) {
                *flag = true;
            }
        }
        let Some((gx0, gy0, guard)) = guard else {
            for ((m, v), shadow) in self.mean.iter_mut().zip(frame.as_raw()).zip(&in_shadow) {
                if !shadow {
                    *m += rate * (v / g - *m);
                }
            }
            return;
        };
        let (gw, gh) = (guard.width() as usize, guard.height() as usize);
        for (y, (means, values)) in self.mean.chunks_exact_mut(w).zip(frame.as_raw().chunks_exact(w)).enumerate() {
            let guarded = y >= gy0 && y < gy0 + gh;
            for (x, (m, v)) in means.iter_mut().zip(values).enumerate() {
                if in_shadow[y * w + x]
                    || guarded && x >= gx0 && x < gx0 + gw && guard.as_raw()[(y - gy0) * gw + (x - gx0)] != 0
                {
                    continue;
                }
                *m += rate * (v / g - *m);
            }
        }
    }
}

/// Normalised cross-correlation of a 5x5 window of `a` and `b` around pixel `i`.
fn ncc(a: &[f32], b: &[f32], w: usize, h: usize, i: usize) -> f32 {
    const R: usize = 2;
    let (x, y) = (i % w, i / w);
    let (x0, x1, y0, y1) = (x.saturating_sub(R), (x + R).min(w - 1), y.saturating_sub(R), (y + R).min(h - 1));
    let (mut sa, mut sb, mut saa, mut sbb, mut sab, mut n) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for yy in y0..=y1 {
        for xx in x0..=x1 {
            let (p, q) = (a[yy * w + xx], b[yy * w + xx]);
            sa += p;
            sb += q;
            saa += p * p;
            sbb += q * q;
            sab += p * q;
            n += 1.0;
        }
    }
    let cov = sab - sa * sb / n;
    let var = (saa - sa * sa / n) * (sbb - sb * sb / n);
    if var <= 1e-12 { 0.0 } else { cov / var.sqrt() }
}

/// Radius (px) of the morphological clean-up: 1 px per 240 px of the smaller image side.
fn morphology_radius(min_side: usize) -> usize {
    (min_side / 240).max(1)
}

/// Bounding box `(x0, y0, x1, y1)` of the pixels that survive an erosion by a
/// `(2r+1)²` square: only they (dilated back) can survive the opening. Separable running
/// counts, O(pixels) on bytes.
/// Inclusive pixel box `(x0, y0, x1, y1)`.
type PixelBox = (usize, usize, usize, usize);

fn erosion_survivors_bbox(data: &[u8], w: usize, h: usize, r: usize, scratch: &mut ErosionScratch) -> Option<PixelBox> {
    // Windows are clipped at the image border (outside counts as foreground), as imageproc's
    // erosion does.
    let ErosionScratch { horizontal, eroded, row_any, counts } = scratch;
    horizontal.clear();
    horizontal.resize(w * h, false);
    row_any.clear();
    row_any.resize(h, false);
    // Horizontal, by runs: a pixel of the run [s, e) survives when its clipped window lies in
    // the run, i.e. from s + r (s itself at the left border) to before e - r (e at the right).
    for y in 0..h {
        let row = &data[y * w..(y + 1) * w];
        let out = &mut horizontal[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            // Empty stretches 32 bytes at a time (an OR over a vector), most of every row.
            if x + 32 <= w && row[x..x + 32].iter().fold(0u8, |any, &v| any | v) == 0 {
                x += 32;
                continue;
            }
            if row[x] == 0 {
                x += 1;
                continue;
            }
            let s = x;
            while x < w && row[x] != 0 {
                x += 1;
            }
            let lo = if s == 0 { 0 } else { s + r };
            let hi = if x == w { w } else { x.saturating_sub(r) };
            if lo < hi {
                out[lo..hi].fill(true);
                row_any[y] = true;
            }
        }
    }
    // Vertical: a sliding window over rows, per-column counts of horizontal survivors
    // (row-major, so the pass streams through memory). Rows without survivors add nothing,
    // and a window holding one of them erodes every column: both are skipped, so the pass
    // costs what the robots' rows cost.
    let mut bbox: Option<PixelBox> = None;
    eroded.clear();
    eroded.resize(w * h, false);
    counts.clear();
    counts.resize(w, 0);
    let mut nonempty = 0u32;
    let add_row = |counts: &mut [u32], nonempty: &mut u32, y: usize, sign: i32| {
        if !row_any[y] {
            return;
        }
        *nonempty = (*nonempty as i32 + sign) as u32;
        for (c, v) in counts.iter_mut().zip(&horizontal[y * w..(y + 1) * w]) {
            *c = (*c as i32 + sign * i32::from(*v)) as u32;
        }
    };
    for y in 0..r.min(h) {
        add_row(counts, &mut nonempty, y, 1);
    }
    for y in 0..h {
        if y + r < h {
            add_row(counts, &mut nonempty, y + r, 1);
        }
        if y > r {
            add_row(counts, &mut nonempty, y - r - 1, -1);
        }
        let window = ((y + r).min(h - 1) - y.saturating_sub(r) + 1) as u32;
        if nonempty < window {
            continue;
        }
        for x in 0..w {
            if counts[x] == window {
                eroded[y * w + x] = true;
                bbox = Some(match bbox {
                    None => (x, y, x, y),
                    Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
                });
            }
        }
    }
    bbox
}

/// Opening (speckle), closing (gaps), hole filling, and removal of small components, on the
/// part of the image where anything can survive the opening (robots are a small part of a
/// frame: this is what makes the clean-up cheap).
fn clean_up(mask: &[u8], w: usize, h: usize, min_component_fraction: f32, scratch: &mut ErosionScratch) -> GrayImage {
    let r = morphology_radius(w.min(h));
    let bbox = erosion_survivors_bbox(mask, w, h, r, scratch);
    let eroded = &scratch.eroded;
    let Some((x0, y0, x1, y1)) = bbox else {
        return GrayImage::new(w as u32, h as u32);
    };
    // The opening dilates the survivors by r, the closing by 2r more; with one more pixel
    // of margin the crop's edge is background after every step, so no operation sees it.
    let margin = 3 * r + 2;
    let (cx0, cy0) = (x0.saturating_sub(margin), y0.saturating_sub(margin));
    let (cx1, cy1) = ((x1 + margin).min(w - 1), (y1 + margin).min(h - 1));
    let (cw, ch) = (cx1 - cx0 + 1, cy1 - cy0 + 1);
    let survivors = GrayImage::from_fn(cw as u32, ch as u32, |x, y| {
        Luma([if eroded[(cy0 + y as usize) * w + cx0 + x as usize] { 255 } else { 0 }])
    });
    let opened = crate::morphology::dilate_square(&survivors, r);
    let min_area = (min_component_fraction * (w * h) as f32).ceil() as usize;
    let cleaned = close_fill_and_filter(opened, r as u8, min_area);
    let mut out = GrayImage::new(w as u32, h as u32);
    image::imageops::replace(&mut out, &cleaned, cx0 as i64, cy0 as i64);
    out
}

/// The clean-up on a whole image: the obvious version, kept as the reference of the fast one.
#[cfg(test)]
fn clean_up_region(mask: GrayImage, r: u8, min_area: usize) -> GrayImage {
    close_fill_and_filter(crate::morphology::open_square(&mask, usize::from(r)), r, min_area)
}

/// Closing (gaps), hole filling and removal of small components of an opened mask.
/// imageproc's connected components (background 0), but for a single-pixel image, on whose
/// foreground imageproc 0.27 indexes its union-find out of range (found by
/// `constant_frames_never_panic`).
fn components(mask: &GrayImage, connectivity: Connectivity) -> image::ImageBuffer<Luma<u32>, Vec<u32>> {
    if mask.width() * mask.height() == 1 {
        return image::ImageBuffer::from_fn(1, 1, |x, y| Luma([u32::from(mask.get_pixel(x, y).0[0] != 0)]));
    }
    connected_components(mask, connectivity, Luma([0u8]))
}

fn close_fill_and_filter(opened: GrayImage, r: u8, min_area: usize) -> GrayImage {
    let closed = crate::morphology::close_square(&opened, 2 * usize::from(r));
    let (w, h) = closed.dimensions();
    // Holes: background regions not connected to the border.
    let inverted = GrayImage::from_fn(w, h, |x, y| Luma([255 - closed.get_pixel(x, y).0[0]]));
    let labels = components(&inverted, Connectivity::Four);
    let mut touches_border = vec![false; 1];
    let mut mark = |label: u32| {
        let l = label as usize;
        if touches_border.len() <= l {
            touches_border.resize(l + 1, false);
        }
        touches_border[l] = true;
    };
    for x in 0..w {
        mark(labels.get_pixel(x, 0).0[0]);
        mark(labels.get_pixel(x, h - 1).0[0]);
    }
    for y in 0..h {
        mark(labels.get_pixel(0, y).0[0]);
        mark(labels.get_pixel(w - 1, y).0[0]);
    }
    let filled = GrayImage::from_fn(w, h, |x, y| {
        let l = labels.get_pixel(x, y).0[0] as usize;
        let hole = l != 0 && !touches_border.get(l).copied().unwrap_or(false);
        if hole || closed.get_pixel(x, y).0[0] != 0 { Luma([255]) } else { Luma([0]) }
    });
    // Small components.
    let labels = components(&filled, Connectivity::Eight);
    let mut areas: Vec<usize> = Vec::new();
    for l in labels.as_raw() {
        let l = *l as usize;
        if areas.len() <= l {
            areas.resize(l + 1, 0);
        }
        areas[l] += 1;
    }
    GrayImage::from_fn(w, h, |x, y| {
        let l = labels.get_pixel(x, y).0[0] as usize;
        if l != 0 && areas[l] >= min_area { Luma([255]) } else { Luma([0]) }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> LumaImage {
        LumaImage::from_fn(w, h, |x, y| Luma([f(x, y)]))
    }

    fn texture(x: u32, y: u32) -> f32 {
        0.4 + 0.2 * ((x as f32 * 0.37).sin() * (y as f32 * 0.23).cos())
    }

    /// A colour frame of `f`'s RGB (0..1) with a little uniform noise (sigma 0.004), as luma
    /// and 8-bit RGB.
    fn colour_frame(w: u32, h: u32, f: &dyn Fn(u32, u32) -> [f32; 3], seed: u32) -> (LumaImage, ChromaImage) {
        let mut bytes = Vec::with_capacity((w * h * 3) as usize);
        let mut luma = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let n = |c: u32| {
                    let k = (x.wrapping_mul(73_856_093)
                        ^ y.wrapping_mul(19_349_663)
                        ^ (seed * 3 + c).wrapping_mul(83_492_791))
                        % 10_007;
                    0.004 * ((k as f32 / 10_007.0) - 0.5) * 3.46
                };
                let p = f(x, y);
                let v = [p[0] + n(0), p[1] + n(1), p[2] + n(2)].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8);
                luma.push((0.299 * f32::from(v[0]) + 0.587 * f32::from(v[1]) + 0.114 * f32::from(v[2])) / 255.0);
                bytes.extend_from_slice(&v);
            }
        }
        (LumaImage::from_raw(w, h, luma).unwrap(), ChromaImage::from_rgb8(w, h, bytes).unwrap())
    }

    /// `rgb` with its BT.601 luma scaled by `ratio` and its Cb and Cr kept: a shadow as a
    /// decoder that kept the lit colour differences returns it (worked out by hand, apart from
    /// the code under test).
    fn luma_scaled_keeping_cb_cr(rgb: [f32; 3], ratio: f32) -> [f32; 3] {
        let [r, g, b] = rgb;
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        let (cb, cr) = (0.564 * (b - y), 0.713 * (r - y));
        let dark = ratio * y;
        [dark + 1.403 * cr, dark - 0.344 * cb - 0.714 * cr, dark + 1.773 * cb]
    }

    /// The share of foreground in the silhouette's 20x25 patch at columns `x0..x0 + 20`, rows
    /// 20..45 (where the colour tests put their objects).
    fn patch_fraction(s: &Silhouette, x0: u32) -> f32 {
        let n = (20..45)
            .flat_map(|y| (x0..x0 + 20).map(move |x| (x, y)))
            .filter(|&(x, y)| s.mask.get_pixel(x, y).0[0] != 0)
            .count();
        n as f32 / 500.0
    }

    fn noisy(base: &LumaImage, seed: u32, sigma: f32) -> LumaImage {
        image(base.width(), base.height(), |x, y| {
            let h = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663) ^ seed.wrapping_mul(83_492_791)) % 10_007;
            base.get_pixel(x, y).0[0] + sigma * ((h as f32 / 10_007.0) - 0.5) * 3.46
        })
    }

    #[test]
    fn chroma_noise_is_measured_through_the_quantisation() {
        // Per pixel a true chromaticity off the integer grid, twelve frames truncated to
        // integers as `ChromaImage` does, deviations from the per-pixel median of the integers;
        // a twentieth of the values are a robot's. The median absolute deviation gives 1.48 or
        // 2.97 for every sigma from 0.9 to 1.9; the estimate follows sigma.
        for sigma in [0.9f32, 1.2, 1.5, 1.9, 3.0] {
            let mut histogram = [0u64; 256];
            for p in 0..4000u64 {
                let base = 80.0 + (p % 97) as f32 / 97.0;
                let values: Vec<f32> = (0..12u64)
                    .map(|k| {
                        let (z, _) = fixtures::noise::gaussian_pair(7, 3, p, k, 0);
                        let robot = (p * 12 + k) % 20 == 0;
                        if robot { 140.0 } else { (base + sigma * z).floor() }
                    })
                    .collect();
                let mut sorted = values.clone();
                sorted.sort_by(f32::total_cmp);
                let median = sorted[6];
                for v in &values {
                    histogram[(v - median).abs() as usize] += 1;
                }
            }
            let estimate = quantised_noise_sigma(&histogram);
            assert!((estimate / sigma - 1.0).abs() < 0.15, "sigma {sigma}: estimated {estimate}");
        }
    }

    #[test]
    fn the_block_scan_skips_no_pixel_over_the_weak_level() {
        // A noisier frame than the training's, on an image whose size is no multiple of the
        // scan block: many pixels sit near the weak level, isolated or in small groups. Every
        // pixel the plain per-pixel test finds over that level must be among the unexplained.
        let base = image(97, 51, texture);
        let frames: Vec<LumaImage> = (0..8).map(|i| noisy(&base, i, 0.01)).collect();
        let refs: Vec<&LumaImage> = frames.iter().collect();
        let model = BackgroundModel::train(&refs, BackgroundParams::default()).unwrap();
        let frame = noisy(&base, 1234, 0.014);
        let mut scratch = SegmentScratch::default();
        let silhouette = model.segment_colour(&frame, None, &mut scratch).unwrap();
        let inv_g = 1.0 / silhouette.gain;
        let over: Vec<u32> = (0..frame.as_raw().len())
            .filter(|&i| {
                (frame.as_raw()[i] - scratch.expected[i]).abs() * model.inv_sigma[i] * inv_g
                    > model.params.weak_threshold_sigmas
            })
            .map(|i| i as u32)
            .collect();
        assert!(over.len() > 20, "only {} pixels over the weak level", over.len());
        let unexplained: std::collections::HashSet<u32> = silhouette.unexplained.iter().copied().collect();
        let missed = over.iter().filter(|i| !unexplained.contains(i)).count();
        assert_eq!(missed, 0, "{missed} of {} pixels over the weak level skipped", over.len());
    }

    #[test]
    fn noise_is_measured_through_a_codecs_quantisation() {
        // Gaussian noise on a frame, both frames rounded to whole grey levels as a codec
        // leaves them, a fiftieth of the pixels changed by a robot: the estimate follows
        // sigma down to a grey level, where the median absolute deviation is 0 or 1 level.
        for sigma_levels in [0.8f32, 1.5, 2.5, 4.0] {
            let frame = |k: u64| -> Vec<f32> {
                (0..20_000u64)
                    .map(|p| {
                        let (z, _) = fixtures::noise::gaussian_pair(3, 9, p, k, 0);
                        let robot = k == 1 && p % 50 == 0;
                        let level = if robot { 200.0 } else { 100.0 + (p % 7) as f32 + sigma_levels * z };
                        level.round() / 255.0
                    })
                    .collect()
            };
            let estimate = noise_from_pair(&frame(0), &frame(1)) * 255.0;
            // Rounding itself adds a twelfth of a level squared.
            let quantised = (sigma_levels * sigma_levels + 1.0 / 12.0).sqrt();
            assert!((estimate / quantised - 1.0).abs() < 0.15, "sigma {sigma_levels}: estimated {estimate}");
        }
    }

    #[test]
    fn scattered_changes_are_static_and_a_patch_or_a_growing_change_is_not() {
        let (w, h) = (80usize, 60usize);
        let params = BackgroundParams::default();
        let reference = vec![0.5f32; w * h];
        let change = |frame: &[f32]| frame_change(frame, &reference, w, 0.02);
        // Artefacts: every 7th pixel far off, never three in a row.
        let speckled: Vec<f32> = (0..w * h).map(|i| if i % 7 == 0 { 0.9 } else { 0.5 }).collect();
        let speckles = change(&speckled);
        assert_eq!(speckles.coherent, 0);
        assert!(is_static(speckles, speckles, w * h, &params));
        // A 6x6 patch: its inner 4x4 survives the erosion, 16 pixels of 4800, over 0.1 %.
        let mut patch = reference.clone();
        for y in 20..26 {
            for x in 30..36 {
                patch[y * w + x] = 0.7;
            }
        }
        assert_eq!(change(&patch).coherent, 16);
        assert!(!is_static(change(&patch), speckles, w * h, &params));
        // Thin changes that grow (a slow robot's outline): each survives the erosion nowhere,
        // but there are ever more of them than in the first pair.
        let outline = |width: usize| -> Vec<f32> {
            (0..w * h).map(|i| if i % w >= 10 && i % w < 10 + width && (i / w) % 2 == 0 { 0.8 } else { 0.5 }).collect()
        };
        let first = change(&outline(1));
        assert!(is_static(first, first, w * h, &params));
        assert_eq!(change(&outline(3)).coherent, 0);
        assert!(!is_static(change(&outline(3)), first, w * h, &params));
        // Below the noise level nothing counts.
        let faint: Vec<f32> = reference.iter().map(|v| v + 0.01).collect();
        assert_eq!(change(&faint), FrameChange { changed: 0, coherent: 0 });
    }

    #[test]
    fn gain_ignores_a_minority_of_changed_pixels() {
        let reference: Vec<f32> = (0..10_000).map(|i| 0.2 + (i % 17) as f32 * 0.03).collect();
        let mut frame: Vec<f32> = reference.iter().map(|v| v * 1.25).collect();
        for v in frame.iter_mut().take(2_000) {
            *v = 0.95;
        }
        assert!((gain(&frame, &reference) - 1.25).abs() < 1e-3);
    }

    #[test]
    fn empty_start_is_detected_and_a_square_is_found_under_a_gain_change() {
        let base = image(96, 72, texture);
        let frames: Vec<LumaImage> = (0..8).map(|i| noisy(&base, i, 0.01)).collect();
        let refs: Vec<&LumaImage> = frames.iter().collect();
        let model = BackgroundModel::train(&refs, BackgroundParams::default()).unwrap();
        assert_eq!(model.training(), TrainingMode::EmptyFrames(8));
        assert!((model.noise_sigma() - 0.01).abs() < 0.003, "noise {}", model.noise_sigma());
        // A bright 20x20 square, with the whole room 25 % brighter.
        let busy = image(96, 72, |x, y| {
            let v = base.get_pixel(x, y).0[0] * 1.25;
            if (30..50).contains(&x) && (20..40).contains(&y) { 0.95 } else { v }
        });
        let s = model.segment(&noisy(&busy, 99, 0.01)).unwrap();
        assert!((s.gain - 1.25).abs() < 0.01);
        let inside = (30..50)
            .flat_map(|x| (20..40).map(move |y| (x, y)))
            .filter(|&(x, y)| s.mask.get_pixel(x, y).0[0] != 0)
            .count();
        let outside = s.mask.as_raw().iter().filter(|v| **v != 0).count() - inside;
        assert!(inside >= 390 && outside <= 10, "inside {inside}/400, outside {outside}");
    }

    #[test]
    fn a_darker_copy_of_the_texture_is_a_shadow() {
        let base = image(96, 72, texture);
        let frames: Vec<LumaImage> = (0..6).map(|i| noisy(&base, i, 0.005)).collect();
        let model = BackgroundModel::train(&frames.iter().collect::<Vec<_>>(), BackgroundParams::default()).unwrap();
        let shadowed = image(96, 72, |x, y| {
            let v = base.get_pixel(x, y).0[0];
            if (10..40).contains(&x) && (10..40).contains(&y) { 0.5 * v } else { v }
        });
        let s = model.segment(&noisy(&shadowed, 50, 0.005)).unwrap();
        // Windows straddling the shadow's edge correlate poorly; the clean-up removes those.
        assert!(s.shadow_pixels > 700, "{} of 900 shadow pixels explained", s.shadow_pixels);
        assert!(s.foreground_fraction < 0.01, "shadow taken as foreground: {}", s.foreground_fraction);
    }

    /// A flat, colourful scene whose texture is too faint for the correlation test: a darker
    /// patch of the same colour is a shadow, a darker patch of another colour is a robot,
    /// and so is a near-black one (its chromaticity is noise).
    #[test]
    fn the_background_colour_decides_where_the_texture_cannot() {
        let (w, h) = (96u32, 72u32);
        let rgb_of = |f: &dyn Fn(u32, u32) -> [f32; 3], seed: u32| colour_frame(w, h, f, seed);
        let floor = |_: u32, _: u32| [0.55, 0.45, 0.30];
        let training: Vec<(LumaImage, ChromaImage)> = (0..8).map(|i| rgb_of(&floor, i)).collect();
        let mut model =
            BackgroundModel::train(&training.iter().map(|t| &t.0).collect::<Vec<_>>(), BackgroundParams::default())
                .unwrap();
        let inside = |x: u32, y: u32, x0: u32| (x0..x0 + 20).contains(&x) && (20..45).contains(&y);
        let scene = |x: u32, y: u32| {
            if inside(x, y, 8) {
                [0.55 * 0.45, 0.45 * 0.45, 0.30 * 0.45] // shadow: the floor at 45 %
            } else if inside(x, y, 38) {
                [0.08, 0.20, 0.30] // a bluish robot, as dark
            } else if inside(x, y, 68) {
                [0.02, 0.015, 0.01] // a near-black robot
            } else {
                floor(x, y)
            }
        };
        let (frame, chroma) = rgb_of(&scene, 99);
        let grey_only = model.segment(&frame).unwrap();
        model.learn_chroma(&training.iter().map(|t| &t.1).collect::<Vec<_>>());
        let mut scratch = SegmentScratch::default();
        let coloured = model.segment_colour(&frame, Some(&chroma), &mut scratch).unwrap();
        // Without colour the flat shadow cannot be told from a robot.
        assert!(patch_fraction(&grey_only, 8) > 0.5, "{}", patch_fraction(&grey_only, 8));
        assert!(patch_fraction(&coloured, 8) < 0.05, "shadow kept as foreground: {}", patch_fraction(&coloured, 8));
        assert!(patch_fraction(&coloured, 38) > 0.9, "robot lost: {}", patch_fraction(&coloured, 38));
        assert!(patch_fraction(&coloured, 68) > 0.9, "black robot lost: {}", patch_fraction(&coloured, 68));

        // A robot whose top face has the floor's luminance in another colour, above a darker
        // face: brightness finds only the dark face, colour grows into the top.
        let camouflaged = |x: u32, y: u32| {
            if (30..60).contains(&x) && (10..30).contains(&y) {
                [0.25, 0.55, 0.60] // luma 0.466 against the floor's 0.463
            } else if (30..60).contains(&x) && (30..50).contains(&y) {
                [0.08, 0.20, 0.30]
            } else {
                floor(x, y)
            }
        };
        let (frame, chroma) = rgb_of(&camouflaged, 7);
        let top = |s: &Silhouette| {
            let n = (10..30)
                .flat_map(|y| (30..60).map(move |x| (x, y)))
                .filter(|&(x, y)| s.mask.get_pixel(x, y).0[0] != 0)
                .count();
            n as f32 / 600.0
        };
        let grey = model.segment(&frame).unwrap();
        let colour = model.segment_colour(&frame, Some(&chroma), &mut scratch).unwrap();
        assert!(top(&grey) < 0.3, "luminance alone found the top face: {}", top(&grey));
        // (Its one-pixel outline is left out: 3 of 20 rows and columns' worth, 11 %.)
        assert!(top(&colour) > 0.85, "colour missed the top face: {}", top(&colour));
        // Nothing beyond the robot: the growth stops at the floor's colour.
        let outside = colour
            .mask
            .enumerate_pixels()
            .filter(|(x, y, v)| v.0[0] != 0 && !((29..61).contains(x) && (9..51).contains(y)))
            .count();
        assert!(outside == 0, "{outside} floor pixels taken");
    }

    /// Cb and Cr kept over a darker luma: the lit colour at the same luma, grey at any luma,
    /// and a darker pixel further from grey along the colour's own hue (BT.601 round trip).
    #[test]
    fn kept_colour_differences_move_a_darkened_colour_away_from_grey() {
        for rg in [[108u8, 88u8], [60, 100], [85, 85], [140, 60]] {
            let same = kept_colour_differences(rg, 0.5, 0.5);
            assert!(
                (same[0] - f32::from(rg[0])).abs() < 0.01 && (same[1] - f32::from(rg[1])).abs() < 0.01,
                "{rg:?} {same:?}"
            );
        }
        let grey = kept_colour_differences([85, 85], 0.6, 0.2);
        assert!((grey[0] - 85.0).abs() < 0.5 && (grey[1] - 85.0).abs() < 0.5, "{grey:?}");
        // An orange floor (0.55, 0.45, 0.30) at 45 %: decoded by hand from its Y, Cb, Cr.
        let floor = [0.55f32, 0.45, 0.30];
        let y = 0.299 * floor[0] + 0.587 * floor[1] + 0.114 * floor[2];
        let rgb = luma_scaled_keeping_cb_cr(floor, 0.45);
        let sum: f32 = rgb.iter().sum();
        let lit_rg = ispace_core::chromaticity(140, 115, 77);
        let kept = kept_colour_differences(lit_rg, y, 0.45 * y);
        // The lit chromaticity is in whole units; darkening to 45 % magnifies that rounding
        // about 2.4 times.
        assert!(
            (kept[0] - 255.0 * rgb[0] / sum).abs() < 3.0 && (kept[1] - 255.0 * rgb[1] / sum).abs() < 3.0,
            "{kept:?}"
        );
        let off = |p: [f32; 2]| (p[0] - 85.0).hypot(p[1] - 85.0);
        let lit = [f32::from(lit_rg[0]), f32::from(lit_rg[1])];
        assert!(off(kept) > 2.0 * off(lit), "{kept:?} against {lit:?}");
        assert!(distance_to_segment([3.0, -4.0], [0.0, 0.0]) == 7.0);
        assert!((distance_to_segment([5.0, 1.0], [10.0, 0.0]) - 1.0).abs() < 1e-6);
        assert!((distance_to_segment([12.0, 0.0], [10.0, 0.0]) - 2.0).abs() < 1e-6);
        assert!((distance_to_segment([4.0, 1.0], [8.0, 8.0]) - 3.0).abs() < 1e-6);
        // Against a fine search along the segment.
        for (p, q) in [([3.0f32, -2.0f32], [5.0f32, 1.0f32]), ([-1.0, 7.0], [2.0, 9.0]), ([0.5, 0.5], [-3.0, 4.0])] {
            let search = (0..=10_000)
                .map(|k| k as f32 / 10_000.0)
                .map(|t| (p[0] - t * q[0]).abs() + (p[1] - t * q[1]).abs())
                .fold(f32::INFINITY, f32::min);
            assert!((distance_to_segment(p, q) - search).abs() < 1e-3, "{p:?} {q:?}");
        }
    }

    /// A flat floor as a JPEG decoder returns it under a shadow: darker luma, the lit floor's
    /// Cb and Cr. A frame marked as coded that way explains it as a shadow; the same pixels
    /// from a lossless frame stay foreground (there a shadow keeps its chromaticity); a dark
    /// robot of another hue is foreground either way.
    #[test]
    fn a_coarse_colour_shadow_keeps_the_floors_colour_differences() {
        let (w, h) = (96u32, 72u32);
        let floor = |_: u32, _: u32| [0.55, 0.45, 0.30];
        let shadow = luma_scaled_keeping_cb_cr([0.55, 0.45, 0.30], 0.5);
        let inside = |x: u32, y: u32, x0: u32| (x0..x0 + 20).contains(&x) && (20..45).contains(&y);
        let scene = |x: u32, y: u32| {
            if inside(x, y, 8) {
                shadow
            } else if inside(x, y, 50) {
                [0.10, 0.24, 0.34] // a bluish robot, as dark
            } else {
                floor(x, y)
            }
        };
        let training: Vec<(LumaImage, ChromaImage)> = (0..8).map(|i| colour_frame(w, h, &floor, i)).collect();
        let mut model =
            BackgroundModel::train(&training.iter().map(|t| &t.0).collect::<Vec<_>>(), BackgroundParams::default())
                .unwrap();
        model.learn_chroma(&training.iter().map(|t| &t.1).collect::<Vec<_>>());
        let (frame, lossless) = colour_frame(w, h, &scene, 99);
        let coded = lossless.clone().with_coarse_colour();
        let mut scratch = SegmentScratch::default();
        let plain = model.segment_colour(&frame, Some(&lossless), &mut scratch).unwrap();
        assert!(
            patch_fraction(&plain, 8) > 0.5,
            "lossless: the hue shift explained as a shadow: {}",
            patch_fraction(&plain, 8)
        );
        let jpeg = model.segment_colour(&frame, Some(&coded), &mut scratch).unwrap();
        assert!(patch_fraction(&jpeg, 8) < 0.05, "coded shadow kept as foreground: {}", patch_fraction(&jpeg, 8));
        assert!(patch_fraction(&jpeg, 50) > 0.9, "robot lost: {}", patch_fraction(&jpeg, 50));
        assert!(patch_fraction(&plain, 50) > 0.9, "robot lost: {}", patch_fraction(&plain, 50));
    }

    /// The expected background from the folded coefficients equals the direct formula
    /// `g (M + P(A / g - M))`, before and after slow updates move the mean.
    #[test]
    fn the_expected_background_folds_the_centring_into_the_coefficients() {
        let base = image(96, 72, texture);
        // Frames under a moving light: the basis has something to hold.
        let lit = |k: u32| {
            let frame = noisy(&base, k, 0.005);
            let s = 0.8 + 0.05 * k as f32;
            image(96, 72, |x, y| frame.get_pixel(x, y).0[0] * (s + 0.002 * k as f32 * x as f32 / 96.0))
        };
        let frames: Vec<LumaImage> = (0..8).map(lit).collect();
        let mut model =
            BackgroundModel::train(&frames.iter().collect::<Vec<_>>(), BackgroundParams::default()).unwrap();
        let mut scratch = SegmentScratch::default();
        for k in 0..12 {
            let frame = lit(50 + k);
            let g = model.expected_into(&frame, &mut scratch);
            let basis = model.basis.as_ref().unwrap();
            let centred: Vec<f32> = frame.as_raw().iter().zip(&model.mean).map(|(v, m)| v / g - m).collect();
            let mut projected = vec![0.0; centred.len()];
            basis.project(&centred, 72, 96, &mut projected);
            let worst = scratch
                .expected
                .iter()
                .zip(model.mean.iter().zip(&projected))
                .map(|(e, (m, p))| (e - g * (m + p)).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 2e-6, "frame {k}: {worst}");
            let s = model.segment(&frame).unwrap();
            model.update(&frame, &s);
        }
    }

    #[test]
    fn the_slow_update_does_not_learn_a_shadow() {
        let base = image(96, 72, texture);
        let frames: Vec<LumaImage> = (0..6).map(|i| noisy(&base, i, 0.005)).collect();
        let mut model =
            BackgroundModel::train(&frames.iter().collect::<Vec<_>>(), BackgroundParams::default()).unwrap();
        let shadowed = image(96, 72, |x, y| {
            let v = base.get_pixel(x, y).0[0];
            if (10..40).contains(&x) && (10..40).contains(&y) { 0.5 * v } else { v }
        });
        for k in 0..200 {
            let frame = noisy(&shadowed, 100 + k, 0.005);
            let s = model.segment(&frame).unwrap();
            model.update(&frame, &s);
        }
        // The shadow leaves: the floor under it is background again, not foreground.
        let s = model.segment(&noisy(&base, 999, 0.005)).unwrap();
        assert!(s.foreground_fraction < 0.01, "the shadow was learnt: {} foreground", s.foreground_fraction);
    }

    #[test]
    fn robust_training_when_something_moves_from_the_first_frame() {
        let base = image(96, 72, texture);
        let frames: Vec<LumaImage> = (0..15)
            .map(|i| {
                let x0 = 5 * i;
                let moving = image(96, 72, |x, y| {
                    if (x0..x0 + 10).contains(&x) && (30..40).contains(&y) { 0.9 } else { base.get_pixel(x, y).0[0] }
                });
                noisy(&moving, i, 0.01)
            })
            .collect();
        let model = BackgroundModel::train(&frames.iter().collect::<Vec<_>>(), BackgroundParams::default()).unwrap();
        assert_eq!(model.training(), TrainingMode::Robust(15));
        // The empty room is background everywhere: the moving square was not learnt.
        let s = model.segment(&noisy(&base, 77, 0.01)).unwrap();
        assert!(s.foreground_fraction < 0.002, "{}", s.foreground_fraction);
    }

    #[test]
    fn a_single_pixel_frame_is_segmented() {
        // The case the property test below found: imageproc's labelling of a 1x1 foreground.
        let model = BackgroundModel::train(&[&image(1, 1, |_, _| 0.0)], BackgroundParams::default()).unwrap();
        let silhouette = model.segment(&image(1, 1, |_, _| 0.21)).unwrap();
        assert!(silhouette.foreground_fraction <= 1.0);
    }

    proptest::proptest! {
        /// Constant frames (a covered lens, lights off, a blank mask stream, a saturated
        /// sensor) train a model and segment without a panic, whatever the value, size, method
        /// or frame count, with a finite gain and a foreground fraction in [0, 1].
        #[test]
        fn constant_frames_never_panic(
            values in proptest::collection::vec(0.0f32..=1.0, 1..14),
            probe in 0.0f32..=1.0,
            width in 1u32..40,
            height in 1u32..30,
            method in 0usize..3,
        ) {
            let method = BackgroundMethod::ALL[method];
            let frames: Vec<LumaImage> = values.iter().map(|&v| image(width, height, |_, _| v)).collect();
            let refs: Vec<&LumaImage> = frames.iter().collect();
            let model = BackgroundModel::train(&refs, BackgroundParams::default().with_method(method)).unwrap();
            let silhouette = model.segment(&image(width, height, |_, _| probe)).unwrap();
            proptest::prop_assert!(silhouette.gain.is_finite());
            proptest::prop_assert!((0.0..=1.0).contains(&silhouette.foreground_fraction));
            let chroma = ChromaImage::from_rgb8(width, height, vec![(probe * 255.0) as u8; (width * height * 3) as usize]);
            let mut model = model;
            if let Some(chroma) = &chroma {
                model.learn_chroma(&[chroma]);
            }
            let mut scratch = SegmentScratch::default();
            let frame = image(width, height, |_, _| probe);
            let silhouette = model.segment_colour(&frame, chroma.as_ref(), &mut scratch).unwrap();
            model.update(&frame, &silhouette);
        }
    }

    proptest::proptest! {
        #[test]
        fn temporal_medians_are_the_per_pixel_medians(
            values in proptest::collection::vec(proptest::collection::vec(0.0f32..1.0, 37), 1..70)
        ) {
            let medians = temporal_medians(&values, 37);
            for (p, &m) in medians.iter().enumerate() {
                let mut column: Vec<f32> = values.iter().map(|f| f[p]).collect();
                proptest::prop_assert_eq!(m, median(&mut column).unwrap());
            }
        }
    }

    proptest::proptest! {
        /// The lane-wise transposition sort gives every pixel the median a sort of its own
        /// values gives, for any frame count and a pixel count off the lane width.
        #[test]
        fn chroma_medians_equal_a_per_pixel_sort(frames in 1usize..16, width in 1u32..150, seed in 0u64..1000) {
            let height = 3;
            let images: Vec<ChromaImage> = (0..frames)
                .map(|k| {
                    let rgb = (0..width * height * 3)
                        .map(|i| (fixtures::noise::hash4(seed, k as u64, u64::from(i), 0, 0) % 256) as u8)
                        .collect();
                    ChromaImage::from_rgb8(width, height, rgb).unwrap()
                })
                .collect();
            let refs: Vec<&ChromaImage> = images.iter().collect();
            let refs: Vec<&&ChromaImage> = refs.iter().collect();
            let pixels = (width * height) as usize;
            let medians = chroma_medians(&refs, pixels);
            proptest::prop_assert_eq!(medians.len(), pixels);
            for (p, m) in medians.iter().enumerate() {
                for (channel, median) in m.iter().enumerate() {
                    let mut values: Vec<u8> = images.iter().map(|f| f.rg(p)[channel]).collect();
                    values.sort_unstable();
                    proptest::prop_assert_eq!(*median, values[frames / 2]);
                }
            }
        }

        /// The cropped clean-up equals the whole-image one (its slow twin) on random blobs,
        /// holes and speckle.
        #[test]
        fn cropped_clean_up_equals_the_whole_image_one(
            blobs in proptest::collection::vec((0u32..150, 0u32..110, 1u32..40, 1u32..30), 0..5),
            holes in proptest::collection::vec((0u32..150, 0u32..110, 1u32..6), 0..4),
            speckle in proptest::collection::vec((0u32..160, 0u32..120), 0..60),
        ) {
            let mut mask = GrayImage::new(160, 120);
            for (x, y, w, h) in blobs {
                for yy in y..(y + h).min(120) {
                    for xx in x..(x + w).min(160) {
                        mask.put_pixel(xx, yy, Luma([255]));
                    }
                }
            }
            for (x, y, s) in holes {
                for yy in y..(y + s).min(120) {
                    for xx in x..(x + s).min(160) {
                        mask.put_pixel(xx, yy, Luma([0]));
                    }
                }
            }
            for (x, y) in speckle {
                mask.put_pixel(x, y, Luma([255]));
            }
            let min_area = (4e-4f32 * 160.0 * 120.0).ceil() as usize;
            let whole = clean_up_region(mask.clone(), morphology_radius(120) as u8, min_area);
            let cropped = clean_up(mask.as_raw(), 160, 120, 4e-4, &mut ErosionScratch::default());
            let differing = cropped.as_raw().iter().zip(whole.as_raw()).filter(|(a, b)| a != b).count();
            proptest::prop_assert!(differing == 0, "{} pixels differ", differing);
        }
    }

    #[test]
    fn training_frames_lead_then_spread() {
        assert_eq!(training_indices(5), vec![0, 1, 2, 3, 4]);
        let long = training_indices(1000);
        assert_eq!(long.len(), MAX_TRAINING_FRAMES);
        assert_eq!(&long[..LEADING_TRAINING_FRAMES], &(0..LEADING_TRAINING_FRAMES).collect::<Vec<_>>()[..]);
        assert!(long.windows(2).all(|w| w[0] < w[1]) && *long.last().unwrap() > 900);
    }

    #[test]
    fn frozen_and_mismatched_frames() {
        let base = image(32, 24, texture);
        assert!(is_frozen(base.as_raw(), base.as_raw(), 0.01));
        assert!(!is_frozen(base.as_raw(), noisy(&base, 3, 0.01).as_raw(), 0.01));
        let model = BackgroundModel::train(&[&base], BackgroundParams::default()).unwrap();
        assert!(matches!(model.segment(&image(31, 24, texture)), Err(BackgroundError::SizeMismatch { .. })));
        assert_eq!(BackgroundModel::train(&[], BackgroundParams::default()).err(), Some(BackgroundError::NoFrames));
    }
}
