//! `ispace feed` and `ispace serve --camera`: camera sources posting their frames to a
//! server's `POST /cameras/{id}/frames`, one thread per camera, so that cameras may sit on
//! other machines than the server.
//!
//! Sources:
//! - `http://HOST/PATH`: an MJPEG stream (`multipart/x-mixed-replace`, what most IP cameras
//!   and ESP32-CAMs serve). Frames are stamped with the feeder's wall clock when they have
//!   arrived (the stream carries no capture time). A stream that fails or ends is reopened
//!   with a backoff (0.5 s doubling to 10 s); a camera that stops is reported, not fatal.
//! - `rtsp://[user:password@]HOST/PATH`: an RTSP camera's H.264 or MJPEG video (see
//!   [`rtsp`]), stamped with the camera's clock from its RTCP sender reports, or by
//!   arrival when it sends none; reopened with the same backoff.
//! - `gst:PIPELINE`: any GStreamer pipeline ending in an `appsink` (V4L2 USB cameras, GigE
//!   through aravis, files), with the cargo feature `gstreamer` (see [`gst`]); stamped with
//!   the pipeline's clock.
//! - a folder: an ASL camera folder (`seq/cam0`) or a sequence folder holding the camera's
//!   id, played at its recorded rate, its timestamps moved to the feeder's clock by one
//!   offset shared by every folder source of the feed (so they stay synchronised).

#[cfg(feature = "gstreamer")]
pub mod gst;
pub mod rtsp;

use crate::client::Client;
use formats::Sequence;
use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Why a source cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    /// Not `ID=SOURCE`.
    #[error("{0:?}: expected ID=SOURCE (cam0=http://192.168.1.20/stream or cam0=recording/cam0)")]
    Syntax(String),
    /// A source kind this build does not read.
    #[error("{given}: {reason}")]
    Unsupported {
        /// The source.
        given: String,
        /// Why, and what is supported.
        reason: String,
    },
    /// A folder that is not a camera of a sequence.
    #[error("{}: {reason}", path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Where a camera's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// An MJPEG stream over HTTP.
    Mjpeg {
        /// Its URL.
        url: String,
    },
    /// An RTSP stream (H.264 or MJPEG).
    Rtsp {
        /// Its URL, credentials included.
        url: String,
    },
    /// A GStreamer pipeline ending in an appsink.
    Gstreamer {
        /// Its description, `gst-launch-1.0` syntax.
        pipeline: String,
    },
    /// One camera of a recorded sequence, played at its rate.
    Recording {
        /// The sequence folder.
        sequence: PathBuf,
        /// The camera's id in it.
        camera: String,
    },
}

/// One camera to feed: its id on the server and its source.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSource {
    /// The camera's id in the server's array.
    pub id: String,
    /// Its frames.
    pub source: Source,
}

/// Parses `ID=SOURCE`.
pub fn parse_camera_source(text: &str) -> Result<CameraSource, FeedError> {
    let (id, source) = text.split_once('=').ok_or_else(|| FeedError::Syntax(text.to_owned()))?;
    if id.is_empty() || source.is_empty() {
        return Err(FeedError::Syntax(text.to_owned()));
    }
    let unsupported = |reason: &str| FeedError::Unsupported { given: source.to_owned(), reason: reason.to_owned() };
    let source = if source.starts_with("http://") {
        Source::Mjpeg { url: source.to_owned() }
    } else if source.starts_with("https://") {
        return Err(unsupported("no TLS in this build: use http:// on the lab network"));
    } else if source.starts_with("rtsp://") {
        Source::Rtsp { url: source.to_owned() }
    } else if source.starts_with("rtsps://") {
        return Err(unsupported("no TLS in this build: use rtsp:// on the lab network"));
    } else if let Some(pipeline) = source.strip_prefix("gst:") {
        if !cfg!(feature = "gstreamer") {
            return Err(unsupported(
                "this build has no GStreamer: build with `--features gstreamer` (needs Debian's \
                 libgstreamer1.0-dev and libgstreamer-plugins-base1.0-dev)",
            ));
        }
        if pipeline.trim().is_empty() {
            return Err(unsupported("an empty pipeline: gst:v4l2src device=/dev/video0 ! videoconvert ! appsink"));
        }
        Source::Gstreamer { pipeline: pipeline.trim().to_owned() }
    } else {
        let path = Path::new(source);
        if path.join("sensor.yaml").is_file() {
            // A camera folder: its sequence is the parent.
            let camera = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .ok_or_else(|| FeedError::Folder { path: path.to_owned(), reason: "no folder name".into() })?;
            let sequence = path.parent().map_or_else(|| PathBuf::from("."), Path::to_owned);
            Source::Recording { sequence, camera }
        } else if path.join(id).join("sensor.yaml").is_file() {
            Source::Recording { sequence: path.to_owned(), camera: id.to_owned() }
        } else {
            return Err(FeedError::Folder {
                path: path.to_owned(),
                reason: format!("neither a camera folder (holding sensor.yaml) nor a sequence with a camera {id}"),
            });
        }
    };
    Ok(CameraSource { id: id.to_owned(), source })
}

