//! RTSP camera sources: `rtsp://[user:password@]HOST[:PORT]/PATH`, H.264 or MJPEG video,
//! read with `retina` (pure Rust, RTP over the RTSP TCP connection) and H.264 decoded with
//! `openh264`.
//!
//! A frame's time is the camera's wall clock when the camera sends RTCP sender reports
//! (each report pairs its NTP time with an RTP time; a frame's RTP time is carried over
//! from the latest): posted as `clock=rtcp`. A camera that sends none within
//! [`SENDER_REPORT_WAIT`], or whose clock is more than [`MAX_CLOCK_ERROR`] away from this
//! machine's, is stamped by arrival (`clock=arrival`, said once on stderr): frames before
//! the first report are not posted, so one session never mixes two clocks.

use super::{CameraFeed, wall_ns};
use futures_util::StreamExt;
use retina::client::{Credentials, PlayOptions, Session, SessionOptions, SetupOptions};
use retina::codec::{CodecItem, FrameFormat};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long a session waits for the camera's first sender report before it stamps frames
/// by arrival. RTP senders report every 5 s (RFC 3550's minimum interval), the first one
/// sooner.
pub const SENDER_REPORT_WAIT: Duration = Duration::from_secs(6);

/// A camera clock further than this from the feeder's is not trusted (an unset clock, a
/// camera without NTP): such a camera is stamped by arrival.
pub const MAX_CLOCK_ERROR: Duration = Duration::from_secs(2);

/// A session that has delivered no frame for this long is reopened.
const IDLE: Duration = Duration::from_secs(5);

/// Time allowed for DESCRIBE, SETUP and PLAY.
const HANDSHAKE: Duration = Duration::from_secs(10);

/// JPEG quality of decoded H.264 frames re-encoded for a server on another machine: high
/// enough that the re-encoding adds far less than the H.264 coding did. A server on this
/// machine gets the raw pixels (PPM): encoding a 640x480 frame costs more CPU than
/// decoding it.
pub const REENCODE_QUALITY: u8 = 95;

/// Whose clock a frame's timestamp is, as `POST /cameras/{id}/frames?clock=` takes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameClock {
    /// The camera's wall clock from RTCP sender reports.
    Rtcp,
    /// When the frame reached the feeder.
    Arrival,
}

impl FrameClock {
    /// The query value.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rtcp => "rtcp",
            Self::Arrival => "arrival",
        }
    }
}

/// Nanoseconds since the Unix epoch of an NTP timestamp (32.32 fixed point seconds since
/// 1900); `None` before 1970.
pub fn ntp_to_unix_ns(ntp: u64) -> Option<u64> {
    let since = ntp.checked_sub(retina::UNIX_EPOCH.0)?;
    let seconds = since >> 32;
    let fraction_ns = ((since & 0xFFFF_FFFF) * 1_000_000_000) >> 32;
    seconds.checked_mul(1_000_000_000)?.checked_add(fraction_ns)
}

/// Maps a stream's RTP times to wall-clock nanoseconds from its sender reports.
#[derive(Debug, Clone)]
pub struct SenderClock {
    clock_rate_hz: u32,
    /// The latest report: (extended RTP time, Unix ns).
    report: Option<(i64, u64)>,
    /// Stamping by arrival for the rest of the session, and why.
    fallback: Option<String>,
    started: Instant,
}

impl SenderClock {
    /// A clock for a stream of `clock_rate_hz` (90 kHz for video), opened at `started`.
    pub fn new(clock_rate_hz: u32, started: Instant) -> Self {
        Self { clock_rate_hz: clock_rate_hz.max(1), report: None, fallback: None, started }
    }

    /// Takes a sender report pairing `rtp` (extended) with `ntp`, received at `arrival_ns`
    /// on the feeder's clock. A report far from the feeder's clock switches to arrival
    /// time; the reason is returned the first time.
    pub fn sender_report(&mut self, rtp: i64, ntp: u64, arrival_ns: u64) -> Option<String> {
        if self.fallback.is_some() {
            return None;
        }
        let Some(unix_ns) = ntp_to_unix_ns(ntp) else {
            return self.fall_back("its sender reports' clock is before 1970 (not set)".into());
        };
        let error_s = (unix_ns as f64 - arrival_ns as f64) / 1e9;
        if error_s.abs() > MAX_CLOCK_ERROR.as_secs_f64() {
            return self.fall_back(format!("its clock is {error_s:+.1} s from this machine's (no NTP?)"));
        }
        self.report = Some((rtp, unix_ns));
        None
    }

