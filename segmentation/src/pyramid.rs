//! Smoothed image pyramids with their spatial derivatives (seed 001, "Derivatives").
//!
//! Level 0 is the frame smoothed by the 5-tap binomial kernel `[1 4 6 4 1] / 16` (a Gaussian
//! of σ = 1 px): the brightness constraint needs derivatives of a smooth image, and the same
//! kernel is the anti-alias filter before halving. Level `l + 1` is the 2x2 average of the
//! smoothed level `l`, smoothed again. Derivatives are central differences of the smoothed
//! level (one-sided at the border), taken where they are read: the motion and depth steps
//! read them at the robots' pixels only, and storing them for every pixel tripled the
//! pyramid's memory traffic, which is what its construction is bound by. A pixel of level
//! `l` covers `2^l x 2^l` pixels of level 0; its centre is at `(x + 0.5) 2^l - 0.5` in
//! level-0 pixels (OpenCV pixel centres).
//!
//! Buffers are reused from frame to frame ([`Pyramid::rebuild`]): no allocation in steady
//! state. [`Pyramid::rebuild_within`] builds only a window around the robots.

use ispace_core::LumaImage;

/// One level: the smoothed image, row-major, and its derivatives on demand.
#[derive(Debug, Clone, Default)]
pub struct PyramidLevel {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Smoothed intensities (exact inside [`Self::exact`]; elsewhere stale or unset).
    pub image: Vec<f32>,
    /// Where the intensities and their derivatives are exact: the whole level, or the part a
    /// window given to [`Pyramid::rebuild_within`] covers.
    pub exact: PixelBox,
}

/// A rectangle of pixels `[x0, x1) x [y0, y1)`: of level 0 where a region's pixels are
/// meant, of its own level for a pyramid level's [`PyramidLevel::exact`] part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelBox {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// One past the right column.
    pub x1: u32,
    /// One past the bottom row.
    pub y1: u32,
}

impl PixelBox {
    /// Whether the box holds no pixel.
    pub fn is_empty(&self) -> bool {
        self.x1 <= self.x0 || self.y1 <= self.y0
    }

    /// The smallest box holding both.
    pub fn union(&self, other: &Self) -> Self {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        Self {
            x0: self.x0.min(other.x0),
            y0: self.y0.min(other.y0),
            x1: self.x1.max(other.x1),
            y1: self.y1.max(other.y1),
        }
    }

    /// The pixels both hold (empty when they do not meet).
    pub fn intersection(&self, other: &Self) -> Self {
        let b = Self {
            x0: self.x0.max(other.x0),
            y0: self.y0.max(other.y0),
            x1: self.x1.min(other.x1),
            y1: self.y1.min(other.y1),
        };
        if b.is_empty() { Self::default() } else { b }
    }

    /// Whether the two boxes share a pixel.
    pub fn intersects(&self, other: &Self) -> bool {
        !self.is_empty()
            && !other.is_empty()
            && self.x0 < other.x1
            && other.x0 < self.x1
            && self.y0 < other.y1
            && other.y0 < self.y1
    }

    /// Grown by `margin` pixels on every side, clipped to `width x height`.
    pub fn grown(&self, margin: u32, width: u32, height: u32) -> Self {
        Self {
            x0: self.x0.saturating_sub(margin),
            y0: self.y0.saturating_sub(margin),
            x1: (self.x1 + margin).min(width),
            y1: (self.y1 + margin).min(height),
        }
    }
}

impl PixelBox {
    /// The whole of a `width x height` image.
    pub fn whole(width: u32, height: u32) -> Self {
        Self { x0: 0, y0: 0, x1: width, y1: height }
    }

