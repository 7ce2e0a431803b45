//! The library call: what a request asks for is what is negotiated, and every kind of bad
//! request is refused with the field it is about, never a panic.

mod common;

use colmin_service::{negotiate, negotiate_value, ServiceContext};
use proptest::prelude::*;
use serde_json::{json, Value};

fn ctx() -> ServiceContext {
    ServiceContext::embedded()
}

fn with(mut v: Value, pointer: &str, value: Value) -> Value {
    *v.pointer_mut(pointer).unwrap_or_else(|| panic!("{pointer} is in the example")) = value;
    v
}

fn without(mut v: Value, pointer: &str) -> Value {
    let (parent, key) = pointer.rsplit_once('/').expect("a pointer");
    v.pointer_mut(parent).and_then(Value::as_object_mut).expect("an object").remove(key);
    v
}

#[test]
fn the_crossing_is_one_conflict_negotiated_and_the_member_out_of_the_way_keeps_its_intent() {
    let a = negotiate(&common::crossing(), &ctx()).expect("the example is served");
    assert_eq!(a.method, "colmin");
    assert_eq!(a.seed, 7);
    assert_eq!(a.conflicts.len(), 1, "{:?}", a.conflicts);
    let c = &a.conflicts[0];
    assert_eq!((c.a.as_str(), c.b.as_str()), ("cav1", "cav2"));
    assert!(c.safety < 0.75 && c.time_s > 0.0 && c.time_s <= 4.0, "{c:?}");
    assert_eq!(a.negotiations.len(), 1);
    let n = &a.negotiations[0];
    assert_eq!(n.members, ["cav1", "cav2"]);
    assert_eq!(n.time_s, 12.4);
    assert_eq!(n.transcript["method"], "colmin");
    assert!(n.transcript["rounds"].as_array().is_some_and(|r| !r.is_empty()), "{}", n.transcript);
    // The negotiation holds someone back: both keeping KEEP is the conflict.
    let held = a.members[..2].iter().filter(|m| m.intent < m.own).count();
    assert!(held >= 1, "{:?}", a.members);
    assert!(n.predicted.expect("predicted").safety > n.min_safety, "the plan is safer than the conflict");
    let cav3 = &a.members[2];
    assert_eq!(
        (cav3.own, cav3.intent, cav3.negotiation),
        (colmin_drive::SpeedIntent::Keep, colmin_drive::SpeedIntent::Keep, None)
    );
    assert_eq!(a.members[1].direction, colmin_drive::Direction::GoStraight, "from the route's manoeuvre");
    assert!(a.stats.as_ref().is_some_and(|s| s.calls > 0 && s.negotiations == 1));
    assert_eq!(a.plan.len(), 3);
    // The same request gives the same answer; another seed is another negotiation.
    assert_eq!(negotiate(&common::crossing(), &ctx()).unwrap(), a);
    let v = with(common::crossing_value(), "/seed", json!(8));
    assert_eq!(negotiate_value(&v, &ctx()).unwrap().seed, 8);
}

#[test]
fn rule_lets_the_first_go_and_none_negotiates_nothing() {
    let v = with(common::crossing_value(), "/method", json!("rule"));
    let a = negotiate_value(&v, &ctx()).unwrap();
    assert_eq!(a.negotiations[0].transcript["method"], "rule");
    let stop = a.members.iter().filter(|m| m.intent == colmin_drive::SpeedIntent::Stop).count();
    assert_eq!(stop, 1, "one of the two stops: {:?}", a.members);
    let v = with(common::crossing_value(), "/method", json!("none"));
    let a = negotiate_value(&v, &ctx()).unwrap();
    assert_eq!(a.conflicts.len(), 1, "conflicts are reported whatever the method");
    assert!(a.negotiations.is_empty());
    assert!(a.members.iter().all(|m| m.intent == m.own));
    let v = with(common::crossing_value(), "/method", json!("search"));
    assert_eq!(negotiate_value(&v, &ctx()).unwrap().negotiations[0].transcript["method"], "search");
}

#[test]
fn an_intent_left_out_is_the_predictors_and_waypoints_given_are_the_plan() {
    // A pedestrian standing 6 m ahead of cav1: its own intent is to stop.
    let mut v = without(common::crossing_value(), "/members/0/intent");
    v["objects"] = json!([{"kind": "pedestrian", "position": [-12.25, -1.75]}]);
    let a = negotiate_value(&v, &ctx()).unwrap();
    assert_eq!(a.members[0].own, colmin_drive::SpeedIntent::Stop, "{:?}", a.members[0]);
    // cav2 plans to stand where it is: no conflict left.
    let still: Vec<Value> = (0..20).map(|_| json!([1.75, -21.75])).collect();
    let mut v = common::crossing_value();
    v["members"][1]["waypoints"] = json!(still);
    let a = negotiate_value(&v, &ctx()).unwrap();
    assert!(a.conflicts.is_empty() && a.negotiations.is_empty(), "{:?}", a.conflicts);
}

