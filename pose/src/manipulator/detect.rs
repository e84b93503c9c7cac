//! Sticker detection in colour images (seed 002, "Marker detection"): per-marker RGB
//! thresholds (the paper's Table 3 by default), binarisation, noise elimination (a
//! morphological opening), hole filling, dilation, then the centroid of the sticker's region.
//!
//! Beyond the paper, which takes "the" region: every connected region is a candidate, and a
//! candidate must look like a sticker (its area near the expected one when the sticker size is
//! known, an ellipse-like fill, a bounded aspect ratio) so that a cable or a poster of the same
//! colour is not taken. Several sticker-like regions are reported as ambiguous, none as
//! missing; the caller may settle an ambiguity with a predicted position.

use std::collections::BTreeMap;

use image::{GrayImage, Luma, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::ManipulatorError;

/// An RGB box `[min, max]` per channel, inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RgbRange {
    /// Red range.
    pub r: [u8; 2],
    /// Green range.
    pub g: [u8; 2],
    /// Blue range.
    pub b: [u8; 2],
}

impl RgbRange {
    /// Whether a pixel falls inside.
    pub fn contains(&self, p: [u8; 3]) -> bool {
        (self.r[0]..=self.r[1]).contains(&p[0])
            && (self.g[0]..=self.g[1]).contains(&p[1])
            && (self.b[0]..=self.b[1]).contains(&p[2])
    }

    /// Refuses an empty range.
    pub fn validate(&self, name: &str) -> Result<(), ManipulatorError> {
        if self.r[0] > self.r[1] || self.g[0] > self.g[1] || self.b[0] > self.b[1] {
            return Err(ManipulatorError::BadDescription(format!(
                "colour threshold of {name}: each range must be [min, max]"
            )));
        }
        Ok(())
    }
}

/// The paper's Table 3.
pub fn default_thresholds() -> BTreeMap<String, RgbRange> {
    let range = |r, g, b| RgbRange { r, g, b };
    BTreeMap::from([
        ("B".to_owned(), range([150, 255], [120, 220], [50, 100])),
        ("P".to_owned(), range([70, 160], [170, 255], [47, 120])),
        ("R".to_owned(), range([25, 55], [65, 130], [80, 180])),
        ("S".to_owned(), range([120, 255], [43, 120], [50, 140])),
    ])
}

/// Knobs of the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectParams {
    /// Expected sticker radius in the image (px); `None` when unknown (then size is not
    /// checked).
    pub expected_radius_px: Option<f64>,
    /// A candidate's area must lie within these factors of the expected disc's area.
    pub area_factor: [f64; 2],
    /// Least ratio of the region's area to that of the ellipse with its second moments (1 for
    /// a filled ellipse; a ragged or hollow region scores lower).
    pub min_fill: f64,
    /// Largest ratio of the ellipse's axes (a disc seen at 75 degrees is about 3.9).
    pub max_aspect: f64,
    /// Smallest region kept at all (px), when the sticker size is unknown.
    pub min_area_px: usize,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self { expected_radius_px: None, area_factor: [0.3, 3.0], min_fill: 0.75, max_aspect: 4.0, min_area_px: 12 }
    }
}

/// A connected region that passed the colour test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Blob {
    /// Centroid `[u, v]` (px).
    pub centroid: [f64; 2],
    /// Area (px).
    pub area: usize,
    /// Area over that of the moment ellipse.
    pub fill: f64,
    /// Ratio of the moment ellipse's axes.
    pub aspect: f64,
}

/// What was found for one marker.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "lowercase")]
pub enum MarkerDetection {
    /// Exactly one sticker-like region.
    Found {
        /// It.
        blob: Blob,
    },
    /// No sticker-like region.
    Missing {
        /// How many colour regions were rejected, and why the first was.
        rejected: usize,
        /// Reason.
        reason: String,
    },
    /// Several sticker-like regions.
    Ambiguous {
        /// All of them.
        candidates: Vec<Blob>,
    },
}

impl MarkerDetection {
    /// The centre when found.
    pub fn centre(&self) -> Option<[f64; 2]> {
        match self {
            MarkerDetection::Found { blob } => Some(blob.centroid),
            _ => None,
        }
    }

