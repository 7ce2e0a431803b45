//! Tests of the test-side DevTools client (`support::cdp`) against a real headless Chromium.
//!
//! Each browser test starts its own Chromium (own profile, own port), so they run in parallel.
//! Without Chromium they print `SKIPPED ...` and pass, unless `COLMIN_REQUIRE_BROWSER=1`.

mod support;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::json;
use support::cdp::{browser_or_skip, chromium_from, decode_png, file_url, Browser, CdpError, WINDOW_SIZE};

fn write_page(dir: &Path, name: &str, html: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, html).expect("write test page");
    path
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

#[test]
fn errors_reports_console_error_and_uncaught_exception() {
    let Some(browser) = browser_or_skip("errors_reports_console_error_and_uncaught_exception") else { return };
    let dir = tempdir();
    let noisy = write_page(
        dir.path(),
        "noisy.html",
        r#"<!doctype html><html><body><p>noisy</p><script>
console.log("just a log line");
console.warn("just a warning");
console.error("boom");
window.addEventListener("load", () => {
  setTimeout(() => {
    setTimeout(() => { window.__thrown = true; }, 0);
    throw new Error("kaboom after load");
  }, 0);
});
</script></body></html>"#,
    );
    let clean = write_page(dir.path(), "clean.html", "<!doctype html><p>clean</p>");

    let page = browser.new_page().expect("new page");
    let other = browser.new_page().expect("second page");
    page.goto(&file_url(&noisy)).expect("load noisy page");
    other.goto(&file_url(&clean)).expect("load clean page");
    page.wait_for("window.__thrown === true", Duration::from_secs(10)).expect("the page threw");

    let errors = page.errors();
    assert_eq!(errors.len(), 2, "expected console.error and the exception, got {errors:#?}");
    assert!(
        errors.iter().any(|e| e.starts_with("console.error: boom") && e.contains("noisy.html:")),
        "no console.error with its location in {errors:#?}"
    );
    assert!(
        errors
            .iter()
            .any(|e| e.starts_with("exception:") && e.contains("kaboom after load") && e.contains("noisy.html:")),
        "no uncaught exception with its location in {errors:#?}"
    );
    // Errors belong to the page that reported them.
    assert_eq!(other.errors(), Vec::<String>::new());

    // A failed resource load is reported through the Log domain.
    page.eval("new Promise(r => { const i = new Image(); i.onerror = () => r(); i.src = 'missing.png'; document.body.append(i); })")
        .expect("load a missing image");
    page.wait_for("true", Duration::from_secs(1)).expect("trivial wait");
    let deadline = Instant::now() + Duration::from_secs(5);
    while page.errors().len() < 3 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let errors = page.errors();
    assert!(
        errors.iter().any(|e| e.starts_with("log (network):") && e.contains("missing.png")),
        "no failed resource load in {errors:#?}"
    );
}

#[test]
fn clean_page_has_no_errors() {
    let Some(browser) = browser_or_skip("clean_page_has_no_errors") else { return };
    let dir = tempdir();
    let path = write_page(
        dir.path(),
        "clean.html",
        "<!doctype html><title>clean</title><p id=p>hello</p><script>console.log('fine'); window.__ok = 1;</script>",
    );
    let page = browser.new_page().expect("new page");
    page.goto(&file_url(&path)).expect("load");
    page.wait_for("window.__ok === 1", Duration::from_secs(5)).expect("script ran");
    assert_eq!(page.eval("document.title").expect("title"), json!("clean"));
    assert_eq!(page.errors(), Vec::<String>::new());
    // An exception inside eval is the eval's error, not one the page reported.
    assert!(page.eval("null.x").is_err());
    assert_eq!(page.errors(), Vec::<String>::new());
}