/// Reads the JPEG parts of a `multipart/x-mixed-replace` body.
pub struct MjpegReader<R> {
    reader: std::io::BufReader<R>,
    boundary: Vec<u8>,
    /// The previous part (which had no length) ended by reading the next boundary line.
    at_part: bool,
}

/// Largest part accepted (a 4K JPEG is a few MB).
const MAX_PART_BYTES: usize = 32 << 20;

impl<R: Read> MjpegReader<R> {
    /// A reader of `body` whose parts are separated by `boundary` (from the Content-Type;
    /// a leading `--` is accepted on it or not, as cameras differ).
    pub fn new(body: R, boundary: &str) -> Self {
        let boundary = boundary.trim().trim_matches('"').trim_start_matches("--").as_bytes().to_vec();
        Self { reader: std::io::BufReader::new(body), boundary, at_part: false }
    }

    fn is_boundary(&self, line: &[u8]) -> Option<bool> {
        let line = line.trim_ascii();
        let line = line.strip_prefix(b"--").unwrap_or(line);
        let rest = line.strip_prefix(self.boundary.as_slice())?;
        match rest {
            b"" => Some(false),
            b"--" => Some(true),
            _ => None,
        }
    }

    /// The next part's bytes; `None` at the end of the stream.
    pub fn next_part(&mut self) -> std::io::Result<Option<Vec<u8>>> {
        let invalid = |what: String| std::io::Error::new(std::io::ErrorKind::InvalidData, what);
        let mut line = Vec::new();
        // Up to the boundary line (skipping the preamble, or the CRLF after the last part).
        while !std::mem::take(&mut self.at_part) {
            line.clear();
            if self.reader.read_until(b'\n', &mut line)? == 0 {
                return Ok(None);
            }
            match self.is_boundary(&line) {
                Some(true) => return Ok(None),
                Some(false) => break,
                None if line.len() > MAX_PART_BYTES => return Err(invalid("no boundary in 32 MB".into())),
                None => {}
            }
        }
        let mut length = None;
        loop {
            line.clear();
            if self.reader.read_until(b'\n', &mut line)? == 0 {
                return Ok(None);
            }
            let text = String::from_utf8_lossy(&line);
            let text = text.trim();
            if text.is_empty() {
                break;
            }
            if let Some((name, value)) = text.split_once(':')
                && name.trim().eq_ignore_ascii_case("content-length")
            {
                let n: usize =
                    value.trim().parse().map_err(|_| invalid(format!("Content-Length {:?}", value.trim())))?;
                if n > MAX_PART_BYTES {
                    return Err(invalid(format!("a part of {n} bytes")));
                }
                length = Some(n);
            }
        }
        match length {
            Some(n) => {
                let mut data = vec![0; n];
                self.reader.read_exact(&mut data)?;
                Ok(Some(data))
            }
            None => {
                // No length: the part ends at the next boundary line.
                let mut data = Vec::new();
                loop {
                    line.clear();
                    if self.reader.read_until(b'\n', &mut line)? == 0 {
                        // Cut before its boundary: an incomplete frame is no frame.
                        return Ok(None);
                    }
                    if let Some(end) = self.is_boundary(&line) {
                        // The CRLF before the boundary belongs to it.
                        if data.ends_with(b"\r\n") {
                            data.truncate(data.len() - 2);
                        } else if data.ends_with(b"\n") {
                            data.truncate(data.len() - 1);
                        }
                        self.at_part = !end;
                        return Ok(Some(data));
                    }
                    data.extend_from_slice(&line);
                    if data.len() > MAX_PART_BYTES {
                        return Err(invalid("a part of more than 32 MB".into()));
                    }
                }
            }
        }
    }
}