    /// Settles an ambiguity with a predicted centre: the candidate nearest to it, when it is
    /// within `gate_px` and clearly nearer than the next one (half the distance or less).
    pub fn resolve(&self, predicted: [f64; 2], gate_px: f64) -> Option<[f64; 2]> {
        let candidates = match self {
            MarkerDetection::Found { blob } => std::slice::from_ref(blob),
            MarkerDetection::Ambiguous { candidates } => candidates.as_slice(),
            MarkerDetection::Missing { .. } => return None,
        };
        let dist = |b: &Blob| (b.centroid[0] - predicted[0]).hypot(b.centroid[1] - predicted[1]);
        let mut sorted: Vec<(f64, &Blob)> = candidates.iter().map(|b| (dist(b), b)).collect();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (d0, best) = *sorted.first()?;
        let clear = sorted.get(1).is_none_or(|(d1, _)| d0 <= 0.5 * d1);
        (d0 <= gate_px && clear).then_some(best.centroid)
    }
}

/// The binary image of pixels inside `range`.
pub fn binarise(image: &RgbImage, range: &RgbRange) -> GrayImage {
    GrayImage::from_fn(image.width(), image.height(), |x, y| {
        Luma([if range.contains(image.get_pixel(x, y).0) { 255 } else { 0 }])
    })
}

/// Sets every background pixel not 4-connected to the image border (a hole) to foreground.
pub fn fill_holes(mask: &mut GrayImage) {
    if mask.width() == 0 || mask.height() == 0 {
        return;
    }
    let inverted = GrayImage::from_fn(mask.width(), mask.height(), |x, y| Luma([255 - mask.get_pixel(x, y).0[0]]));
    let labels = connected_components(&inverted, Connectivity::Four, Luma([0u8]));
    let (w, h) = (mask.width(), mask.height());
    let mut touches_border = vec![false; labels.pixels().map(|p| p.0[0] as usize).max().unwrap_or(0) + 1];
    for x in 0..w {
        for y in [0, h - 1] {
            touches_border[labels.get_pixel(x, y).0[0] as usize] = true;
        }
    }
    for y in 0..h {
        for x in [0, w - 1] {
            touches_border[labels.get_pixel(x, y).0[0] as usize] = true;
        }
    }
    for (p, l) in mask.pixels_mut().zip(labels.pixels()) {
        let l = l.0[0] as usize;
        if l != 0 && !touches_border[l] {
            p.0[0] = 255;
        }
    }
}

/// The connected regions of a binary mask with their moments.
pub fn blobs(mask: &GrayImage) -> Vec<Blob> {
    let labels = connected_components(mask, Connectivity::Eight, Luma([0u8]));
    let count = labels.pixels().map(|p| p.0[0] as usize).max().unwrap_or(0);
    // Per label: n, Σx, Σy, Σxx, Σxy, Σyy (about the first pixel, for precision).
    let mut sums = vec![[0.0f64; 6]; count + 1];
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l == 0 {
            continue;
        }
        let (x, y) = (f64::from(x), f64::from(y));
        let s = &mut sums[l];
        s[0] += 1.0;
        s[1] += x;
        s[2] += y;
        s[3] += x * x;
        s[4] += x * y;
        s[5] += y * y;
    }
    sums.iter()
        .skip(1)
        .filter(|s| s[0] > 0.0)
        .map(|s| {
            let n = s[0];
            let (mx, my) = (s[1] / n, s[2] / n);
            // Second moments of the pixels as unit squares (+1/12 per axis).
            let sxx = s[3] / n - mx * mx + 1.0 / 12.0;
            let syy = s[5] / n - my * my + 1.0 / 12.0;
            let sxy = s[4] / n - mx * my;
            let det = (sxx * syy - sxy * sxy).max(1e-12);
            let trace = sxx + syy;
            let disc = (0.25 * trace * trace - det).max(0.0).sqrt();
            let (l1, l2) = (0.5 * trace + disc, (0.5 * trace - disc).max(1e-12));
            Blob {
                centroid: [mx, my],
                area: n as usize,
                fill: n / (4.0 * std::f64::consts::PI * det.sqrt()),
                aspect: (l1 / l2).sqrt(),
            }
        })
        .collect()
}

