//! Negotiating in real time on suite routes (issue 16): the interim plan keeps the members
//! safe while a negotiation is on its way, whatever the decode rate, and anytime plans change
//! nothing without latency.

use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, EpisodeResult};
use colmin_negotiate::{ApplyMode, LatencyMode};
use colmin_sim::Traffic;

fn colmin(route: &str, seed: u64, config: &Config) -> EpisodeResult {
    colmin_in(route, Traffic::None, seed, config)
}

fn colmin_in(route: &str, traffic: Traffic, seed: u64, config: &Config) -> EpisodeResult {
    let s = colmin_sim::suite::Source::Builtin.find(route).expect("a suite route");
    run_episode(&s, traffic, config.coordinator("colmin", seed).unwrap().as_mut(), seed, config).unwrap()
}

/// Modelled latency at `decode` completion tokens per second, with the paper's protocol (in
/// turn, candidates by the model: what these routes were studied under).
fn modelled(decode: f64) -> Config {
    let mut c = Config::paper();
    c.latency.mode = LatencyMode::Modelled;
    c.latency.decode_tokens_per_s = decode;
    c
}

#[test]
fn at_twice_the_decode_rate_no_chaos_route_collides_while_a_negotiation_is_pending() {
    // `ic_chaos_02` (eight CAVs): a group that gained a partner while its negotiation was
    // pending kept an interim order computed without it, and two released CAVs met.
    // `ic_chaos_04`: a late interim order by distance alone stopped a CAV that could no longer
    // stop (8 m/s, 4 m from the point) inside the junction and released another into it.
    let config = modelled(240.0);
    for route in ["ic_chaos_02", "ic_chaos_04"] {
        let r = colmin(route, 0, &config);
        assert!(r.negotiations > 0 && r.records.iter().any(|n| n.latency_s > 0.5), "{route}");
        assert_eq!((r.collisions, r.pending_collisions), (0, 0), "{route}");
    }
}

#[test]
fn without_latency_each_round_gives_exactly_what_final_gives() {
    let mut each = Config::default();
    assert_eq!(each.negotiation.apply, ApplyMode::EachRound, "the default");
    each.latency.mode = LatencyMode::Ideal;
    let mut last = each.clone();
    last.negotiation.apply = ApplyMode::Final;
    for route in ["ic_straight_straight_01", "ic_chaos_01"] {
        let (a, b) = (colmin(route, 0, &each), colmin(route, 0, &last));
        assert!(a.negotiations > 0);
        // The results line and every negotiation's record (not the wall time it took).
        let json = |r: &EpisodeResult| serde_json::to_string(r).unwrap();
        assert_eq!(json(&a), json(&b), "{route}");
        let records = |r: &EpisodeResult| serde_json::to_string(&r.records).unwrap();
        assert_eq!(records(&a), records(&b), "{route}");
    }
}

#[test]
fn a_conflict_lookahead_starts_the_negotiation_earlier_and_stays_safe() {
    let plain = modelled(120.0);
    let mut ahead = plain.clone();
    ahead.drive.conflict.lookahead_s = 8.0;
    let route = "ic_straight_straight_01";
    let (p, a) = (colmin(route, 0, &plain), colmin(route, 0, &ahead));
    let (tp, ta) = (p.records[0].time_s, a.records[0].time_s);
    assert!(ta < tp - 2.0, "first negotiation at {ta} s with the lookahead, {tp} s without");
    assert_eq!((a.collisions, a.pending_collisions), (0, 0));
}

#[test]
fn at_four_times_the_decode_rate_an_in_time_plan_does_not_collide_on_the_opposite_lane_route() {
    // At 480 completion tokens/s `ic_opposite_lane_01` collided on every seed after a plan that
    // had passed the arrival check: cav1, told STOP after driving its interim FASTER, stood
    // turned into its left turn about a metre off its route towards the oncoming lane (the
    // steering to a point 10 m ahead cuts the turn), where no plan puts it, and cav2 grazed its
    // corner. The controller's cross-track term keeps it on its route; with the term off
    // (`cross_track_gain = 0`, the reference's controller) the collisions come back.
    let config = modelled(480.0);
    for seed in 0..5 {
        let r = colmin("ic_opposite_lane_01", seed, &config);
        assert!(r.records.iter().any(|n| n.arrivals.iter().any(|a| a.refused.is_none())), "seed {seed}");
        assert_eq!(r.collisions, 0, "seed {seed}");
    }
    let mut reference = config.clone();
    reference.drive.controller.cross_track_gain = 0.0;
    assert!((0..5).any(|seed| colmin("ic_opposite_lane_01", seed, &reference).collisions > 0));
}