#[test]
fn models_and_parameters_are_the_requests() {
    let v = with(common::crossing_value(), "/models", json!({"negotiator": "builtin:timid"}));
    let a = negotiate_value(&v, &ctx()).unwrap();
    let proposals = a.negotiations[0].transcript["rounds"][0]["proposals"].as_array().cloned().unwrap_or_default();
    assert!(!proposals.is_empty());
    assert!(proposals.iter().all(|p| p["my_intent"] == "STOP"), "timid negotiators yield: {proposals:?}");
    let mut v = common::crossing_value();
    v["params"] = json!({"negotiation": {"max_rounds": 1, "tau": 1.0}});
    let a = negotiate_value(&v, &ctx()).unwrap();
    assert_eq!(a.negotiations[0].transcript["rounds"].as_array().map(Vec::len), Some(1));
    v["params"] = json!({"embedded": {"self_priority_bias": 0.0}});
    assert!(negotiate_value(&v, &ctx()).is_ok());
}

/// Every kind of bad request, with the field its refusal must name.
// long: a table of over 60 cases, one line or one literal each, read top to bottom; split into
// several tests it would repeat the base request and the check.
#[test]
fn each_bad_request_names_its_field() {
    let base = common::crossing_value();
    let far_member = with(base.clone(), "/members/0/position", json!([-18.25, 100.0]));
    let many: Vec<Value> = (0..17)
        .map(|k| {
            let mut m = base["members"][0].clone();
            m["name"] = json!(format!("cav{k}"));
            m
        })
        .collect();
    let cases: Vec<(&str, Value, &str)> = vec![
        ("an array body", json!([1, 2]), "body"),
        (
            "unknown top field",
            {
                let mut v = base.clone();
                v["budget"] = json!(1);
                v
            },
            "budget",
        ),
        ("no members", without(base.clone(), "/members"), "members"),
        ("members not an array", with(base.clone(), "/members", json!({"a": 1})), "members"),
        ("one member", with(base.clone(), "/members", json!([base["members"][0].clone()])), "members"),
        ("17 members", with(base.clone(), "/members", json!(many)), "members"),
        ("a member not an object", with(base.clone(), "/members/0", json!("cav1")), "members[0]"),
        ("no name", without(base.clone(), "/members/1/name"), "members[1].name"),
        ("a name with a space", with(base.clone(), "/members/0/name", json!("cav 1")), "members[0].name"),
        ("a name too long", with(base.clone(), "/members/0/name", json!("c".repeat(33))), "members[0].name"),
        ("a name twice", with(base.clone(), "/members/1/name", json!("cav1")), "members[1].name"),
        ("a position of one number", with(base.clone(), "/members/0/position", json!([1.0])), "members[0].position"),
        ("a position of strings", with(base.clone(), "/members/0/position", json!(["a", "b"])), "members[0].position"),
        (
            "a position out of the world",
            with(base.clone(), "/members/0/position", json!([1e9, 0])),
            "members[0].position",
        ),
        ("a position far from the route", far_member, "members[0].position"),
        ("a heading as a word", with(base.clone(), "/members/0/heading", json!("north")), "members[0].heading"),
        ("no heading", without(base.clone(), "/members/2/heading"), "members[2].heading"),
        ("a negative speed", with(base.clone(), "/members/0/speed", json!(-1)), "members[0].speed"),
        ("a speed of 1000 m/s", with(base.clone(), "/members/1/speed", json!(1000)), "members[1].speed"),
        ("an unknown intent", with(base.clone(), "/members/0/intent", json!("REVERSE")), "members[0].intent"),
        ("an intent as a number", with(base.clone(), "/members/0/intent", json!(2)), "members[0].intent"),
        (
            "an unknown direction",
            with(base.clone(), "/members/0/direction", json!("backwards")),
            "members[0].direction",
        ),
        ("no route", without(base.clone(), "/members/0/route"), "members[0].route"),
        ("a route that is a list", with(base.clone(), "/members/0/route", json!([[0, 0], [1, 1]])), "members[0].route"),
        (
            "a route of one point",
            with(base.clone(), "/members/0/route/points", json!([[0, 0]])),
            "members[0].route.points",
        ),
        (
            "a route of one point twice",
            with(base.clone(), "/members/0/route/points", json!([[0, 0], [0, 0]])),
            "members[0].route.points",
        ),
        (
            "a bad route point",
            with(base.clone(), "/members/0/route/points/1", json!("x")),
            "members[0].route.points[1]",
        ),
        (
            "a route with lanes",
            with(base.clone(), "/members/0/route", json!({"points": [[-40, -1.75], [60, -1.75]], "lanes": ["a"]})),
            "members[0].route.lanes",
        ),
        (
            "an unknown manoeuvre",
            with(base.clone(), "/members/1/route/maneuvers/0/kind", json!("u_turn")),
            "members[1].route.maneuvers[0].kind",
        ),
        (
            "a manoeuvre ending first",
            with(base.clone(), "/members/1/route/maneuvers/0/s1", json!(10.0)),
            "members[1].route.maneuvers[0].s1",
        ),
        (
            "a manoeuvre past the route",
            with(base.clone(), "/members/1/route/maneuvers/0/s1", json!(1000.0)),
            "members[1].route.maneuvers[0].s1",
        ),
        (
            "manoeuvres not a list",
            with(base.clone(), "/members/1/route/maneuvers", json!(3)),
            "members[1].route.maneuvers",
        ),
        (
            "an unknown member field",
            {
                let mut v = base.clone();
                v["members"][0]["colour"] = json!("red");
                v
            },
            "members[0].colour",
        ),
        (
            "one waypoint",
            {
                let mut v = base.clone();
                v["members"][0]["waypoints"] = json!([[0, 0]]);
                v
            },
            "members[0].waypoints",
        ),
        (
            "a bad waypoint",
            {
                let mut v = base.clone();
                v["members"][0]["waypoints"] = json!([[0, 0], [1]]);
                v
            },
            "members[0].waypoints[1]",
        ),
        ("objects not a list", with(base.clone(), "/objects", json!({})), "objects"),
        ("an unknown object kind", with(base.clone(), "/objects/0/kind", json!("ufo")), "objects[0].kind"),
        ("an object without position", without(base.clone(), "/objects/0/position"), "objects[0].position"),
        (
            "an object of no length",
            with(base.clone(), "/objects/0", json!({"kind": "vehicle", "position": [0, 0], "length": 0})),
            "objects[0].length",
        ),
        (
            "an object's unknown field",
            with(base.clone(), "/objects/0", json!({"kind": "vehicle", "position": [0, 0], "mass": 1})),
            "objects[0].mass",
        ),
        ("an unknown method", with(base.clone(), "/method", json!("telepathy")), "method"),
        ("a method as a number", with(base.clone(), "/method", json!(3)), "method"),
        ("a candidate count out of range", with(base.clone(), "/method", json!("colmin/k=9")), "method"),
        ("a model URL", with(base.clone(), "/models", json!("http://127.0.0.1:1/v1")), "models"),
        (
            "a model file",
            with(base.clone(), "/models", json!({"negotiator": "local:/etc/passwd"})),
            "models.negotiator",
        ),
        (
            "a server table",
            with(base.clone(), "/models", json!({"consensus": {"base_url": "http://x", "model": "m"}})),
            "models.consensus",
        ),
        ("an unknown role", with(base.clone(), "/models", json!({"judge": "server"})), "models.judge"),
        ("models as a number", with(base.clone(), "/models", json!(5)), "models"),
        ("an unknown builtin", with(base.clone(), "/models", json!("builtin:oracle")), "models"),
        (
            "tau out of range",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"tau": 2}});
                v
            },
            "params.negotiation.tau",
        ),
        (
            "an unknown negotiation parameter",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"taux": 1}});
                v
            },
            "params.negotiation.taux",
        ),
        (
            "rounds as a word",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"max_rounds": "three"}});
                v
            },
            "params.negotiation.max_rounds",
        ),
        (
            "zero candidates",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"candidates": 0}});
                v
            },
            "params.negotiation.candidates",
        ),
        (
            "all weights zero",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"w_safety": 0, "w_efficiency": 0, "w_consensus": 0}});
                v
            },
            "params.negotiation",
        ),
        (
            "an unknown feedback mode",
            {
                let mut v = base.clone();
                v["params"] = json!({"negotiation": {"feedback": "shouting"}});
                v
            },
            "params.negotiation.feedback",
        ),
        (
            "a probability above 1",
            {
                let mut v = base.clone();
                v["params"] = json!({"embedded": {"self_priority_bias": 1.5}});
                v
            },
            "params.embedded.self_priority_bias",
        ),
        (
            "an unknown parameter section",
            {
                let mut v = base.clone();
                v["params"] = json!({"drive": {}});
                v
            },
            "params.drive",
        ),
        (
            "params as a list",
            {
                let mut v = base.clone();
                v["params"] = json!([]);
                v
            },
            "params",
        ),
        ("a negative seed", with(base.clone(), "/seed", json!(-1)), "seed"),
        ("a fractional seed", with(base.clone(), "/seed", json!(1.5)), "seed"),
        (
            "a zero budget",
            {
                let mut v = base.clone();
                v["budget_s"] = json!(0);
                v
            },
            "budget_s",
        ),
        (
            "a budget over the limit",
            {
                let mut v = base.clone();
                v["budget_s"] = json!(3600);
                v
            },
            "budget_s",
        ),
        ("a negative time", with(base.clone(), "/time", json!(-1)), "time"),
    ];
    let ctx = ctx();
    for (what, v, field) in &cases {
        let e = negotiate_value(v, &ctx).expect_err(what);
        assert_eq!(e.field, *field, "{what}: {e}");
        assert!(!e.message.is_empty(), "{what}");
    }
    for (text, field) in
        [("{", "body"), ("", "body"), ("null", "body"), ("{\"members\": [}", "body"), ("1e999", "body")]
    {
        assert_eq!(negotiate(text, &ctx).expect_err(text).field, field, "{text}");
    }
    // Nesting deeper than the parser allows is refused, not a stack overflow.
    let deep = format!("{{\"members\": {}{}}}", "[".repeat(100_000), "]".repeat(100_000));
    assert_eq!(negotiate(&deep, &ctx).expect_err("deep").field, "body");
    assert!(cases.len() >= 60, "{} cases", cases.len());
}

