//! Sticker detection in colour images (seed 002, "Marker detection"): per-marker RGB
//! thresholds (the paper's Table 3 by default), binarisation, noise elimination (a
//! morphological opening), hole filling, dilation, then the centroid of the sticker's region,
//! here weighted by each rim pixel's coverage against its own background (a binary centroid
//! moves by a tenth of a pixel on a shaded link) and given with its standard deviation.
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
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
    /// Standard deviation of the centroid per axis (px) from the pixel noise and the rim
    /// pixels whose coverage is unknown: large for a thin (edge-on) or cluttered sticker.
    pub centroid_sigma_px: f64,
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
    pub fn resolve(&self, predicted: [f64; 2], gate_px: f64) -> Option<Blob> {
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
        (d0 <= gate_px && clear).then_some(*best)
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
    labelled_blobs(mask).1.into_iter().map(|(_, blob)| blob).collect()
}

/// Connected-component labels of a mask (0 = background).
type Labels = image::ImageBuffer<Luma<u32>, Vec<u32>>;

/// How deep (px) the rim band reaches into a region from its edge: the region (thresholded,
/// then dilated by 1 px) holds every mixed pixel of an anti-aliased edge in its outer ring or
/// two; deeper pixels are the sticker's own colour.
const RIM_PX: i64 = 2;