#[test]
fn at_twice_the_decode_rate_no_left_right_merge_collides_while_a_negotiation_is_pending() {
    // `lm_left_right_01` (seeds 1-4): cav1, held STOP by the plan of its conflict with cav2,
    // was released FASTER by the interim order of its next group (with cav3) and drove into
    // cav2 while that negotiation was pending. An interim plan keeps an arrived plan's hold.
    // The first plan reversed the interim order cav1 and cav2 drove; it is applied here
    // (`late_reversal = "apply"`) so that the next group forms as it did.
    let mut config = modelled(240.0);
    config.negotiation.late_reversal = colmin_negotiate::LateReversal::Apply;
    for seed in 1..5 {
        let r = colmin("lm_left_right_01", seed, &config);
        assert!(r.negotiations > 1, "seed {seed}");
        assert_eq!((r.collisions, r.pending_collisions), (0, 0), "seed {seed}");
    }
    // By default that plan is refused at arrival (cav1 keeps going, cav2 keeps waiting), and
    // nothing collides either.
    for seed in 1..5 {
        let r = colmin("lm_left_right_01", seed, &modelled(240.0));
        assert_eq!((r.collisions, r.pending_collisions), (0, 0), "seed {seed}");
    }
}

#[test]
fn the_realistic_configuration_is_modelled_latency_with_the_shorter_protocol_and_its_plans_arrive_in_time() {
    let text = include_str!("../../../configs/realistic.toml");
    let realistic = Config::from_toml_str(text).expect("configs/realistic.toml loads");
    let mut expected = Config::paper();
    expected.latency.mode = LatencyMode::Modelled;
    expected.negotiation.speaking = colmin_negotiate::Speaking::AtOnce;
    expected.negotiation.candidate_plans = colmin_negotiate::CandidatePlans::Rules;
    assert_eq!(realistic, expected, "nothing but these three differs from the paper's setting");
    assert_eq!(realistic, Config::default(), "and it is the default");
    let paper = Config::from_toml_str(include_str!("../../../configs/paper.toml")).expect("configs/paper.toml loads");
    assert_eq!(paper, Config::paper(), "configs/paper.toml is the paper's setting");
    assert_eq!(paper.latency.mode, LatencyMode::Ideal);
    // lm_left_right_02, seed 0: under the paper's protocol no plan arrives in time; under the
    // shorter one, round 1's plan arrives, and is refused because it would reverse the order
    // the interim plan drives.
    let paper = colmin("lm_left_right_02", 0, &modelled(120.0));
    let short = colmin("lm_left_right_02", 0, &realistic);
    let first_arrival =
        |r: &EpisodeResult| r.records[0].arrivals.first().map(|a| (a.time_s, a.refused.clone().unwrap_or_default()));
    let (at, why) = first_arrival(&short).expect("a plan arrived");
    assert!(at < 2.5 && why.starts_with("reverses the order"), "{at} s: {why}");
    assert!(paper.records[0].arrivals.iter().all(|a| a.refused.is_some()), "{:?}", paper.records[0].arrivals);
    assert_eq!((short.collisions, paper.collisions), (0, 0));
}

#[test]
fn a_late_reversal_is_refused_when_the_held_plan_is_safe_among_the_members_and_the_arriving_one_is_unsafe() {
    // ic_opposite_lane_01, seed 2, with participants, realistic configuration: the interim
    // order sends cav1 (turning left) first and stops cav2 and cav3. Round 1's plan arrives at
    // 2.4 s with the opposite order. Among the members both plans are safe; towards
    // participants both are unsafe (0.19 held, 0.25 arriving). Applied, it stops cav1
    // inside the junction, and participants hit the CAVs there (DS 30, 2 collisions).
    let realistic = Config::from_toml_str(include_str!("../../../configs/realistic.toml")).unwrap();
    let refused = colmin_in("ic_opposite_lane_01", Traffic::Participants, 2, &realistic);
    let first = |r: &EpisodeResult| r.records[0].arrivals.first().cloned().expect("a plan arrived");
    let why = first(&refused).refused.unwrap_or_default();
    assert!(why.starts_with("reverses the order") && why.contains("safe among the members"), "{why}");
    assert_eq!(refused.collisions, 0);
    let mut apply = realistic.clone();
    apply.negotiation.late_reversal = colmin_negotiate::LateReversal::Apply;
    let applied = colmin_in("ic_opposite_lane_01", Traffic::Participants, 2, &apply);
    assert!(first(&applied).refused.is_none(), "{:?}", first(&applied));
    assert!(applied.collisions > 0, "{} collisions", applied.collisions);
}

