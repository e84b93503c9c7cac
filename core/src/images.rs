//! The image types every stage passes around.

use image::{ImageBuffer, Luma};

/// A grey image with intensities in [0, 1] (BT.601 luma of RGB input).
pub type LumaImage = ImageBuffer<Luma<f32>, Vec<f32>>;

/// A depth map: metres of camera-frame Z per pixel (0 or infinity where nothing is seen, as
/// the producer documents).
pub type DepthMap = ImageBuffer<Luma<f32>, Vec<f32>>;

/// A colour frame's 8-bit RGB, kept for its chromaticity `(r, g) / (r + g + b)` (scaled to
/// 0..=255): what a shadow keeps (it dims the light, not its colour), unlike a robot of another
/// colour. The chromaticity is computed where the shadow test asks for it, not for every pixel
/// of every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ChromaImage {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
    /// The colour-difference signals were coded more coarsely than brightness (see
    /// [`Self::with_coarse_colour`]).
    coarse_colour: bool,
}

impl ChromaImage {
    /// From interleaved 8-bit RGB (taken over, not copied); `None` when the buffer does not
    /// hold `width x height` pixels.
    pub fn from_rgb8(width: u32, height: u32, rgb: Vec<u8>) -> Option<Self> {
        (rgb.len() == width as usize * height as usize * 3).then_some(Self { width, height, rgb, coarse_colour: false })
    }

    /// Marks the frame as coded with its colour differences (Cb, Cr) at a coarser
    /// quantisation or resolution than its brightness, as JPEG and video codecs do: a region
    /// whose brightness changes (a shadow) may then keep its old colour differences, so its
    /// chromaticity moves away from grey along its own hue instead of staying put.
    pub fn with_coarse_colour(mut self) -> Self {
        self.coarse_colour = true;
        self
    }

    /// Whether the colour differences were coded coarsely (see [`Self::with_coarse_colour`]).
    pub fn coarse_colour(&self) -> bool {
        self.coarse_colour
    }

    /// `(width, height)`.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The chromaticity of pixel `i` (row-major).
    #[inline]
    pub fn rg(&self, i: usize) -> [u8; 2] {
        let p = &self.rgb[3 * i..3 * i + 3];
        chromaticity(p[0], p[1], p[2])
    }

    /// The chromaticities of the pixels from `start` on, as many as `red` holds (`green` as
    /// long): one branch-free loop, which vectorises.
    #[inline]
    pub fn rg_into(&self, start: usize, red: &mut [u8], green: &mut [u8]) {
        let rgb = &self.rgb[3 * start..3 * (start + red.len())];
        for ((p, r), g) in rgb.chunks_exact(3).zip(red.iter_mut()).zip(green.iter_mut()) {
            [*r, *g] = chromaticity(p[0], p[1], p[2]);
        }
    }
}

/// `(r, g) / (r + g + b)` scaled to 0..=255; black (no colour) is grey's (85, 85).
#[inline]
pub fn chromaticity(r: u8, g: u8, b: u8) -> [u8; 2] {
    let sum = f32::from(r) + f32::from(g) + f32::from(b);
    let scale = if sum > 0.0 { 255.0 / sum } else { 0.0 };
    let grey = if sum > 0.0 { 0 } else { 85 };
    [(f32::from(r) * scale) as u8 + grey, (f32::from(g) * scale) as u8 + grey]
}