/// What one camera's feed did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeedStats {
    /// The camera.
    pub id: String,
    /// Frames the server accepted.
    pub posted: u64,
    /// Of those, frames it answered late (their frame-set had gone).
    pub late: u64,
    /// Frames it refused, and frames that could not be read.
    pub failed: u64,
    /// Times the stream was reopened.
    pub reconnects: u64,
    /// The last problem, for the report.
    pub last_error: Option<String>,
    /// The source is done (a recording played to its end, or the frame limit reached).
    pub finished: bool,
    /// Whose clock the posted timestamps are (`sender`, `rtcp`, `pipeline` or `arrival`),
    /// once known.
    pub clock: Option<&'static str>,
}

impl FeedStats {
    /// Counts one frame of a stream, stamped by `clock`: posted, or the reason it was not.
    fn record_frame(&mut self, answer: Result<serde_json::Value, String>, clock: &'static str) {
        self.clock = Some(clock);
        match answer {
            Ok(body) => self.record(Ok(body)),
            Err(e) => {
                self.failed += 1;
                self.last_error = Some(e);
            }
        }
    }

    fn record(&mut self, answer: Result<serde_json::Value, crate::client::ClientError>) {
        match answer {
            Ok(body) => {
                self.posted += 1;
                self.late += u64::from(body["late"] == true);
            }
            Err(e) => {
                self.failed += 1;
                self.last_error = Some(e.to_string());
            }
        }
    }
}

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Sleeps up to `duration`, waking early when `stop` is set; whether it was.
fn sleep_unless(stop: &AtomicBool, duration: Duration) -> bool {
    let until = Instant::now() + duration;
    while Instant::now() < until {
        if stop.load(Ordering::Relaxed) {
            return true;
        }
        std::thread::sleep((until - Instant::now()).min(Duration::from_millis(50)));
    }
    stop.load(Ordering::Relaxed)
}

/// The boundary of a `multipart/x-mixed-replace` content type.
pub fn mjpeg_boundary(content_type: &str) -> Option<String> {
    let mut parts = content_type.split(';');
    let kind = parts.next()?.trim();
    if !kind.eq_ignore_ascii_case("multipart/x-mixed-replace") {
        return None;
    }
    parts.find_map(|p| {
        let (name, value) = p.split_once('=')?;
        name.trim().eq_ignore_ascii_case("boundary").then(|| value.trim().trim_matches('"').to_owned())
    })
}

/// A decoded frame as a file the server reads: PPM/PGM for a server on this machine
/// (`raw`), JPEG at [`rtsp::REENCODE_QUALITY`] elsewhere. `fill` writes the frame's
/// `width * height * channels` bytes (RGB or grey, rows tight) into the slice it is given:
/// for a raw frame that is the file's own pixel block, so the frame is written once, behind
/// its header, with no copy.
fn frame_file(
    width: usize,
    height: usize,
    channels: usize,
    raw: bool,
    fill: impl FnOnce(&mut [u8]),
) -> Result<Vec<u8>, String> {
    if !matches!(channels, 1 | 3) {
        return Err(format!("a frame of {channels} channels: RGB or grey"));
    }
    let size = width * height * channels;
    if raw {
        let header = format!("P{}\n{width} {height}\n255\n", if channels == 3 { 6 } else { 5 });
        let mut out = vec![0; header.len() + size];
        out[..header.len()].copy_from_slice(header.as_bytes());
        fill(&mut out[header.len()..]);
        return Ok(out);
    }
    let mut pixels = vec![0; size];
    fill(&mut pixels);
    let rgb = if channels == 3 { pixels } else { pixels.iter().flat_map(|&v| [v, v, v]).collect() };
    let image = image::RgbImage::from_raw(width as u32, height as u32, rgb)
        .ok_or_else(|| format!("a {width}x{height} frame that does not fit"))?;
    formats::encode_jpeg(&image, rtsp::REENCODE_QUALITY).map_err(|e| format!("JPEG: {e}"))
}