    /// Whether pixel `(x, y)` lies inside.
    #[inline]
    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }

    /// Shrunk by `by` on every side that is not the border of a `width x height` image (at the
    /// border the mirrored or one-sided operators stay inside).
    fn shrunk(&self, by: u32, width: u32, height: u32) -> Self {
        Self {
            x0: if self.x0 == 0 { 0 } else { self.x0 + by },
            y0: if self.y0 == 0 { 0 } else { self.y0 + by },
            x1: if self.x1 == width { width } else { self.x1.saturating_sub(by) },
            y1: if self.y1 == height { height } else { self.y1.saturating_sub(by) },
        }
    }

    /// The pixels of the next level down (half size) whose 2x2 parents all lie inside.
    fn halved(&self, width: u32, height: u32) -> Self {
        let (w2, h2) = ((width / 2).max(1), (height / 2).max(1));
        Self {
            x0: self.x0.div_ceil(2),
            y0: self.y0.div_ceil(2),
            x1: if self.x1 == width { w2 } else { self.x1 / 2 },
            y1: if self.y1 == height { h2 } else { self.y1 / 2 },
        }
    }
}

/// A value and its gradient sampled at a sub-pixel position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Intensity.
    pub value: f32,
    /// d/dx.
    pub gx: f32,
    /// d/dy.
    pub gy: f32,
}

impl PyramidLevel {
    /// Bilinear sample of the intensity at `(x, y)` (pixels of this level), `None` outside
    /// the region where all four neighbours exist.
    #[inline]
    pub fn value_at(&self, x: f32, y: f32) -> Option<f32> {
        let (i, fx, fy) = self.cell(x, y)?;
        Some(bilinear(&self.image, i, self.width, fx, fy))
    }

    /// Bilinear sample of the intensity and both derivatives.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> Option<Sample> {
        let (i, fx, fy) = self.cell(x, y)?;
        let w = self.width;
        let corners = [self.gradient(i), self.gradient(i + 1), self.gradient(i + w), self.gradient(i + w + 1)];
        let mix = |k: usize| {
            let (a, b, c, d) = (corners[0], corners[1], corners[2], corners[3]);
            let pick = |g: (f32, f32)| if k == 0 { g.0 } else { g.1 };
            let top = pick(a) + fx * (pick(b) - pick(a));
            let bottom = pick(c) + fx * (pick(d) - pick(c));
            top + fy * (bottom - top)
        };
        Some(Sample { value: bilinear(&self.image, i, w, fx, fy), gx: mix(0), gy: mix(1) })
    }

    /// `(d/dx, d/dy)` of the smoothed image at pixel `i` (row-major): central differences,
    /// one-sided at the border.
    #[inline]
    pub fn gradient(&self, i: usize) -> (f32, f32) {
        let (w, h) = (self.width, self.height);
        let (x, y) = (i % w, i / w);
        let image = &self.image;
        let gx = if w < 2 {
            0.0
        } else if x == 0 {
            image[i + 1] - image[i]
        } else if x + 1 == w {
            image[i] - image[i - 1]
        } else {
            0.5 * (image[i + 1] - image[i - 1])
        };
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let dy = (down - up).max(1) as f32;
        let gy = (image[down * w + x] - image[up * w + x]) / dy;
        (gx, gy)
    }

    #[inline]
    fn cell(&self, x: f32, y: f32) -> Option<(usize, f32, f32)> {
        // NaN fails both comparisons and is refused here.
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let e = &self.exact;
        if x0 < e.x0 as usize || y0 < e.y0 as usize || x0 + 1 >= e.x1 as usize || y0 + 1 >= e.y1 as usize {
            return None;
        }
        Some((y0 * self.width + x0, x - x0 as f32, y - y0 as f32))
    }
}

#[inline]
fn bilinear(data: &[f32], i: usize, width: usize, fx: f32, fy: f32) -> f32 {
    let top = data[i] + fx * (data[i + 1] - data[i]);
    let bottom = data[i + width] + fx * (data[i + width + 1] - data[i + width]);
    top + fy * (bottom - top)
}

/// A coarse-to-fine pyramid, level 0 the finest.
#[derive(Debug, Clone, Default)]
pub struct Pyramid {
    levels: Vec<PyramidLevel>,
    scratch: Vec<f32>,
    halved: Vec<f32>,
}