/// Detects one marker: threshold, opening, hole filling, dilation, regions, sticker test.
///
/// The morphology runs per connected region of the thresholded image, on its bounding box
/// only (it cannot join separate regions except through the final 1 px dilation): a region
/// too small to hold the opening's square cannot survive it and is skipped at once, so the
/// cost follows what is in the thresholds, not the image size.
pub fn detect_marker(image: &RgbImage, range: &RgbRange, params: &DetectParams) -> MarkerDetection {
    if image.width() == 0 || image.height() == 0 {
        return MarkerDetection::Missing { rejected: 0, reason: "empty image".into() };
    }
    let mask = binarise(image, range);
    // Noise elimination: an opening whose radius grows with the sticker (isolated pixels and
    // thin lines go, a sticker keeps its shape).
    let open_radius = params.expected_radius_px.map_or(1, |r| (r / 5.0).clamp(1.0, 3.0) as u8);
    let side = 2 * u32::from(open_radius) + 1;
    let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
    let count = labels.pixels().map(|p| p.0[0] as usize).max().unwrap_or(0);
    // Per label: area and bounding box.
    let mut regions = vec![(0u32, u32::MAX, u32::MAX, 0u32, 0u32); count + 1];
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l != 0 {
            let r = &mut regions[l];
            *r = (r.0 + 1, r.1.min(x), r.2.min(y), r.3.max(x), r.4.max(y));
        }
    }
    let mut found = Vec::new();
    let margin = u32::from(open_radius) + 2;
    for (label, &(area, x0, y0, x1, y1)) in regions.iter().enumerate().skip(1) {
        if area < side * side || x1 + 1 - x0 < side || y1 + 1 - y0 < side {
            continue;
        }
        let (cx0, cy0) = (x0.saturating_sub(margin), y0.saturating_sub(margin));
        let (cx1, cy1) = ((x1 + margin).min(mask.width() - 1), (y1 + margin).min(mask.height() - 1));
        let mut crop = GrayImage::from_fn(cx1 + 1 - cx0, cy1 + 1 - cy0, |x, y| {
            Luma([if labels.get_pixel(x + cx0, y + cy0).0[0] as usize == label { 255 } else { 0 }])
        });
        crop = imageproc::morphology::open(&crop, Norm::LInf, open_radius);
        fill_holes(&mut crop);
        // The paper's dilation: restores the rim the thresholds and the opening nibbled,
        // without moving a symmetric region's centroid.
        crop = imageproc::morphology::dilate(&crop, Norm::LInf, 1);
        for mut blob in blobs(&crop) {
            blob.centroid[0] += f64::from(cx0);
            blob.centroid[1] += f64::from(cy0);
            found.push(blob);
        }
    }
    let mut accepted = Vec::new();
    let mut rejected = 0;
    let mut reason = String::from("no region inside the colour thresholds survives the noise elimination");
    for blob in found {
        let why = sticker_test(&blob, params);
        match why {
            None => accepted.push(blob),
            Some(r) => {
                if rejected == 0 {
                    reason = r;
                }
                rejected += 1;
            }
        }
    }
    match accepted.len() {
        0 => MarkerDetection::Missing { rejected, reason },
        1 => MarkerDetection::Found { blob: accepted[0] },
        _ => MarkerDetection::Ambiguous { candidates: accepted },
    }
}

/// `None` when the region looks like a sticker, else why not.
fn sticker_test(blob: &Blob, params: &DetectParams) -> Option<String> {
    if let Some(r) = params.expected_radius_px {
        // The dilation added about one pixel of rim.
        let expected = std::f64::consts::PI * (r + 1.0) * (r + 1.0);
        let [lo, hi] = params.area_factor;
        if (blob.area as f64) < lo * expected || (blob.area as f64) > hi * expected {
            return Some(format!(
                "region at ({:.0}, {:.0}) has {} px, a sticker about {:.0}",
                blob.centroid[0], blob.centroid[1], blob.area, expected
            ));
        }
    } else if blob.area < params.min_area_px {
        return Some(format!("region at ({:.0}, {:.0}) has only {} px", blob.centroid[0], blob.centroid[1], blob.area));
    }
    if blob.aspect > params.max_aspect {
        return Some(format!(
            "region at ({:.0}, {:.0}) is elongated ({:.1}:1)",
            blob.centroid[0], blob.centroid[1], blob.aspect
        ));
    }
    if blob.fill < params.min_fill {
        return Some(format!(
            "region at ({:.0}, {:.0}) is not disc-like (fill {:.2})",
            blob.centroid[0], blob.centroid[1], blob.fill
        ));
    }
    None
}