/// One camera's stream being fed: what a session of any source needs.
#[derive(Clone, Copy)]
struct CameraFeed<'a> {
    client: &'a Client,
    id: &'a str,
    url: &'a str,
    limit: Option<u64>,
    stop: &'a AtomicBool,
    stats: &'a Mutex<FeedStats>,
    /// Decoded video goes to the server as raw pixels (it is on this machine), not JPEG.
    raw_frames: bool,
}

/// Whether a server URL names this machine (`localhost`, `127.x.x.x`, `[::1]`): frames
/// decoded from video then go to it raw, costing no encoding.
pub fn is_local_server(url: &str) -> bool {
    url::Url::parse(url).ok().and_then(|u| u.host().map(|h| h.to_owned())).is_some_and(|host| match host {
        url::Host::Domain(d) => d.eq_ignore_ascii_case("localhost"),
        url::Host::Ipv4(ip) => ip.is_loopback(),
        url::Host::Ipv6(ip) => ip.is_loopback(),
    })
}

/// Opens the MJPEG stream once and posts its frames until it ends, fails, `stop` is set or
/// `limit` frames have gone. Ok(true) when done for good.
fn stream_mjpeg(feed: &CameraFeed<'_>) -> Result<bool, String> {
    let CameraFeed { client, id, url, limit, stop, stats, .. } = *feed;
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_connect(Some(Duration::from_secs(5)))
        .build()
        .into();
    let response = agent.get(url).call().map_err(|e| e.to_string())?;
    if response.status() != 200 {
        return Err(format!("HTTP {}", response.status()));
    }
    let content_type =
        response.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or_default().to_owned();
    let boundary = mjpeg_boundary(&content_type)
        .ok_or_else(|| format!("not an MJPEG stream: Content-Type {content_type:?}, not multipart/x-mixed-replace"))?;
    let mut reader = MjpegReader::new(response.into_body().into_reader(), &boundary);
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(true);
        }
        let Some(part) = reader.next_part().map_err(|e| e.to_string())? else {
            return Err("the stream ended".into());
        };
        let timestamp_ns = wall_ns();
        let answer = client.post_camera_frame_clocked(id, timestamp_ns, &part, "arrival");
        let mut s = stats.lock().map_err(|_| "stats poisoned".to_owned())?;
        s.clock = Some("arrival");
        s.record(answer);
        if limit.is_some_and(|n| s.posted + s.failed >= n) {
            return Ok(true);
        }
    }
}

/// Runs `session` (one connection to a stream) until it is done for good or `stop` is set,
/// reopening it after a failure with a backoff of 0.5 s doubling to 10 s (back to 0.5 s
/// once a session has posted frames).
fn reconnecting(feed: &CameraFeed<'_>, session: fn(&CameraFeed<'_>) -> Result<bool, String>) {
    let CameraFeed { id, url, stop, stats, .. } = *feed;
    const FIRST_BACKOFF: Duration = Duration::from_millis(500);
    let mut backoff = FIRST_BACKOFF;
    loop {
        let before = stats.lock().map_or(0, |s| s.posted);
        match session(feed) {
            Ok(_) => break,
            Err(_) if stop.load(Ordering::Relaxed) => break,
            Err(error) => {
                let posted = stats.lock().map_or(0, |s| s.posted);
                if posted > before {
                    backoff = FIRST_BACKOFF;
                }
                tracing::warn!("{id}: {url}: {error}; reopening in {:.1} s", backoff.as_secs_f64());
                if let Ok(mut s) = stats.lock() {
                    s.reconnects += 1;
                    s.last_error = Some(error);
                }
                if sleep_unless(stop, backoff) {
                    break;
                }
                backoff = (backoff * 2).min(Duration::from_secs(10));
            }
        }
    }
    if let Ok(mut s) = stats.lock() {
        s.finished = true;
    }
}