/// The centroid of a sticker region weighted by each rim pixel's coverage, in image
/// coordinates; `None` when the region has too little interior to know its colour.
///
/// A binary region's centroid moves wherever the background behind the rim differs around it
/// (a shaded link, a dark backdrop on one side): a mixed pixel passes the threshold at a
/// coverage that depends on what it is mixed with. Here each rim pixel's coverage is read off
/// the line from its own local background to the sticker's colour (the interior's mean):
/// `a = (p - bg)·(c - bg) / |c - bg|²`, clamped to [0, 1]. The background is whichever pixel
/// outside the region nearby (or the one outward along the ray from the centroid,
/// extrapolated) puts the pixel closest to that line. Where that model does not hold the
/// pixel is read against the rim's mean background instead, and where that fails too it
/// counts as the colour threshold says; both with the variance of a coverage known only to
/// lie in [0, 1]. Each weight sits at the centroid of the part of its pixel the sticker
/// covers ([`covered_offset`]). Also returns the centroid's standard deviation per axis: each
/// rim pixel's coverage variance times its squared distance from the centroid, over the
/// squared area.
fn coverage_centroid(
    image: &RgbImage,
    range: &RgbRange,
    labels: &Labels,
    label: u32,
    origin: (u32, u32),
    centroid: [f64; 2],
) -> Option<([f64; 2], f64)> {
    let (w, h) = (i64::from(labels.width()), i64::from(labels.height()));
    let inside =
        |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && labels.get_pixel(x as u32, y as u32).0[0] == label;
    let index = |x: i64, y: i64| (y * w + x) as usize;
    // The region eroded by RIM_PX (L-infinity).
    let mut interior = vec![true; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            if !inside(x, y) {
                for dy in -RIM_PX..=RIM_PX {
                    for dx in -RIM_PX..=RIM_PX {
                        let (u, v) = (x + dx, y + dy);
                        if u >= 0 && v >= 0 && u < w && v < h {
                            interior[index(u, v)] = false;
                        }
                    }
                }
            }
        }
    }
    let (ox, oy) = (i64::from(origin.0), i64::from(origin.1));
    let colour = |x: i64, y: i64| -> Option<[f64; 3]> {
        let (u, v) = (x + ox, y + oy);
        (u >= 0 && v >= 0 && u < i64::from(image.width()) && v < i64::from(image.height()))
            .then(|| image.get_pixel(u as u32, v as u32).0.map(f64::from))
    };
    let (mut sticker, mut count) = ([0.0; 3], 0usize);
    for y in 0..h {
        for x in 0..w {
            if interior[index(x, y)] && inside(x, y) {
                let c = colour(x, y)?;
                for k in 0..3 {
                    sticker[k] += c[k];
                }
                count += 1;
            }
        }
    }
    if count < 4 {
        return None;
    }
    let sticker = sticker.map(|v| v / count as f64);
    // How far from a rim pixel its background is looked for: three quarters of the
    // sticker's radius (the region's equivalent disc), so that the background of a rim
    // pixel on a link is found on the same link beside the sticker, not only beyond its
    // edge; at least the rim's own width.
    let area = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| inside(x, y)).count();
    let reach = ((0.75 * (area as f64 / std::f64::consts::PI).sqrt()).round() as i64).clamp(RIM_PX, 4 * RIM_PX);
    // The interior's colour scatter: the pixel noise, which says when a rim pixel is not a
    // mix of the sticker and its background (a neighbouring sticker or edge in the rim).
    let mut scatter = 0.0;
    for y in 0..h {
        for x in 0..w {
            if interior[index(x, y)] && inside(x, y) {
                let c = colour(x, y)?;
                scatter += (0..3).map(|k| (c[k] - sticker[k]).powi(2)).sum::<f64>();
            }
        }
    }
    let noise = (scatter / (3 * count) as f64).sqrt();
    let off_line = (4.0 * std::f64::consts::SQRT_2 * noise + 2.0).powi(2);
    let (mx, my) = (centroid[0], centroid[1]);
    // A rim pixel's coverage against its own background (the first pixel outward beyond the
    // region along the ray from the centroid), the coverage's variance and that background.
    // `None` where the mixing model does not hold (no background in reach, too little
    // contrast, a colour off the line between the two: a neighbouring sticker or an edge of
    // the scene in the rim).
    let rim_coverage = |p: [f64; 3], x: i64, y: i64| -> Option<(f64, f64, [f64; 3])> {
        let (dx, dy) = (x as f64 - mx, y as f64 - my);
        let len = dx.hypot(dy);
        if len <= 0.5 {
            return None;
        }
        let (ux, uy) = (dx / len, dy / len);
        let mut t = 0.5;
        let outward = loop {
            let (u, v) = ((x as f64 + ux * t).round() as i64, (y as f64 + uy * t).round() as i64);
            if !inside(u, v) {
                break Some((u, v));
            }
            t += 0.5;
            if t >= 4.0 * RIM_PX as f64 {
                break None;
            }
        };
        // Candidates: the pixel outward along the ray, that background extrapolated along
        // the ray, and every pixel outside the region within `reach`; the one that explains
        // the pixel best. A link's edge running under the rim leaves the first pixel
        // outward on the other side of it, and a cylinder's shading falls off fastest at
        // its edge, so the pixel outward is darker than the one under the rim; the same
        // link beside the sticker has its colour.
        let near = (-reach..=reach)
            .flat_map(|dy| (-reach..=reach).map(move |dx| (x + dx, y + dy)))
            .filter(|&(u, v)| !inside(u, v));
        let extrapolated = outward.and_then(|(u1, v1)| {
            let (u2, v2) = ((x as f64 + ux * (t + 1.0)).round() as i64, (y as f64 + uy * (t + 1.0)).round() as i64);
            if inside(u2, v2) || (u2, v2) == (u1, v1) {
                return None;
            }
            let (b1, b2) = (colour(u1, v1)?, colour(u2, v2)?);
            let near_d = ((u1 - x) as f64).hypot((v1 - y) as f64);
            let far_d = ((u2 - u1) as f64).hypot((v2 - v1) as f64);
            Some(std::array::from_fn::<f64, 3, _>(|k| b1[k] + (b1[k] - b2[k]) * near_d / far_d))
        });
        let candidates = outward.into_iter().chain(near).filter_map(|(u, v)| colour(u, v)).chain(extrapolated);
        let mut best: Option<(f64, f64, f64, [f64; 3])> = None;
        for background in candidates {
            if let Some((a, contrast, residual)) = mix_coverage(p, background, sticker, off_line)
                && best.is_none_or(|b| residual < b.2)
            {
                best = Some((a, contrast, residual, background));
            }
        }
        let (a, contrast, _, background) = best?;
        // The coverage's variance: the pixel's and the background's noise along the line.
        Some((a, 2.0 * noise * noise / contrast, background))
    };
    // The rim's pixels with their coverage where their own background explains them; the
    // others are tried against the rim's mean background, and last counted as the threshold
    // says (a coverage known only to lie in [0, 1]).
    let mut pixels = Vec::new();
    let (mut mean_bg, mut backgrounds) = ([0.0; 3], 0usize);
    let (mut sa, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in 0..h {
        for x in 0..w {
            if !inside(x, y) {
                continue;
            }
            if interior[index(x, y)] {
                sa += 1.0;
                sx += x as f64;
                sy += y as f64;
                continue;
            }
            let Some(p) = colour(x, y) else { continue };
            let found = rim_coverage(p, x, y);
            if let Some((_, _, bg)) = found {
                for k in 0..3 {
                    mean_bg[k] += bg[k];
                }
                backgrounds += 1;
            }
            pixels.push((x, y, p, found.map(|(a, v, _)| (a, v))));
        }
    }
    let mean_bg = mean_bg.map(|v| v / backgrounds.max(1) as f64);
    let mut rim = Vec::with_capacity(pixels.len());
    for (x, y, p, found) in pixels {
        let (a, variance) = found
            .or_else(|| {
                let (a, _, _) = mix_coverage(p, mean_bg, sticker, off_line).filter(|_| backgrounds > 0)?;
                Some((a, 1.0 / 12.0))
            })
            .unwrap_or((if range.contains(p.map(|v| v as u8)) { 1.0 } else { 0.0 }, 1.0 / 12.0));
        rim.push((x as f64, y as f64, a, variance));
        sa += a;
        sx += a * x as f64;
        sy += a * y as f64;
    }
    if sa <= 0.0 {
        return None;
    }
    let (cx, cy) = (sx / sa, sy / sa);
    // A mixed pixel's covered part does not sit at the pixel's centre but on the sticker's
    // side of it: with the edge's normal from the region's second moments (an ellipse's
    // normal at x is along its inverse moment matrix times x - c), each rim pixel's weight
    // moves to the centroid of the part of it the sticker covers. Without this the centroid
    // is that of the pixelated disc, 0.005-0.01 px from the disc's own.
    let (mut mxx, mut mxy, mut myy) = (0.0, 0.0, 0.0);
    let mut moment = |x: f64, y: f64, w: f64| {
        mxx += w * (x - cx) * (x - cx);
        mxy += w * (x - cx) * (y - cy);
        myy += w * (y - cy) * (y - cy);
    };
    for y in 0..h {
        for x in 0..w {
            if interior[index(x, y)] && inside(x, y) {
                moment(x as f64, y as f64, 1.0);
            }
        }
    }
    for &(x, y, a, _) in &rim {
        moment(x, y, a);
    }
    let (mxx, mxy, myy) = (mxx / sa + 1.0 / 12.0, mxy / sa, myy / sa + 1.0 / 12.0);
    let det = mxx * myy - mxy * mxy;
    let (mut qx, mut qy) = (cx, cy);
    if det > 1e-12 {
        let (mut dx, mut dy) = (0.0, 0.0);
        for &(x, y, a, _) in &rim {
            if a <= 0.0 || a >= 1.0 {
                continue;
            }
            // Inverse moment matrix times (x - c): the outward normal.
            let (rx, ry) = (x - cx, y - cy);
            let (gx, gy) = (myy * rx - mxy * ry, mxx * ry - mxy * rx);
            let norm = gx.hypot(gy);
            if norm <= 0.0 {
                continue;
            }
            let (nx, ny) = (gx / norm, gy / norm);
            let along = covered_offset([nx, ny], a);
            dx += a * along * nx;
            dy += a * along * ny;
        }
        (qx, qy) = (cx + dx / sa, cy + dy / sa);
    }
    let variance: f64 =
        rim.iter().map(|&(x, y, _, v)| v * 0.5 * ((x - cx).powi(2) + (y - cy).powi(2))).sum::<f64>() / (sa * sa);
    Some(([qx + ox as f64, qy + oy as f64], variance.sqrt()))
}

