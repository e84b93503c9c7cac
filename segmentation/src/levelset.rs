//! Step 3 of the greedy minimisation: the curves, as multi-region level sets (seed 001).
//!
//! One level-set function per robot region (`phi_k < 0` inside), the background being what no
//! robot claims. With per-pixel costs `xi_j` of every region (the background included),
//! region k evolves by
//!
//! ```text
//!     phi_t = (xi_k - min_{j != k} xi_j + lambda kappa) |grad phi|
//! ```
//!
//! so a pixel joins the region that explains it best, and `lambda kappa` shortens the curve.
//! The data term uses Osher-Sethian upwind differences, the curvature central differences; a
//! narrow band of `band_px` around the zero level is updated, and the functions are
//! re-initialised to signed distances (exact Euclidean distance transform) every
//! `reinit_every` steps. Everything works on a crop of the image: the pixels near the robots.

/// Settings of the curve evolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurveParams {
    /// Curvature weight `lambda` (cost units per pixel of length).
    pub lambda: f32,
    /// Evolution steps per greedy iteration.
    pub steps: usize,
    /// Half-width of the narrow band (px).
    pub band_px: f32,
    /// Re-initialise to a signed distance every this many steps.
    pub reinit_every: usize,
}

impl Default for CurveParams {
    fn default() -> Self {
        Self { lambda: 0.4, steps: 8, band_px: 3.0, reinit_every: 8 }
    }
}

/// The level-set functions of `regions` robot regions over a `width x height` crop.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelSet {
    width: usize,
    height: usize,
    phi: Vec<Vec<f32>>,
    /// The functions have evolved since they were last signed distances.
    evolved: bool,
}

impl LevelSet {
    /// Signed distances of each region `1..=regions` of a label crop (0 = background).
    pub fn from_labels(labels: &[u8], width: usize, height: usize, regions: usize) -> Self {
        let phi = (1..=regions).map(|k| signed_distance(labels, width, height, k as u8)).collect();
        Self { width, height, phi, evolved: false }
    }

    /// The level-set function of region `k` (1-based).
    pub fn phi(&self, k: usize) -> Option<&[f32]> {
        self.phi.get(k.wrapping_sub(1)).map(Vec::as_slice)
    }

    /// The labels: the region whose function is most negative, 0 where none is negative.
    pub fn labels_into(&self, out: &mut [u8]) {
        for (i, o) in out.iter_mut().enumerate().take(self.width * self.height) {
            let mut best = (0u8, 0.0f32);
            for (k, phi) in self.phi.iter().enumerate() {
                if phi[i] < best.1 {
                    best = ((k + 1) as u8, phi[i]);
                }
            }
            *o = best.0;
        }
    }

