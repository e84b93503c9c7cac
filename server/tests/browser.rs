//! The status page in real headless Chromium (through chromedriver and WebDriver): robots,
//! the demo's manipulator and camera tiles appear while the demo feed runs, the DOM holds their ids and positions and a
//! job's progress, a screenshot is saved; and with the server stopped the page says so.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`.ci/run` installs them). Without them the
//! tests say so and pass, unless `ISPACE_REQUIRE_BROWSER=1` (set by `.ci/run`).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

mod common;
use common::Server;

use fixtures::{Preset, Scene, SceneConfig};
use ispace::client::Client;
use ispace_core::Resolution;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn chromedriver() -> Option<String> {
    let found = ["/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver"].into_iter().find(|p| Path::new(p).exists());
    if found.is_none() {
        assert!(
            std::env::var("ISPACE_REQUIRE_BROWSER").is_err(),
            "chromedriver is not installed (apt-get install chromium chromium-driver)"
        );
        eprintln!("browser test not run: install chromium and chromium-driver");
    }
    found.map(str::to_owned)
}

/// A server on `data` and its address.
fn start_server(data: &Path) -> (Server, String) {
    let server = Server::start(data, &[]);
    let url = server.url.clone();
    (server, url)
}

async fn browser(driver: &str) -> (Process, fantoccini::Client) {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let process = Process(
        Command::new(driver).arg(format!("--port={port}")).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap(),
    );
    let mut capabilities = serde_json::Map::new();
    capabilities.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({"args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
            "--disable-quic", "--window-size=1400,1000"]}),
    );
    let started = Instant::now();
    loop {
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        match fantoccini::ClientBuilder::new(connector)
            .capabilities(capabilities.clone())
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
        {
            Ok(client) => return (process, client),
            Err(e) => {
                assert!(started.elapsed() < Duration::from_secs(30), "chromedriver did not start: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    }
}

/// A browser on the status page, once the page reports its connection.
async fn open_page(driver: &str, url: &str) -> (Process, fantoccini::Client) {
    let (process, page) = browser(driver).await;
    page.goto(&format!("{url}/")).await.unwrap();
    wait_for(
        &page,
        "the connection",
        "document.getElementById('connection').textContent === 'connected'",
        Duration::from_secs(20),
    )
    .await;
    (process, page)
}

/// Polls a JavaScript expression until it is true.
async fn wait_for(page: &fantoccini::Client, what: &str, expression: &str, timeout: Duration) {
    let started = Instant::now();
    loop {
        let value = page.execute(&format!("return Boolean({expression});"), vec![]).await.unwrap();
        if value == serde_json::Value::Bool(true) {
            return;
        }
        assert!(started.elapsed() < timeout, "waited {timeout:?} for {what}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_shows_robots_tiles_and_jobs_while_the_demo_feed_runs() {
    let Some(driver) = chromedriver() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (_server, url) = start_server(&dir.path().join("data"));
    let config =
        SceneConfig { frames: 60, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let scene = Scene::preset(Preset::TwoRobots, &config).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feed = {
        let (client, stop) = (Client::new(&url, None), stop.clone());
        std::thread::spawn(move || ispace::demo::run_feed(&client, &scene, Some(5), &stop))
    };
    let (_driver, page) = open_page(&driver, &url).await;
    wait_for(
        &page,
        "two robots in the table",
        "document.querySelectorAll('#robots tbody tr[data-kind=mobile]').length >= 2",
        Duration::from_secs(60),
    )
    .await;
    wait_for(
        &page,
        "the live figures (arrival rate, refined share, latency, each camera's rate)",
        "/Hz in .* refined .* latency p50 \\d+ ms.* cam0 \\d+\\.\\d Hz/.test(document.getElementById('live').textContent)",
        Duration::from_secs(30),
    )
    .await;
    wait_for(
        &page,
        "camera tiles with images",
        "document.querySelectorAll('#tiles figure[data-loaded=true]').length === 4",
        Duration::from_secs(30),
    )
    .await;
    // The demo's arm: one block with a row per variable (an angle in degrees, or "not
    // determined") and its history plot.
    wait_for(
        &page,
        "the manipulator with its six variables and a history plot",
        "document.querySelectorAll('#arms .arm[data-arm=scorbot] tr[data-variable]').length === 6 && document.querySelector('#arms .arm canvas') !== null",
        Duration::from_secs(30),
    )
    .await;
    let theta1 = page
        .execute("return document.querySelector('#arms tr[data-variable=theta1] .value').textContent;", vec![])
        .await
        .unwrap();
    assert!(theta1.as_str().unwrap().contains('°'), "{theta1}");
    // The demo's robot with its own camera (seed 000): a row of its own, with a heading.
    wait_for(
        &page,
        "the onboard robot with its heading",
        "[...document.querySelectorAll('#robots tbody tr[data-kind=onboard]')].some(r => r.dataset.robot === 'scout' && /°/.test(r.querySelector('.yaw').textContent))",
        Duration::from_secs(30),
    )
    .await;
    // The mobile robots' ids are positive integers and its positions lie in the room.
    let rows = page
        .execute(
            "return [...document.querySelectorAll('#robots tbody tr[data-kind=mobile]')].map(r => [Number(r.dataset.robot), Number(r.querySelector('.x').textContent), Number(r.querySelector('.y').textContent)]);",
            vec![],
        )
        .await
        .unwrap();
    for row in rows.as_array().unwrap() {
        let (id, x, y) = (row[0].as_f64().unwrap(), row[1].as_f64().unwrap(), row[2].as_f64().unwrap());
        assert!(id >= 1.0 && id.fract() == 0.0, "{row}");
        assert!(x.abs() < 3.0 && y.abs() < 3.0, "{row}");
    }
    // A posted sequence appears with a progress bar that reaches its end.
    let seq_dir = tempfile::tempdir().unwrap();
    let short =
        SceneConfig { frames: 16, resolution: Resolution { width: 320, height: 240 }, ..SceneConfig::default() };
    let sequence = ispace::fixture::write_fixture(
        &Scene::preset(Preset::Single, &short).unwrap(),
        &seq_dir.path().join("seq"),
        formats::FrameFormat::Png,
        &|_| {},
    )
    .unwrap();
    Client::new(&url, None).post_sequence(&sequence, &|_| {}).unwrap();
    wait_for(
        &page,
        "the job done with a full progress bar",
        "[...document.querySelectorAll('#jobs li')].some(li => li.querySelector('.state').textContent === 'done' && li.querySelector('progress').value == 16)",
        Duration::from_secs(120),
    )
    .await;
    let png = page.screenshot().await.unwrap();
    let artifact = Path::new(env!("CARGO_TARGET_TMPDIR")).join("status-page.png");
    std::fs::write(&artifact, &png).unwrap();
    eprintln!("screenshot: {}", artifact.display());
    assert!(png.len() > 10_000);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    page.close().await.unwrap();
    feed.join().unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_says_when_the_server_is_gone() {
    let Some(driver) = chromedriver() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (server, url) = start_server(&dir.path().join("data"));
    let (_driver, page) = open_page(&driver, &url).await;
    drop(server);
    wait_for(
        &page,
        "the page to report the server gone",
        "document.getElementById('connection').textContent.includes('unreachable')",
        Duration::from_secs(20),
    )
    .await;
    page.close().await.unwrap();
}

/// A server with a token: the page asks for it, refuses a wrong one, and after the login
/// (an HttpOnly session cookie, which the page's script cannot read) follows the events.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_logs_in_to_a_server_with_a_token() {
    let Some(driver) = chromedriver() else { return };
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--token", "s3cret-token"]);
    let (_driver, page) = browser(&driver).await;
    page.goto(&format!("{}/", server.url)).await.unwrap();
    wait_for(&page, "the login form", "!document.getElementById('login').hidden", Duration::from_secs(20)).await;
    let submit = |token: &'static str| {
        let page = page.clone();
        async move {
            page.execute(
                "document.getElementById('login-token').value = arguments[0];\
                 document.querySelector('#login button').click();",
                vec![serde_json::json!(token)],
            )
            .await
            .unwrap();
        }
    };
    submit("wrong").await;
    wait_for(
        &page,
        "the refusal",
        "document.getElementById('login-error').textContent.includes('not this server')",
        Duration::from_secs(10),
    )
    .await;
    submit("s3cret-token").await;
    wait_for(
        &page,
        "the connection after the login",
        "document.getElementById('connection').textContent === 'connected'",
        Duration::from_secs(20),
    )
    .await;
    let cookie_visible = page.execute("return document.cookie.includes('ispace_session');", vec![]).await.unwrap();
    assert_eq!(cookie_visible, serde_json::Value::Bool(false), "the session cookie is HttpOnly");
    page.close().await.unwrap();
}
