//! `ispace serve`, `ispace demo`, `ispace post`, `ispace load`: the server and its clients.

use crate::*;

#[derive(clap::Args)]
pub(crate) struct DemoArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: std::net::SocketAddr,
    /// Scene preset.
    #[arg(long, default_value = "two-robots")]
    scene: String,
    /// Frames per loop.
    #[arg(long, default_value_t = 120)]
    frames: usize,
    /// Image size, WIDTHxHEIGHT: small enough that two cores keep up with 15 Hz.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    size: Resolution,
    /// Number of cameras.
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Stop after this many loops (default: run until Ctrl-C).
    #[arg(long)]
    loops: Option<usize>,
    /// Also serve the Foxglove WebSocket protocol here (e.g. 127.0.0.1:8765): open Foxglove,
    /// connect to ws://ADDRESS, and see the room in 3D with the cameras, robots and images.
    #[arg(long, value_name = "ADDRESS")]
    foxglove: Option<std::net::SocketAddr>,
    /// Record the Foxglove channels to an MCAP file in this folder, as `serve --record`.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct ServeArgs {
    /// A TOML file of settings (the keys are these flags' names with `_` for `-`; cameras as
    /// a `[cameras]` table of id = source). A flag beats its ISPACE_* variable, which beats
    /// the file, which beats the default.
    #[arg(long, env = "ISPACE_CONFIG", value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the settings in force, as a file `--config` reads, and exit.
    #[arg(long)]
    print_config: bool,
    /// Address to listen on (a non-loopback address needs a token) [default: 127.0.0.1:8080].
    #[arg(long, env = "ISPACE_BIND")]
    bind: Option<std::net::SocketAddr>,
    /// Data directory (database, uploads, sequences) [default: ispace-data].
    #[arg(long, env = "ISPACE_DATA")]
    data: Option<PathBuf>,
    /// Token every request but /health and the page's files needs (Authorization: Bearer,
    /// or the page's login).
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// A second token that may only read (GET): for dashboards and viewers.
    #[arg(long, env = "ISPACE_READ_TOKEN", hide_env_values = true)]
    read_token: Option<String>,
    /// Largest sequence upload (MiB) [default: 4096].
    #[arg(long, env = "ISPACE_MAX_SEQUENCE_MIB")]
    max_sequence_mib: Option<u64>,
    /// Largest other request body, such as a frame-set (MiB) [default: 64].
    #[arg(long, env = "ISPACE_MAX_BODY_MIB")]
    max_body_mib: Option<u64>,
    /// How long a frame-set of per-camera frames waits for a missing camera after its first
    /// frame (ms); 1.5 frame periods by default. Longer for cameras on a network with jitter.
    #[arg(long, env = "ISPACE_SYNC_DEADLINE_MS", value_name = "MS")]
    sync_deadline_ms: Option<u64>,
    /// Also serve the Foxglove WebSocket protocol (`foxglove.sdk.v1`) here, e.g.
    /// 127.0.0.1:8765 (port 0: any free port, printed): the live robots, cameras, images and
    /// occupancy for Foxglove. It has no access control.
    #[arg(long, env = "ISPACE_FOXGLOVE", value_name = "ADDRESS")]
    foxglove: Option<std::net::SocketAddr>,
    /// Record the same channels to an MCAP file in this folder (`live-<unix seconds>.mcap`,
    /// indexed when the server stops with Ctrl-C).
    #[arg(long, env = "ISPACE_RECORD", value_name = "DIR")]
    record: Option<PathBuf>,
    /// A camera to pull frames from, ID=SOURCE (an RTSP or HTTP MJPEG URL or a recording's
    /// camera folder), repeated per camera; as `ispace feed` does, in this process. In
    /// ISPACE_CAMERAS, comma-separated.
    #[arg(long = "camera", env = "ISPACE_CAMERAS", value_delimiter = ',', value_name = "ID=SOURCE")]
    cameras: Vec<String>,
}