#[test]
fn eval_returns_json_values() {
    let Some(browser) = browser_or_skip("eval_returns_json_values") else { return };
    let page = browser.new_page().expect("new page");
    assert_eq!(page.eval("1 + 2").expect("number"), json!(3));
    assert_eq!(page.eval("0.5 * 3").expect("float"), json!(1.5));
    assert_eq!(page.eval("'col' + 'min'").expect("string"), json!("colmin"));
    assert_eq!(
        page.eval("({ a: 1, b: [true, null, 'x'], c: { d: 2.5 } })").expect("object"),
        json!({ "a": 1, "b": [true, null, "x"], "c": { "d": 2.5 } })
    );
    assert_eq!(page.eval("[1, 2, 3].map(x => x * x)").expect("array"), json!([1, 4, 9]));
    assert_eq!(page.eval("undefined").expect("undefined"), json!(null));
    assert_eq!(page.eval("NaN").expect("NaN"), json!("NaN"));
    assert_eq!(page.eval("new Promise(r => setTimeout(() => r(42), 20))").expect("promise"), json!(42));

    match page.eval("throw new TypeError('nope')") {
        Err(CdpError::Js(message)) => assert!(message.contains("TypeError: nope"), "{message}"),
        other => panic!("expected a JS error, got {other:?}"),
    }
    match page.eval("Promise.reject(new Error('rejected'))") {
        Err(CdpError::Js(message)) => assert!(message.contains("rejected"), "{message}"),
        other => panic!("expected a JS error, got {other:?}"),
    }
    match page.call("No.suchMethod", json!({})) {
        Err(CdpError::Protocol { method, .. }) => assert_eq!(method, "No.suchMethod"),
        other => panic!("expected a protocol error, got {other:?}"),
    }

    // wait_for gives up with a Timeout that names the condition.
    let started = Instant::now();
    match page.wait_for("window.__never", Duration::from_millis(200)) {
        Err(CdpError::Timeout(message)) => assert!(message.contains("window.__never"), "{message}"),
        other => panic!("expected a timeout, got {other:?}"),
    }
    assert!(started.elapsed() < Duration::from_secs(3), "wait_for overran: {:?}", started.elapsed());

    // A file that does not exist fails the navigation.
    let dir = tempdir();
    match page.goto(&file_url(&dir.path().join("absent.html"))) {
        Err(CdpError::Page(message)) => assert!(message.contains("ERR_FILE_NOT_FOUND"), "{message}"),
        other => panic!("expected a navigation error, got {other:?}"),
    }
    assert!(browser.version().expect("version").contains("Chrome"));
}

#[test]
fn click_selector_and_keys_reach_the_page() {
    let Some(browser) = browser_or_skip("click_selector_and_keys_reach_the_page") else { return };
    let dir = tempdir();
    let path = write_page(
        dir.path(),
        "button.html",
        r#"<!doctype html><html><body style="margin:0">
<div style="height:1500px">spacer</div>
<button id="go" style="width:120px;height:40px">Play</button>
<span id="empty"></span>
<div style="position:relative;width:200px;height:40px">
  <button id="under" style="width:200px;height:40px">Under</button>
  <div id="overlay" style="position:absolute;left:0;top:0;width:200px;height:40px"></div>
</div>
<div id="keys"></div>
<script>
  const go = document.getElementById("go");
  go.addEventListener("click", (e) => { go.textContent = e.isTrusted ? "Clicked" : "Synthetic"; });
  const seen = [];
  document.addEventListener("keydown", (e) => { seen.push(e.key); document.getElementById("keys").textContent = seen.join(","); });
</script></body></html>"#,
    );
    let page = browser.new_page().expect("new page");
    page.goto(&file_url(&path)).expect("load");

    // The button starts below the fold: click_selector scrolls it into view first.
    let (x, y) = page.click_selector("#go").expect("click the button");
    assert!(x > 0.0 && y > 0.0 && y < f64::from(WINDOW_SIZE.1), "clicked at ({x}, {y})");
    page.wait_for("document.getElementById('go').textContent !== 'Play'", Duration::from_secs(5)).expect("handler ran");
    assert_eq!(page.eval("document.getElementById('go').textContent").expect("text"), json!("Clicked"));

    match page.click_selector("#missing") {
        Err(CdpError::Page(message)) => assert!(message.contains("missing"), "{message}"),
        other => panic!("expected an error for a missing element, got {other:?}"),
    }
    match page.click_selector("#empty") {
        Err(CdpError::Page(message)) => assert!(message.contains("zero size"), "{message}"),
        other => panic!("expected an error for a zero-size element, got {other:?}"),
    }

    match page.click_selector("#under") {
        Err(CdpError::Page(message)) => assert!(message.contains("covered by div#overlay"), "{message}"),
        other => panic!("expected an error for a covered element, got {other:?}"),
    }

    page.key(" ").expect("space");
    page.key("ArrowRight").expect("arrow");
    page.key("a").expect("letter");
    assert_eq!(page.eval("seen").expect("keys"), json!([" ", "ArrowRight", "a"]));
    assert!(page.key("NoSuchKey").is_err());
    assert_eq!(page.errors(), Vec::<String>::new());
}

