//! GStreamer pipelines as camera sources (cargo feature `gstreamer`): `cam0=gst:PIPELINE`,
//! any pipeline in `gst-launch-1.0` syntax ending in an `appsink`, such as
//! `v4l2src device=/dev/video0 ! videoconvert ! appsink` (a USB camera),
//! `aravissrc camera-name=X ! videoconvert ! appsink` (GigE Vision) or
//! `filesrc location=run.mp4 ! decodebin ! videoconvert ! appsink` (a file, played at its rate).
//! A pipeline that names no `appsink` gets `! videoconvert ! appsink` appended.
//!
//! The appsink takes RGB, GRAY8 or JPEG (its own `caps=` win when given): JPEG goes to the
//! server as it came, raw pixels as PPM/PGM to a server on this machine and as JPEG
//! elsewhere, as decoded RTSP video does.
//!
//! A frame's time is its buffer's presentation time on the pipeline's clock (for `v4l2src`
//! the driver's capture time), moved to this machine's wall clock by the pipeline clock's
//! current offset: posted as `clock=pipeline`. A buffer without a time is stamped by
//! arrival. The appsink keeps only the newest two frames: a feeder that falls behind skips
//! frames, it never queues them. An error on the pipeline's bus (a camera unplugged, caps
//! that do not negotiate) ends the session and [`super::reconnecting`] rebuilds the
//! pipeline with its backoff; the end of the stream (a file played out) ends the feed.

use super::{CameraFeed, frame_file, wall_ns};
use gst::prelude::*;
use gst_video::prelude::*;
use gstreamer as gst;
use gstreamer_app as gst_app;
use gstreamer_video as gst_video;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// A pipeline that has delivered no frame for this long is rebuilt (as an idle RTSP
/// session is reopened).
const IDLE: Duration = Duration::from_secs(5);

/// The pipeline description with an appsink at its end (appended when it names none).
pub fn with_appsink(description: &str) -> String {
    let names_appsink = description.split(|c: char| c.is_whitespace() || c == '!').any(|word| word == "appsink");
    if names_appsink {
        description.trim().to_owned()
    } else {
        format!("{} ! videoconvert ! appsink", description.trim())
    }
}

/// Stops the pipeline whatever way the session ends (a running pipeline holds the camera).
struct Running(gst::Pipeline);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.set_state(gst::State::Null);
    }
}

/// What a bus error means for the user, with a hint for the common one.
fn bus_error(error: &gst::message::Error) -> String {
    let source = error.src().map(|s| s.path_string().to_string()).unwrap_or_default();
    let debug = error.debug().map(|d| d.to_string()).unwrap_or_default();
    let hint = if debug.contains("not-negotiated") {
        "; the appsink takes RGB, GRAY8 or JPEG: put `videoconvert` before it"
    } else {
        ""
    };
    format!("GStreamer: {} ({source}){hint}", error.error())
}

/// The first error waiting on the bus, for the user.
fn pending_error(bus: &gst::Bus) -> Option<String> {
    let message = bus.pop_filtered(&[gst::MessageType::Error])?;
    match message.view() {
        gst::MessageView::Error(e) => Some(bus_error(e)),
        _ => None,
    }
}

/// A sample as an image file the server reads, and whether its colour is coded coarser
/// than its brightness (raw video from a camera almost always is: YUY2, I420, NV12).
fn sample_file(sample: &gst::Sample, raw: bool) -> Result<(Vec<u8>, bool), String> {
    let caps = sample.caps().ok_or("a sample without caps")?;
    let structure = caps.structure(0).ok_or("a sample with empty caps")?;
    let buffer = sample.buffer().ok_or("a sample without a buffer")?;
    if structure.name() == "image/jpeg" {
        let map = buffer.map_readable().map_err(|e| format!("buffer: {e}"))?;
        return Ok((map.as_slice().to_vec(), false));
    }
    let info = gst_video::VideoInfo::from_caps(caps).map_err(|e| format!("caps {caps}: {e}"))?;
    let channels = match info.format() {
        gst_video::VideoFormat::Rgb => 3,
        gst_video::VideoFormat::Gray8 => 1,
        other => return Err(format!("a {other:?} frame: the appsink takes RGB, GRAY8 or JPEG")),
    };
    let frame = gst_video::VideoFrameRef::from_buffer_ref_readable(buffer, &info).map_err(|e| format!("frame: {e}"))?;
    let (width, height) = (info.width() as usize, info.height() as usize);
    let stride = usize::try_from(frame.plane_stride()[0]).map_err(|_| "a negative stride".to_owned())?;
    let data = frame.plane_data(0).map_err(|e| format!("frame: {e}"))?;
    let row = width * channels;
    if stride < row || data.len() < stride * (height.max(1) - 1) + row {
        return Err(format!("a {width}x{height} frame of {} bytes with stride {stride}", data.len()));
    }
    // Rows are padded to 4 bytes in GStreamer's layout; the server wants them tight.
    let file = frame_file(width, height, channels, raw, |pixels| {
        for (y, out) in pixels.chunks_exact_mut(row).enumerate() {
            out.copy_from_slice(&data[y * stride..y * stride + row]);
        }
    })?;
    Ok((file, channels == 3))
}

