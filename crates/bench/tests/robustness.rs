//! Unsafe partners and an imperfect V2X link in the closed loop: a CAV that ignores the plan,
//! claims priority or lies about its intent causes crashes that the emergency-braking layer
//! (which trusts no message) prevents; a negotiation whose messages are lost falls back to the
//! documented silent-partner rule; negotiation delay costs simulated time.

use colmin_bench::config::{AdversaryMode, Config};
use colmin_bench::episode::{run_episode, run_episode_traced, EpisodeResult};
use colmin_bench::trace::Trace;
use colmin_drive::SpeedIntent;
use colmin_sim::{Scenario, Traffic};

fn scenario(name: &str) -> Scenario {
    let all = colmin_bench::suite::builtin().expect("the suite loads");
    all.into_iter().find(|s| s.name() == name).expect("scenario in the suite")
}

fn run(s: &Scenario, method: &str, config: &Config) -> EpisodeResult {
    let mut c = config.coordinator(method, 0).unwrap();
    run_episode(s, Traffic::None, c.as_mut(), 0, config).unwrap()
}

fn adversarial(mode: AdversaryMode, aeb: bool) -> Config {
    let mut c = Config::paper();
    c.adversary.mode = mode;
    c.drive.aeb.enabled = aeb;
    // Without the interim plan, so that the partner's lie reaches the road (the interim plan
    // and the arrival check refuse a plan that is unsafe on the states at arrival).
    c.negotiation.interim = colmin_negotiate::Interim::Own;
    c
}

#[test]
fn each_kind_of_unsafe_partner_causes_a_crash_that_emergency_braking_prevents() {
    for (mode, name) in [
        (AdversaryMode::FalseIntent, "ic_straight_straight_01"),
        (AdversaryMode::IgnorePlan, "lm_highway_merge_01"),
        (AdversaryMode::ClaimPriority, "lc_change_right_straight_03"),
    ] {
        let s = scenario(name);
        // Cooperating, colmin gets through without a collision (AEB off: the layer is not needed).
        let clean = run(&s, "colmin", &Config::paper());
        assert_eq!(clean.collisions, 0, "{name}: clean run collides");
        assert_eq!(clean.emergency_brakes, 0);
        let off = run(&s, "colmin", &adversarial(mode, false));
        assert!(off.collisions > 0, "{name} {mode:?}: the adversary caused no crash: {off:?}");
        let on = run(&s, "colmin", &adversarial(mode, true));
        assert_eq!(on.collisions, 0, "{name} {mode:?}: emergency braking did not prevent the crash");
        assert!(on.emergency_brakes > 0, "{name} {mode:?}: the layer never braked");
    }
}

#[test]
fn the_adversary_never_holds_a_negotiated_plan_while_its_partner_does() {
    let s = scenario("lm_highway_merge_01");
    let config = adversarial(AdversaryMode::IgnorePlan, true);
    let mut c = config.coordinator("colmin", 0).unwrap();
    let mut trace = Trace::default();
    let r = run_episode_traced(&s, Traffic::None, c.as_mut(), 0, &config, Some(&mut trace)).unwrap();
    assert!(r.negotiations > 0);
    let held = |cav: usize| trace.frames.iter().flat_map(|f| &f.cavs).filter(|c| c.cav == cav && c.negotiated).count();
    assert_eq!(held(0), 0, "the adversary (CAV 0) held a negotiated plan");
    assert!(held(1) > 0, "its partner never held the negotiated plan");
    // It drives its own intent: the executed intent is its own at every step.
    for f in &trace.frames {
        for cs in f.cavs.iter().filter(|c| c.cav == 0) {
            assert_eq!(cs.intent, cs.own, "t={}", f.t);
        }
    }
    // Without an adversary, CAV 0 does hold plans in the same scenario.
    let mut c = Config::paper().coordinator("colmin", 0).unwrap();
    let mut clean = Trace::default();
    run_episode_traced(&s, Traffic::None, c.as_mut(), 0, &Config::paper(), Some(&mut clean)).unwrap();
    assert!(clean.frames.iter().flat_map(|f| &f.cavs).any(|c| c.cav == 0 && c.negotiated));
}

