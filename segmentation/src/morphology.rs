//! Binary morphology with square (chessboard, L∞) structuring elements on 8-bit masks:
//! what the silhouette clean-up and the robust background training use, with imageproc's
//! semantics (a pixel is foreground when non-zero; windows are clipped at the image border,
//! outside counting as neither) but without its distance transform. A square window is
//! separable, and a run of `2r + 1` bytes is an OR of two overlapping runs of the largest
//! power of two that fits, built by doubling: `log2(2r + 1) + 1` passes of byte-wise ORs over
//! whole rows, which vectorise, whatever the radius.

use image::GrayImage;

/// 255 where a non-zero pixel of `mask` lies within `r` pixels in x and in y, else 0:
/// `imageproc::morphology::dilate(mask, Norm::LInf, r)`.
pub fn dilate_square(mask: &GrayImage, r: usize) -> GrayImage {
    square(mask, r, |v| v != 0, |v| if v != 0 { 255 } else { 0 })
}

/// 255 where every pixel of `mask` within `r` pixels in x and in y is non-zero (the window
/// clipped at the border), else 0: `imageproc::morphology::erode(mask, Norm::LInf, r)`, as
/// the complement of the complement's dilation.
pub fn erode_square(mask: &GrayImage, r: usize) -> GrayImage {
    square(mask, r, |v| v == 0, |v| if v != 0 { 0 } else { 255 })
}

/// Dilation then erosion by `r`: `imageproc::morphology::close(mask, Norm::LInf, r)`.
pub fn close_square(mask: &GrayImage, r: usize) -> GrayImage {
    erode_square(&dilate_square(mask, r), r)
}

/// Erosion then dilation by `r`: `imageproc::morphology::open(mask, Norm::LInf, r)`.
pub fn open_square(mask: &GrayImage, r: usize) -> GrayImage {
    dilate_square(&erode_square(mask, r), r)
}

/// The dilation by the `(2r+1)²` square of the pixels where `set` holds, written through
/// `out` (0 or 1 in, the mask's byte out).
fn square(mask: &GrayImage, r: usize, set: impl Fn(u8) -> bool, out: impl Fn(u8) -> u8) -> GrayImage {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    if w == 0 || h == 0 {
        return GrayImage::new(w as u32, h as u32);
    }
    let window = 2 * r + 1;
    // Horizontal: rows padded with r zeros either side, one buffer: a window starting in a
    // row's first w bytes ends inside that row's padding, so the rows never mix.
    let padded_w = w + 2 * r;
    let mut rows = vec![0u8; padded_w * h];
    for (src, dst) in mask.as_raw().chunks_exact(w).zip(rows.chunks_exact_mut(padded_w)) {
        for (d, &v) in dst[r..r + w].iter_mut().zip(src) {
            *d = u8::from(set(v));
        }
    }
    let mut tmp = Vec::new();
    window_or(&mut rows, &mut tmp, window, 1);
    // Vertical: the same on whole rows, r zero rows either side, strides of w.
    let mut columns = vec![0u8; w * (h + 2 * r)];
    for (src, dst) in rows.chunks_exact(padded_w).zip(columns[r * w..].chunks_exact_mut(w)) {
        dst.copy_from_slice(&src[..w]);
    }
    window_or(&mut columns, &mut tmp, window, w);
    let pixels: Vec<u8> = columns[..w * h].iter().map(|&v| out(v)).collect();
    GrayImage::from_raw(w as u32, h as u32, pixels).unwrap_or_else(|| GrayImage::new(w as u32, h as u32))
}

/// `data[i]` becomes the OR of `data[i + k * stride]` for `k < window` (where those exist;
/// a run reaching past the end is shorter, the same as zeros beyond): runs of 1, 2, 4, ...
/// by doubling, then two overlapping runs of the largest power of two up to `window`.
fn window_or(data: &mut Vec<u8>, tmp: &mut Vec<u8>, window: usize, stride: usize) {
    let mut run = 1;
    while 2 * run <= window {
        or_shifted(data, tmp, run * stride);
        run *= 2;
    }
    if run < window {
        or_shifted(data, tmp, (window - run) * stride);
    }
}