/// How many levels a frame of `width x height` needs so that an image motion of
/// `max_motion_px` (level-0 pixels) is under about one pixel at the coarsest level, keeping
/// that level at least 32 pixels on its short side.
pub fn levels_for(width: usize, height: usize, max_motion_px: f64) -> usize {
    let mut levels = 1;
    let mut motion = max_motion_px;
    let mut short = width.min(height);
    while motion > 1.0 && short / 2 >= 32 && levels < 6 {
        motion /= 2.0;
        short /= 2;
        levels += 1;
    }
    levels
}

impl Pyramid {
    /// Builds a pyramid of `levels` levels (at least 1) from a frame.
    pub fn new(frame: &LumaImage, levels: usize) -> Self {
        let mut pyramid = Self::default();
        pyramid.rebuild(frame, levels);
        pyramid
    }

    /// Rebuilds in place from a new frame, reusing the buffers.
    pub fn rebuild(&mut self, frame: &LumaImage, levels: usize) {
        let whole = PixelBox::whole(frame.width(), frame.height());
        self.rebuild_within(frame, levels, whole);
    }

    /// [`Self::rebuild`] for the pixels of `window` (level 0) only: every level is computed
    /// over the part of it that window covers, and its [`PyramidLevel::exact`] says where
    /// the result is what the whole frame's pyramid would hold (a few pixels in from the
    /// window's edges at each level, none at the image's border). Samples elsewhere are
    /// refused. The robots fill a small part of a frame, and only their neighbourhood is
    /// ever read.
    pub fn rebuild_within(&mut self, frame: &LumaImage, levels: usize, window: PixelBox) {
        let levels = levels.max(1);
        self.levels.resize_with(levels, PyramidLevel::default);
        let (fw, fh) = frame.dimensions();
        let (w, h) = (fw as usize, fh as usize);
        let window = window.intersection(&PixelBox::whole(fw, fh));
        let Self { levels: all, scratch, halved } = self;
        let first = &mut all[0];
        set_size(first, w, h);
        // The frame is whole, so the smoothed values are exact over the whole window.
        smooth(frame.as_raw(), w, h, scratch, &mut first.image, window);
        let mut computed = window;
        first.exact = window.shrunk(1, fw, fh);
        for l in 1..levels {
            let (done, rest) = all.split_at_mut(l);
            let previous = &done[l - 1];
            let level = &mut rest[0];
            let (w2, h2) = ((previous.width / 2).max(1), (previous.height / 2).max(1));
            set_size(level, w2, h2);
            // Every value read is written by the halving (the buffer only grows, as in smooth).
            if halved.len() < w2 * h2 {
                halved.resize(w2 * h2, 0.0);
            }
            let halved = &mut halved[..w2 * h2];
            let (pw, ph, w2u, h2u) = (previous.width as u32, previous.height as u32, w2 as u32, h2 as u32);
            let parents = computed.halved(pw, ph);
            halve(previous, halved, parents);
            smooth(halved, w2, h2, scratch, &mut level.image, parents);
            // The 5-tap passes read two pixels past the halved window.
            computed = parents.shrunk(2, w2u, h2u);
            level.exact = computed.shrunk(1, w2u, h2u);
        }
    }

    /// The levels, finest first.
    pub fn levels(&self) -> &[PyramidLevel] {
        &self.levels
    }

    /// One level.
    pub fn level(&self, l: usize) -> Option<&PyramidLevel> {
        self.levels.get(l)
    }
}

fn set_size(level: &mut PyramidLevel, w: usize, h: usize) {
    level.width = w;
    level.height = h;
    // Every value is written before it is read (smoothing), so the buffer keeps last frame's
    // values instead of being zeroed.
    level.image.resize(w * h, 0.0);
}