impl ServeArgs {
    /// The settings these flags and variables give (what they leave out is `None`).
    fn settings(&self) -> Result<ispace::config::ServeSettings> {
        let cameras = if self.cameras.is_empty() {
            None
        } else {
            let mut table = std::collections::BTreeMap::new();
            for camera in &self.cameras {
                // Kept as written; the sources are opened (and checked) when the server starts.
                let Some((id, source)) = camera.split_once('=').filter(|(id, s)| !id.is_empty() && !s.is_empty())
                else {
                    bail!("--camera {camera:?}: expected ID=SOURCE, e.g. cam0=rtsp://192.168.1.21/stream1");
                };
                if table.insert(id.to_owned(), source.to_owned()).is_some() {
                    bail!("--camera {camera}: camera {id} is given twice");
                }
            }
            Some(table)
        };
        Ok(ispace::config::ServeSettings {
            bind: self.bind,
            data: self.data.clone(),
            token: self.token.clone(),
            read_token: self.read_token.clone(),
            max_sequence_mib: self.max_sequence_mib,
            max_body_mib: self.max_body_mib,
            sync_deadline_ms: self.sync_deadline_ms,
            foxglove: self.foxglove,
            record: self.record.clone(),
            cameras,
            log_format: None,
            log: None,
        })
    }
}

#[derive(clap::Args)]
pub(crate) struct FeedArgs {
    /// Cameras, ID=SOURCE: an RTSP stream, H.264 or MJPEG
    /// (cam0=rtsp://user:password@192.168.1.21/stream1), an HTTP MJPEG stream
    /// (cam0=http://192.168.1.20:81/stream) or a recording's camera folder played at its rate
    /// (cam0=recording/cam0).
    #[arg(required = true, value_name = "ID=SOURCE")]
    cameras: Vec<String>,
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// Stop after this many frames per camera (default: run until Ctrl-C or the recordings end).
    #[arg(long)]
    frames: Option<u64>,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

/// One line per camera: frames posted, late, failed, reopened, the last problem.
fn feed_report(stats: &[ispace::feed::FeedStats]) {
    for s in stats {
        let problem = s.last_error.as_deref().map(|e| format!("; last problem: {e}")).unwrap_or_default();
        let clock = s.clock.map(|c| format!(" ({c} clock)")).unwrap_or_default();
        eprintln!(
            "{}: {} frames posted{clock}, {} late, {} failed, {} reopened{}{problem}",
            s.id,
            s.posted,
            s.late,
            s.failed,
            s.reconnects,
            if s.finished { ", done" } else { "" }
        );
    }
}

pub(crate) fn feed(args: FeedArgs) -> Result<()> {
    let cameras = args.cameras.iter().map(|c| ispace::feed::parse_camera_source(c)).collect::<Result<Vec<_>, _>>()?;
    let client = ispace::client::Client::new(&args.server, args.token.clone());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            if let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() {
                let _ = runtime.block_on(tokio::signal::ctrl_c());
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        });
    }
    let stats = ispace::feed::run_feed(&client, &cameras, args.frames, &stop, Duration::from_secs(5), &feed_report)?;
    let posted: u64 = stats.iter().map(|s| s.posted).sum();
    println!("{posted} frames posted from {} cameras", stats.len());
    Ok(())
}

