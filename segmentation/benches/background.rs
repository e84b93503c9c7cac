//! Background-model kernels on one rendered 640x480 camera of the `single` preset, one core:
//! silhouette extraction per frame (the per-frame cost), the training steps of the set-up
//! (GLRAM fit, chromaticity medians), and the square dilation of a robust training's moving
//! pixels (radius 6) against imageproc's distance-transform one.
//!
//! `cargo bench -p segmentation --bench background`.

#![allow(clippy::expect_used)] // a benchmark on a fixed preset

use criterion::{Criterion, criterion_group, criterion_main};
use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::Resolution;
use ispace_core::{ChromaImage, LumaImage};
use segmentation::{BackgroundModel, BackgroundParams, SegmentScratch};
use std::hint::black_box;

const TRAINING_FRAMES: usize = 12;

struct Frames {
    luma: Vec<LumaImage>,
    chroma: Vec<ChromaImage>,
}

fn frames() -> Frames {
    let config = SceneConfig { resolution: Resolution { width: 640, height: 480 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).expect("preset builds");
    let renderer = Renderer::new(&scene);
    let (mut luma, mut chroma) = (Vec::new(), Vec::new());
    // The empty start, then frames with the robot in view.
    for frame in (0..TRAINING_FRAMES).chain([30, 40, 50]) {
        let view = renderer.render(frame, 0);
        let (w, h) = view.rgb.dimensions();
        luma.push(LumaImage::from_fn(w, h, |x, y| {
            let p = view.rgb.get_pixel(x, y).0;
            image::Luma([(0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0])
        }));
        chroma.push(ChromaImage::from_rgb8(w, h, view.rgb.into_raw()).expect("rgb buffer"));
    }
    Frames { luma, chroma }
}

fn background(c: &mut Criterion) {
    let frames = frames();
    let training: Vec<&LumaImage> = frames.luma[..TRAINING_FRAMES].iter().collect();
    let colour: Vec<&ChromaImage> = frames.chroma[..TRAINING_FRAMES].iter().collect();
    let mut group = c.benchmark_group("background_640x480");
    group.sample_size(20);
    group.bench_function("train", |b| {
        b.iter(|| BackgroundModel::train(black_box(&training), BackgroundParams::default()).expect("trains"))
    });
    let mut model = BackgroundModel::train(&training, BackgroundParams::default()).expect("trains");
    group.bench_function("learn_chroma", |b| b.iter(|| model.clone().learn_chroma(black_box(&colour))));
    model.learn_chroma(&colour);
    let mut scratch = SegmentScratch::default();
    let mut k = TRAINING_FRAMES;
    group.bench_function("segment_colour", |b| {
        b.iter(|| {
            k = if k + 1 >= frames.luma.len() { TRAINING_FRAMES } else { k + 1 };
            model.segment_colour(black_box(&frames.luma[k]), Some(&frames.chroma[k]), &mut scratch).expect("segments")
        })
    });
    let silhouette = model.segment_colour(
        &frames.luma[TRAINING_FRAMES + 1],
        Some(&frames.chroma[TRAINING_FRAMES + 1]),
        &mut scratch,
    );
    let mask = silhouette.expect("segments").mask;
    group.bench_function("dilate_square_r6", |b| {
        b.iter(|| segmentation::morphology::dilate_square(black_box(&mask), 6))
    });
    group.bench_function("imageproc_dilate_r6", |b| {
        b.iter(|| imageproc::morphology::dilate(black_box(&mask), imageproc::distance_transform::Norm::LInf, 6))
    });
    group.finish();
}

criterion_group!(benches, background);
criterion_main!(benches);