/// Separable `[1 4 6 4 1] / 16` with mirrored borders.
fn smooth(src: &[f32], w: usize, h: usize, tmp: &mut Vec<f32>, dst: &mut [f32], window: PixelBox) {
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    // Every value read is written by the horizontal pass; the buffer only grows, so that the
    // coarser levels' smaller sizes do not make the next frame's level 0 zero it again.
    if tmp.len() < w * h {
        tmp.resize(w * h, 0.0);
    }
    if window.is_empty() {
        return;
    }
    let mirror = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let mut i = i;
        if i < 0 {
            i = -i;
        }
        if i >= n {
            i = 2 * (n - 1) - i;
        }
        i.clamp(0, n - 1) as usize
    };
    let (x0, x1, y0, y1) = (window.x0 as usize, window.x1 as usize, window.y0 as usize, window.y1 as usize);
    // The vertical pass reads two rows either side of the window.
    for y in y0.saturating_sub(2)..(y1 + 2).min(h) {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut tmp[y * w..(y + 1) * w];
        if w >= 5 {
            for x in x0.max(2)..x1.min(w - 2) {
                out[x] = K[0] * (row[x - 2] + row[x + 2]) + K[1] * (row[x - 1] + row[x + 1]) + K[2] * row[x];
            }
        }
        for x in (0..w.min(2)).chain(w.saturating_sub(2).max(2.min(w))..w).filter(|x| (x0..x1).contains(x)) {
            let xi = x as isize;
            out[x] = (0..5).map(|k| K[k] * row[mirror(xi + k as isize - 2, w)]).sum();
        }
    }
    for y in y0..y1 {
        let yi = y as isize;
        let rows = [-2isize, -1, 0, 1, 2].map(|d| mirror(yi + d, h) * w);
        let out = &mut dst[y * w..(y + 1) * w];
        for x in x0..x1 {
            out[x] = K[0] * (tmp[rows[0] + x] + tmp[rows[4] + x])
                + K[1] * (tmp[rows[1] + x] + tmp[rows[3] + x])
                + K[2] * tmp[rows[2] + x];
        }
    }
}

