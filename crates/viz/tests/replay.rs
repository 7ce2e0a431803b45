//! The data a replay embeds and the pictures drawn from it, on real episodes of the benchmark.

use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, run_episode_traced, EpisodeResult};
use colmin_bench::results::TestKey;
use colmin_bench::trace::Trace;
use colmin_drive::SpeedIntent;
use colmin_sim::{Scenario, Traffic};
use colmin_viz::palette;
use colmin_viz::replay::{self, ReplayData};
use colmin_viz::scene::{self, GifOptions, SceneOptions};

fn scenario(name: &str) -> Scenario {
    colmin_bench::suite::Source::Builtin.find(name).expect("scenario")
}

fn traced(s: &Scenario, method: &str, traffic: Traffic) -> (EpisodeResult, Trace) {
    let config = Config::default();
    let mut coord = colmin_negotiate::coordinator(method).expect("method");
    let mut trace = Trace::default();
    let r = run_episode_traced(s, traffic, coord.as_mut(), 0, &config, Some(&mut trace)).expect("episode");
    (r, trace)
}

#[test]
fn recording_a_trace_leaves_the_result_unchanged() {
    let s = scenario("ic_opposite_lane_02");
    for method in ["colmin", "none"] {
        let (with, _) = traced(&s, method, Traffic::Participants);
        let mut coord = colmin_negotiate::coordinator(method).unwrap();
        let without = run_episode(&s, Traffic::Participants, coord.as_mut(), 0, &Config::default()).unwrap();
        assert_eq!(serde_json::to_value(&with).unwrap(), serde_json::to_value(&without).unwrap(), "{method}");
    }
}

#[test]
fn the_trace_follows_the_episode_at_the_control_rate() {
    let s = scenario("ic_straight_straight_01");
    let (r, tr) = traced(&s, "colmin", Traffic::None);
    assert!((tr.dt - 0.2).abs() < 1e-9, "dt {}", tr.dt);
    assert!(tr.frames.len() >= 2);
    for w in tr.frames.windows(2) {
        assert!(w[1].t > w[0].t, "times increase");
    }
    // Every control step until the episode ended, and one last frame at its end.
    assert!((tr.duration() - r.sim_time_s).abs() < 1e-6, "{} vs {}", tr.duration(), r.sim_time_s);
    let cav_ids: Vec<u32> = tr.actors.iter().filter(|a| !a.name.is_empty()).map(|a| a.id).collect();
    assert_eq!(cav_ids.len(), r.cavs.len());
    let first = &tr.frames[0];
    assert_eq!(first.cavs.len(), 2);
    for c in &first.cavs {
        assert_eq!(c.plan.len(), Config::default().drive.planner.waypoints, "a full plan per CAV");
    }
    // The negotiation's plan shows in the frames: after it, its members are held by it.
    let n = r.records.first().expect("a negotiation");
    let f = tr.frame_at(n.time_s).unwrap();
    assert!((f.t - n.time_s).abs() < 1e-6);
    assert!(f.cavs.iter().all(|c| c.negotiated), "members held after the negotiation");
    assert!(!f.links.is_empty(), "the conflict that started it is linked");
    for c in &f.cavs {
        let name = &r.cavs[c.cav].name;
        assert_eq!(c.intent, n.plan[name].min(c.own), "{name} drives min(negotiated, own)");
    }
}

#[test]
fn replay_data_round_trips_through_the_page_and_is_compact() {
    let s = scenario("ic_chaos_01");
    let (r, tr) = traced(&s, "colmin", Traffic::Participants);
    let data = ReplayData::new(&s, &r, &tr);
    assert_eq!(data.frames.len(), tr.frames.len());
    assert_eq!(data.negotiations.len(), r.negotiations);
    assert_eq!(data.meta.cavs.len(), 6);
    // Positions to the centimetre.
    let (f, d) = (&tr.frames[5], &data.frames[5]);
    for (a, q) in f.actors.iter().zip(d.a.chunks_exact(5)) {
        assert_eq!(a.id as i32, q[0]);
        assert!((a.x - q[1] as f64 / 100.0).abs() <= 0.005 && (a.y - q[2] as f64 / 100.0).abs() <= 0.005);
    }
    let page = replay::html(&data);
    let back = replay::data_of_html(&page).expect("the page's data parses");
    // The bulk is integers and comes back exactly; floats to their printed precision.
    assert!(back.frames == data.frames && back.map == data.map && back.actors == data.actors, "bulk data differs");
    assert_eq!(back.negotiations.len(), data.negotiations.len());
    assert!((back.meta.ds - data.meta.ds).abs() < 1e-9 && back.meta.cavs.len() == data.meta.cavs.len());
    assert!(!page.contains("http://") && !page.contains("https://"), "nothing fetched from the network");
    let per_second = page.len() as f64 / data.duration();
    assert!(per_second < 40_000.0, "{} bytes per simulated second", per_second as u64);
}