/// Plays one camera of a recording at its rate: frame `t` goes out at `start + (t - t0)`,
/// stamped `t + offset_ns`.
#[allow(clippy::too_many_arguments)]
fn feed_recording(
    client: &Client,
    id: &str,
    stream: &formats::CameraStream,
    t0_ns: u64,
    offset_ns: i128,
    start: Instant,
    limit: Option<u64>,
    stop: &AtomicBool,
    stats: &Mutex<FeedStats>,
) {
    for (k, frame) in stream.frames.iter().enumerate() {
        if limit.is_some_and(|n| k as u64 >= n) {
            break;
        }
        let due = start + Duration::from_nanos(frame.timestamp_ns.saturating_sub(t0_ns));
        if sleep_unless(stop, due.saturating_duration_since(Instant::now())) {
            break;
        }
        let timestamp_ns = u64::try_from(i128::from(frame.timestamp_ns) + offset_ns).unwrap_or(0);
        let answer = std::fs::read(&frame.file)
            .map_err(|e| format!("{}: {e}", frame.file.display()))
            .map(|bytes| client.post_camera_frame(id, timestamp_ns, &bytes));
        if let Ok(mut s) = stats.lock() {
            s.clock = Some("sender");
            match answer {
                Ok(answer) => s.record(answer),
                Err(e) => {
                    s.failed += 1;
                    s.last_error = Some(e);
                }
            }
        }
    }
    if let Ok(mut s) = stats.lock() {
        s.finished = true;
    }
}