    fn fall_back(&mut self, reason: String) -> Option<String> {
        if self.report.is_some() && self.fallback.is_none() {
            // Reports were good earlier: keep using the last good one rather than switch
            // clocks mid-session.
            return None;
        }
        self.fallback = Some(reason.clone());
        Some(reason)
    }

    /// The timestamp of a frame of (extended) RTP time `rtp` that arrived at `arrival_ns`
    /// (`now` on the monotonic clock), and whose clock it is; `None` while waiting for the
    /// first sender report. The second value is a reason, given once, when the wait ends
    /// without one.
    pub fn stamp(&mut self, rtp: i64, arrival_ns: u64, now: Instant) -> (Option<(u64, FrameClock)>, Option<String>) {
        if let Some((report_rtp, report_ns)) = self.report {
            // Integer nanoseconds: an f64 of today's Unix time in ns is off by up to 128 ns.
            let offset_ns = i128::from(rtp - report_rtp) * 1_000_000_000 / i128::from(self.clock_rate_hz);
            let ns = u64::try_from((i128::from(report_ns) + offset_ns).max(0)).unwrap_or(u64::MAX);
            return (Some((ns, FrameClock::Rtcp)), None);
        }
        if self.fallback.is_some() {
            return (Some((arrival_ns, FrameClock::Arrival)), None);
        }
        if now.duration_since(self.started) < SENDER_REPORT_WAIT {
            return (None, None);
        }
        let reason = format!("no RTCP sender report in {} s", SENDER_REPORT_WAIT.as_secs());
        self.fallback = Some(reason.clone());
        (Some((arrival_ns, FrameClock::Arrival)), Some(reason))
    }
}

/// Turns a stream's frames into images the server takes.
enum Decoder {
    /// H.264 (Annex B with parameter sets at every key frame) decoded, then sent as raw
    /// pixels (PPM) or re-encoded as JPEG.
    H264 { decoder: Box<openh264::decoder::Decoder>, raw: bool },
    /// RFC 2435 JPEG: retina hands over complete JPEG files.
    Jpeg,
}

impl Decoder {
    fn is_video(&self) -> bool {
        matches!(self, Self::H264 { .. })
    }

    /// The frame as an image file; `None` when the decoder needs more data (before the
    /// first key frame).
    fn image(&mut self, data: &[u8]) -> Result<Option<Vec<u8>>, String> {
        match self {
            Self::Jpeg => Ok(Some(data.to_vec())),
            Self::H264 { decoder, raw } => {
                use openh264::formats::YUVSource;
                let Some(yuv) = decoder.decode(data).map_err(|e| format!("H.264: {e}"))? else {
                    return Ok(None);
                };
                let (width, height) = yuv.dimensions();
                super::frame_file(width, height, 3, *raw, |rgb| yuv.write_rgb8(rgb)).map(Some)
            }
        }
    }
}

/// The URL without its user info, and the credentials it held.
fn split_credentials(url: &str) -> Result<(url::Url, Option<Credentials>), String> {
    let mut url = url::Url::parse(url).map_err(|e| format!("not a URL: {e}"))?;
    let creds = (!url.username().is_empty()).then(|| Credentials {
        username: percent_decode(url.username()),
        password: percent_decode(url.password().unwrap_or_default()),
    });
    // Both succeed on an rtsp:// URL with a host.
    let _ = url.set_username("");
    let _ = url.set_password(None);
    Ok((url, creds))
}

fn percent_decode(text: &str) -> String {
    percent_encoding::percent_decode_str(text).decode_utf8_lossy().into_owned()
}