    /// Evolves every region against the costs `costs[j]` (`j = 0` background, `j = k` region
    /// k), each `width x height`. Afterwards the functions' zero levels are the new curves;
    /// they are re-initialised to signed distances between steps, and at the start of the
    /// next evolution, not after the last step: reading the regions off
    /// ([`Self::labels_into`]) does not need it.
    pub fn evolve(&mut self, costs: &[Vec<f32>], params: &CurveParams) {
        let (w, h) = (self.width, self.height);
        if w < 3 || h < 3 || costs.len() != self.phi.len() + 1 {
            return;
        }
        if self.evolved {
            self.reinitialise();
        }
        // Per region the competition speed `xi_k - min_{j != k} xi_j`, fixed during the steps.
        let speeds: Vec<Vec<f32>> = (1..costs.len())
            .map(|k| {
                (0..w * h)
                    .map(|i| {
                        let others =
                            (0..costs.len()).filter(|&j| j != k).map(|j| costs[j][i]).fold(f32::INFINITY, f32::min);
                        costs[k][i] - others
                    })
                    .collect()
            })
            .collect();
        let mut next = vec![0.0f32; w * h];
        for step in 0..params.steps {
            for (phi, speed) in self.phi.iter_mut().zip(&speeds) {
                let max_speed = phi
                    .iter()
                    .zip(speed)
                    .filter(|(p, _)| p.abs() < params.band_px)
                    .fold(0.0f32, |m, (_, s)| m.max(s.abs()));
                let dt = (0.5 / max_speed.max(1e-6)).min(0.2 / params.lambda.max(1e-6)).min(1.0);
                next.copy_from_slice(phi);
                for y in 1..h - 1 {
                    for x in 1..w - 1 {
                        let i = y * w + x;
                        let p = phi[i];
                        if p.abs() >= params.band_px {
                            continue;
                        }
                        let (l, r, u, d) = (phi[i - 1], phi[i + 1], phi[i - w], phi[i + w]);
                        let (dxm, dxp, dym, dyp) = (p - l, r - p, p - u, d - p);
                        // phi_t = F |grad phi| is phi_t + (-F)|grad phi| = 0: upwind for -F.
                        let f = -speed[i];
                        let grad = if f > 0.0 {
                            (dxm.max(0.0).powi(2) + dxp.min(0.0).powi(2) + dym.max(0.0).powi(2) + dyp.min(0.0).powi(2))
                                .sqrt()
                        } else {
                            (dxm.min(0.0).powi(2) + dxp.max(0.0).powi(2) + dym.min(0.0).powi(2) + dyp.max(0.0).powi(2))
                                .sqrt()
                        };
                        let (px, py) = (0.5 * (r - l), 0.5 * (d - u));
                        let (pxx, pyy) = (r - 2.0 * p + l, d - 2.0 * p + u);
                        let pxy = 0.25 * (phi[i + w + 1] - phi[i + w - 1] - phi[i - w + 1] + phi[i - w - 1]);
                        let norm2 = px * px + py * py;
                        let kappa_grad = if norm2 > 1e-8 {
                            // kappa |grad phi| = (pxx py^2 - 2 px py pxy + pyy px^2) / |grad phi|^2
                            ((pxx * py * py - 2.0 * px * py * pxy + pyy * px * px) / norm2).clamp(-2.0, 2.0)
                        } else {
                            0.0
                        };
                        next[i] = p - dt * f * grad + dt * params.lambda * kappa_grad;
                    }
                }
                phi.copy_from_slice(&next);
            }
            // Between steps only: after the last one the regions are read off the signs
            // (`labels_into`), which a re-initialisation would leave as they are.
            if step + 1 < params.steps && (step + 1) % params.reinit_every.max(1) == 0 {
                self.reinitialise();
            }
        }
        self.evolved = params.steps > 0;
    }

    /// Resets every function to the signed distance of its current zero level, keeping the
    /// regions disjoint (a pixel claimed twice goes to the deeper claim).
    fn reinitialise(&mut self) {
        let mut labels = vec![0u8; self.width * self.height];
        self.labels_into(&mut labels);
        *self = Self::from_labels(&labels, self.width, self.height, self.phi.len());
    }
}

