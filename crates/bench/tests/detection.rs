//! Conflict detection, plans behind the car ahead and the release of held plans, in the closed
//! loop, on four small scenarios of their own (`tests/scenarios/`, not part of the suite): two
//! CAVs side by side in neighbouring lanes (not a conflict), two CAVs at 11-12 m/s clipping
//! corners half a second apart (a conflict, found), a follower behind its leader in the same
//! lane (not a conflict), and two negotiations a few seconds apart over one crossing, each
//! stopping a different CAV (no collision when both restart).

use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, EpisodeResult};
use colmin_drive::SpeedIntent;
use colmin_sim::{Scenario, Traffic};
use std::collections::BTreeSet;
use std::path::Path;

fn scenario(name: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/scenarios").join(format!("{name}.toml"));
    Scenario::load(&path).expect("the test scenario loads")
}

fn run_with(s: &Scenario, method: &str, config: &Config) -> EpisodeResult {
    run_episode(s, Traffic::None, config.coordinator(method, 0).unwrap().as_mut(), 0, config).unwrap()
}

fn run(s: &Scenario, method: &str) -> EpisodeResult {
    run_with(s, method, &Config::paper())
}

#[test]
fn two_cavs_side_by_side_in_neighbouring_lanes_are_not_a_conflict() {
    let s = scenario("adjacent_lanes");
    let none = run(&s, "none");
    assert_eq!(none.conflict_steps, 0, "a conflict was flagged between neighbouring lanes");
    let single = run(&s, "single");
    assert_eq!(single.negotiations, 0);
    assert_eq!(single.score.ds, 100.0);
}

#[test]
fn a_corner_crossing_at_speed_half_a_second_apart_is_grouped_and_colmin_avoids_it() {
    let s = scenario("high_speed_corner");
    let mut fast = Config::paper();
    fast.drive.planner.speed_cap = 12.0;
    fast.drive.predictor.cruise_speed = 12.0;
    let none = run_with(&s, "none", &fast);
    assert!(none.collisions > 0, "without coordination they collide");
    assert!(none.conflict_steps > 0, "the conflict is found");
    let colmin = run_with(&s, "colmin", &fast);
    assert!(colmin.negotiations > 0);
    assert_eq!(colmin.collisions, 0);
}

#[test]
fn a_follower_behind_its_leader_in_the_same_lane_is_not_a_conflict() {
    let s = scenario("same_lane_follower");
    let none = run(&s, "none");
    assert_eq!(none.conflict_steps, 0, "the car ahead was flagged as a conflict");
    assert_eq!(none.collisions, 0);
    let single = run(&s, "single");
    assert_eq!((single.negotiations, single.collisions), (0, 0));
}

#[test]
fn two_negotiations_stopping_different_cavs_over_one_crossing_do_not_end_in_a_collision() {
    let s = scenario("successive_negotiations");
    let single = run(&s, "single");
    // The situation arises: different negotiations told different CAVs to stop.
    let stopped: BTreeSet<&str> = single
        .records
        .iter()
        .flat_map(|r| r.plan.iter().filter(|(_, &i)| i == SpeedIntent::Stop).map(|(v, _)| v.as_str()))
        .collect();
    assert!(single.negotiations >= 2 && stopped.len() >= 2, "{stopped:?} in {} negotiations", single.negotiations);
    assert_eq!(single.collisions, 0);
    assert!(single.score.rc > 99.0, "RC {}", single.score.rc);
    // Released at closest approach + 1 s whatever the conflict (the rule before holds waited
    // for their conflict to be resolved), two of the stopped CAVs restart into each other.
    let mut at_once = Config::paper();
    at_once.drive.conflict.hold_max_extension_s = 0.0;
    // (and the members driving their own intents while a plan is checked, as before issue 16)
    at_once.negotiation.interim = colmin_negotiate::Interim::Own;
    assert!(run_with(&s, "single", &at_once).collisions > 0);
}
