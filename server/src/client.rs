//! A small blocking HTTP client of the API, for `ispace post` (and the tests).

use std::io::Read;
use std::time::Duration;

/// A failed call: transport, or an error status with the server's problem detail.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server could not be reached or the connection broke.
    #[error("{url}: {source}")]
    Transport {
        /// The URL.
        url: String,
        /// Why.
        source: ureq::Error,
    },
    /// The server answered with an error.
    #[error("{url}: HTTP {status}: {detail}")]
    Status {
        /// The URL.
        url: String,
        /// The status code.
        status: u16,
        /// The problem's `detail` (or the body).
        detail: String,
    },
    /// The answer is not the JSON expected.
    #[error("{url}: unexpected answer: {detail}")]
    Body {
        /// The URL.
        url: String,
        /// Why.
        detail: String,
    },
}

/// A client of one server.
#[derive(Clone)]
pub struct Client {
    base: String,
    token: Option<String>,
    agent: ureq::Agent,
}

/// `request` with `Authorization: Bearer TOKEN` when there is a token.
pub fn with_token<B>(request: ureq::RequestBuilder<B>, token: Option<&str>) -> ureq::RequestBuilder<B> {
    match token {
        Some(token) => request.header("Authorization", format!("Bearer {token}")),
        None => request,
    }
}

impl Client {
    /// A client of `base` (`http://host:port`), with the bearer token for every call.
    pub fn new(base: &str, token: Option<String>) -> Self {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_connect(Some(Duration::from_secs(10)))
            .build()
            .into();
        Self { base: base.trim_end_matches('/').to_owned(), token, agent }
    }

    fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    fn finish(
        url: String,
        response: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<String, ClientError> {
        let response = response.map_err(|source| ClientError::Transport { url: url.clone(), source })?;
        let status = response.status().as_u16();
        let text = response
            .into_body()
            .with_config()
            .limit(1 << 30)
            .read_to_string()
            .map_err(|source| ClientError::Transport { url: url.clone(), source })?;
        if status >= 400 {
            let detail = serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v["detail"].as_str().map(str::to_owned))
                .unwrap_or(text);
            return Err(ClientError::Status { url, status, detail });
        }
        Ok(text)
    }

    /// The bearer token, if any.
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    /// `GET url`, with the token.
    fn get_request(&self, url: &str) -> Result<ureq::http::Response<ureq::Body>, ureq::Error> {
        with_token(self.agent.get(url), self.token.as_deref()).call()
    }

    /// `GET path` as JSON.
    pub fn get(&self, path: &str) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let text = Self::finish(url.clone(), self.get_request(&url))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// `GET path` as text (a CSV or TUM trajectory).
    pub fn get_text(&self, path: &str) -> Result<String, ClientError> {
        let url = self.url(path);
        Self::finish(url.clone(), self.get_request(&url))
    }

    /// `POST path` with a streamed body of `content_type`.
    pub fn post_stream(
        &self,
        path: &str,
        content_type: &str,
        body: &mut dyn Read,
    ) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let request = with_token(self.agent.post(&url).header("Content-Type", content_type), self.token.as_deref());
        let text = Self::finish(url.clone(), request.send(ureq::SendBody::from_reader(body)))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// `PUT path` with a JSON body.
    pub fn put_json(&self, path: &str, body: &serde_json::Value) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let request =
            with_token(self.agent.put(&url).header("Content-Type", "application/json"), self.token.as_deref());
        let text = Self::finish(url.clone(), request.send(body.to_string()))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// Posts a JSON document.
    pub fn post_json(&self, path: &str, body: &serde_json::Value) -> Result<serde_json::Value, ClientError> {
        self.post_bytes(path, "application/json", body.to_string().as_bytes())
    }

    /// Posts a body of the given content type (an image, say).
    pub fn post_bytes(&self, path: &str, content_type: &str, body: &[u8]) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let request = with_token(self.agent.post(&url).header("Content-Type", content_type), self.token.as_deref());
        let text = Self::finish(url.clone(), request.send(body))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// Posts one camera's live frame (PNG or JPEG bytes) taken at `timestamp_ns`; the server
    /// groups the cameras' frames into frame-sets.
    pub fn post_camera_frame(
        &self,
        camera: &str,
        timestamp_ns: u64,
        image: &[u8],
    ) -> Result<serde_json::Value, ClientError> {
        self.post_camera_frame_clocked(camera, timestamp_ns, image, "sender")
    }