#[derive(clap::Args)]
pub(crate) struct LoadArgs {
    /// A sequence to process during the load (and once without, for the slowdown).
    sequence: PathBuf,
    /// The server.
    #[arg(long)]
    server: String,
    /// Clients polling GET /robots back to back.
    #[arg(long, default_value_t = 100)]
    clients: usize,
    /// Subscribers of /events.
    #[arg(long, default_value_t = 20)]
    subscribers: usize,
    /// Each client's polling period (ms); 0 polls back to back.
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

#[derive(clap::Args)]
pub(crate) struct PostArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// What the frames are: camera images, or binary masks from another segmenter.
    #[arg(long, value_enum, default_value = "frames")]
    input: super::hull::InputArg,
    /// The frames up to this timestamp (ns) show the empty room: the job learns the
    /// background from them.
    #[arg(long, value_name = "TIMESTAMP_NS", conflicts_with = "background")]
    empty_until: Option<u64>,
    /// A recording of the empty room (same cameras), sent with the sequence, for the job to
    /// learn the background from.
    #[arg(long, value_name = "DIR")]
    background: Option<PathBuf>,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

pub(crate) fn demo(args: DemoArgs) -> Result<()> {
    let preset: Preset = args.scene.parse()?;
    let scene = Scene::preset(
        preset,
        &SceneConfig { frames: args.frames, resolution: args.size, cameras: args.cameras, ..SceneConfig::default() },
    )?;
    let data = std::env::temp_dir().join(format!("ispace-demo-{}", std::process::id()));
    let mut config = ispace::api::ServerConfig::new(data.clone());
    config.foxglove = args.foxglove;
    config.record = args.record;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    let listener = runtime.block_on(ispace::api::bind_checked(args.bind, &config))?;
    let address = listener.local_addr()?;
    // Stopped through this, not aborted: a recording is closed (indexed) on the way out.
    let (shutdown, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = runtime.spawn(ispace::api::serve_until(listener, config, async {
        let _ = stopped.await;
    }));
    println!("open http://{address}/ (Ctrl-C to stop)");
    let client = ispace::client::Client::new(&format!("http://{address}"), None);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feeding = {
        let stop = stop.clone();
        std::thread::spawn(move || ispace::demo::run_feed(&client, &scene, args.loops, &stop))
    };
    let result = runtime.block_on(async {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => Ok(()),
            done = tokio::task::spawn_blocking(move || feeding.join()) => match done {
                Ok(Ok(result)) => result.map(drop).map_err(anyhow::Error::from),
                _ => Err(anyhow::anyhow!("the feed stopped")),
            },
        }
    });
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = shutdown.send(());
    if runtime.block_on(async { tokio::time::timeout(std::time::Duration::from_secs(10), server).await }).is_err() {
        eprintln!("warning: the server did not stop within 10 s");
    }
    let _ = std::fs::remove_dir_all(&data);
    result
}

pub(crate) fn serve(args: ServeArgs, log_format: Option<ispace::logging::LogFormat>) -> Result<()> {
    let file = match &args.config {
        Some(path) => ispace::config::ServeSettings::read(path)?,
        None => ispace::config::ServeSettings::default(),
    };
    let mut settings = args.settings()?.over(file);
    settings.log_format = log_format.or(settings.log_format);
    let effective = settings.effective()?;
    if args.print_config {
        print!("{}", effective.to_toml());
        return Ok(());
    }
    ispace::logging::init(effective.log_format, Some(&effective.log));
    let config = effective.server_config();
    let cameras = effective
        .camera_sources()
        .iter()
        .map(|c| ispace::feed::parse_camera_source(c))
        .collect::<Result<Vec<_>, _>>()?;
    let bind = effective.bind;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    if cameras.is_empty() {
        runtime.block_on(ispace::api::serve(bind, config))?;
        return Ok(());
    }
    // The cameras post to this server's own address, as a feed beside it would.
    let listener = runtime.block_on(ispace::api::bind_checked(bind, &config))?;
    let address = listener.local_addr()?;
    let client = ispace::client::Client::new(&format!("http://{address}"), config.token.clone());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feeding = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            ispace::feed::run_feed(&client, &cameras, None, &stop, Duration::from_secs(60), &feed_report)
        })
    };
    let served = runtime.block_on(ispace::api::serve_on(listener, config));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = feeding.join();
    served?;
    Ok(())
}