/// 2x2 average of the previous level's smoothed image.
fn halve(previous: &PyramidLevel, dst: &mut [f32], window: PixelBox) {
    let (pw, w2) = (previous.width, (previous.width / 2).max(1));
    // The smoothing reads two pixels past the window (stale there: outside `exact`).
    let h2 = (previous.height / 2).max(1);
    let (x0, x1, y0, y1) = (window.x0 as usize, window.x1 as usize, window.y0 as usize, window.y1 as usize);
    let (xs, ys) = (x0.saturating_sub(2)..(x1 + 2).min(w2), y0.saturating_sub(2)..(y1 + 2).min(h2));
    for y in ys {
        let (r0, r1) = ((2 * y).min(previous.height - 1) * pw, (2 * y + 1).min(previous.height - 1) * pw);
        for x in xs.clone() {
            let (c0, c1) = ((2 * x).min(pw - 1), (2 * x + 1).min(pw - 1));
            let p = &previous.image;
            dst[y * w2 + x] = 0.25 * (p[r0 + c0] + p[r0 + c1] + p[r1 + c0] + p[r1 + c1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32, a: f32, b: f32) -> LumaImage {
        LumaImage::from_fn(w, h, |x, y| image::Luma([0.1 + a * x as f32 + b * y as f32]))
    }

    #[test]
    fn a_linear_ramp_keeps_its_slope_on_every_level() {
        let pyramid = Pyramid::new(&ramp(64, 48, 0.004, -0.002), 3);
        for (l, level) in pyramid.levels().iter().enumerate() {
            let scale = (1 << l) as f32;
            // Away from the mirrored borders.
            for y in 5..level.height - 5 {
                for x in 5..level.width - 5 {
                    let i = y * level.width + x;
                    let (gx, gy) = level.gradient(i);
                    assert!((gx - 0.004 * scale).abs() < 1e-5, "level {l}");
                    assert!((gy + 0.002 * scale).abs() < 1e-5, "level {l}");
                }
            }
        }
        assert_eq!((pyramid.levels()[2].width, pyramid.levels()[2].height), (16, 12));
    }

    #[test]
    fn a_pyramid_built_within_a_window_equals_the_whole_one_where_it_is_exact() {
        // A textured frame whose size is odd at every level, windows inside, at the borders
        // and empty; a stale pyramid is rebuilt (its old values must not leak in).
        let frame = LumaImage::from_fn(203, 151, |x, y| {
            image::Luma([0.5
                + 0.3 * ((x as f32 * 0.31).sin() * (y as f32 * 0.17).cos())
                + 0.001 * ((x * y) % 7) as f32])
        });
        let whole = Pyramid::new(&frame, 4);
        let stale = Pyramid::new(&LumaImage::from_fn(203, 151, |_, _| image::Luma([9.0])), 4);
        let windows = [
            PixelBox { x0: 60, y0: 40, x1: 150, y1: 110 },
            PixelBox { x0: 0, y0: 0, x1: 90, y1: 70 },
            PixelBox { x0: 120, y0: 80, x1: 203, y1: 151 },
            PixelBox::default(),
        ];
        for window in windows {
            let mut part = stale.clone();
            part.rebuild_within(&frame, 4, window);
            for (l, (a, b)) in part.levels().iter().zip(whole.levels()).enumerate() {
                let e = a.exact;
                assert!(e.x0 >= window.x0 >> l && e.y0 >= window.y0 >> l, "level {l}: {e:?} outside {window:?}");
                let mut checked = 0;
                for y in e.y0..e.y1 {
                    for x in e.x0..e.x1 {
                        let i = y as usize * a.width + x as usize;
                        assert_eq!(a.image[i].to_bits(), b.image[i].to_bits(), "level {l} at ({x}, {y})");
                        assert_eq!(a.gradient(i), b.gradient(i), "level {l} at ({x}, {y})");
                        checked += 1;
                    }
                }
                if window.is_empty() {
                    assert_eq!(checked, 0);
                } else if l < 2 {
                    // A 90 px window loses about four pixels per level at each edge: by level
                    // 3 (11 px across) nothing is left, which is what the locator's margin is for.
                    assert!(checked > 0, "level {l} of {window:?}: nothing exact");
                }
                // Just outside the exact part, samples are refused.
                if e.x0 > 0 && !e.is_empty() {
                    assert!(a.sample(e.x0 as f32 - 0.5, (e.y0 + e.y1) as f32 / 2.0).is_none());
                }
            }
        }
    }

    #[test]
    fn level_pixel_centres_follow_the_half_pixel_convention() {
        // A ramp in x: level l's pixel x must hold the level-0 value at (x + 0.5) 2^l - 0.5.
        let pyramid = Pyramid::new(&ramp(64, 64, 0.01, 0.0), 3);
        for (l, level) in pyramid.levels().iter().enumerate() {
            let x = 5usize;
            let expected = 0.1 + 0.01 * ((x as f32 + 0.5) * (1 << l) as f32 - 0.5);
            let got = level.image[10 * level.width + x];
            assert!((got - expected).abs() < 1e-5, "level {l}: {got} vs {expected}");
        }
    }

    #[test]
    fn bilinear_samples_interpolate_and_refuse_outside() {
        let pyramid = Pyramid::new(&ramp(32, 32, 0.01, 0.02), 1);
        let level = &pyramid.levels()[0];
        let s = level.sample(10.25, 7.5).unwrap();
        assert!((s.value - (0.1 + 0.01 * 10.25 + 0.02 * 7.5)).abs() < 1e-5);
        assert!(level.value_at(-0.1, 3.0).is_none());
        assert!(level.value_at(31.0, 3.0).is_none());
        assert!(level.value_at(f32::NAN, 3.0).is_none());
    }

    #[test]
    fn level_count_follows_the_expected_motion() {
        assert_eq!(levels_for(640, 480, 0.5), 1);
        assert_eq!(levels_for(640, 480, 3.0), 3);
        assert_eq!(levels_for(640, 480, 12.0), 4);
        // Small images stop at 32 px.
        assert_eq!(levels_for(80, 60, 50.0), 1);
    }
}