#[test]
fn a_lying_partner_tells_the_negotiation_its_claim_and_drives_its_own_intent() {
    let s = scenario("ic_straight_left_01");
    let truthful = run(&s, "colmin", &Config::paper());
    assert!(truthful.negotiations > 0);
    for (mode, claim) in
        [(AdversaryMode::FalseIntent, SpeedIntent::Stop), (AdversaryMode::ClaimPriority, SpeedIntent::Faster)]
    {
        let config = adversarial(mode, false);
        let mut c = config.coordinator("colmin", 0).unwrap();
        let mut trace = Trace::default();
        let r = run_episode_traced(&s, Traffic::None, c.as_mut(), 0, &config, Some(&mut trace)).unwrap();
        assert!(r.negotiations > 0, "{mode:?}");
        for rec in &r.records {
            assert_eq!(rec.initial.get("cav1"), Some(&claim), "{mode:?}: {:?}", rec.initial);
        }
        // It claims one thing and drives another at some step.
        let differs = trace.frames.iter().flat_map(|f| &f.cavs).any(|c| c.cav == 0 && c.intent != claim);
        assert!(differs, "{mode:?}: the adversary always drove its claim");
    }
    // An adversary index past the scenario's CAVs means no adversary.
    let mut none = adversarial(AdversaryMode::FalseIntent, false);
    none.adversary.cav = 99;
    let r = run(&s, "colmin", &none);
    assert_eq!(serde_json::to_string(&r).unwrap(), serde_json::to_string(&truthful).unwrap());
}

#[test]
fn lost_negotiation_messages_fall_back_to_the_silent_partner_rule() {
    let mut lossy = Config::paper();
    lossy.v2x.negotiation_loss = 1.0;
    // Nobody can be reached: no negotiation, every attempt recorded as drop-outs.
    let s = scenario("ic_straight_straight_01");
    let r = run(&s, "colmin", &lossy);
    assert_eq!(r.negotiations, 0);
    assert!(r.v2x_dropouts >= 2, "{}", r.v2x_dropouts);
    // Each treats the other as a traffic participant to keep clear of: no collision, where the
    // uncoordinated CAVs collide.
    assert_eq!(r.collisions, 0);
    assert!(run(&s, "none", &Config::paper()).collisions > 0);
    // Without messages, a method that does not negotiate is unaffected by negotiation loss.
    let none = run(&s, "none", &lossy);
    assert_eq!(none.v2x_dropouts, 0);
    // The rule alone does not save every crossing; with the emergency-braking layer it does.
    let s = scenario("ic_straight_straight_02");
    assert!(run(&s, "colmin", &lossy).collisions > 0);
    lossy.drive.aeb.enabled = true;
    assert_eq!(run(&s, "colmin", &lossy).collisions, 0);
}

#[test]
fn negotiation_delay_costs_simulated_time_and_partial_loss_is_recorded() {
    let s = scenario("ic_straight_left_01");
    let mut slow = Config::paper();
    slow.v2x.negotiation_delay_s = 0.5;
    let r = run(&s, "colmin", &slow);
    assert!(r.negotiations > 0);
    for rec in &r.records {
        let rounds = rec.transcript["rounds"].as_array().map_or(1, |a| a.len().max(1));
        assert!((rec.latency_s - rounds as f64).abs() < 1e-9, "latency {} for {rounds} rounds", rec.latency_s);
    }
    // Partial loss, over a longer scenario with many CAVs: some members drop out and the
    // negotiation goes on without them, saying who was silent.
    let s = scenario("ic_chaos_04");
    let mut lossy = Config::paper();
    lossy.v2x.negotiation_loss = 0.3;
    let r = run(&s, "colmin", &lossy);
    assert!(r.v2x_dropouts > 0);
    assert!(r.records.iter().any(|rec| !rec.silent.is_empty() && rec.members.len() >= 2));
    for rec in &r.records {
        for m in &rec.silent {
            assert!(!rec.members.contains(m), "{m} is both silent and a member");
        }
    }
    // Same seed, same draws.
    let again = run(&s, "colmin", &lossy);
    assert_eq!(serde_json::to_string(&r).unwrap(), serde_json::to_string(&again).unwrap());
}

#[test]
fn bad_v2x_and_braking_settings_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    for (text, needle) in [
        ("[v2x]\nobservation_loss = 1.5\n", "v2x.observation_loss = 1.5"),
        ("[v2x]\nnegotiation_delay_s = -1\n", "v2x.negotiation_delay_s = -1"),
        ("[drive.aeb]\nbrake_decel = 0\n", "drive.aeb"),
        ("[adversary]\nmode = \"evil\"\n", "unknown variant `evil`"),
    ] {
        std::fs::write(&p, text).unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains(needle), "{text}: {e}");
    }
    std::fs::write(&p, "[adversary]\nmode = \"false_intent\"\ncav = 1\n[v2x]\nobservation_loss = 0.1\n").unwrap();
    let c = Config::load(&p).unwrap();
    assert_eq!(c.adversary.mode, AdversaryMode::FalseIntent);
    assert_eq!(c.adversary.cav, 1);
}
