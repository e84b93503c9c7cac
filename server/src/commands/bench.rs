//! `ispace bench`: per-stage times of the hull stage and the pipeline on a recording.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct BenchArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    #[command(flatten)]
    training: TrainingArgs,
}

pub(crate) fn bench(args: BenchArgs, strict: bool) -> Result<()> {
    let (sequence, run) = hull_run(&args.sequence, &args.training, None, strict)?;
    // Pipeline work only: set-up, decoding and processing, not the scoring against truth.
    let wall = run.setup + run.processing;
    let n = run.times.len().max(1) as f64;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let mean = |f: &dyn Fn(&(Duration, pipeline::hull::StageTimes)) -> Duration| {
        run.times.iter().map(|t| ms(f(t))).sum::<f64>() / n
    };
    let (decode, background, hull, depth) =
        (mean(&|t| t.0), mean(&|t| t.1.background), mean(&|t| t.1.hull), mean(&|t| t.1.depth));
    let camera = &sequence.cameras().cameras()[0];
    println!(
        "{} frame-sets x {} cameras at {}x{} on {} cores",
        run.times.len(),
        sequence.cameras().len(),
        camera.resolution().width,
        camera.resolution().height,
        std::thread::available_parallelism().map_or(1, |p| p.get())
    );
    println!("set-up (training + voxel tables): {:.0} ms", ms(run.setup));
    if let Some(grid) = &run.grid {
        println!("voxel grid: {grid}");
    }
    println!(
        "per frame-set, mean: decode {decode:.2} ms, background {background:.2} ms, hull {hull:.2} ms, depth init {depth:.2} ms"
    );
    println!(
        "background + hull + depth init: {:.2} ms per frame-set; set-up, decode and processing {:.1} frame-sets/s ({:.2} s)",
        background + hull + depth,
        n / wall.as_secs_f64(),
        wall.as_secs_f64()
    );
    print_scores(&run);
    Ok(())
}
