//! Pyramid construction (smoothing and halving; derivatives are taken where read) of one
//! rendered 640x480 frame, four levels as `ispace locate` builds at 15 Hz, one core.
//!
//! `cargo bench -p segmentation --bench pyramid`.

#![allow(clippy::expect_used)] // a benchmark on a fixed preset

use criterion::{Criterion, criterion_group, criterion_main};
use fixtures::{Preset, Renderer, Scene, SceneConfig};
use ispace_core::LumaImage;
use ispace_core::Resolution;
use segmentation::pyramid::Pyramid;
use std::hint::black_box;

fn pyramid(c: &mut Criterion) {
    let config = SceneConfig { resolution: Resolution { width: 640, height: 480 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::Single, &config).expect("preset builds");
    let view = Renderer::new(&scene).render(30, 0);
    let frame = LumaImage::from_fn(640, 480, |x, y| {
        let p = view.rgb.get_pixel(x, y).0;
        image::Luma([(0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0])
    });
    let mut pyramid = Pyramid::new(&frame, 4);
    c.bench_function("pyramid_640x480_4_levels", |b| b.iter(|| pyramid.rebuild(black_box(&frame), 4)));
}

criterion_group!(benches, pyramid);
criterion_main!(benches);
