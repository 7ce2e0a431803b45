//! Replay pages in a real headless Chromium (driven over the DevTools protocol, `support::cdp`):
//! no console errors; the canvas is drawn and shows the CAVs' intent colours; clicking the
//! timeline shows the negotiation of that time; play advances the frames; a `#t=` link opens at
//! its time; drawing a large episode stays fast. Screenshots go to
//! `$CARGO_TARGET_TMPDIR/screenshots/` (and to `$COLMIN_SCREENSHOTS/` when set, which is how the
//! README's pictures are made). Without Chromium the tests print SKIPPED, unless
//! `COLMIN_REQUIRE_BROWSER=1` (CI sets it).

mod support;

use colmin_bench::config::Config;
use colmin_bench::episode::run_episode_traced;
use colmin_bench::trace::Trace;
use colmin_sim::{Scenario, Traffic};
use colmin_viz::palette;
use colmin_viz::replay::{self, ReplayData};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Duration;
use support::cdp::{browser_or_skip, decode_png, file_url, Page};

fn scenario(name: &str) -> Scenario {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive");
    colmin_bench::suite::find(&dir, name).expect("scenario")
}

fn replay_data(name: &str, method: &str, traffic: Traffic) -> ReplayData {
    let s = scenario(name);
    // The paper's setting: the episode of the README's screenshot.
    let config = Config::paper();
    let mut coord = config.coordinator(method, 0).expect("method");
    let mut trace = Trace::default();
    let r = run_episode_traced(&s, traffic, coord.as_mut(), 0, &config, Some(&mut trace)).expect("episode");
    ReplayData::new(&s, &r, &trace)
}

fn write(dir: &Path, data: &ReplayData) -> PathBuf {
    let p = dir.join("replay.html");
    std::fs::write(&p, replay::html(data)).expect("write the page");
    p
}

/// Saves a screenshot for people to look at.
pub fn keep_screenshot(name: &str, png: &[u8]) {
    let mut dirs = vec![PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("screenshots")];
    if let Some(d) = std::env::var_os("COLMIN_SCREENSHOTS") {
        // Relative to the workspace's root (tests run in the crate's directory).
        dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(d));
    }
    for d in dirs {
        std::fs::create_dir_all(&d).expect("screenshot directory");
        std::fs::write(d.join(name), png).expect("write the screenshot");
        eprintln!("screenshot: {}", d.join(name).display());
    }
}

fn open(page: &Page, path: &Path, hash: &str) {
    page.goto(&format!("{}{hash}", file_url(path))).expect("page loads");
    page.wait_for("document.body.dataset.ready === '1'", Duration::from_secs(20)).expect("player ready");
}

fn num(page: &Page, js: &str) -> f64 {
    page.eval(js).expect(js).as_f64().unwrap_or_else(|| panic!("{js}: not a number"))
}

fn rect(page: &Page, selector: &str) -> [f64; 4] {
    let v = page
        .eval(&format!(
            "(() => {{ const r = document.querySelector({selector:?}).getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }})()"
        ))
        .expect("rect");
    let a: Vec<f64> = v.as_array().expect("array").iter().map(|x| x.as_f64().unwrap_or(0.0)).collect();
    [a[0], a[1], a[2], a[3]]
}

fn hex(c: &str) -> [u8; 3] {
    let v = u32::from_str_radix(&c[1..], 16).unwrap();
    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
}

/// Pixels of each colour inside `area` but outside `except` (CSS pixels = screenshot pixels).
fn count_colours(png: &[u8], area: [f64; 4], except: [f64; 4], colours: &[[u8; 3]]) -> (Vec<usize>, usize) {
    let (w, _h, rgba) = decode_png(png).expect("png");
    let mut counts = vec![0; colours.len()];
    let mut distinct = std::collections::HashSet::new();
    for y in area[1].ceil() as u32..area[3].floor() as u32 {
        for x in area[0].ceil() as u32..area[2].floor() as u32 {
            let (fx, fy) = (x as f64, y as f64);
            if fx >= except[0] && fx < except[2] && fy >= except[1] && fy < except[3] {
                continue;
            }
            let i = ((y * w + x) * 4) as usize;
            let px = [rgba[i], rgba[i + 1], rgba[i + 2]];
            distinct.insert(px);
            for (k, c) in colours.iter().enumerate() {
                if px == *c {
                    counts[k] += 1;
                }
            }
        }
    }
    (counts, distinct.len())
}