#[test]
fn screenshot_shows_the_red_canvas() {
    let Some(browser) = browser_or_skip("screenshot_shows_the_red_canvas") else { return };
    let dir = tempdir();
    let path = write_page(
        dir.path(),
        "canvas.html",
        r#"<!doctype html><html><body style="margin:0;background:#fff">
<canvas id="c" width="400" height="300" style="position:absolute;left:100px;top:50px"></canvas>
<script>
  const ctx = document.getElementById("c").getContext("2d");
  ctx.fillStyle = "rgb(255, 0, 0)";
  ctx.fillRect(0, 0, 400, 300);
</script></body></html>"#,
    );
    let page = browser.new_page().expect("new page");
    page.goto(&file_url(&path)).expect("load");
    let png = page.screenshot().expect("screenshot");
    let (width, height, rgba) = decode_png(&png).expect("decode screenshot");
    assert_eq!((width, height), WINDOW_SIZE, "screenshot size");
    assert_eq!(rgba.len(), (width * height * 4) as usize);

    let pixel = |x: u32, y: u32| {
        let i = ((y * width + x) * 4) as usize;
        [rgba[i], rgba[i + 1], rgba[i + 2], rgba[i + 3]]
    };
    let (mut min_x, mut min_y, mut max_x, mut max_y) = (u32::MAX, u32::MAX, 0, 0);
    for (i, px) in rgba.chunks_exact(4).enumerate() {
        if px[0] > 200 && px[1] < 50 && px[2] < 50 {
            let (x, y) = (i as u32 % width, i as u32 / width);
            (min_x, min_y, max_x, max_y) = (min_x.min(x), min_y.min(y), max_x.max(x), max_y.max(y));
        }
    }
    assert_eq!((min_x, min_y, max_x, max_y), (100, 50, 499, 349), "red area");
    assert_eq!(pixel(300, 200), [255, 0, 0, 255]);
    assert_eq!(pixel(50, 25), [255, 255, 255, 255]);
    assert_eq!(pixel(700, 600), [255, 255, 255, 255]);
}

#[test]
fn dropping_the_browser_leaves_no_process_or_profile() {
    let Some(browser) = browser_or_skip("dropping_the_browser_leaves_no_process_or_profile") else { return };
    let page = browser.new_page().expect("new page");
    assert_eq!(page.eval("2 * 21").expect("eval"), json!(42));
    let pid = browser.pid();
    let profile = browser.profile_dir().to_path_buf();
    assert!(profile.join("DevToolsActivePort").exists());
    drop(browser);
    // The main process is reaped (no zombie); its helpers are gone.
    assert!(!Path::new(&format!("/proc/{pid}")).exists(), "chromium {pid} still exists (zombie or alive)");
    assert!(!profile.exists(), "profile {} not removed", profile.display());
    let marker = profile.to_string_lossy().into_owned();
    let leftovers: Vec<String> = std::fs::read_dir("/proc")
        .expect("read /proc")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().bytes().all(|b| b.is_ascii_digit()))
        .filter_map(|e| {
            let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
            String::from_utf8_lossy(&cmdline).contains(&marker).then(|| e.file_name().to_string_lossy().into_owned())
        })
        .collect();
    assert!(leftovers.is_empty(), "chromium processes left behind: {leftovers:?}");
    // The page outlived its browser: it now fails cleanly instead of hanging.
    match page.eval("1") {
        Err(CdpError::Connection(_)) => {}
        other => panic!("expected a connection error, got {other:?}"),
    }
}

#[test]
fn launching_a_missing_binary_is_a_clear_error() {
    let missing = Path::new("/nonexistent/colmin/chromium");
    let started = Instant::now();
    match Browser::launch(missing) {
        Err(CdpError::Launch(message)) => {
            assert!(message.contains("/nonexistent/colmin/chromium"), "{message}");
            let shown = CdpError::Launch(message).to_string();
            assert!(shown.starts_with("chromium launch failed: cannot start"), "{shown}");
        }
        Err(other) => panic!("expected a launch error, got {other:?}"),
        Ok(_) => panic!("launching {} succeeded", missing.display()),
    }
    // A binary that starts but is not Chromium: the error carries its exit and stderr.
    match Browser::launch("/bin/false") {
        Err(CdpError::Launch(message)) => assert!(message.contains("exited"), "{message}"),
        Err(other) => panic!("expected a launch error, got {other:?}"),
        Ok(_) => panic!("/bin/false became a browser"),
    }
    assert!(started.elapsed() < Duration::from_secs(5), "failing launches took {:?}", started.elapsed());
}