/// Where the covered part of a pixel lies: a straight edge with outward unit normal `n`
/// covering the fraction `a` of the pixel (the unit square about its centre) leaves the
/// covered part's centroid at this distance along `n` from the pixel's centre (negative:
/// inwards). The edge's offset `s = n·q` of a point `q` uniform in the square has a
/// trapezoidal density (the sum of two uniforms of widths |n_x| and |n_y|); the edge sits
/// where its distribution reaches `a`, and the answer is the mean of `s` below it.
fn covered_offset(n: [f64; 2], a: f64) -> f64 {
    let a = a.clamp(0.0, 1.0);
    let (big, small) = if n[0].abs() >= n[1].abs() { (n[0].abs(), n[1].abs()) } else { (n[1].abs(), n[0].abs()) };
    if big <= 0.0 || a <= 0.0 {
        return 0.0;
    }
    let (h, k) = (0.5 * (big + small), 0.5 * (big - small));
    if small < 1e-9 {
        // A uniform of width `big`: the covered part is the inner `a` of it.
        return -0.5 * big * (1.0 - a);
    }
    let ab = big * small;
    // The mean of s over s <= d, times the probability: the first moment up to d.
    let low = |d: f64| (d * d * d / 3.0 + h * d * d / 2.0 - h * h * h / 6.0) / ab;
    let corner = small / (2.0 * big);
    let moment = if a <= corner {
        low(-h + (2.0 * ab * a).sqrt())
    } else if a >= 1.0 - corner {
        let d = h - (2.0 * ab * (1.0 - a)).sqrt();
        low(-k) + ((h * d * d / 2.0 - d * d * d / 3.0) - (h * k * k / 2.0 - k * k * k / 3.0)) / ab
    } else {
        let d = big * (a - 0.5);
        low(-k) + (d * d - k * k) / (2.0 * big)
    };
    moment / a
}