#[test]
fn a_round_whose_plan_would_come_after_the_closest_approach_is_not_started() {
    // ic_chaos_01, seed 0, the default setting: the first negotiation's round 1 takes 2.37 s
    // of a plan of use for 2.00 s. Run every round and rounds 2 and 3 arrive too late too;
    // skip them (the default) and it ends after round 1, which arrives at the same time.
    let skip = Config::default();
    assert_eq!(skip.negotiation.late_rounds, colmin_negotiate::LateRounds::Skip);
    let mut run = Config::default();
    run.negotiation.late_rounds = colmin_negotiate::LateRounds::Run;
    let (short, long) = (colmin("ic_chaos_01", 0, &skip), colmin("ic_chaos_01", 0, &run));
    let (s, l) = (&short.records[0], &long.records[0]);
    assert_eq!(l.transcript["rounds"].as_array().map(Vec::len), Some(3));
    assert!(
        l.arrivals.iter().all(|a| a.refused.as_deref().is_some_and(|w| w.contains("too late"))),
        "{:?}",
        l.arrivals
    );
    assert_eq!(s.transcript["rounds"].as_array().map(Vec::len), Some(1));
    // The negotiation's clock is its arrival's: round 1 took what its plan took to arrive.
    let why = s.transcript["out_of_time"].as_str().unwrap_or_default();
    let took = format!("out of time: 1 round(s) took {:.2} s,", s.arrivals[0].time_s - s.time_s);
    assert!(why.starts_with(&took) && why.ends_with("past the 2.00 s limit"), "{why}");
    assert_eq!((s.arrivals.len(), s.arrivals[0].time_s), (1, l.arrivals[0].time_s));
    let tokens = |r: &EpisodeResult| r.process.as_ref().map_or(0, |p| p.prompt_tokens + p.completion_tokens);
    assert!(2 * tokens(&short) < tokens(&long), "{} against {}", tokens(&short), tokens(&long));
    assert_eq!(short.process.as_ref().map(|p| p.out_of_time), Some(short.records.len() as u64));
    assert_eq!((short.collisions, long.collisions), (0, 0));
    // Without latency no time passes and nothing is cut short.
    let ideal = colmin("ic_chaos_01", 0, &Config::paper());
    assert!(ideal.records.iter().all(|r| r.transcript.get("out_of_time").is_none()));
    // The summary counts them per method.
    let summary = colmin_bench::summary::markdown(std::slice::from_ref(&short), &["colmin@modelled".to_string()], "");
    let line = format!("colmin@modelled {} of {}.", short.records.len(), short.records.len());
    assert!(summary.contains("Ended out of time (") && summary.contains(&line), "{summary}");
}

#[test]
fn the_v2x_delay_of_each_round_counts_towards_the_limit_in_real_time_and_without_latency() {
    // Wall time (the embedded model's microseconds) or no call time at all, and a V2X round
    // trip of 2 s a round: the first negotiation of ic_chaos_01 (its plan of use for 2.00 s)
    // has time for one round, whose plan arrives 2 s after it started; every round run, the
    // later ones arrive late.
    for mode in [LatencyMode::Realtime, LatencyMode::Ideal] {
        let mut skip = Config::default();
        skip.latency.mode = mode;
        skip.v2x.negotiation_delay_s = 1.0;
        let mut run = skip.clone();
        run.negotiation.late_rounds = colmin_negotiate::LateRounds::Run;
        let (short, long) = (colmin("ic_chaos_01", 0, &skip), colmin("ic_chaos_01", 0, &run));
        let (s, l) = (&short.records[0], &long.records[0]);
        assert_eq!(l.transcript["rounds"].as_array().map(Vec::len), Some(3), "{mode:?}");
        assert!(l.arrivals.iter().skip(1).all(|a| a.refused.as_deref().is_some_and(|w| w.contains("too late"))));
        assert_eq!(s.transcript["rounds"].as_array().map(Vec::len), Some(1), "{mode:?}");
        let why = s.transcript["out_of_time"].as_str().unwrap_or_default();
        // Under realtime the round's wall time adds a few milliseconds (more on a loaded
        // machine or in a debug build): the figures are read, not matched to the digit.
        let figure = |before: &str| {
            why.split(before).nth(1).and_then(|r| r.split(' ').next()).and_then(|x| x.parse::<f64>().ok())
        };
        let (took, end) = (figure("took ").unwrap_or(f64::NAN), figure("at about ").unwrap_or(f64::NAN));
        assert!(why.starts_with("out of time: 1 round(s) took "), "{why}");
        assert!((took - 2.0).abs() < 0.05 && (end - 4.0).abs() < 0.1, "{mode:?}: {why}");
        if mode == LatencyMode::Ideal {
            assert!(
                why.starts_with("out of time: 1 round(s) took 2.00 s, and another would end at about 4.00 s"),
                "{why}"
            );
        }
        assert!((s.arrivals[0].time_s - s.time_s - 2.0).abs() < 0.05, "{mode:?}: {:?}", s.arrivals);
    }
}