#[test]
fn replay_draws_the_cavs_in_their_intent_colours_without_errors() {
    let Some(browser) = browser_or_skip("replay_draws_the_cavs_in_their_intent_colours_without_errors") else { return };
    let dir = tempfile::tempdir().unwrap();
    let data = replay_data("ic_chaos_01", "colmin", Traffic::Participants);
    let page = browser.new_page().expect("page");
    open(&page, &write(dir.path(), &data), "");
    assert_eq!(page.errors(), Vec::<String>::new(), "console errors");
    // At t = 0 every CAV drives an intent; the canvas shows each one's colour (the legend,
    // which also has them, is left out of the count).
    let st = colmin_viz::scene::state_at(&data, 0.0);
    let colours: Vec<[u8; 3]> = st.cavs.iter().map(|c| hex(palette::intent(c.intent))).collect();
    let shot = page.screenshot().expect("screenshot");
    keep_screenshot("replay-start.png", &shot);
    let (counts, distinct) = count_colours(&shot, rect(&page, "#canvas"), rect(&page, "#legend"), &colours);
    for (c, n) in st.cavs.iter().zip(&counts) {
        assert!(*n > 30, "{:?} of cav{} drawn in {} pixels", c.intent, c.cav + 1, n);
    }
    assert!(distinct > 8, "the canvas is not blank: {distinct} colours");
    let road = count_colours(&shot, rect(&page, "#canvas"), [0.0; 4], &[hex(palette::ROAD)]).0[0];
    assert!(road > 10_000, "the road is drawn ({road} pixels)");
    // The header says how the episode ended.
    let outcome = page.eval("document.getElementById('outcome').textContent").unwrap();
    assert!(outcome.as_str().unwrap().contains(&format!("DS {:.1}", data.meta.ds)), "{outcome}");
}

#[test]
fn clicking_the_timeline_shows_the_negotiation_of_that_time() {
    let Some(browser) = browser_or_skip("clicking_the_timeline_shows_the_negotiation_of_that_time") else { return };
    let dir = tempfile::tempdir().unwrap();
    let data = replay_data("ic_chaos_01", "colmin", Traffic::Participants);
    assert!(data.negotiations.len() >= 3, "an episode with several negotiations");
    let page = browser.new_page().expect("page");
    open(&page, &write(dir.path(), &data), "");
    // Before the first negotiation the panel says when it comes.
    let before_first = page.eval("document.querySelector('#transcript .none') !== null").unwrap();
    assert_eq!(before_first.as_bool(), Some(data.negotiations[0].time_s > 0.0));
    // The negotiation whose marker has the most room (a neighbour can cover a marker).
    let times: Vec<f64> = data.negotiations.iter().map(|n| n.time_s).collect();
    let room = |k: usize| {
        let before = if k == 0 { f64::INFINITY } else { times[k] - times[k - 1] };
        let after = times.get(k + 1).map_or(f64::INFINITY, |t| t - times[k]);
        before.min(after)
    };
    let k = (0..times.len()).max_by(|&a, &b| room(a).total_cmp(&room(b))).unwrap();
    page.click_selector(&format!(".mark.neg[data-index='{k}']")).expect("click the marker");
    assert!((num(&page, "colminReplay.time") - times[k]).abs() < 1e-6);
    let n = &data.negotiations[k];
    let shown = num(&page, "Number(document.querySelector('#transcript .neg-head').dataset.time)");
    assert_eq!(shown, n.time_s);
    let head = page.eval("document.querySelector('#transcript .neg-head').textContent").unwrap();
    for m in &n.members {
        assert!(head.as_str().unwrap().contains(m.as_str()), "{head} names {m}");
    }
    let rounds = n.transcript["rounds"].as_array().expect("rounds").len();
    assert_eq!(num(&page, "document.querySelectorAll('#transcript .round').length") as usize, rounds);
    let best = n.transcript["rounds"][0]["best"].as_u64().unwrap() as usize;
    let cands = n.transcript["rounds"][0]["candidates"].as_array().unwrap();
    assert_eq!(
        num(&page, "document.querySelectorAll('#transcript .round')[0].querySelectorAll('tr').length") as usize,
        cands.len() + 1
    );
    let best_row = page.eval("document.querySelector('#transcript .round tr.best').textContent").unwrap();
    let total = cands[best]["scores"]["total"].as_f64().unwrap();
    assert!(best_row.as_str().unwrap().contains(&format!("{total:.3}")), "{best_row} shows total {total:.3}");
    let chosen = page.eval("document.querySelector('#transcript .chosen').textContent").unwrap();
    for (v, i) in n.plan.iter() {
        assert!(chosen.as_str().unwrap().contains(&format!("{v} {}", i.as_str())), "{chosen} has {v} {}", i.as_str());
    }
    keep_screenshot("replay-negotiation.png", &page.screenshot().unwrap());
    // Scrubbing: a click on the slider a little after another negotiation shows that one.
    let j = if k == 0 { 1 } else { 0 };
    let [x0, _, x1, y1] = rect(&page, "#scrub");
    let target = times[j] + 0.05 * (times.get(j + 1).copied().unwrap_or(data.duration()) - times[j]);
    // The slider's thumb travels 8 px short of each end.
    let x = x0 + 8.0 + (x1 - x0 - 16.0) * target / data.duration();
    page.click(x, y1 - 8.0).expect("click the slider");
    let t = num(&page, "colminReplay.time");
    let expect = times.iter().rposition(|&s| s <= t + 1e-6).expect("a negotiation before the click");
    assert_eq!(num(&page, "Number(document.getElementById('transcript').dataset.index)") as usize, expect, "t = {t}");
    // The list names every negotiation, and the shown one is highlighted.
    assert_eq!(num(&page, "document.querySelectorAll('#neglist li').length") as usize, times.len());
    assert_eq!(
        num(&page, "[...document.querySelectorAll('#neglist li')].findIndex(li => li.classList.contains('current'))")
            as usize,
        expect
    );
    assert_eq!(page.errors(), Vec::<String>::new());
}

