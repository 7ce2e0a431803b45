//! The report of a real (small) benchmark directory: its tables are summary.md's numbers, every
//! figure is written as SVG and PNG, failed routes link into their replays where there are
//! replays and give the render command where not, and text from the directory is escaped.

use colmin_bench::config::Config;
use colmin_bench::episode::EpisodeResult;
use colmin_bench::runner::{run_bench, BenchSpec};
use colmin_negotiate::LatencyMode;
use colmin_sim::Traffic;
use colmin_viz::report;
use std::path::{Path, PathBuf};

const METHODS: [&str; 4] = ["none", "colmin", "colmin/k=1", "colmin/k=2"];
/// Each method ideal and with modelled latency: 8 runs (labelled `colmin`, `colmin@modelled`, ...).
const LATENCY: [LatencyMode; 2] = [LatencyMode::Ideal, LatencyMode::Modelled];
const RUNS: usize = METHODS.len() * LATENCY.len();

fn bench(out: &Path) -> Vec<EpisodeResult> {
    let wanted = ["ic_straight_left_01", "ic_straight_straight_01", "lm_straight_right_01"];
    let scenarios: Vec<_> = colmin_bench::suite::builtin()
        .expect("the suite loads")
        .into_iter()
        .filter(|s| wanted.contains(&s.name()))
        .collect();
    assert_eq!(scenarios.len(), 3);
    let config = Config::default();
    let spec = BenchSpec {
        scenarios,
        methods: METHODS.map(String::from).to_vec(),
        models: Vec::new(),
        latency: LATENCY.to_vec(),
        traffic: vec![Traffic::None],
        seeds: vec![0],
        backends: colmin_negotiate::Backends::embedded(&config.embedded),
        config,
        jobs: 0,
        shard: None,
        out: out.to_path_buf(),
        resume: false,
        on_trace: None,
    };
    run_bench(&spec, &|_, _, _| {}).expect("the benchmark runs").results
}

/// The cells of the first three tables (scores, events, delay) under each `## ` heading of
/// summary.md.
fn summary_tables(md: &str) -> Vec<Vec<Vec<String>>> {
    let mut out = Vec::new();
    for section in md.split("\n## ").skip(1) {
        let mut tables: Vec<Vec<Vec<String>>> = Vec::new();
        let mut current: Vec<Vec<String>> = Vec::new();
        for line in section.lines().chain([""]) {
            if line.starts_with('|') {
                current.push(line.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect());
            } else if !current.is_empty() {
                // Header and separator lines off.
                tables.push(current.split_off(2));
                current.clear();
            }
        }
        out.extend(tables.into_iter().take(3));
    }
    out
}

/// The body cells of every `<table class="CLASS"...>` of the page, in order.
fn html_tables(page: &str, class: &str) -> Vec<Vec<Vec<String>>> {
    let open = format!("<table class=\"{class}\"");
    page.split(&open)
        .skip(1)
        .map(|t| {
            let body = &t[t.find("<tbody>").unwrap()..t.find("</tbody>").unwrap()];
            body.split("<tr>")
                .skip(1)
                .map(|row| {
                    row.split("<td")
                        .skip(1)
                        .map(|c| {
                            let c = &c[c.find('>').unwrap() + 1..];
                            c[..c.find("</td>").unwrap()].to_string()
                        })
                        .collect()
                })
                .collect()
        })
        .collect()
}

fn key(r: &EpisodeResult) -> colmin_bench::results::TestKey {
    r.key()
}

#[test]
fn the_report_of_a_small_benchmark() {
    let tmp = tempfile::tempdir().unwrap();
    // A directory name that needs escaping in HTML and quoting in a shell.
    let dir: PathBuf = tmp.path().join("run <&> x");
    let results = bench(&dir);
    assert_eq!(results.len(), 3 * RUNS);

    let first = report::write(&dir).expect("the report is written");
    let page1 = std::fs::read(&first.html).unwrap();
    assert_eq!(first.results, 3 * RUNS);
    every_figure_is_written_as_svg_and_png(&dir, &first);

    // The failed routes: none collides on both IC routes, and so does colmin with modelled latency.
    let failed: Vec<&EpisodeResult> = results.iter().filter(|r| report::failure_of(r).is_some()).collect();
    assert_eq!(first.failures, failed.len());
    assert!(failed.iter().filter(|r| r.method == "none").count() >= 2, "none collides on the IC routes");
    assert_eq!(first.failures_with_replay, 0);

    // A replay for the first failure, then the report again.
    let file = colmin_viz::replay::file_name(&key(failed[0]));
    std::fs::create_dir_all(dir.join("replays")).unwrap();
    std::fs::write(dir.join("replays").join(&file), "<!DOCTYPE html><title>dummy</title>").unwrap();
    let second = report::write(&dir).unwrap();
    assert_eq!((second.failures, second.failures_with_replay), (first.failures, 1));
    let page = std::fs::read_to_string(&second.html).unwrap();
    // The header names the run's setting: both latency modes, the default protocol.
    assert!(
        page.contains("latency ideal, modelled, the shorter protocol (at once, candidates by rules)"),
        "no setting"
    );

    the_page_has_its_hooks_and_loads_nothing(&page, &first.figures);
    the_tables_are_summary_md_cell_for_cell(&dir, &page);
    failures_link_into_their_replay_or_give_the_render_command(&dir, &page, &failed, first.failures);

    // The same directory gives the same page.
    std::fs::remove_file(dir.join("replays").join(&file)).unwrap();
    assert_eq!(std::fs::read(report::write(&dir).unwrap().html).unwrap(), page1);
}