/// `data[i] |= data[i + shift]` (the old values), through `tmp`: two slices, so it vectorises.
fn or_shifted(data: &mut Vec<u8>, tmp: &mut Vec<u8>, shift: usize) {
    let n = data.len();
    if shift >= n {
        return;
    }
    tmp.resize(n, 0);
    for ((t, a), b) in tmp[..n - shift].iter_mut().zip(&data[..n - shift]).zip(&data[shift..]) {
        *t = a | b;
    }
    tmp[n - shift..].copy_from_slice(&data[n - shift..]);
    std::mem::swap(data, tmp);
}

#[cfg(test)]
mod tests {
    use super::*;
    use imageproc::distance_transform::Norm;

    fn random_mask(w: u32, h: u32, seed: u64, density: u64) -> GrayImage {
        let mut state = seed;
        GrayImage::from_fn(w, h, |_, _| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            image::Luma([if (state >> 33) % 100 < density { ((state >> 40) as u8) | 1 } else { 0 }])
        })
    }

    #[test]
    fn equals_imageproc_on_random_masks() {
        for (w, h) in [(1, 1), (2, 1), (1, 9), (9, 1), (7, 5), (40, 31), (64, 3)] {
            for r in [0usize, 1, 2, 3, 5, 6, 12] {
                for (seed, density) in [(1, 2), (2, 10), (3, 50), (4, 95)] {
                    let m = random_mask(w, h, seed * 31 + r as u64, density);
                    // imageproc's distance transform of an image without a single foreground
                    // (or background) pixel is not a distance: it dilates an empty 2x1 image
                    // by 3 to a full one. Those masks are the test above.
                    if m.iter().all(|&v| v == 0) || m.iter().all(|&v| v != 0) {
                        continue;
                    }
                    let k = r as u8;
                    assert_eq!(
                        dilate_square(&m, r),
                        imageproc::morphology::dilate(&m, Norm::LInf, k),
                        "dilate {w}x{h} r {r}"
                    );
                    assert_eq!(
                        erode_square(&m, r),
                        imageproc::morphology::erode(&m, Norm::LInf, k),
                        "erode {w}x{h} r {r}"
                    );
                    let degenerate = |i: &GrayImage| i.iter().all(|&v| v == 0) || i.iter().all(|&v| v != 0);
                    if !degenerate(&dilate_square(&m, r)) {
                        assert_eq!(
                            close_square(&m, r),
                            imageproc::morphology::close(&m, Norm::LInf, k),
                            "close {w}x{h} r {r}"
                        );
                    }
                    if !degenerate(&erode_square(&m, r)) {
                        assert_eq!(
                            open_square(&m, r),
                            imageproc::morphology::open(&m, Norm::LInf, k),
                            "open {w}x{h} r {r}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn an_empty_mask_stays_empty_and_a_full_one_full() {
        for (w, h) in [(1, 1), (2, 1), (30, 20)] {
            let m = GrayImage::new(w, h);
            assert!(dilate_square(&m, 3).iter().all(|&v| v == 0));
            assert!(erode_square(&m, 3).iter().all(|&v| v == 0));
            let full = GrayImage::from_pixel(w, h, image::Luma([9]));
            assert!(dilate_square(&full, 3).iter().all(|&v| v == 255));
            assert!(erode_square(&full, 3).iter().all(|&v| v == 255));
        }
    }

    #[test]
    fn a_single_pixel_grows_into_a_clipped_square() {
        let mut m = GrayImage::new(10, 8);
        m.put_pixel(1, 6, image::Luma([7]));
        let d = dilate_square(&m, 2);
        for y in 0..8 {
            for x in 0..10 {
                let inside = x <= 3 && (4..8).contains(&y);
                assert_eq!(d.get_pixel(x, y).0[0], if inside { 255 } else { 0 }, "({x}, {y})");
            }
        }
    }
}