#[test]
fn play_advances_the_frames_and_pause_holds_them() {
    let Some(browser) = browser_or_skip("play_advances_the_frames_and_pause_holds_them") else { return };
    let dir = tempfile::tempdir().unwrap();
    let data = replay_data("ic_straight_straight_01", "colmin", Traffic::None);
    let page = browser.new_page().expect("page");
    open(&page, &write(dir.path(), &data), "");
    assert_eq!(num(&page, "colminReplay.frame"), 0.0);
    page.click_selector("#play").expect("play");
    page.wait_for("colminReplay.frame >= 3", Duration::from_secs(10)).expect("frames advance while playing");
    assert!(page.eval("colminReplay.playing").unwrap().as_bool().unwrap());
    page.click_selector("#play").expect("pause");
    let t = num(&page, "colminReplay.time");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(num(&page, "colminReplay.time"), t, "paused");
    // The keyboard steps one control period.
    page.key("ArrowRight").expect("key");
    assert!((num(&page, "colminReplay.time") - (t + data.dt).min(data.duration())).abs() < 1e-6);
    // The HUD and clock follow.
    let clock = page.eval("document.getElementById('clock').textContent").unwrap();
    assert!(clock.as_str().unwrap().starts_with(&format!("{:.1}", num(&page, "colminReplay.time"))), "{clock}");
    assert_eq!(page.errors(), Vec::<String>::new());
}

fn replay_with(name: &str, config: &Config) -> ReplayData {
    let s = scenario(name);
    let mut coord = config.coordinator("colmin", 0).expect("method");
    let mut trace = Trace::default();
    let r = run_episode_traced(&s, Traffic::None, coord.as_mut(), 0, config, Some(&mut trace)).expect("episode");
    ReplayData::new(&s, &r, &trace)
}

