//! A real negotiation (colmin-negotiate) through the HTTP backend (colmin-openai's
//! [`ServerModel`]) against loopback servers ([`FakeServer`]) of each structured-output
//! dialect: what reaches the server is each request's tight schema (the group's own vehicle
//! ids, K candidates, one score per plan), in the form the server takes, not the role's loose
//! shared schema.

use std::sync::Arc;

use colmin_drive::conflict::{closest_approach, pairwise_safety, ConflictEdge};
use colmin_drive::planner::{plan, Plan, PlannerInput, PlannerParams};
use colmin_drive::{Direction, Intent, SpeedIntent};
use colmin_llm::{ChatModel, Role};
use colmin_negotiate::params::FeedbackMode;
use colmin_negotiate::{
    Member, ModelNegotiation, NegotiationParams, NegotiationRequest, RoleModels, StopRule, Variant,
};
use colmin_openai::forms::capped_lengths;
use colmin_openai::testserver::{instance, model_for, schema_sent, Dialect, FakeReply, FakeRequest, FakeServer};
use colmin_openai::OutputForm;
use colmin_sim::builders::{four_way, JunctionParams};
use colmin_sim::map::Turn;
use colmin_sim::route::RouteCommand;
use colmin_sim::{ActorId, Route};
use serde_json::{json, Value};

const IDS: [&str; 3] = ["cav1", "cav2", "cav3"];

/// Three CAVs: cav1 from the south and cav2 from the east meet at the crossing; cav3 follows
/// far behind cav1 (colmin-negotiate's `testing::crossing_group`, which this crate's tests
/// reach only with that crate's test support).
fn crossing_group() -> NegotiationRequest<'static> {
    let m = four_way(&JunctionParams::default()).expect("the junction");
    let straight = [RouteCommand::Turn { turn: Turn::Straight }];
    let routes: Vec<&'static Route> = [("s_in_0", 65.25), ("e_in_0", 54.75), ("s_in_0", 20.0)]
        .iter()
        .map(|(l, o)| &*Box::leak(Box::new(Route::build(&m, l, *o, &straight, None).expect("a route"))))
        .collect();
    let pp: &'static PlannerParams = Box::leak(Box::new(PlannerParams::default()));
    let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 50.0, n_objects: 2, leader: None };
    let plans: Vec<&'static Plan> =
        routes.iter().map(|r| &*Box::leak(Box::new(plan(r, &input, SpeedIntent::Keep, pp)))).collect();
    let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
    let members: Vec<Member<'static>> =
        (0..3).map(|k| Member::at_route_start(ActorId(k as u32), IDS[k], routes[k], plans[k], input, intent)).collect();
    let ap = closest_approach(plans[0], plans[1]).expect("they meet");
    let edges = vec![ConflictEdge { i: 0, j: 1, safety: pairwise_safety(ap.d_min), approach: ap }];
    NegotiationRequest { time: 3.0, members, edges, planner: pp, budget_s: None, time_limit: None }
}

/// A server of `dialect` whose model answers with a value of the schema it is sent where the
/// server constrains decoding, and with prose where it does not.
fn server(dialect: Dialect) -> FakeServer {
    FakeServer::start(move |req| match dialect.judge(&req.body) {
        Err(refusal) => refusal,
        Ok(true) => match schema_sent(&req.body) {
            Some(schema) => FakeReply::chat(&instance(schema).to_string()),
            None => FakeReply::chat("no schema"),
        },
        Ok(false) => FakeReply::chat("Sure! Here is my answer: everyone keeps going."),
    })
}

/// The role a schema is for, by the key its answer must have.
fn role_of(schema: &Value) -> Option<Role> {
    let required: Vec<&str> = schema["required"].as_array()?.iter().filter_map(Value::as_str).collect();
    [
        ("messages", Role::Negotiator),
        ("candidates", Role::Candidates),
        ("scores", Role::Consensus),
        ("feedback", Role::ShallowReflection),
        ("new_rule", Role::DeepReflection),
    ]
    .into_iter()
    .find(|(key, _)| required.contains(key))
    .map(|(_, role)| role)
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array().into_iter().flatten().filter_map(Value::as_str).map(String::from).collect()
}