    /// [`Self::post_camera_frame`] saying whose clock the timestamp is: `sender` (the
    /// camera's) or `arrival` (when the frame reached the sender).
    pub fn post_camera_frame_clocked(
        &self,
        camera: &str,
        timestamp_ns: u64,
        image: &[u8],
        clock: &str,
    ) -> Result<serde_json::Value, ClientError> {
        self.post_camera_frame_coded(camera, timestamp_ns, image, clock, false)
    }

    /// [`Self::post_camera_frame_clocked`] saying whether the image's colour was coded
    /// coarser than its brightness before it became these bytes (a video frame's 4:2:0
    /// chroma, sent as raw pixels): the server then treats its colour as it does JPEG's.
    pub fn post_camera_frame_coded(
        &self,
        camera: &str,
        timestamp_ns: u64,
        image: &[u8],
        clock: &str,
        coarse_colour: bool,
    ) -> Result<serde_json::Value, ClientError> {
        let content_type = if image.starts_with(&[0xff, 0xd8]) {
            "image/jpeg"
        } else if image.starts_with(b"P6") || image.starts_with(b"P5") {
            "image/x-portable-anymap"
        } else {
            "image/png"
        };
        let coarse = if coarse_colour { "&coarse_colour=true" } else { "" };
        let path = format!("/cameras/{camera}/frames?timestamp_ns={timestamp_ns}&clock={clock}{coarse}");
        self.post_bytes(&path, content_type, image)
    }

    /// The server's address as given.
    pub fn base(&self) -> &str {
        &self.base
    }

    /// Posts a live frame-set: one image (PNG or JPEG bytes) per camera id, as multipart.
    pub fn post_frameset(&self, timestamp_ns: u64, images: &[(&str, &[u8])]) -> Result<serde_json::Value, ClientError> {
        const BOUNDARY: &str = "ispace-frameset-boundary-7d1f";
        let mut body = Vec::new();
        let mut part = |name: &str, data: &[u8]| {
            body.extend_from_slice(
                format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n").as_bytes(),
            );
            body.extend_from_slice(data);
            body.extend_from_slice(b"\r\n");
        };
        part("timestamp_ns", timestamp_ns.to_string().as_bytes());
        for (id, data) in images {
            part(id, data);
        }
        body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
        self.post_stream("/framesets", &format!("multipart/form-data; boundary={BOUNDARY}"), &mut body.as_slice())
    }

    /// Posts a sequence folder as a tar built on the fly (never whole in memory). `sent` is
    /// called with the bytes sent so far.
    pub fn post_sequence(
        &self,
        folder: &std::path::Path,
        sent: &dyn Fn(u64),
    ) -> Result<serde_json::Value, ClientError> {
        self.post_sequence_to("/sequences", folder, sent)
    }

    /// [`Self::post_sequence`] to `path` (`/sequences` with a query, such as
    /// `/sequences?input=masks`).
    pub fn post_sequence_to(
        &self,
        path: &str,
        folder: &std::path::Path,
        sent: &dyn Fn(u64),
    ) -> Result<serde_json::Value, ClientError> {
        self.post_archive(path, folder, None, sent)
    }

    /// Posts a sequence folder as a job learning its background from `clip`, a recording of
    /// the empty room with the same cameras, sent in the same archive.
    pub fn post_sequence_with_clip(
        &self,
        folder: &std::path::Path,
        clip: &std::path::Path,
        sent: &dyn Fn(u64),
    ) -> Result<serde_json::Value, ClientError> {
        self.post_archive(&format!("/sequences?background={CLIP_FOLDER}"), folder, Some(clip), sent)
    }

    /// Posts `folder` (and `clip`, as the folder [`CLIP_FOLDER`]) as a tar built on the fly.
    fn post_archive(
        &self,
        path: &str,
        folder: &std::path::Path,
        clip: Option<&std::path::Path>,
        sent: &dyn Fn(u64),
    ) -> Result<serde_json::Value, ClientError> {
        let (reader, writer) =
            std::io::pipe().map_err(|e| ClientError::Body { url: self.url(path), detail: e.to_string() })?;
        let root = folder.to_owned();
        let clip = clip.map(std::path::Path::to_owned);
        let builder = std::thread::spawn(move || -> std::io::Result<()> {
            let mut tar = tar::Builder::new(writer);
            tar.follow_symlinks(false);
            tar.append_dir_all("sequence", &root)?;
            if let Some(clip) = clip {
                tar.append_dir_all(CLIP_FOLDER, &clip)?;
            }
            tar.into_inner().map(drop)
        });
        let mut counting = Counting { inner: reader, count: 0, sent };
        let result = self.post_stream(path, "application/x-tar", &mut counting);
        drop(counting);
        let built = builder.join();
        match (result, built) {
            (Ok(v), Ok(Ok(()))) => Ok(v),
            (Err(e), _) => Err(e),
            (_, Ok(Err(e))) => {
                Err(ClientError::Body { url: self.url(path), detail: format!("packing the sequence: {e}") })
            }
            (_, Err(_)) => Err(ClientError::Body { url: self.url(path), detail: "packing the sequence failed".into() }),
        }
    }
}