#[test]
fn transcript_text_cannot_break_out_of_the_page() {
    let s = scenario("ic_straight_straight_01");
    let (mut r, tr) = traced(&s, "colmin", Traffic::None);
    let evil = "</script><script>alert(1)</script><!-- & \"quotes\" 'too'";
    r.records[0].transcript["rounds"][0]["proposals"][0]["text"] = serde_json::Value::String(evil.into());
    let data = ReplayData::new(&s, &r, &tr);
    let page = replay::html(&data);
    assert!(!page.contains("<script>alert(1)"), "raw model text in the page");
    assert_eq!(page.matches("</script>").count(), 3, "only the page's own three scripts close");
    let back = replay::data_of_html(&page).unwrap();
    assert_eq!(back.negotiations[0].transcript["rounds"][0]["proposals"][0]["text"], evil);
}

#[test]
fn scene_state_interpolates_between_frames_as_the_page_does() {
    let s = scenario("ic_straight_straight_01");
    let (r, tr) = traced(&s, "rule", Traffic::None);
    let data = ReplayData::new(&s, &r, &tr);
    let (t0, t1) = (data.frames[10].t as f64 / 1000.0, data.frames[11].t as f64 / 1000.0);
    let a = scene::state_at(&data, t0);
    let b = scene::state_at(&data, t1);
    let mid = scene::state_at(&data, (t0 + t1) / 2.0);
    assert_eq!((a.frame, mid.frame, b.frame), (Some(10), Some(10), Some(11)));
    let q = &data.frames[10].a;
    assert_eq!((a.actors[0].x, a.actors[0].y), (q[1] as f64 / 100.0, q[2] as f64 / 100.0));
    for (p, (pa, pb)) in mid.actors.iter().zip(a.actors.iter().zip(&b.actors)) {
        assert_eq!(p.id, pa.id);
        assert!((p.x - (pa.x + pb.x) / 2.0).abs() < 1e-9 && (p.y - (pa.y + pb.y) / 2.0).abs() < 1e-9);
    }
    // Decisions hold between control steps.
    assert_eq!(mid.cavs, a.cavs);
    // Out of range: clamped to the first and last frames.
    assert_eq!(scene::state_at(&data, -5.0).frame, Some(0));
    assert_eq!(scene::state_at(&data, 1e9).frame, Some(data.frames.len() - 1));
}

fn pixels_of(png: &[u8], rgb: [u8; 3]) -> usize {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    buf[..info.buffer_size()].chunks_exact(ch).filter(|p| p[..3] == rgb).count()
}

fn hex(c: &str) -> [u8; 3] {
    let v = u32::from_str_radix(&c[1..], 16).unwrap();
    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
}

#[test]
fn pictures_show_the_intent_colours_and_the_collisions() {
    let s = scenario("ic_chaos_01");
    let (r, tr) = traced(&s, "none", Traffic::None);
    let data = ReplayData::new(&s, &r, &tr);
    let hit = data.collisions.first().expect("`none` collides in chaos_01").t;
    let opts = SceneOptions { width: 600, ..SceneOptions::default() };
    let before = scene::png(&data, (hit - 1.0).max(0.0), &opts).unwrap();
    let after = scene::png(&data, hit + 0.3, &opts).unwrap();
    let yellow = hex(palette::COLLISION);
    // The legend has one yellow swatch (11 x 11 inside its border); a collision adds a disc.
    let legend = pixels_of(&before, yellow);
    assert!(legend > 50, "legend swatch");
    assert!(pixels_of(&after, yellow) > legend + 100, "collision marked");
    // At the start every CAV drives its own intent; each CAV's colour is in the picture.
    let st = scene::state_at(&data, 0.0);
    let start = scene::png(&data, 0.0, &SceneOptions { legend: false, ..opts.clone() }).unwrap();
    for c in &st.cavs {
        assert!(pixels_of(&start, hex(palette::intent(c.intent))) > 20, "{:?} drawn", c.intent);
    }
    let unused: Vec<SpeedIntent> =
        SpeedIntent::ALL.into_iter().filter(|i| st.cavs.iter().all(|c| c.intent != *i)).collect();
    for i in unused {
        assert_eq!(pixels_of(&start, hex(palette::intent(i))), 0, "{i:?} not drawn without a legend");
    }
    let svg = scene::svg(&data, 0.0, &opts);
    assert!(svg.starts_with("<svg") && svg.contains("cav1") && svg.ends_with("</svg>"));
}