/// Detects every named marker (names without thresholds are reported missing).
pub fn detect_markers(
    image: &RgbImage,
    thresholds: &BTreeMap<String, RgbRange>,
    names: &[String],
    expected_radius_px: &[Option<f64>],
) -> BTreeMap<String, MarkerDetection> {
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let detection = match thresholds.get(name) {
                Some(range) => detect_marker(
                    image,
                    range,
                    &DetectParams {
                        expected_radius_px: expected_radius_px.get(i).copied().flatten(),
                        ..DetectParams::default()
                    },
                ),
                None => MarkerDetection::Missing { rejected: 0, reason: format!("no colour threshold for {name}") },
            };
            (name.clone(), detection)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn disc(image: &mut RgbImage, cx: f64, cy: f64, r: f64, colour: [u8; 3]) {
        for y in 0..image.height() {
            for x in 0..image.width() {
                if (f64::from(x) - cx).hypot(f64::from(y) - cy) <= r {
                    image.put_pixel(x, y, Rgb(colour));
                }
            }
        }
    }

    #[test]
    fn finds_a_disc_and_rejects_lookalikes() {
        let mut image = RgbImage::from_pixel(200, 160, Rgb([90, 90, 90]));
        disc(&mut image, 60.3, 70.7, 8.0, [190, 80, 95]); // S
        // Same colour: a big blob, a thin strip, specks.
        disc(&mut image, 150.0, 40.0, 20.0, [190, 80, 95]);
        for x in 20..190 {
            image.put_pixel(x, 140, Rgb([190, 80, 95]));
            image.put_pixel(x, 141, Rgb([190, 80, 95]));
        }
        for (x, y) in [(10, 10), (100, 100), (101, 100)] {
            image.put_pixel(x, y, Rgb([190, 80, 95]));
        }
        // A hole (a highlight) inside the sticker.
        image.put_pixel(60, 71, Rgb([250, 250, 250]));
        let range = default_thresholds()["S"];
        let found =
            detect_marker(&image, &range, &DetectParams { expected_radius_px: Some(8.0), ..DetectParams::default() });
        let c = found.centre().unwrap_or_else(|| panic!("{found:?}"));
        assert!((c[0] - 60.3).hypot(c[1] - 70.7) < 0.3, "{c:?}");
        // Without the size, the big blob is sticker-like too: reported, not picked.
        let unsure = detect_marker(&image, &range, &DetectParams::default());
        assert!(matches!(&unsure, MarkerDetection::Ambiguous { candidates } if candidates.len() == 2), "{unsure:?}");
        assert!(unsure.resolve([62.0, 69.0], 30.0).is_some_and(|c| (c[0] - 60.3).abs() < 0.5));
        assert!(unsure.resolve([105.0, 55.0], 100.0).is_none(), "half way between: not clear");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 48, ..Default::default() })]
        /// Any image, any size (0 included), any sticker size: an answer, never a panic.
        #[test]
        fn arbitrary_images(w in 0u32..40, h in 0u32..40, seed in 0u64..1000, radius in proptest::option::of(0.0f64..30.0)) {
            let image = RgbImage::from_fn(w, h, |x, y| {
                let v = (u64::from(x) * 31 + u64::from(y) * 17 + seed).wrapping_mul(2654435761);
                Rgb([(v >> 3) as u8, (v >> 11) as u8, (v >> 19) as u8])
            });
            for range in default_thresholds().values() {
                let _ = detect_marker(&image, range, &DetectParams { expected_radius_px: radius, ..DetectParams::default() });
            }
        }
    }

    #[test]
    fn a_missing_sticker_is_reported() {
        let image = RgbImage::from_pixel(50, 50, Rgb([90, 90, 90]));
        let d = detect_marker(&image, &default_thresholds()["B"], &DetectParams::default());
        assert!(matches!(d, MarkerDetection::Missing { rejected: 0, .. }));
    }

    #[test]
    fn moments_of_a_filled_disc() {
        let mut mask = GrayImage::new(60, 60);
        for y in 0..60 {
            for x in 0..60 {
                if (f64::from(x) - 30.0).hypot(f64::from(y) - 25.0) <= 12.0 {
                    mask.put_pixel(x, y, Luma([255]));
                }
            }
        }
        let b = blobs(&mask);
        assert_eq!(b.len(), 1);
        assert!((b[0].centroid[0] - 30.0).abs() < 1e-9 && (b[0].centroid[1] - 25.0).abs() < 1e-9);
        assert!((b[0].fill - 1.0).abs() < 0.03 && b[0].aspect < 1.02, "{:?}", b[0]);
    }

    #[test]
    fn fill_holes_leaves_the_outside_alone() {
        let mut mask = GrayImage::new(10, 10);
        for i in 2..8 {
            for j in [2, 7] {
                mask.put_pixel(i, j, Luma([255]));
                mask.put_pixel(j, i, Luma([255]));
            }
        }
        fill_holes(&mut mask);
        assert_eq!(mask.get_pixel(4, 4).0[0], 255);
        assert_eq!(mask.get_pixel(0, 0).0[0], 0);
        assert_eq!(mask.get_pixel(9, 5).0[0], 0);
    }
}