/// The archive folder [`Client::post_sequence_with_clip`] puts the empty-room clip in.
pub const CLIP_FOLDER: &str = "background";

struct Counting<'a, R> {
    inner: R,
    count: u64,
    sent: &'a dyn Fn(u64),
}

impl<R: Read> Read for Counting<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count += n as u64;
        (self.sent)(self.count);
        Ok(n)
    }
}

/// What a load run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadReport {
    /// Requests completed.
    pub requests: u64,
    /// Failed requests (transport errors or error statuses).
    pub errors: u64,
    /// Requests per second.
    pub requests_per_s: f64,
    /// Median latency (s).
    pub p50_s: f64,
    /// 99th-percentile latency (s).
    pub p99_s: f64,
    /// Events received by the subscribers.
    pub events: u64,
}

/// A bounded load: `subscribers` threads reading `/events` (connected before anything
/// else starts) and `clients` threads polling `GET /robots` every `interval` (back to back
/// for zero), while `during`
/// runs (for instance a sequence being processed). Returns the figures and `during`'s value.
pub fn load<T>(
    base: &str,
    token: Option<&str>,
    clients: usize,
    subscribers: usize,
    interval: Duration,
    during: impl FnOnce() -> T,
) -> (LoadReport, T) {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let events = std::sync::Arc::new(AtomicU64::new(0));
    let connected = std::sync::Arc::new(std::sync::Barrier::new(subscribers + 1));
    for _ in 0..subscribers {
        let (stop, events, connected) = (stop.clone(), events.clone(), connected.clone());
        let url = format!("{}/api/v1/events", base.trim_end_matches('/'));
        let token = token.map(str::to_owned);
        // Detached: a subscriber blocks on its stream and ends with the process.
        std::thread::spawn(move || {
            let agent: ureq::Agent = ureq::Agent::config_builder().timeout_global(None).build().into();
            let response = with_token(agent.get(&url), token.as_deref()).call();
            connected.wait();
            let Ok(response) = response else { return };
            let mut reader = std::io::BufReader::new(response.into_body().into_reader());
            let mut line = String::new();
            while !stop.load(Ordering::Relaxed) {
                line.clear();
                match std::io::BufRead::read_line(&mut reader, &mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) if line.starts_with("data:") => {
                        events.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(_) => {}
                }
            }
        });
    }
    connected.wait();
    let started = std::time::Instant::now();
    let pollers: Vec<_> = (0..clients)
        .map(|_| {
            let (stop, client) = (stop.clone(), Client::new(base, token.map(str::to_owned)));
            std::thread::spawn(move || {
                let (mut latencies, mut errors) = (Vec::new(), 0u64);
                while !stop.load(Ordering::Relaxed) {
                    let t = std::time::Instant::now();
                    if client.get("/robots").is_err() {
                        errors += 1;
                    }
                    let took = t.elapsed();
                    latencies.push(took.as_secs_f64());
                    if let Some(rest) = interval.checked_sub(took) {
                        std::thread::sleep(rest);
                    }
                }
                (latencies, errors)
            })
        })
        .collect();
    let value = during();
    stop.store(true, Ordering::Relaxed);
    let elapsed = started.elapsed().as_secs_f64();
    let (mut latencies, mut errors) = (Vec::new(), 0);
    for poller in pollers {
        if let Ok((l, e)) = poller.join() {
            latencies.extend(l);
            errors += e;
        }
    }
    latencies.sort_by(f64::total_cmp);
    let at = |q: f64| latencies.get(((latencies.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0);
    let report = LoadReport {
        requests: latencies.len() as u64,
        errors,
        requests_per_s: latencies.len() as f64 / elapsed.max(1e-9),
        p50_s: at(0.5),
        p99_s: at(0.99),
        events: events.load(Ordering::Relaxed),
    };
    (report, value)
}
