//! The InterDrive suite in the closed loop: every route of every type really makes its CAVs'
//! planned paths conflict when they keep their own intents, and the rule baseline has clearly
//! fewer collisions than no coordination.

use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, EpisodeResult};
use colmin_negotiate::LatencyMode;
use colmin_sim::scenario::ScenarioKind;
use colmin_sim::{Scenario, Traffic};
use std::collections::BTreeMap;

fn suite() -> Vec<Scenario> {
    colmin_bench::suite::builtin().expect("the suite loads")
}

/// An episode in the paper's setting (no latency, in turn, candidates by the model).
fn run(s: &Scenario, method: &str, traffic: Traffic) -> EpisodeResult {
    run_in(s, method, traffic, &Config::paper())
}

fn run_in(s: &Scenario, method: &str, traffic: Traffic, config: &Config) -> EpisodeResult {
    run_episode(s, traffic, config.coordinator(method, 0).unwrap().as_mut(), 0, config).unwrap()
}

#[test]
fn every_route_has_conflicting_plans_without_coordination_and_rule_collides_far_less() {
    let all = suite();
    assert_eq!(all.len(), 46);
    let mut per_kind: BTreeMap<ScenarioKind, (usize, usize, usize)> = BTreeMap::new();
    let (mut none_collisions, mut rule_collisions) = (0, 0);
    for s in &all {
        let none = run(s, "none", Traffic::None);
        // The conflict detector (pairwise safety < 0.75 on the planning bank) fires: the CAVs'
        // planned paths conflict, as the route's type promises.
        assert!(none.conflict_steps > 0, "{}: the CAVs' planned paths never conflict", s.name());
        let rule = run(s, "rule", Traffic::None);
        assert!(rule.negotiations > 0, "{}: rule never coordinated", s.name());
        let e = per_kind.entry(s.kind()).or_default();
        e.0 += 1;
        e.1 += none.collisions;
        e.2 += rule.collisions;
        none_collisions += none.collisions;
        rule_collisions += rule.collisions;
    }
    assert_eq!(per_kind.len(), 10, "all ten types are in the suite");
    // Uncoordinated CAVs collide in every type of the benchmark.
    for (kind, (_, none_c, _)) in &per_kind {
        assert!(*none_c > 0, "{kind:?}: no collision without coordination");
    }
    assert!(rule_collisions * 5 < none_collisions, "rule {rule_collisions} vs none {none_collisions}");
}

#[test]
fn the_same_seed_gives_the_same_episode_with_participants() {
    let all = suite();
    let s = all.iter().find(|s| s.kind() == ScenarioKind::Chaos).unwrap();
    let a = serde_json::to_string(&run(s, "rule", Traffic::Participants)).unwrap();
    let b = serde_json::to_string(&run(s, "rule", Traffic::Participants)).unwrap();
    assert_eq!(a, b);
}

#[test]
fn colmin_with_the_embedded_model_does_not_collide_where_none_does() {
    let all = suite();
    let mut firsts: Vec<&Scenario> = Vec::new();
    for s in &all {
        if !firsts.iter().any(|f| f.kind() == s.kind()) {
            firsts.push(s);
        }
    }
    assert_eq!(firsts.len(), 10);
    let mut none_collided = 0;
    for s in firsts {
        let none = run(s, "none", Traffic::None);
        none_collided += usize::from(none.collisions > 0);
        // In the paper's setting and in the default one (modelled latency, the shorter protocol).
        for config in [Config::paper(), Config::default()] {
            let colmin = run_in(s, "colmin", Traffic::None, &config);
            let setting = config.latency.mode.as_str();
            assert_eq!(colmin.collisions, 0, "{} ({setting}): colmin collided", s.name());
            assert!(colmin.negotiations > 0 && colmin.process.as_ref().is_some_and(|p| p.rounds >= p.negotiations));
            assert!(colmin.score.rc > 99.0, "{} ({setting}): RC {}", s.name(), colmin.score.rc);
        }
    }
    assert!(none_collided >= 8, "none collided on only {none_collided} of the 10");
}

#[test]
fn with_modelled_latency_the_plan_applies_later_and_ideal_is_unchanged() {
    let all = suite();
    let s = all.iter().find(|s| s.name() == "ic_straight_straight_01").unwrap();
    let ideal = run(s, "colmin", Traffic::None);
    assert!(ideal.records.iter().all(|r| r.latency_s == 0.0));
    assert_eq!(ideal.latency, LatencyMode::Ideal);
    // The latency mode is configuration: a method name with a suffix is not a method.
    assert!(colmin_negotiate::coordinator("colmin@modelled").is_err());
    let mut cfg = Config::paper();
    cfg.latency.mode = LatencyMode::Modelled;
    let slow = run_in(s, "colmin", Traffic::None, &cfg);
    assert_eq!((slow.method.as_str(), slow.latency), ("colmin", LatencyMode::Modelled));
    let first = &slow.records[0];
    // The latency is the modelled time of the negotiation's critical path.
    let st = slow.process.as_ref().unwrap();
    assert!(first.latency_s > 1.0, "{}", first.latency_s);
    assert!(st.critical_completion_tokens > 0 && st.critical_calls > 0);
    // While it runs the members drive the interim plan (the rule order, each computing it
    // alone): no collision. Keeping their own intents instead (`interim = "own"`, colmin
    // before issue 16), they meet and collide on this route.
    assert_eq!((slow.collisions, slow.pending_collisions), (0, 0));
    cfg.negotiation.interim = colmin_negotiate::Interim::Own;
    let own = run_in(s, "colmin", Traffic::None, &cfg);
    assert!(own.collisions > ideal.collisions, "{} vs {}", own.collisions, ideal.collisions);
    assert_eq!(own.pending_collisions, own.collisions);
}