fn every_figure_is_written_as_svg_and_png(dir: &Path, first: &report::ReportSummary) {
    assert_eq!(first.figures, ["metrics_none", "rounds_none", "candidates_none", "latency_none", "delay_none"]);
    assert!(first.absent.is_empty(), "{:?}", first.absent);
    assert_eq!(first.files.len(), 10);
    let figs = colmin_viz::plots::figures_for_dir(dir).unwrap();
    assert_eq!(figs.iter().map(|f| f.name.as_str()).collect::<Vec<_>>(), first.figures);
    for name in &first.figures {
        let svg = std::fs::read_to_string(dir.join("plots").join(format!("{name}.svg"))).unwrap();
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""), "{name}");
        let png = std::fs::read(dir.join("plots").join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}");
    }
}

fn the_page_has_its_hooks_and_loads_nothing(page: &str, figures: &[String]) {
    for hook in ["<section id=\"tables\">", "<section id=\"plots\">", "<section id=\"failures\">"] {
        assert_eq!(page.matches(hook).count(), 1, "{hook}");
    }
    for name in figures {
        let fig = format!("<figure class=\"plot\" id=\"plot-{name}\">\n<svg xmlns=");
        assert!(page.contains(&fig), "{name} inline");
        assert!(
            page.contains(&format!("href=\"plots/{name}.svg\""))
                && page.contains(&format!("href=\"plots/{name}.png\""))
        );
    }
    assert!(page.contains("href=\"run.json\"") && page.contains("href=\"summary.md\""));
    assert!(
        !page.contains("http://") || page.matches("http://").count() == page.matches("xmlns=\"http://").count(),
        "nothing is loaded from the network"
    );
}

fn the_tables_are_summary_md_cell_for_cell(dir: &Path, page: &str) {
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    let want = summary_tables(&md);
    let metrics = html_tables(page, "metrics");
    let events = html_tables(page, "events");
    let delay = html_tables(page, "delay");
    assert_eq!(want.len(), 3);
    assert_eq!(metrics.len(), 1);
    assert_eq!(metrics[0], want[0]);
    assert_eq!(events[0], want[1]);
    assert_eq!(delay[0], want[2]);
    assert_eq!(metrics[0].len(), RUNS);
    // Three routes per run (Total), two IC, one LM: intervals where there are two or more.
    for row in &metrics[0] {
        assert!(row[1..9].iter().all(|c| !c.contains("n = 1")), "{row:?}");
        assert!(row[9].ends_with("(n = 1)"), "{row:?}");
    }
    assert!(delay[0].iter().all(|row| row[1].contains(" ± ")), "{:?}", delay[0]);
}

/// `failed[0]` has a replay; the others do not.
fn failures_link_into_their_replay_or_give_the_render_command(
    dir: &Path,
    page: &str,
    failed: &[&EpisodeResult],
    count: usize,
) {
    // The failure with a replay links into it a little before its first collision.
    let with = failed[0];
    let file = colmin_viz::replay::file_name(&key(with));
    let failures = &page[page.find("<section id=\"failures\">").unwrap()..];
    let href = format!("<a class=\"replay-link\" href=\"replays/{file}#t=");
    let at = failures.find(&href).unwrap_or_else(|| panic!("no link into {file}"));
    let t: f64 = failures[at + href.len()..].split('"').next().unwrap().parse().unwrap();
    let first_collision = with
        .cavs
        .iter()
        .flat_map(|c| &c.outcome.infractions)
        .filter_map(|i| match i {
            colmin_sim::metrics::Infraction::Collision { time_s, .. } => Some(*time_s),
            _ => None,
        })
        .fold(f64::INFINITY, f64::min);
    assert!(first_collision.is_finite(), "the first failure collided");
    let expected = (first_collision - 2.0).max(0.0);
    assert!((t - expected).abs() <= 0.051, "#t={t}, first collision at {first_collision}");
    assert_eq!(failures.matches("class=\"replay-link\"").count(), 1);
    // The others give the command that makes their replay, with the directory quoted and escaped.
    let other = failed[1];
    let cmd = format!(
        "colmin render {} --results &#39;{}&#39; --traffic none --method {} --latency {} --seed 0 --out replay.html",
        other.scenario,
        colmin_viz::replay::escape(&dir.display().to_string()),
        other.method,
        // Rendered under its own latency mode (the directory holds both).
        other.latency.as_str()
    );
    assert!(failures.contains(&cmd), "no render command {cmd}");
    assert_eq!(failures.matches("class=\"render-command\"").count(), count - 1);
    assert!(failures.contains("collided with a vehicle at"));
    assert!(page.contains("run &lt;&amp;&gt; x") && !page.contains("run <&> x"), "the directory's name is escaped");

    // Failures are grouped by method, in the run's order.
    let none_at = failures.find("<h3>none (").unwrap();
    let modelled_at = failures.find("<h3>none@modelled (").expect("none under modelled latency fails");
    assert!(none_at < modelled_at);
    assert!(failed.iter().any(|r| r.method == "none" && r.latency == LatencyMode::Modelled));
}

#[test]
fn a_directory_without_results_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let e = report::write(&tmp.path().join("nowhere")).unwrap_err().to_string();
    assert!(e.contains("nowhere/results.jsonl") && e.contains("colmin bench"), "{e}");
}