#[test]
fn decode_png_normalises_to_rgba8() {
    fn encode(width: u32, height: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(color);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().expect("png header");
        writer.write_image_data(data).expect("png data");
        writer.finish().expect("png finish");
        out
    }
    let rgb = encode(2, 1, png::ColorType::Rgb, png::BitDepth::Eight, &[255, 0, 0, 0, 0, 255]);
    assert_eq!(decode_png(&rgb).expect("rgb"), (2, 1, vec![255, 0, 0, 255, 0, 0, 255, 255]));
    let rgba = encode(1, 2, png::ColorType::Rgba, png::BitDepth::Eight, &[1, 2, 3, 4, 5, 6, 7, 8]);
    assert_eq!(decode_png(&rgba).expect("rgba"), (1, 2, vec![1, 2, 3, 4, 5, 6, 7, 8]));
    let gray = encode(2, 1, png::ColorType::Grayscale, png::BitDepth::Eight, &[10, 200]);
    assert_eq!(decode_png(&gray).expect("gray"), (2, 1, vec![10, 10, 10, 255, 200, 200, 200, 255]));
    let deep = encode(1, 1, png::ColorType::Rgb, png::BitDepth::Sixteen, &[0xff, 0xff, 0x80, 0x00, 0x00, 0x00]);
    assert_eq!(decode_png(&deep).expect("16-bit"), (1, 1, vec![255, 128, 0, 255]));
    assert!(matches!(decode_png(b"not a png"), Err(CdpError::Image(_))));
}

#[test]
fn chromium_lookup_order() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempdir();
    let (bin_a, bin_b) = (dir.path().join("a"), dir.path().join("b"));
    std::fs::create_dir_all(&bin_a).expect("mkdir");
    std::fs::create_dir_all(&bin_b).expect("mkdir");
    let make = |path: &Path, mode: u32| {
        std::fs::write(path, "#!/bin/sh\n").expect("write");
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).expect("chmod");
    };
    make(&bin_a.join("chromium"), 0o644); // not executable: passed over
    make(&bin_b.join("chromium"), 0o755);
    make(&bin_a.join("google-chrome"), 0o755);
    let path = std::env::join_paths([&bin_a, &bin_b]).expect("PATH");
    let nowhere = dir.path().join("no/chromium");

    // The override wins, even when it does not exist (so a typo fails loudly at launch).
    assert_eq!(chromium_from(Some("/opt/x/chrome".into()), Some(path.clone()), &nowhere), Some("/opt/x/chrome".into()));
    // `chromium` anywhere on PATH comes before `google-chrome`.
    assert_eq!(chromium_from(Some("".into()), Some(path.clone()), &nowhere), Some(bin_b.join("chromium")));
    assert_eq!(chromium_from(None, Some(bin_a.clone().into_os_string()), &nowhere), Some(bin_a.join("google-chrome")));
    // Then the fallback, if it is there.
    let fallback = bin_b.join("chromium");
    assert_eq!(chromium_from(None, None, &fallback), Some(fallback.clone()));
    assert_eq!(chromium_from(None, Some("".into()), &nowhere), None);
}

/// A process stopped and continued (a CI machine's container frozen and thawed, a debugger, ^Z
/// then fg) has its socket reads with a timeout fail with EINTR, signal handler or not
/// (signal(7)); the client reads again instead of failing the page. CI once failed on this.
#[test]
fn a_stop_and_continue_during_a_read_is_not_an_error() {
    let Some(browser) = browser_or_skip("a_stop_and_continue_during_a_read_is_not_an_error") else { return };
    let page = browser.new_page().expect("new page");
    let me = std::process::id();
    // Stops this whole test process while the eval below waits for its answer, then continues it.
    let mut freezer = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("sleep 0.3; kill -STOP {me}; sleep 0.2; kill -CONT {me}"))
        .spawn()
        .expect("spawn sh");
    let answer = page.eval("new Promise(r => setTimeout(() => r('thawed'), 1500))");
    let status = freezer.wait().expect("wait for sh");
    assert!(status.success(), "the freezer failed: {status}");
    assert_eq!(answer.expect("an answer across the stop"), json!("thawed"));
    // The connection still works afterwards.
    assert_eq!(page.eval("6 * 7").expect("after the stop"), json!(42));
}
