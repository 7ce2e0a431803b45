//! The delay figures in the closed loop: a CAV driven alone loses no time against its free-flow
//! drive, a CAV held at a STOP loses about the time it stood, and the benchmark's summary shows
//! the figures with their 95 % intervals over seeds.

use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, EpisodeResult};
use colmin_bench::free_flow::{free_flow, score_time_loss};
use colmin_bench::runner::{run_bench, BenchSpec};
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_negotiate::{Coordination, Coordinator, NegotiationRequest, NoCoordination};
use colmin_sim::{Scenario, Traffic};

/// Two CAVs that reach one crossing of a four-way junction together (the suite's
/// `ic_straight_straight_01`, kept here so that regenerating the suite does not change it).
const CROSSING: &str = r#"
name = "delay_crossing"
kind = "straight_straight"
[map]
builder = "four_way"
[[cav]]
lane = "s_in_0"
offset = 46.0
speed = 6.0
route = [{ turn = "straight" }]
length = 64.0
[[cav]]
lane = "e_in_0"
offset = 35.0
speed = 7.0
route = [{ turn = "straight" }]
length = 75.0
"#;

fn crossing() -> Scenario {
    Scenario::from_toml_str(CROSSING, "delay test").expect("the test scenario loads")
}

/// The first CAV of the crossing alone.
fn solo() -> Scenario {
    let mut s = crossing();
    s.file.cav.truncate(1);
    s.routes.truncate(1);
    s.file.name = "delay_solo".into();
    s
}

fn scored(s: &Scenario, coordinator: &mut dyn Coordinator, seed: u64) -> EpisodeResult {
    let config = Config::paper();
    let mut r = run_episode(s, Traffic::None, coordinator, seed, &config).expect("the episode runs");
    score_time_loss(&mut r, &free_flow(s, &config).expect("the free-flow drives run"));
    r
}

#[test]
fn a_cav_driven_alone_loses_no_time() {
    let s = solo();
    let ff = free_flow(&s, &Config::paper()).unwrap();
    assert_eq!(ff.len(), 1);
    assert_eq!(ff[0].cav, "cav1");
    let done = ff[0].completion_s.expect("the solo drive completes");
    assert_eq!(ff[0].time_at(0.0), Some(0.0));
    assert!(ff[0].time_at(30.0).is_some_and(|t| t > 0.0 && t < done));
    // Another seed (other sensor noise draws): still about no loss, and no halt.
    for seed in [0, 3] {
        let r = scored(&s, &mut NoCoordination::default(), seed);
        let c = &r.cavs[0];
        let loss = c.time_loss_s.expect("a time loss");
        assert!(loss.abs() < 0.15, "seed {seed}: alone, it lost {loss} s");
        assert_eq!(c.outcome.stops, 0);
        assert!(c.outcome.mean_speed_mps > 5.0, "{}", c.outcome.mean_speed_mps);
    }
}

/// Holds the CAV named `cav` at STOP (the others KEEP) in every negotiation before `until` s.
struct StopUntil {
    cav: &'static str,
    until: f64,
    asked: usize,
}

impl Coordinator for StopUntil {
    fn name(&self) -> &str {
        "stop-until"
    }
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
        self.asked += 1;
        if request.time >= self.until {
            return None;
        }
        let mut plan = JointPlan::default();
        for m in &request.members {
            plan.0.insert(m.vehicle, if m.name == self.cav { SpeedIntent::Stop } else { SpeedIntent::Keep });
        }
        Some(Coordination {
            plan,
            transcript: serde_json::json!({ "method": "stop-until" }),
            stats: None,
            rounds: Vec::new(),
        })
    }
}

#[test]
fn a_cav_held_at_a_stop_loses_about_the_time_it_stood_and_its_halt_counts_once() {
    let s = crossing();
    let mut hold = StopUntil { cav: "cav1", until: 4.0, asked: 0 };
    let r = scored(&s, &mut hold, 0);
    assert!(hold.asked > 0, "the crossing was never negotiated");
    let (held, other) = (&r.cavs[0], &r.cavs[1]);
    let stood = held.outcome.halted_s;
    assert!(stood >= 1.0, "cav1 was not held: {:?}", held.outcome);
    assert_eq!(held.outcome.stops, 1, "one hold, one halt: {:?}", held.outcome);
    let loss = held.time_loss_s.expect("a time loss");
    // It loses the time it stood, plus braking to and starting from the stop (a few seconds).
    assert!(loss >= stood - 0.2 && loss <= stood + 4.0, "stood {stood} s, lost {loss} s");
    // The CAV that kept its speed lost far less.
    let other_loss = other.time_loss_s.expect("a time loss");
    assert!(other_loss < loss - 1.0, "cav2 lost {other_loss} s, cav1 {loss} s");
}

#[test]
fn the_summary_shows_delay_and_intervals_over_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::paper();
    let spec = BenchSpec {
        scenarios: vec![crossing(), solo()],
        methods: vec!["none".into(), "rule".into()],
        latency: Vec::new(),
        models: Vec::new(),
        traffic: vec![Traffic::None],
        seeds: vec![0, 1],
        backends: colmin_negotiate::Backends::embedded(&config.embedded),
        config,
        jobs: 2,
        shard: None,
        out: dir.path().join("run"),
        resume: false,
        on_trace: None,
    };
    let out = run_bench(&spec, &|_, _, _| {}).unwrap();
    assert_eq!(out.results.len(), 8);
    // Every CAV of every episode got its time loss, and it survives the results file.
    assert!(out.results.iter().flat_map(|r| &r.cavs).all(|c| c.time_loss_s.is_some()));
    let md = &out.summary;
    assert!(md.contains("time loss"), "{md}");
    // Four episodes per method: intervals (±), not n = 1.
    let none_row = md.lines().find(|l| l.starts_with("| none |")).expect("a row for none");
    assert!(none_row.contains(" ± "), "{none_row}");
    assert!(md.contains("95 %"), "{md}");
}