/// Every path into a JSON value (JSON pointers), objects and arrays included.
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    out.push(at.clone());
    match v {
        Value::Object(m) => m.iter().for_each(|(k, x)| pointers(x, format!("{at}/{k}"), out)),
        Value::Array(a) => a.iter().enumerate().for_each(|(k, x)| pointers(x, format!("{at}/{k}"), out)),
        _ => {}
    }
}

fn any_json() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|x| json!(x)),
        any::<u64>().prop_map(|x| json!(x)),
        prop_oneof![any::<f64>(), -1e7..1e7f64, -2.0..2.0f64]
            .prop_map(|x| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)),
        prop_oneof![
            ".{0,12}",
            Just("KEEP".to_string()),
            Just("server".to_string()),
            Just("builtin:random".to_string()),
            Just("colmin".to_string()),
            Just("search".to_string()),
        ]
        .prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::vec(("[a-z_]{1,8}", inner), 0..3).prop_map(|kv| Value::Object(kv.into_iter().collect())),
        ]
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    /// A few hundred mutated bodies: a field replaced by any JSON value, or removed, or the
    /// text cut short or with a byte changed; each is served or refused with a field, and
    /// never panics.
    #[test]
    fn mutated_requests_are_served_or_refused_with_a_field_never_a_panic(
        pick in any::<prop::sample::Index>(),
        value in any_json(),
        how in 0..4u8,
        cut in any::<prop::sample::Index>(),
        byte in any::<u8>(),
    ) {
        let mut base = common::crossing_value();
        base["method"] = json!("rule");
        let mut paths = Vec::new();
        pointers(&base, String::new(), &mut paths);
        let at = pick.get(&paths).clone();
        let ctx = ServiceContext::embedded();
        let out = match how {
            0 | 1 => {
                let mut v = base.clone();
                if at.is_empty() {
                    v = value;
                } else if how == 1 && !at.ends_with(|c: char| c.is_ascii_digit()) {
                    v = without(v, &at);
                } else if let Some(slot) = v.pointer_mut(&at) {
                    *slot = value;
                }
                negotiate_value(&v, &ctx)
            }
            _ => {
                let mut text = base.to_string().into_bytes();
                let i = cut.index(text.len());
                if how == 2 { text.truncate(i) } else { text[i] = byte }
                negotiate(&String::from_utf8_lossy(&text), &ctx)
            }
        };
        if let Err(e) = out {
            prop_assert!(!e.field.is_empty() && !e.message.is_empty(), "{e:?}");
        }
    }
}