/// Feeds every camera from its own thread until all sources are done or `stop` is set;
/// `report` gets every camera's figures every `report_every` (and at the end).
pub fn run_feed(
    client: &Client,
    cameras: &[CameraSource],
    limit: Option<u64>,
    stop: &AtomicBool,
    report_every: Duration,
    report: &dyn Fn(&[FeedStats]),
) -> Result<Vec<FeedStats>, FeedError> {
    // Recordings are opened (and checked) before anything is posted.
    let mut opened: Vec<Option<formats::CameraStream>> = Vec::with_capacity(cameras.len());
    for camera in cameras {
        opened.push(match &camera.source {
            Source::Mjpeg { .. } | Source::Rtsp { .. } | Source::Gstreamer { .. } => None,
            Source::Recording { sequence, camera: name } => {
                let folder_error = |reason: String| FeedError::Folder { path: sequence.clone(), reason };
                let sequence = Sequence::open(sequence).map_err(|e| folder_error(e.to_string()))?;
                let stream = sequence
                    .streams()
                    .iter()
                    .find(|s| &s.id == name)
                    .cloned()
                    .ok_or_else(|| folder_error(format!("no camera {name}")))?;
                Some(stream)
            }
        });
    }
    let raw_frames = is_local_server(client.base());
    // One clock for every recording: the earliest frame goes out now.
    let t0_ns = opened.iter().flatten().filter_map(|s| s.frames.first().map(|f| f.timestamp_ns)).min().unwrap_or(0);
    let start = Instant::now();
    let offset_ns = i128::from(wall_ns()) - i128::from(t0_ns);
    let stats: Vec<Arc<Mutex<FeedStats>>> =
        cameras.iter().map(|c| Arc::new(Mutex::new(FeedStats { id: c.id.clone(), ..FeedStats::default() }))).collect();
    let snapshot = || stats.iter().filter_map(|s| s.lock().ok().map(|s| s.clone())).collect::<Vec<_>>();
    std::thread::scope(|scope| {
        for ((camera, stream), stats) in cameras.iter().zip(&opened).zip(&stats) {
            let client = client.clone();
            scope.spawn(move || {
                let streamed =
                    |url| CameraFeed { client: &client, id: &camera.id, url, limit, stop, stats, raw_frames };
                match (&camera.source, stream) {
                    (Source::Mjpeg { url }, _) => reconnecting(&streamed(url), stream_mjpeg),
                    (Source::Rtsp { url }, _) => reconnecting(&streamed(url), rtsp::stream_rtsp),
                    #[cfg(feature = "gstreamer")]
                    (Source::Gstreamer { pipeline }, _) => reconnecting(&streamed(pipeline), gst::stream_gstreamer),
                    #[cfg(not(feature = "gstreamer"))]
                    (Source::Gstreamer { .. }, _) => {}
                    (Source::Recording { .. }, Some(stream)) => {
                        feed_recording(&client, &camera.id, stream, t0_ns, offset_ns, start, limit, stop, stats);
                    }
                    (Source::Recording { .. }, None) => {}
                }
            });
        }
        let mut last_report = Instant::now();
        loop {
            let now = snapshot();
            if now.iter().all(|s| s.finished) || stop.load(Ordering::Relaxed) {
                break;
            }
            if last_report.elapsed() >= report_every {
                report(&now);
                last_report = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    let last = snapshot();
    report(&last);
    Ok(last)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    fn stream(parts: &[Vec<u8>], lengths: bool, boundary: &str) -> Vec<u8> {
        let mut out = b"preamble the server may send\r\n".to_vec();
        for part in parts {
            out.extend_from_slice(format!("--{boundary}\r\nContent-Type: image/jpeg\r\n").as_bytes());
            if lengths {
                out.extend_from_slice(format!("Content-Length: {}\r\n", part.len()).as_bytes());
            }
            out.extend_from_slice(b"\r\n");
            out.extend_from_slice(part);
            out.extend_from_slice(b"\r\n");
        }
        out.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
        out
    }

    fn parse(bytes: &[u8], boundary: &str) -> std::io::Result<Vec<Vec<u8>>> {
        let mut reader = MjpegReader::new(bytes, boundary);
        let mut parts = Vec::new();
        while let Some(part) = reader.next_part()? {
            parts.push(part);
        }
        Ok(parts)
    }

    #[test]
    fn content_types() {
        assert_eq!(mjpeg_boundary("multipart/x-mixed-replace; boundary=frame").as_deref(), Some("frame"));
        assert_eq!(
            mjpeg_boundary("multipart/x-mixed-replace;boundary=\"--myboundary\"").as_deref(),
            Some("--myboundary")
        );
        assert_eq!(mjpeg_boundary("image/jpeg"), None);
        assert_eq!(mjpeg_boundary("multipart/x-mixed-replace"), None);
    }

    #[test]
    fn local_servers() {
        for url in ["http://127.0.0.1:8080", "http://localhost:80/", "http://[::1]:8080", "http://127.1.2.3"] {
            assert!(is_local_server(url), "{url}");
        }
        for url in ["http://192.168.1.5:8080", "http://ispace.lab", "not a url"] {
            assert!(!is_local_server(url), "{url}");
        }
    }

    #[test]
    fn sources() {
        assert!(matches!(parse_camera_source("cam0=http://10.0.0.5/stream").unwrap().source, Source::Mjpeg { .. }));
        assert!(parse_camera_source("cam0").unwrap_err().to_string().contains("ID=SOURCE"));
        assert!(matches!(parse_camera_source("cam0=rtsp://x/y").unwrap().source, Source::Rtsp { .. }));
        assert!(parse_camera_source("cam0=rtsps://x/y").unwrap_err().to_string().contains("TLS"));
        assert!(parse_camera_source("cam0=https://x/y").unwrap_err().to_string().contains("TLS"));
        assert!(parse_camera_source("cam0=/nonexistent/folder").unwrap_err().to_string().contains("camera folder"));
        let gst = parse_camera_source("cam0=gst:v4l2src ! videoconvert ! appsink");
        if cfg!(feature = "gstreamer") {
            let pipeline = "v4l2src ! videoconvert ! appsink".to_owned();
            assert_eq!(gst.unwrap().source, Source::Gstreamer { pipeline });
            assert!(parse_camera_source("cam0=gst: ").unwrap_err().to_string().contains("empty pipeline"));
        } else {
            assert!(gst.unwrap_err().to_string().contains("--features gstreamer"));
        }
    }

    proptest! {
        /// Frames come back byte for byte, with and without Content-Length, whatever bytes
        /// (CRLFs, boundary-like runs) they hold.
        #[test]
        fn parts_round_trip(
            parts in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..6),
            lengths: bool,
        ) {
            let boundary = "ispaceframe";
            // Without lengths a part must not contain its own boundary line.
            let parts: Vec<Vec<u8>> = parts
                .into_iter()
                .map(|p| if lengths { p } else { p.into_iter().map(|b| if b == b'\n' { b'x' } else { b }).collect() })
                .collect();
            let parsed = parse(&stream(&parts, lengths, boundary), boundary).unwrap();
            prop_assert_eq!(parsed, parts);
        }

        /// Arbitrary bytes never panic the reader.
        #[test]
        fn arbitrary_bytes_are_an_error_or_parts(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let _ = parse(&bytes, "b");
        }
    }
}