#[test]
fn gif_frames_cover_the_episode_within_bounds() {
    let s = scenario("ic_straight_straight_01");
    let (r, tr) = traced(&s, "colmin", Traffic::None);
    let data = ReplayData::new(&s, &r, &tr);
    let o = GifOptions { fps: 10.0, speed: 2.0, ..GifOptions::default() };
    let times = scene::gif_times(&data, &o);
    assert_eq!(times[0], 0.0);
    assert!((times[1] - 0.2).abs() < 1e-9);
    assert!(*times.last().unwrap() <= data.duration() + 1e-9);
    let capped = scene::gif_times(&data, &GifOptions { max_frames: 10, ..o.clone() });
    assert_eq!(capped.len(), 10);
    assert!((capped[9] - data.duration()).abs() < 1e-9);
    let part = scene::gif_times(&data, &GifOptions { from: Some(2.0), to: Some(3.0), ..o.clone() });
    assert_eq!(part.len(), 6);
    let small = GifOptions { scene: SceneOptions { width: 200, ..SceneOptions::default() }, max_frames: 8, ..o };
    let bytes = scene::gif(&data, &small).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
}

#[test]
fn replay_file_names_are_safe_and_distinct() {
    let key = |m: &str| TestKey {
        scenario: "ic_chaos_01".into(),
        traffic: Traffic::Participants,
        method: m.into(),
        model: None,
        latency: Default::default(),
        seed: 3,
    };
    assert_eq!(replay::file_name(&key("lmin+esrm")), "ic_chaos_01__participants__lmin_esrm__s3.html");
    assert_eq!(
        replay::file_name(&key("colmin/k=2@modelled")),
        "ic_chaos_01__participants__colmin_k_2_modelled__s3.html"
    );
    assert_ne!(replay::file_name(&key("colmin")), replay::file_name(&key("rule")));
    let weird = TestKey {
        scenario: "../../etc/passwd".into(),
        traffic: Traffic::None,
        method: "x".into(),
        model: None,
        latency: Default::default(),
        seed: 0,
    };
    assert!(!replay::file_name(&weird).contains('/'));
}

#[test]
fn failures_are_collisions_and_unfinished_routes() {
    let s = scenario("ic_chaos_01");
    let (bad, _) = traced(&s, "none", Traffic::None);
    let (good, _) = traced(&scenario("ic_straight_straight_01"), "colmin", Traffic::None);
    assert!(bad.collisions > 0 && replay::failed(&bad));
    assert!(!replay::failed(&good), "{:?}", good.score);
}

/// An unsafe partner (it reports STOP and drives on) with the emergency-braking layer on, and a
/// lossy negotiation link: what the robustness study shows has to be visible in a replay.
fn traced_with(s: &Scenario, config: &Config) -> (EpisodeResult, Trace) {
    let mut coord = colmin_negotiate::coordinator("colmin").expect("method");
    let mut trace = Trace::default();
    let r = run_episode_traced(s, Traffic::None, coord.as_mut(), 0, config, Some(&mut trace)).expect("episode");
    (r, trace)
}