#[test]
fn emergency_braking_and_silent_partners_are_shown() {
    let Some(browser) = browser_or_skip("emergency_braking_and_silent_partners_are_shown") else { return };
    let dir = tempfile::tempdir().unwrap();
    // A partner that reports STOP and drives on, and the emergency-braking layer.
    let mut config = Config::default();
    config.adversary.mode = colmin_bench::config::AdversaryMode::FalseIntent;
    config.drive.aeb.enabled = true;
    let data = replay_with("ic_straight_left_01", &config);
    let braking =
        |f: &replay::FrameData| -> Vec<i32> { f.c.chunks_exact(4).filter(|c| c[3] & 2 == 2).map(|c| c[0]).collect() };
    // One timeline mark where each CAV's run of braked frames begins.
    let mut runs = 0;
    for (i, f) in data.frames.iter().enumerate() {
        let prev = if i == 0 { Vec::new() } else { braking(&data.frames[i - 1]) };
        runs += braking(f).iter().filter(|c| !prev.contains(c)).count();
    }
    assert!(runs > 0, "the layer braked");
    let page = browser.new_page().expect("page");
    open(&page, &write(dir.path(), &data), "");
    assert_eq!(num(&page, "document.querySelectorAll('.mark.aeb').length") as usize, runs);
    let f = data.frames.iter().find(|f| !braking(f).is_empty()).unwrap();
    let cav = &data.meta.cavs[braking(f)[0] as usize].name;
    page.eval(&format!("colminReplay.seek({})", f.t as f64 / 1000.0)).unwrap();
    let shown = page.eval("document.body.dataset.aeb").unwrap();
    assert!(shown.as_str().unwrap().split(',').any(|n| n == cav), "{shown} names {cav}");
    page.eval("colminReplay.seek(0)").unwrap();
    assert_eq!(page.eval("document.body.dataset.aeb").unwrap().as_str(), Some(""));
    assert_eq!(page.errors(), Vec::<String>::new());

    // A negotiation that went on without a member whose messages were lost says so.
    let mut lossy = Config::default();
    lossy.v2x.negotiation_loss = 0.3;
    let data = replay_with("ic_chaos_04", &lossy);
    let n = data.negotiations.iter().find(|n| !n.silent.is_empty()).expect("a silent member");
    let page = browser.new_page().expect("page");
    open(&page, &write(dir.path(), &data), "");
    page.eval(&format!("colminReplay.seek({})", n.time_s)).unwrap();
    let text = page.eval("(document.querySelector('#transcript .silent') || {}).textContent || ''").unwrap();
    let text = text.as_str().unwrap();
    for m in &n.silent {
        assert!(text.contains(m.as_str()), "{text:?} names {m}");
    }
    assert!(text.contains("dropped out"), "{text}");
    assert_eq!(page.errors(), Vec::<String>::new());
}

#[test]
fn a_time_link_opens_at_its_time_and_marks_collisions() {
    let Some(browser) = browser_or_skip("a_time_link_opens_at_its_time_and_marks_collisions") else { return };
    let dir = tempfile::tempdir().unwrap();
    let data = replay_data("ic_chaos_01", "none", Traffic::None);
    let hit = data.collisions.iter().map(|c| c.t).min_by(f64::total_cmp).expect("a collision");
    let page = browser.new_page().expect("page");
    let path = write(dir.path(), &data);
    open(&page, &path, &format!("#t={:.2}", hit + 0.2));
    assert!((num(&page, "colminReplay.time") - (hit + 0.2)).abs() < 0.006);
    assert_eq!(num(&page, "document.querySelectorAll('.mark.col').length") as usize, data.collisions.len());
    let shot = page.screenshot().unwrap();
    keep_screenshot("replay-collision.png", &shot);
    let yellow = count_colours(&shot, rect(&page, "#canvas"), rect(&page, "#legend"), &[hex(palette::COLLISION)]).0[0];
    assert!(yellow > 100, "the collision is marked ({yellow} pixels)");
    // Before it, nothing is marked.
    page.eval(&format!("colminReplay.seek({})", (hit - 1.0).max(0.0))).unwrap();
    let shot = page.screenshot().unwrap();
    let before = count_colours(&shot, rect(&page, "#canvas"), rect(&page, "#legend"), &[hex(palette::COLLISION)]).0[0];
    assert_eq!(before, 0);
    assert_eq!(page.errors(), Vec::<String>::new());
}

#[test]
fn a_large_episode_draws_fast() {
    let Some(browser) = browser_or_skip("a_large_episode_draws_fast") else { return };
    let dir = tempfile::tempdir().unwrap();
    // The longest route of the suite (8 CAVs on a highway) with traffic participants.
    let data = replay_data("lc_highway_lane_change_04", "colmin", Traffic::Participants);
    let page = browser.new_page().expect("page");
    let path = write(dir.path(), &data);
    let bytes = std::fs::metadata(&path).unwrap().len();
    open(&page, &path, "");
    let v: Value = page
        .eval(
            "(() => { const d = colminReplay.duration; const t0 = performance.now();
               for (let k = 0; k < 200; k++) colminReplay.seek((k * 7.31) % d);
               return (performance.now() - t0) / 200; })()",
        )
        .unwrap();
    let ms = v.as_f64().unwrap();
    eprintln!(
        "{} frames, {} actors, {} KB page: {ms:.2} ms per drawn frame",
        data.frames.len(),
        data.actors.len(),
        bytes / 1024
    );
    assert!(ms < 25.0, "{ms:.2} ms per frame");
    assert_eq!(page.errors(), Vec::<String>::new());
}