/// A pixel `p` as a mix of a sticker's colour and a background: its coverage (the position
/// along the line from `background` to `sticker`, clamped to [0, 1]), the squared contrast
/// and the squared distance from the line; `None` with too little contrast (10 levels) or a
/// colour farther than `off_line` (squared) from the line.
fn mix_coverage(p: [f64; 3], background: [f64; 3], sticker: [f64; 3], off_line: f64) -> Option<(f64, f64, f64)> {
    let d: [f64; 3] = std::array::from_fn(|k| sticker[k] - background[k]);
    let contrast = d.iter().map(|v| v * v).sum::<f64>();
    if contrast < 100.0 {
        return None;
    }
    let a = (0..3).map(|k| (p[k] - background[k]) * d[k]).sum::<f64>() / contrast;
    let residual = (0..3).map(|k| (p[k] - background[k] - a * d[k]).powi(2)).sum::<f64>();
    (residual <= off_line).then_some((a.clamp(0.0, 1.0), contrast, residual))
}

/// The connected regions of a binary mask with their labels and moments.
fn labelled_blobs(mask: &GrayImage) -> (Labels, Vec<(u32, Blob)>) {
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
    let blobs = sums
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, s)| s[0] > 0.0)
        .map(|(label, s)| {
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
            // The rim pixels of a binary region (its perimeter, Ramanujan's for the moment
            // ellipse of semi-axes 2 sqrt(l)), each of a coverage known only to lie in [0, 1]
            // (variance 1/12), at a mean squared distance of 2 trace from the centroid.
            let (a, b) = (2.0 * l1.sqrt(), 2.0 * l2.sqrt());
            let perimeter = std::f64::consts::PI * (3.0 * (a + b) - ((3.0 * a + b) * (a + 3.0 * b)).sqrt());
            let blob = Blob {
                centroid: [mx, my],
                area: n as usize,
                fill: n / (4.0 * std::f64::consts::PI * det.sqrt()),
                aspect: (l1 / l2).sqrt(),
                centroid_sigma_px: (perimeter * trace / 12.0).sqrt() / n,
            };
            (label as u32, blob)
        })
        .collect();
    (labels, blobs)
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
        // The opening decides what survives; the region keeps the component's own pixels
        // near what survived (the opening's square nibbles the ends of a sticker seen at a
        // slant, unevenly when it is tilted: up to a quarter of a pixel of centroid), so only
        // thin parts farther from the opened shape than the square's size are cut.
        let opened = imageproc::morphology::open(&crop, Norm::LInf, open_radius);
        let reach = imageproc::morphology::dilate(&opened, Norm::LInf, 2 * open_radius);
        for (p, r) in crop.pixels_mut().zip(reach.pixels()) {
            p.0[0] = p.0[0].min(r.0[0]);
        }
        fill_holes(&mut crop);
        // The paper's dilation: restores the rim the thresholds and the opening nibbled,
        // without moving a symmetric region's centroid.
        crop = imageproc::morphology::dilate(&crop, Norm::LInf, 1);
        let (labels, parts) = labelled_blobs(&crop);
        for (label, mut blob) in parts {
            if let Some((centroid, sigma)) = coverage_centroid(image, range, &labels, label, (cx0, cy0), blob.centroid)
            {
                (blob.centroid, blob.centroid_sigma_px) = (centroid, sigma);
            } else {
                blob.centroid = [blob.centroid[0] + f64::from(cx0), blob.centroid[1] + f64::from(cy0)];
            }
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

    /// Pixel (x, y) of a disc `[cx, cy, r]` of `colour` over `background`, 4x4 supersampled,
    /// with uniform noise of 2.5 levels rms per channel (a hash of the pixel and `seed`).
    fn noisy_disc_pixel(x: u32, y: u32, seed: u32, disc: [f64; 3], background: [f64; 3], colour: [f64; 3]) -> Rgb<u8> {
        let (fx, fy) = (f64::from(x), f64::from(y));
        let mut hits = 0.0;
        for sy in 0..4 {
            for sx in 0..4 {
                let (u, v) = (fx + (f64::from(sx) + 0.5) / 4.0 - 0.5, fy + (f64::from(sy) + 0.5) / 4.0 - 0.5);
                if (u - disc[0]).hypot(v - disc[1]) <= disc[2] {
                    hits += 1.0 / 16.0;
                }
            }
        }
        let h = (u64::from(x) * 7919 + u64::from(y) * 104729 + u64::from(seed) * 1299709)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Rgb(std::array::from_fn(|k| {
            let noise = 2.5 * 3.0f64.sqrt() * (((h >> (8 * k)) & 0xff) as f64 / 255.0 * 2.0 - 1.0);
            ((1.0 - hits) * background[k] + hits * colour[k] + noise).round().clamp(0.0, 255.0) as u8
        }))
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
        assert!(unsure.resolve([62.0, 69.0], 30.0).is_some_and(|b| (b.centroid[0] - 60.3).abs() < 0.5));
        assert!(unsure.resolve([105.0, 55.0], 100.0).is_none(), "half way between: not clear");
    }

    /// A sticker on a shaded surface (the background 50 levels brighter on one side than on
    /// the other, as across a lit cylinder), anti-aliased and noisy: the threshold's mixed
    /// pixels pass on the bright side sooner, which pulls a binary centroid; the coverage
    /// centroid stays on the disc's centre, and its stated deviation is the size of its scatter.
    #[test]
    fn a_sticker_on_a_shaded_surface_keeps_its_centre() {
        let colour = [40.0, 97.0, 130.0];
        let r = 9.0;
        let (mut sq, mut mean, mut stated, mut binary_sq) = (0.0, [0.0; 2], 0.0, 0.0);
        let runs = 24u32;
        for seed in 0..runs {
            let (cx, cy) = (40.0 + 0.37 * f64::from(seed % 5), 35.0 + 0.23 * f64::from(seed % 7));
            let image = RgbImage::from_fn(80, 70, |x, y| {
                let shade = 75.0 + 50.0 * ((f64::from(x) - 25.0) / 30.0).clamp(0.0, 1.0);
                noisy_disc_pixel(x, y, seed, [cx, cy, r], [shade; 3], colour)
            });
            let range = default_thresholds()["R"];
            let params = DetectParams { expected_radius_px: Some(r), ..DetectParams::default() };
            let MarkerDetection::Found { blob } = detect_marker(&image, &range, &params) else {
                panic!("seed {seed}: not found");
            };
            let e = [blob.centroid[0] - cx, blob.centroid[1] - cy];
            sq += e[0] * e[0] + e[1] * e[1];
            mean[0] += e[0] / f64::from(runs);
            mean[1] += e[1] / f64::from(runs);
            stated += blob.centroid_sigma_px / f64::from(runs);
            // The plain binary centroid of the thresholded region, for comparison.
            let mask = binarise(&image, &range);
            let b = blobs(&mask).into_iter().max_by_key(|b| b.area).unwrap_or_else(|| panic!("seed {seed}"));
            binary_sq += (b.centroid[0] - cx).powi(2) + (b.centroid[1] - cy).powi(2);
        }
        let rms = (sq / f64::from(2 * runs)).sqrt();
        let binary_rms = (binary_sq / f64::from(2 * runs)).sqrt();
        assert!(mean[0].hypot(mean[1]) < 0.03, "bias {mean:?}");
        assert!(rms < 0.04 && rms < 0.5 * binary_rms, "rms {rms:.3} px, binary {binary_rms:.3} px");
        assert!(stated > 0.3 * rms && stated < 3.0 * rms.max(0.005), "stated {stated:.4} px, measured {rms:.4} px");
    }

    /// A sticker at the end of a link (a cylinder-shaded band, darker towards its edges, not
    /// anti-aliased, on a darker backdrop) whose edge runs under the sticker's rim, as the
    /// finger's sticker sits on the tool: the pixel first outward is then darker than the link
    /// under the rim, or the backdrop beyond the link's edge. The coverage is read against
    /// the background that explains each rim pixel best, extrapolated along the shading.
    #[test]
    fn a_sticker_across_a_shaded_links_edge_keeps_its_centre() {
        let colour = [185.0, 80.0, 94.0];
        let (r, half_width) = (7.5, 8.0);
        let (mut mean, mut sq) = ([0.0; 2], 0.0);
        let runs = 24u32;
        for seed in 0..runs {
            let (cx, cy) = (40.0 + 0.29 * f64::from(seed % 6), 36.0 + 0.17 * f64::from(seed % 5));
            // The band's axis a little off the sticker's centre, so that its lower edge
            // crosses the rim.
            let axis_y = cy - 1.0;
            let image = RgbImage::from_fn(80, 72, |x, y| {
                let (fx, fy) = (f64::from(x), f64::from(y));
                let d = (fy - axis_y).abs();
                let background = if d <= half_width && fx <= cx + 12.0 {
                    let shade = 0.75 + 0.35 * (1.0 - (d / half_width).powi(2)).sqrt();
                    [96.0 * shade, 98.0 * shade, 104.0 * shade]
                } else {
                    [72.0, 80.0, 92.0]
                };
                noisy_disc_pixel(x, y, seed, [cx, cy, r], background, colour)
            });
            let range = default_thresholds()["S"];
            let params = DetectParams { expected_radius_px: Some(r), ..DetectParams::default() };
            let MarkerDetection::Found { blob } = detect_marker(&image, &range, &params) else {
                panic!("seed {seed}: not found");
            };
            let e = [blob.centroid[0] - cx, blob.centroid[1] - cy];
            mean[0] += e[0] / f64::from(runs);
            mean[1] += e[1] / f64::from(runs);
            sq += e[0] * e[0] + e[1] * e[1];
        }
        let rms = (sq / f64::from(2 * runs)).sqrt();
        assert!(mean[0].hypot(mean[1]) < 0.01 && rms < 0.015, "bias {mean:?} px, rms {rms:.4} px");
    }

    /// The covered part's centroid against brute force: a 400x400 grid of the pixel, the
    /// edge placed to cover the fraction `a`.
    #[test]
    fn covered_offset_matches_integration() {
        for angle_deg in [0.0f64, 10.0, 30.0, 45.0, 60.0, 80.0, 90.0, 135.0, 200.0, 300.0] {
            let n = [angle_deg.to_radians().cos(), angle_deg.to_radians().sin()];
            let grid = 400;
            let mut s: Vec<f64> = (0..grid * grid)
                .map(|i| {
                    let (u, v) = (
                        (f64::from(i % grid) + 0.5) / f64::from(grid) - 0.5,
                        (f64::from(i / grid) + 0.5) / f64::from(grid) - 0.5,
                    );
                    n[0] * u + n[1] * v
                })
                .collect();
            s.sort_by(f64::total_cmp);
            for a in [0.02, 0.1, 0.25, 0.5, 0.75, 0.9, 0.98] {
                let count = (a * s.len() as f64).round() as usize;
                let brute = s[..count].iter().sum::<f64>() / count as f64;
                let closed = covered_offset(n, a);
                assert!((closed - brute).abs() < 2e-3, "angle {angle_deg}, a {a}: {closed} against {brute}");
            }
        }
        assert_eq!(covered_offset([1.0, 0.0], 1.0), 0.0);
        assert!((covered_offset([1.0, 0.0], 0.5) + 0.25).abs() < 1e-12);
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