#[test]
fn replays_show_emergency_braking_and_silent_partners() {
    let s = scenario("ic_straight_left_01");
    let mut config = Config::default();
    config.adversary.mode = colmin_bench::config::AdversaryMode::FalseIntent;
    config.drive.aeb.enabled = true;
    let (r, tr) = traced_with(&s, &config);
    assert!(r.emergency_brakes > 0, "the layer braked");
    // Recording leaves the result as it was.
    let mut coord = colmin_negotiate::coordinator("colmin").unwrap();
    let plain = run_episode(&s, Traffic::None, coord.as_mut(), 0, &config).unwrap();
    assert_eq!(serde_json::to_value(&plain).unwrap(), serde_json::to_value(&r).unwrap());
    // Every braked control step is marked on its CAV in its frame, and nothing else is.
    let marked: usize = tr.frames.iter().map(|f| f.cavs.iter().filter(|c| c.aeb).count()).sum();
    assert_eq!(marked, r.emergency_brakes);
    let data = ReplayData::new(&s, &r, &tr);
    let flagged: usize = data.frames.iter().map(|f| f.c.chunks_exact(4).filter(|c| c[3] & 2 == 2).count()).sum();
    assert_eq!(flagged, r.emergency_brakes);
    let back = replay::data_of_html(&replay::html(&data)).expect("the page's data");
    assert_eq!(back, data);
    // The picture of a braked frame says so, on the braking CAV; one of an unbraked frame does not.
    let (i, f) = data.frames.iter().enumerate().find(|(_, f)| f.c.chunks_exact(4).any(|c| c[3] & 2 == 2)).unwrap();
    let t = f.t as f64 / 1000.0;
    let st = scene::state_at(&data, t);
    assert_eq!(st.frame, Some(i));
    assert!(st.cavs.iter().any(|c| c.aeb));
    assert!(scene::svg(&data, t, &SceneOptions::default()).contains(" AEB</text>"));
    let calm = data.frames.iter().find(|f| f.c.chunks_exact(4).all(|c| c[3] & 2 == 0)).unwrap();
    assert!(!scene::svg(&data, calm.t as f64 / 1000.0, &SceneOptions::default()).contains("AEB"));
    // Without the layer, no frame is marked.
    let (_, plain_trace) = traced_with(&s, &Config::default());
    assert!(plain_trace.frames.iter().all(|f| f.cavs.iter().all(|c| !c.aeb)));

    // A member whose messages were lost is named in the replay's negotiation record.
    let s = scenario("ic_chaos_04");
    let mut lossy = Config::default();
    lossy.v2x.negotiation_loss = 0.3;
    let (r, tr) = traced_with(&s, &lossy);
    let data = ReplayData::new(&s, &r, &tr);
    let silent = data.negotiations.iter().find(|n| !n.silent.is_empty()).expect("a negotiation with a silent member");
    assert!(silent.silent.iter().all(|m| !silent.members.contains(m)));
    assert!(replay::html(&data).contains("\"silent\":["));
}

/// The GIF draws the map once and each frame's moving parts over a copy of it: the same picture
/// as the one-document frame (`png`), to a few units per channel on the few pixels where
/// antialiased edges composite in another order, with the title, legend, actors and collisions all there.
#[test]
fn gif_frames_drawn_over_the_map_once_match_the_whole_frame() {
    let s = scenario("ic_chaos_01");
    let (r, tr) = traced(&s, "none", Traffic::Participants);
    let data = ReplayData::new(&s, &r, &tr);
    let hit = data.collisions.iter().map(|c| c.t).fold(f64::INFINITY, f64::min);
    assert!(hit.is_finite(), "an episode with a collision");
    let opts = SceneOptions { width: 480, ..SceneOptions::default() };
    let mut worst = 0u8;
    let (mut differing, mut total) = (0usize, 0usize);
    for t in [0.0, data.duration() / 3.0, hit + 0.5, data.duration()] {
        let whole = colmin_viz::raster::svg_to_pixmap(&scene::svg(&data, t, &opts), 1.0).unwrap();
        let layered = scene::layered_pixmap(&data, t, &opts).unwrap();
        assert_eq!((whole.width(), whole.height()), (layered.width(), layered.height()));
        for (a, b) in whole.data().chunks_exact(4).zip(layered.data().chunks_exact(4)) {
            let d = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
            worst = worst.max(d);
            differing += usize::from(d > 0);
        }
        total += whole.data().len() / 4;
    }
    // Measured: at most 4 of 255 in a channel, on 0.6 % of the pixels.
    eprintln!("worst channel difference {worst}, {differing} of {total} pixels differ");
    assert!(worst <= 6, "layered frames differ by {worst} in a channel");
    assert!(differing * 50 < total, "{differing} of {total} pixels differ");
    // What moves is drawn: frames at different times differ.
    let first = scene::layered_pixmap(&data, 0.0, &opts).unwrap();
    let later = scene::layered_pixmap(&data, data.duration() / 3.0, &opts).unwrap();
    assert_ne!(first.data(), later.data());
    // The collision is drawn over the map when it has happened (the legend, with its swatch of
    // the collision colour, left out).
    let opts = SceneOptions { legend: false, ..opts };
    let collision = hex(palette::COLLISION);
    let layered = scene::layered_pixmap(&data, hit + 0.5, &opts).unwrap();
    let png = layered.encode_png().unwrap();
    assert!(pixels_of(&png, collision) > 20, "the collision is drawn over the map");
    let before = scene::layered_pixmap(&data, (hit - 1.0).max(0.0), &opts).unwrap().encode_png().unwrap();
    assert_eq!(pixels_of(&before, collision), 0);
}