pub(crate) fn load(args: LoadArgs) -> Result<()> {
    use ispace::client::Client;
    let client = Client::new(&args.server, args.token.clone());
    let sequence = args.sequence.clone();
    let process = move |client: &Client| -> Result<f64> {
        let started = Instant::now();
        let id = client.post_sequence(&sequence, &|_| {})?["id"].as_str().context("no job id")?.to_owned();
        loop {
            let job = client.get(&format!("/sequences/{id}"))?;
            match job["state"].as_str() {
                Some("done") => return Ok(started.elapsed().as_secs_f64()),
                Some("failed") => bail!("job {id} failed: {}", job["error"]),
                _ => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    };
    let quiet = process(&client)?;
    println!("sequence alone: {quiet:.2} s");
    let (report, loaded) = ispace::client::load(
        &args.server,
        args.token.as_deref(),
        args.clients,
        args.subscribers,
        Duration::from_millis(args.interval_ms),
        || process(&client),
    );
    let loaded = loaded?;
    println!(
        "{} clients on /robots every {} ms, {} on /events: {:.0} requests/s, p50 {:.2} ms, p99 {:.2} ms, {} errors of {}; {} events received",
        args.clients,
        args.interval_ms,
        args.subscribers,
        report.requests_per_s,
        report.p50_s * 1e3,
        report.p99_s * 1e3,
        report.errors,
        report.requests,
        report.events
    );
    println!("sequence under load: {loaded:.2} s ({:+.0} %)", (loaded / quiet - 1.0) * 100.0);
    Ok(())
}

pub(crate) fn post(args: PostArgs, strict: bool) -> Result<()> {
    use ispace::client::Client;
    // Refuse a folder that is not a sequence before sending anything.
    let sequence = crate::open_sequence(&args.sequence, strict)?;
    let total: u64 = sequence
        .streams()
        .iter()
        .flat_map(|s| s.frames.iter())
        .filter_map(|f| std::fs::metadata(&f.file).ok())
        .map(|m| m.len())
        .sum();
    let client = Client::new(&args.server, args.token);
    let clip_bytes: u64 = match &args.background {
        Some(clip) => {
            let clip =
                crate::open_sequence(clip, strict).with_context(|| format!("background clip {}", clip.display()))?;
            clip.streams()
                .iter()
                .flat_map(|s| s.frames.iter())
                .filter_map(|f| std::fs::metadata(&f.file).ok())
                .map(|m| m.len())
                .sum()
        }
        None => 0,
    };
    let total = total + clip_bytes;
    let bar = progress_bar(total, "upload");
    let progress = |sent: u64| bar.set_position(sent.min(total));
    let masks = matches!(args.input, super::hull::InputArg::Masks);
    if masks && (args.background.is_some() || args.empty_until.is_some()) {
        bail!("masks are silhouettes already: no background is learnt (drop --background and --empty-until)");
    }
    let posted = match (&args.background, args.empty_until) {
        (Some(clip), _) => client.post_sequence_with_clip(&args.sequence, clip, &progress)?,
        (None, Some(until)) => client.post_sequence_to(
            &format!("/sequences?input={}&empty_until_ns={until}", if masks { "masks" } else { "frames" }),
            &args.sequence,
            &progress,
        )?,
        (None, None) if masks => client.post_sequence_to("/sequences?input=masks", &args.sequence, &progress)?,
        (None, None) => client.post_sequence(&args.sequence, &progress)?,
    };
    bar.finish_and_clear();
    let id = posted["id"].as_str().context("the server's answer has no job id")?.to_owned();
    println!("posted as job {id}");
    let bar = progress_bar(0, "processing");
    let job = loop {
        let job = client.get(&format!("/sequences/{id}"))?;
        bar.set_length(job["frames_total"].as_u64().unwrap_or(0));
        bar.set_position(job["frames_done"].as_u64().unwrap_or(0));
        match job["state"].as_str() {
            Some("done") | Some("failed") => break job,
            _ => std::thread::sleep(Duration::from_millis(250)),
        }
    };
    bar.finish_and_clear();
    if job["state"] == "failed" {
        bail!("job {id} failed: {}", job["error"].as_str().unwrap_or("unknown error"));
    }
    let summary = &job["summary"];
    println!("job {id} done: {} frame-sets", summary["frame_sets"]);
    if let Some(truth) = summary.get("ground_truth") {
        let mm = |v: &serde_json::Value| v.as_f64().map_or("-".to_owned(), |v| format!("{:.1}", v * 1e3));
        println!(
            "against ground truth: position RMSE {} mm XY, {} mm 3D; velocity RMSE {} mm/frame; yaw-rate RMSE {} rad/s; {} id switches, {} missed, {} false",
            mm(&truth["position_rmse_xy_m"]),
            mm(&truth["position_rmse_3d_m"]),
            mm(&truth["velocity_rmse_m_per_frame"]),
            truth["yaw_rate_rmse_rad_s"].as_f64().map_or("-".to_owned(), |v| format!("{v:.3}")),
            truth["id_switches"],
            truth["missed"],
            truth["false_robots"]
        );
    }
    println!("trajectory: {}/api/v1/sequences/{id}/trajectory", args.server.trim_end_matches('/'));
    Ok(())
}

#[derive(clap::Args)]
pub(crate) struct ReplayArgs {
    /// The ASL sequence folder.
    sequence: PathBuf,
    /// The server, e.g. http://127.0.0.1:8080 (its cameras are set to the sequence's).
    #[arg(long)]
    server: String,
    /// Times the recorded rate (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Seconds without an event after the last frame-set before the figures are taken.
    #[arg(long, default_value_t = 3.0)]
    settle: f64,
    /// Post each camera's frames on their own, one thread per camera (POST
    /// /cameras/{id}/frames), as cameras on their own machines do; the server synchronises
    /// them. Default: one multipart POST per frame-set.
    #[arg(long)]
    per_camera: bool,
    /// Bearer token.
    #[arg(long, env = "ISPACE_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

pub(crate) fn replay(args: ReplayArgs, strict: bool) -> Result<()> {
    use ispace::client::Client;
    let sequence = crate::open_sequence(&args.sequence, strict)?;
    let total = sequence.frame_sets().len();
    let client = Client::new(&args.server, args.token.clone());
    let bar = progress_bar(total as u64, "replay");
    let report = ispace::replay::replay(
        &client,
        &args.server,
        &sequence,
        args.speed,
        if args.per_camera { ispace::replay::Feed::PerCamera } else { ispace::replay::Feed::FrameSets },
        Duration::from_secs_f64(args.settle.max(0.0)),
        &|done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    println!("{}", report.summary());
    Ok(())
}
