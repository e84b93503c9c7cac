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

impl Client {
    /// A client of `base` (`http://host:port`), with the bearer token for mutating calls.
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

    /// `GET path` as JSON.
    pub fn get(&self, path: &str) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let text = Self::finish(url.clone(), self.agent.get(&url).call())?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// `POST path` with a streamed body of `content_type`.
    pub fn post_stream(
        &self,
        path: &str,
        content_type: &str,
        body: &mut dyn Read,
    ) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let mut request = self.agent.post(&url).header("Content-Type", content_type);
        if let Some(token) = &self.token {
            request = request.header("Authorization", format!("Bearer {token}"));
        }
        let text = Self::finish(url.clone(), request.send(ureq::SendBody::from_reader(body)))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
    }

    /// `PUT path` with a JSON body.
    pub fn put_json(&self, path: &str, body: &serde_json::Value) -> Result<serde_json::Value, ClientError> {
        let url = self.url(path);
        let mut request = self.agent.put(&url).header("Content-Type", "application/json");
        if let Some(token) = &self.token {
            request = request.header("Authorization", format!("Bearer {token}"));
        }
        let text = Self::finish(url.clone(), request.send(body.to_string()))?;
        serde_json::from_str(&text).map_err(|e| ClientError::Body { url, detail: e.to_string() })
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
        let (reader, writer) =
            std::io::pipe().map_err(|e| ClientError::Body { url: self.url("/sequences"), detail: e.to_string() })?;
        let root = folder.to_owned();
        let builder = std::thread::spawn(move || -> std::io::Result<()> {
            let mut tar = tar::Builder::new(writer);
            tar.follow_symlinks(false);
            tar.append_dir_all("sequence", &root)?;
            tar.into_inner().map(drop)
        });
        let mut counting = Counting { inner: reader, count: 0, sent };
        let result = self.post_stream("/sequences", "application/x-tar", &mut counting);
        drop(counting);
        let built = builder.join();
        match (result, built) {
            (Ok(v), Ok(Ok(()))) => Ok(v),
            (Err(e), _) => Err(e),
            (_, Ok(Err(e))) => {
                Err(ClientError::Body { url: self.url("/sequences"), detail: format!("packing the sequence: {e}") })
            }
            (_, Err(_)) => {
                Err(ClientError::Body { url: self.url("/sequences"), detail: "packing the sequence failed".into() })
            }
        }
    }
}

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