/// `future`, given up after [`HANDSHAKE`] or when `stop` is set.
async fn within<T, E: std::fmt::Display>(
    what: &str,
    stop: &AtomicBool,
    future: impl std::future::Future<Output = Result<T, E>>,
) -> Result<T, String> {
    let stopped = async {
        while !stop.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    tokio::select! {
        result = tokio::time::timeout(HANDSHAKE, future) => match result {
            Ok(result) => result.map_err(|e| format!("{what}: {e}")),
            Err(_) => Err(format!("{what}: no answer in {} s", HANDSHAKE.as_secs())),
        },
        () = stopped => Err("stopped".into()),
    }
}

/// Opens the RTSP session once and posts its frames until it ends, fails, `stop` is set or
/// `limit` frames have gone. Ok(true) when done for good.
pub(super) fn stream_rtsp(feed: &CameraFeed<'_>) -> Result<bool, String> {
    let runtime =
        tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(|e| format!("runtime: {e}"))?;
    runtime.block_on(session(feed))
}

async fn session(feed: &CameraFeed<'_>) -> Result<bool, String> {
    let CameraFeed { client, id, url, limit, stop, stats, .. } = *feed;
    let (url, creds) = split_credentials(url)?;
    let options = SessionOptions::default().creds(creds).user_agent(format!("ispace/{}", env!("CARGO_PKG_VERSION")));
    let mut described = within("DESCRIBE", stop, Session::describe(url, options)).await?;
    let streams = described.streams();
    let Some(index) = streams.iter().position(|s| s.media() == "video" && matches!(s.encoding_name(), "h264" | "jpeg"))
    else {
        let offered: Vec<String> = streams.iter().map(|s| format!("{} {}", s.media(), s.encoding_name())).collect();
        return Err(format!("no H.264 or MJPEG video stream; the camera offers [{}]", offered.join(", ")));
    };
    let clock_rate_hz = streams[index].clock_rate_hz();
    let mut decoder = if streams[index].encoding_name() == "h264" {
        let decoder = openh264::decoder::Decoder::new().map_err(|e| format!("H.264 decoder: {e}"))?;
        Decoder::H264 { decoder: Box::new(decoder), raw: feed.raw_frames }
    } else {
        Decoder::Jpeg
    };
    within("SETUP", stop, described.setup(index, SetupOptions::default().frame_format(FrameFormat::SIMPLE))).await?;
    let playing = within("PLAY", stop, described.play(PlayOptions::default())).await?;
    let mut demuxed = playing.demuxed().map_err(|e| e.to_string())?;
    let mut clock = SenderClock::new(clock_rate_hz, Instant::now());
    let mut last_frame = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(true);
        }
        let item = match tokio::time::timeout(Duration::from_millis(200), demuxed.next()).await {
            Err(_) => {
                if last_frame.elapsed() > IDLE {
                    return Err(format!("no frame for {} s", IDLE.as_secs()));
                }
                continue;
            }
            Ok(None) => return Err("the stream ended".into()),
            Ok(Some(Err(e))) => return Err(e.to_string()),
            Ok(Some(Ok(item))) => item,
        };
        match item {
            CodecItem::Rtcp(rtcp) if rtcp.stream_id() == index => {
                let report = rtcp.rtp_timestamp().and_then(|rtp| {
                    let sr = rtcp.pkts().next()?.as_sender_report().ok()??;
                    Some((rtp.timestamp(), sr.ntp_timestamp().0))
                });
                if let Some((rtp, ntp)) = report
                    && let Some(reason) = clock.sender_report(rtp, ntp, wall_ns())
                {
                    tracing::warn!("{id}: {reason}; stamping its frames by arrival");
                }
            }
            CodecItem::VideoFrame(frame) if frame.stream_id() == index => {
                last_frame = Instant::now();
                let (stamp, reason) = clock.stamp(frame.timestamp().timestamp(), wall_ns(), Instant::now());
                if let Some(reason) = reason {
                    tracing::warn!("{id}: {reason}; stamping its frames by arrival");
                }
                // The decoder sees every frame (later ones depend on earlier ones), posted or not.
                let image = decoder.image(frame.data());
                let Some((timestamp_ns, frame_clock)) = stamp else { continue };
                let answer = match image {
                    // H.264 codes colour at half resolution (4:2:0), as JPEG mostly does.
                    Ok(Some(image)) => client
                        .post_camera_frame_coded(id, timestamp_ns, &image, frame_clock.name(), decoder.is_video())
                        .map_err(|e| e.to_string()),
                    Ok(None) => continue,
                    Err(e) => Err(e),
                };
                let mut s = stats.lock().map_err(|_| "stats poisoned".to_owned())?;
                s.record_frame(answer, frame_clock.name());
                if limit.is_some_and(|n| s.posted + s.failed >= n) {
                    return Ok(true);
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const NTP_2026: u64 = (retina::UNIX_EPOCH.0 >> 32) + 1_798_000_000;

    #[test]
    fn ntp_times() {
        assert_eq!(ntp_to_unix_ns(retina::UNIX_EPOCH.0), Some(0));
        assert_eq!(ntp_to_unix_ns(retina::UNIX_EPOCH.0 + (3 << 32) + (1 << 31)), Some(3_500_000_000));
        assert_eq!(ntp_to_unix_ns(12), None);
    }

    #[test]
    fn frames_carry_the_sender_clock_from_the_latest_report() {
        let start = Instant::now();
        let mut clock = SenderClock::new(90_000, start);
        let unix_ns = (NTP_2026 - (retina::UNIX_EPOCH.0 >> 32)) * 1_000_000_000;
        // Before a report, nothing is posted.
        assert_eq!(clock.stamp(1000, unix_ns, start), (None, None));
        assert_eq!(clock.sender_report(9000, NTP_2026 << 32, unix_ns + 40_000_000), None);
        // 1/15 s after the report in RTP ticks.
        let (stamp, _) = clock.stamp(9000 + 6000, unix_ns + 999, start);
        assert_eq!(stamp, Some((unix_ns + 66_666_666, FrameClock::Rtcp)));
        // A frame before the report (RTP times are extended, so they may be smaller).
        let (stamp, _) = clock.stamp(9000 - 90_000, 0, start);
        assert_eq!(stamp, Some((unix_ns - 1_000_000_000, FrameClock::Rtcp)));
    }

    #[test]
    fn no_report_or_a_wrong_clock_means_arrival_time() {
        let start = Instant::now();
        let mut clock = SenderClock::new(90_000, start);
        let later = start + SENDER_REPORT_WAIT + Duration::from_millis(1);
        let (stamp, reason) = clock.stamp(0, 123, later);
        assert_eq!(stamp, Some((123, FrameClock::Arrival)));
        assert!(reason.unwrap().contains("no RTCP sender report"));
        assert_eq!(clock.stamp(0, 124, later), (Some((124, FrameClock::Arrival)), None));

        let mut clock = SenderClock::new(90_000, start);
        let unix_ns = (NTP_2026 - (retina::UNIX_EPOCH.0 >> 32)) * 1_000_000_000;
        let reason = clock.sender_report(0, (NTP_2026 + 30) << 32, unix_ns).unwrap();
        assert!(reason.contains("+30.0 s"), "{reason}");
        assert_eq!(clock.stamp(0, 5, start).0, Some((5, FrameClock::Arrival)));

        let mut clock = SenderClock::new(90_000, start);
        assert!(clock.sender_report(0, 77, unix_ns).unwrap().contains("before 1970"));
    }

    /// A textured frame through openh264's encoder, then the feed's decoder: raw PPM and
    /// re-encoded JPEG both give the picture back, to the H.264 coding's error.
    #[test]
    fn h264_frames_become_images_the_server_reads() {
        let (w, h) = (96usize, 64usize);
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                let v = (128.0 + 90.0 * ((x as f64) * 0.21).sin() * ((y as f64) * 0.13).cos()) as u8;
                [v, v / 2 + 40, 255 - v]
            })
            .collect();
        let yuv = openh264::formats::YUVBuffer::from_rgb8_source(openh264::formats::RgbSliceU8::new(&rgb, (w, h)));
        let mut encoder = openh264::encoder::Encoder::new().unwrap();
        let stream = encoder.encode(&yuv).unwrap().to_vec();
        for raw in [true, false] {
            let decoder = openh264::decoder::Decoder::new().unwrap();
            let mut decoder = Decoder::H264 { decoder: Box::new(decoder), raw };
            let bytes = decoder.image(&stream).unwrap().expect("a key frame decodes on its own");
            assert_eq!(bytes.starts_with(b"P6"), raw);
            let (luma, colour) = formats::decode_frame(&bytes).unwrap();
            assert_eq!((luma.width() as usize, luma.height() as usize), (w, h));
            assert!(colour.is_some());
            let error: f64 = rgb
                .chunks_exact(3)
                .zip(luma.as_raw())
                .map(|(p, l)| {
                    let truth = (0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])) / 255.0;
                    (truth - f64::from(*l)).abs()
                })
                .sum::<f64>()
                / (w * h) as f64;
            assert!(error < 0.03, "raw {raw}: mean luma error {error}");
        }
    }

    #[test]
    fn credentials_leave_the_url() {
        let (url, creds) = split_credentials("rtsp://admin:p%40ss@10.0.0.7:554/Streaming/101").unwrap();
        assert_eq!(url.as_str(), "rtsp://10.0.0.7:554/Streaming/101");
        assert_eq!(creds, Some(Credentials { username: "admin".into(), password: "p@ss".into() }));
        assert_eq!(split_credentials("rtsp://cam/x").unwrap().1, None);
        assert!(split_credentials("rtsp//cam").is_err());
    }
}