/// A small benchmark directory with replays of its failed routes and its report.
fn bench_dir(out: &Path) -> Vec<colmin_bench::episode::EpisodeResult> {
    use colmin_bench::runner::{run_bench, BenchSpec, TraceHook};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive");
    let wanted = ["ic_chaos_01", "ic_straight_straight_01"];
    let scenarios: Vec<_> =
        colmin_bench::suite::load_dir(&dir).unwrap().into_iter().filter(|s| wanted.contains(&s.name())).collect();
    // Every round run (by default a round that cannot arrive in time is not started, and in
    // these two routes every negotiation then has one round): the rounds plot gets bars of
    // more than one length.
    let mut config = Config::default();
    config.negotiation.late_rounds = colmin_negotiate::LateRounds::Run;
    let out_dir = out.to_path_buf();
    let spec = BenchSpec {
        scenarios,
        methods: ["none", "single", "colmin"].map(String::from).to_vec(),
        models: Vec::new(),
        latency: Vec::new(),
        traffic: vec![Traffic::None, Traffic::Participants],
        seeds: vec![0],
        backends: colmin_negotiate::Backends::embedded(&config.embedded),
        config,
        jobs: 0,
        shard: None,
        out: out.to_path_buf(),
        resume: false,
        on_trace: Some(TraceHook(std::sync::Arc::new(move |key, s, r, t| {
            if replay::failed(r) {
                replay::write_replay(&out_dir, key, s, r, t).map_err(|e| e.to_string())?;
            }
            Ok(())
        }))),
    };
    let results = run_bench(&spec, &|_, _, _| {}).expect("the benchmark runs").results;
    colmin_viz::report::write(out).expect("the report");
    results
}

#[test]
fn the_report_shows_its_plots_and_links_into_the_failed_routes_replays() {
    let Some(browser) = browser_or_skip("the_report_shows_its_plots_and_links_into_the_failed_routes_replays") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let results = bench_dir(dir.path());
    let failed = results.iter().filter(|r| replay::failed(r)).count();
    assert!(failed > 0);
    let page = browser.new_page().expect("page");
    page.goto(&file_url(&dir.path().join("report.html"))).expect("report loads");
    assert_eq!(page.errors(), Vec::<String>::new(), "console errors");
    // Every figure is drawn: an inline SVG with bars or boxes, of a real size.
    let figures = page
        .eval(
            "[...document.querySelectorAll('#plots figure.plot')].map(f => { const s = f.querySelector('svg');
               const r = s.getBoundingClientRect(); return [f.id, r.width, r.height, s.querySelectorAll('rect').length]; })",
        )
        .unwrap();
    let figures = figures.as_array().unwrap();
    let ids: Vec<&str> = figures.iter().map(|f| f[0].as_str().unwrap()).collect();
    for want in ["plot-metrics_none", "plot-metrics_participants", "plot-rounds_none", "plot-rounds_participants"] {
        assert!(ids.contains(&want), "{want} in {ids:?}");
    }
    for f in figures {
        assert!(f[1].as_f64().unwrap() > 300.0 && f[2].as_f64().unwrap() > 200.0, "{f} has a size");
        assert!(f[3].as_u64().unwrap() > 5, "{f} has bars or boxes");
    }
    // The tables hold the methods.
    let tables = page.eval("document.querySelector('#tables').textContent").unwrap();
    for m in ["none", "single", "colmin"] {
        assert!(tables.as_str().unwrap().contains(m));
    }
    // One link per failed route, each to a replay that exists.
    let links = page.eval("[...document.querySelectorAll('#failures a.replay-link')].map(a => a.href)").unwrap();
    let links: Vec<String> = links.as_array().unwrap().iter().map(|l| l.as_str().unwrap().to_string()).collect();
    assert_eq!(links.len(), failed);
    for l in &links {
        let path = l.trim_start_matches("file://").split('#').next().unwrap().replace("%20", " ");
        assert!(Path::new(&path).is_file(), "{l}");
        assert!(l.contains("#t="), "{l} opens at the failure");
    }
    keep_screenshot("report.png", &page.screenshot().unwrap());
    // Following a link opens the replay at the moment it names.
    page.click_selector("#failures a.replay-link").expect("click the first replay link");
    page.wait_for("document.body && document.body.dataset.ready === '1'", Duration::from_secs(20)).expect("replay");
    let want: f64 = links[0].split("#t=").nth(1).unwrap().parse().unwrap();
    let t = num(&page, "colminReplay.time");
    assert!((t - want).abs() < 0.01, "opened at {t}, link says {want}");
    assert_eq!(page.errors(), Vec::<String>::new(), "console errors in the replay");
}