/// The sample's capture time on this machine's wall clock: its presentation time on the
/// pipeline clock, less how long ago that was on the same clock.
fn capture_wall_ns(pipeline: &gst::Pipeline, buffer: &gst::BufferRef) -> Option<u64> {
    let pts = buffer.pts()?;
    let clock = pipeline.clock()?;
    let captured = pipeline.base_time()? + pts;
    let age = clock.time().checked_sub(captured).map_or(0, |age| age.nseconds());
    Some(wall_ns().saturating_sub(age))
}

/// Builds and plays the pipeline once and posts its frames until it ends, fails, `stop`
/// is set or `limit` frames have gone. Ok(true) when done for good.
pub(super) fn stream_gstreamer(feed: &CameraFeed<'_>) -> Result<bool, String> {
    let CameraFeed { client, id, url: description, limit, stop, stats, raw_frames } = *feed;
    gst::init().map_err(|e| format!("GStreamer: {e}"))?;
    let description = with_appsink(description);
    let element = gst::parse::launch(&description).map_err(|e| format!("pipeline {description:?}: {e}"))?;
    let pipeline = match element.downcast::<gst::Pipeline>() {
        Ok(pipeline) => pipeline,
        // A single element parses to itself: wrap it.
        Err(element) => {
            let pipeline = gst::Pipeline::new();
            pipeline.add(&element).map_err(|e| format!("pipeline: {e}"))?;
            pipeline
        }
    };
    let sink = pipeline
        .iterate_sinks()
        .into_iter()
        .filter_map(Result::ok)
        .find_map(|e| e.downcast::<gst_app::AppSink>().ok())
        .ok_or_else(|| format!("pipeline {description:?} has no appsink"))?;
    if sink.caps().is_none() {
        let mut caps = gst::Caps::builder("video/x-raw").field("format", gst::List::new(["RGB", "GRAY8"])).build();
        caps.make_mut().append(gst::Caps::builder("image/jpeg").build());
        sink.set_caps(Some(&caps));
    }
    sink.set_max_buffers(2);
    sink.set_drop(true);
    let bus = pipeline.bus().ok_or("a pipeline without a bus")?;
    let running = Running(pipeline);
    running.0.set_state(gst::State::Playing).map_err(|_| {
        // The reason is on the bus.
        pending_error(&bus).unwrap_or_else(|| format!("pipeline {description:?} does not start"))
    })?;
    let mut last_frame = Instant::now();
    let mut said_arrival = false;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(true);
        }
        if let Some(error) = pending_error(&bus) {
            return Err(error);
        }
        let Some(sample) = sink.try_pull_sample(gst::ClockTime::from_mseconds(200)) else {
            if sink.is_eos() {
                // A stream cut by an error also ends in EOS: the error is the news.
                if let Some(error) = pending_error(&bus) {
                    return Err(error);
                }
                tracing::info!("{id}: the pipeline reached its end");
                return Ok(true);
            }
            if last_frame.elapsed() > IDLE {
                return Err(format!("no frame for {} s", IDLE.as_secs()));
            }
            continue;
        };
        last_frame = Instant::now();
        let stamp = sample.buffer().and_then(|b| capture_wall_ns(&running.0, b));
        let (timestamp_ns, clock) = stamp.map_or_else(|| (wall_ns(), "arrival"), |t| (t, "pipeline"));
        if stamp.is_none() && !std::mem::replace(&mut said_arrival, true) {
            tracing::warn!("{id}: the pipeline's buffers carry no time; stamping its frames by arrival");
        }
        let answer = sample_file(&sample, raw_frames).and_then(|(image, coarse_colour)| {
            client.post_camera_frame_coded(id, timestamp_ns, &image, clock, coarse_colour).map_err(|e| e.to_string())
        });
        let mut s = stats.lock().map_err(|_| "stats poisoned".to_owned())?;
        s.record_frame(answer, clock);
        if limit.is_some_and(|n| s.posted + s.failed >= n) {
            return Ok(true);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::client::Client;
    use crate::feed::FeedStats;
    use std::sync::Mutex;
    use std::sync::atomic::AtomicBool;

    #[test]
    fn an_appsink_is_appended_when_none_is_named() {
        assert_eq!(with_appsink("v4l2src"), "v4l2src ! videoconvert ! appsink");
        assert_eq!(with_appsink("videotestsrc ! appsink name=x"), "videotestsrc ! appsink name=x");
        assert_eq!(with_appsink("videotestsrc ! appsink"), "videotestsrc ! appsink");
        // A property value mentioning appsink is not one.
        assert_eq!(
            with_appsink("filesrc location=appsink.mp4"),
            "filesrc location=appsink.mp4 ! videoconvert ! appsink"
        );
    }

    /// Runs one session of `pipeline` against a server that is not there (every post
    /// fails): what the session returned and the camera's figures.
    fn session(pipeline: &str) -> (Result<bool, String>, FeedStats) {
        // Port 9 (discard) on loopback: nothing listens, posts fail at once.
        let client = Client::new("http://127.0.0.1:9", None);
        let stats = Mutex::new(FeedStats::default());
        let stop = AtomicBool::new(false);
        let feed = CameraFeed {
            client: &client,
            id: "cam0",
            url: pipeline,
            limit: None,
            stop: &stop,
            stats: &stats,
            raw_frames: true,
        };
        let result = stream_gstreamer(&feed);
        (result, stats.into_inner().unwrap())
    }

    #[test]
    fn a_pipeline_that_ends_ends_the_feed_after_its_frames() {
        let (result, stats) = session("videotestsrc num-buffers=4 is-live=true ! video/x-raw,width=64,height=48");
        assert_eq!(result, Ok(true));
        assert_eq!((stats.posted, stats.failed), (0, 4), "{stats:?}");
        assert_eq!(stats.clock, Some("pipeline"));
    }

    #[test]
    fn bad_pipelines_are_clear_errors() {
        let (result, _) = session("nosuchelement ! appsink");
        assert!(result.unwrap_err().contains("nosuchelement"));
        // An appsink (appended) cannot follow a sink.
        let (result, _) = session("videotestsrc ! fakesink");
        let error = result.unwrap_err();
        assert!(error.contains("fakesink ! videoconvert ! appsink"), "{error}");
        // Raw video the appsink does not take, without a converter.
        let (result, _) = session("videotestsrc ! video/x-raw,format=YUY2 ! appsink");
        assert!(result.unwrap_err().contains("put `videoconvert` before it"));
    }

    /// A raw RGB sample whose rows are padded (65 pixels, 195 bytes, stride 196) becomes a
    /// tight PPM with every pixel where it was; GRAY8 a PGM; JPEG stays as it came.
    #[test]
    fn samples_become_tight_image_files() {
        gst::init().unwrap();
        let (width, height, stride) = (65usize, 31usize, 196usize);
        let mut data = vec![0u8; stride * height];
        for y in 0..height {
            for x in 0..width * 3 {
                data[y * stride + x] = ((x * 7 + y * 13) % 251) as u8;
            }
            // Padding a tight copy must not carry.
            data[y * stride + width * 3] = 255;
        }
        let caps = gst_video::VideoInfo::builder(gst_video::VideoFormat::Rgb, width as u32, height as u32)
            .build()
            .unwrap()
            .to_caps()
            .unwrap();
        let sample = gst::Sample::builder().buffer(&gst::Buffer::from_slice(data.clone())).caps(&caps).build();
        let (file, coarse) = sample_file(&sample, true).unwrap();
        assert!(coarse);
        let image = image::load_from_memory(&file).unwrap().to_rgb8();
        assert_eq!(image.dimensions(), (65, 31));
        for (x, y, pixel) in image.enumerate_pixels() {
            let (x, y) = (x as usize, y as usize);
            assert_eq!(pixel.0, [0, 1, 2].map(|c| data[y * stride + x * 3 + c]), "({x}, {y})");
        }
        // The same frame for a server elsewhere: a JPEG close to it.
        let (jpeg, _) = sample_file(&sample, false).unwrap();
        assert!(jpeg.starts_with(&[0xff, 0xd8]));
        assert_eq!(image::load_from_memory(&jpeg).unwrap().to_rgb8().dimensions(), (65, 31));

        let grey = gst_video::VideoInfo::builder(gst_video::VideoFormat::Gray8, 5, 2).build().unwrap();
        let pixels = vec![1u8, 2, 3, 4, 5, 0, 0, 0, 6, 7, 8, 9, 10, 0, 0, 0];
        let sample =
            gst::Sample::builder().buffer(&gst::Buffer::from_slice(pixels)).caps(&grey.to_caps().unwrap()).build();
        let (file, coarse) = sample_file(&sample, true).unwrap();
        assert!(!coarse);
        assert_eq!(image::load_from_memory(&file).unwrap().to_luma8().into_raw(), (1..=10).collect::<Vec<u8>>());

        let jpeg_caps = gst::Caps::builder("image/jpeg").build();
        let sample = gst::Sample::builder().buffer(&gst::Buffer::from_slice(jpeg.clone())).caps(&jpeg_caps).build();
        assert_eq!(sample_file(&sample, true).unwrap().0, jpeg);

        let i420 = gst_video::VideoInfo::builder(gst_video::VideoFormat::I420, 4, 4).build().unwrap();
        let sample = gst::Sample::builder()
            .buffer(&gst::Buffer::from_slice(vec![0u8; 24]))
            .caps(&i420.to_caps().unwrap())
            .build();
        assert!(sample_file(&sample, true).unwrap_err().contains("RGB, GRAY8 or JPEG"));
    }
}