/// Checks that `schema`, sent for `role`, is the tight one for a group of [`IDS`] with K =
/// `k`, not the role's shared schema; for a negotiator, returns the vehicles its plans name.
fn assert_tight(role: Role, schema: &Value, k: usize) -> Vec<String> {
    let loose = colmin_negotiate::schemas::schema(role);
    assert!(*schema != loose && *schema != capped_lengths(&loose), "{role:?} got the loose schema: {schema}");
    let p = &schema["properties"];
    match role {
        Role::Negotiator => {
            let messages = &p["messages"];
            let prefix = messages["prefixItems"].as_array().expect("one message per strategy");
            let n = k.min(4);
            assert_eq!(prefix.len(), n, "{schema}");
            assert_eq!(
                (&messages["minItems"], &messages["maxItems"], &messages["items"]),
                (&json!(n), &json!(n), &json!(false))
            );
            let named = strings(&prefix[0]["properties"]["others"]["required"]);
            for m in prefix {
                let others = &m["properties"]["others"];
                assert_eq!(strings(&others["required"]), named, "{schema}");
                assert_eq!(others["additionalProperties"], json!(false));
                assert!(m["properties"]["strategy"].get("const").is_some(), "{schema}");
            }
            assert_eq!(named.len(), IDS.len() - 1, "the other members, the speaker left out: {named:?}");
            assert!(named.iter().all(|id| IDS.contains(&id.as_str())), "{named:?}");
            named
        }
        Role::Candidates => {
            let c = &p["candidates"];
            assert_eq!(strings(&c["items"]["required"]), IDS, "{schema}");
            assert_eq!(c["items"]["additionalProperties"], json!(false));
            assert_eq!((&c["minItems"], &c["maxItems"]), (&json!(k), &json!(k)), "{schema}");
            Vec::new()
        }
        Role::Consensus => {
            let s = &p["scores"];
            assert!(s["minItems"].as_u64().is_some_and(|n| n >= 1) && s["minItems"] == s["maxItems"], "{schema}");
            Vec::new()
        }
        Role::ShallowReflection => {
            assert_eq!((&p["feedback"]["minItems"], &p["feedback"]["maxItems"]), (&json!(1), &json!(3)), "{schema}");
            Vec::new()
        }
        Role::DeepReflection => {
            assert!(p["mistake"]["maxLength"].is_u64() && p["trend_analysis"]["maxLength"].is_u64(), "{schema}");
            Vec::new()
        }
    }
}

#[test]
fn a_negotiation_through_a_server_model_sends_every_role_its_tight_schema_in_the_form_the_server_takes() {
    for (dialect, form) in [
        (Dialect::OpenAi, OutputForm::JsonSchema),
        (Dialect::LlamaCppPython, OutputForm::JsonObject),
        (Dialect::GuidedJsonOnly, OutputForm::GuidedJson),
    ] {
        let server = server(dialect);
        let model = Arc::new(model_for(&server));
        let shared: Arc<dyn ChatModel> = model.clone();
        // The paper's protocol with every role asked (model feedback, no early stop).
        let mut params = NegotiationParams { tau: 1.01, stop: StopRule::Tau, ..NegotiationParams::paper() };
        params.feedback = FeedbackMode::Model;
        let k = params.candidates;
        let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(shared), params, 1).negotiate(&crossing_group());

        let requests: Vec<FakeRequest> =
            server.requests().into_iter().filter(|r| r.path == "/v1/chat/completions").collect();
        let mut asked = Vec::new();
        let mut speakers = Vec::new();
        for r in &requests {
            let schema = schema_sent(&r.body).unwrap_or_else(|| panic!("{dialect:?}: a request without a schema"));
            let role = role_of(schema).unwrap_or_else(|| panic!("{dialect:?}: whose schema? {schema}"));
            asked.push(role);
            let named = assert_tight(role, schema, k);
            if role == Role::Negotiator {
                let speaker: Vec<&str> = IDS.iter().copied().filter(|id| !named.iter().any(|n| n == id)).collect();
                speakers.extend(speaker.into_iter().map(String::from));
            }
            if let Some(name) = r.body["response_format"]["json_schema"]["name"].as_str() {
                assert_eq!(name, role.as_str(), "{dialect:?}");
            }
        }
        for role in Role::ALL {
            assert!(asked.contains(&role), "{dialect:?}: {role:?} was never asked");
        }
        // Every member spoke, each with a schema naming the other two.
        speakers.sort();
        speakers.dedup();
        assert_eq!(speakers, IDS, "{dialect:?}");
        // The last requests went in the form the server takes.
        let last = requests.last().expect("requests");
        let sent_in = match last.body["response_format"]["type"].as_str() {
            Some("json_schema") => OutputForm::JsonSchema,
            Some("json_object") => OutputForm::JsonObject,
            _ if last.body.get("guided_json").is_some() => OutputForm::GuidedJson,
            _ => OutputForm::None,
        };
        assert_eq!(sent_in, form, "{dialect:?}");
        assert_eq!(model.output_form(), Some(form), "{dialect:?}");
        // And the answers, which fit the schemas, were read without a fallback.
        assert!(t.repairs.iter().all(|r| !r.fallback), "{dialect:?}: {:?}", t.repairs);
    }
}