/// Signed distance to the boundary of region `label` (negative inside), in pixels, with the
/// boundary half-way between an inside and an outside pixel. Exact within
/// [`EXACT_MARGIN_PX`] of the region (all the evolution ever reads: its band is a few pixels);
/// further out the value is that margin, a lower bound, so that several robots' regions in
/// one crop each cost what their own neighbourhood costs, not the whole crop. No pixel of
/// `label`: [`FAR_PX`] everywhere.
pub fn signed_distance(labels: &[u8], width: usize, height: usize, label: u8) -> Vec<f32> {
    let n = width * height;
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for (i, _) in labels.iter().enumerate().take(n).filter(|(_, l)| **l == label) {
        let (x, y) = (i % width, i / width);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if x0 > x1 {
        return vec![FAR_PX; n];
    }
    // The nearest outside pixel of an inside one lies within the box's one-pixel ring, the
    // nearest inside pixel of an outside one within the box: distances in the grown box are
    // those of the whole image.
    let m = EXACT_MARGIN_PX;
    let (gx0, gy0) = (x0.saturating_sub(m), y0.saturating_sub(m));
    let (gx1, gy1) = ((x1 + m).min(width - 1), (y1 + m).min(height - 1));
    let (gw, gh) = (gx1 - gx0 + 1, gy1 - gy0 + 1);
    let inside: Vec<bool> = (0..gw * gh).map(|j| labels[(gy0 + j / gw) * width + gx0 + j % gw] == label).collect();
    let to_inside = squared_distance_transform(&inside, gw, gh);
    let outside: Vec<bool> = inside.iter().map(|&b| !b).collect();
    let to_outside = squared_distance_transform(&outside, gw, gh);
    let mut phi = vec![m as f32; n];
    for j in 0..gw * gh {
        let d = if inside[j] { 0.5 - to_outside[j].sqrt() } else { to_inside[j].sqrt() - 0.5 };
        // An outside pixel of the grown box may be nearer to a border of the box than to the
        // region: beyond the margin the lower bound stands.
        phi[(gy0 + j / gw) * width + gx0 + j % gw] = if inside[j] { d } else { d.min(m as f32) };
    }
    phi
}

/// How far from a region [`signed_distance`] is exact (px): beyond the narrow band and the
/// neighbours its differences read, with room to spare.
pub const EXACT_MARGIN_PX: usize = 8;

/// The signed distance where a region has no pixel at all.
pub const FAR_PX: f32 = 1e5;

/// Exact squared Euclidean distance from every pixel to the nearest `true` pixel
/// (Felzenszwalb & Huttenlocher's two-pass lower envelope of parabolas); a large value when
/// there is none.
pub fn squared_distance_transform(features: &[bool], width: usize, height: usize) -> Vec<f32> {
    const FAR: f32 = 1e10;
    let mut d: Vec<f32> = features.iter().map(|&f| if f { 0.0 } else { FAR }).collect();
    let n = width.max(height);
    let (mut f, mut out, mut v, mut z) = (vec![0.0f32; n], vec![0.0f32; n], vec![0usize; n], vec![0.0f32; n + 1]);
    for x in 0..width {
        for y in 0..height {
            f[y] = d[y * width + x];
        }
        envelope(&f[..height], &mut out[..height], &mut v, &mut z);
        for y in 0..height {
            d[y * width + x] = out[y];
        }
    }
    for y in 0..height {
        f[..width].copy_from_slice(&d[y * width..(y + 1) * width]);
        envelope(&f[..width], &mut out[..width], &mut v, &mut z);
        d[y * width..(y + 1) * width].copy_from_slice(&out[..width]);
    }
    d
}

/// One-dimensional squared distance transform of samples `f`.
fn envelope(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    let parabola =
        |q: usize, p: usize| ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q as f32 - p as f32));
    for q in 1..n {
        let mut s = parabola(q, v[k]);
        // z[0] is -inf, so the search stops at k = 0.
        while s <= z[k] {
            k -= 1;
            s = parabola(q, v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f32::INFINITY;
    }
    let mut k = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f32 {
            k += 1;
        }
        let p = v[k];
        let dq = q as f32 - p as f32;
        *o = dq * dq + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn the_distance_transform_is_exact(width in 1usize..12, height in 1usize..12, seed in 0u64..1000) {
            let features: Vec<bool> = (0..width * height).map(|i| (i as u64 * 2654435761 + seed * 97).is_multiple_of(7)).collect();
            let d = squared_distance_transform(&features, width, height);
            let any = features.iter().any(|&f| f);
            for (i, &found) in d.iter().enumerate() {
                let (x, y) = ((i % width) as i64, (i / width) as i64);
                let brute = (0..width * height)
                    .filter(|&j| features[j])
                    .map(|j| { let (a, b) = ((j % width) as i64, (j / width) as i64); ((a - x).pow(2) + (b - y).pow(2)) as f32 })
                    .fold(f32::INFINITY, f32::min);
                if any { prop_assert_eq!(found, brute); } else { prop_assert!(found >= 1e9); }
            }
        }
    }

    proptest! {
        /// Within the margin the band-limited signed distance is the whole image's; beyond
        /// it, a lower bound of at least the margin; the sign everywhere is the label's.
        #[test]
        fn the_signed_distance_is_exact_near_its_region(width in 1usize..40, height in 1usize..40, seed in 0u64..1000) {
            let labels: Vec<u8> = (0..width * height)
                .map(|i| {
                    let (x, y) = ((i % width) as u64, (i / width) as u64);
                    u8::from((x * 7 + y * 13 + seed).is_multiple_of(5) && x * 3 < width as u64 * 2)
                })
                .collect();
            let phi = signed_distance(&labels, width, height, 1);
            let inside: Vec<bool> = labels.iter().map(|&l| l == 1).collect();
            if !inside.iter().any(|&b| b) {
                prop_assert!(phi.iter().all(|&p| p == FAR_PX));
                return Ok(());
            }
            let outside: Vec<bool> = inside.iter().map(|&b| !b).collect();
            let (to_in, to_out) = (squared_distance_transform(&inside, width, height), squared_distance_transform(&outside, width, height));
            for i in 0..width * height {
                let exact = if inside[i] { 0.5 - to_out[i].sqrt() } else { to_in[i].sqrt() - 0.5 };
                if exact.abs() <= EXACT_MARGIN_PX as f32 - 1.0 {
                    prop_assert_eq!(phi[i], exact);
                } else {
                    prop_assert!(phi[i].signum() == exact.signum() && phi[i].abs() >= EXACT_MARGIN_PX as f32 - 1.0, "{} vs {}", phi[i], exact);
                }
            }
        }
    }

    fn disc(w: usize, h: usize, cx: f32, cy: f32, r: f32) -> Vec<u8> {
        (0..w * h).map(|i| u8::from(((i % w) as f32 - cx).hypot((i / w) as f32 - cy) < r)).collect()
    }

    /// The known two-region image: costs favour a disc of radius 12; the curve starts as a
    /// square of side 16 off-centre and must settle on the disc.
    #[test]
    fn the_curve_settles_on_the_region_its_costs_describe() {
        let (w, h) = (64, 64);
        let truth = disc(w, h, 32.0, 30.0, 12.0);
        let costs = vec![
            truth.iter().map(|&t| if t == 1 { 4.0 } else { 0.0 }).collect::<Vec<f32>>(),
            truth.iter().map(|&t| if t == 1 { 0.0 } else { 4.0 }).collect::<Vec<f32>>(),
        ];
        let start: Vec<u8> =
            (0..w * h).map(|i| u8::from((i % w).abs_diff(26) < 8 && (i / w).abs_diff(26) < 8)).collect();
        let mut set = LevelSet::from_labels(&start, w, h, 1);
        for _ in 0..12 {
            set.evolve(&costs, &CurveParams::default());
        }
        let mut labels = vec![0u8; w * h];
        set.labels_into(&mut labels);
        let wrong = labels.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let area = truth.iter().filter(|&&t| t == 1).count();
        assert!(wrong * 20 < area, "{wrong} of {area} pixels wrong");
    }

    /// Two touching regions with their own costs separate along the true border.
    #[test]
    fn two_regions_compete_for_their_border() {
        let (w, h) = (60, 30);
        // Truth: left half region 1, right half region 2, border at x = 30; the start puts
        // the border at x = 24.
        let cost = |k: usize| -> Vec<f32> {
            (0..w * h)
                .map(|i| {
                    let x = i % w;
                    let (y, inner) = (i / w, (3..27).contains(&(i / w)) && (3..57).contains(&x));
                    let truth = if !inner {
                        0
                    } else if x < 30 {
                        1
                    } else {
                        2
                    };
                    let _ = y;
                    if truth == k { 0.0 } else { 3.0 }
                })
                .collect()
        };
        let costs = vec![cost(0), cost(1), cost(2)];
        let start: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if !(3..27).contains(&y) || !(3..57).contains(&x) {
                    0
                } else if x < 24 {
                    1
                } else {
                    2
                }
            })
            .collect();
        let mut set = LevelSet::from_labels(&start, w, h, 2);
        for _ in 0..6 {
            set.evolve(&costs, &CurveParams::default());
        }
        let mut labels = vec![0u8; w * h];
        set.labels_into(&mut labels);
        let row = &labels[15 * w..16 * w];
        let border = row.iter().position(|&l| l == 2).unwrap();
        assert!((29..=31).contains(&border), "border at {border}");
    }
}
