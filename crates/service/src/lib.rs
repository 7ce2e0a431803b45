//! # colmin-service
//!
//! colmin's negotiation for simulators in any language: a conflict group as the simulator sees
//! it goes in (each member's name, position, heading, speed and own intent, its route as a
//! polyline with its manoeuvres, optionally its planned waypoints; the objects it perceives; the
//! method, the models per role, parameter overrides, a seed and a time budget), and every
//! member's intent, the conflicts and each negotiation in the shape of `transcripts.jsonl` come
//! out. colmin plans each member (`colmin_drive`'s predictor and planner), detects the conflicts
//! on the plans (pairwise safety below 0.75) and negotiates each connected group with the
//! method's [`Coordinator`](colmin_negotiate::Coordinator).
//!
//! [`negotiate`] is the whole of it as one call (the `colmin negotiate` command and the Python
//! package call it in-process); [`http`] serves it as `POST /v1/negotiate` on HTTP/1.1
//! (`colmin serve`), with `GET /health` and `GET /openapi.json` ([`openapi`]).
//!
//! ```
//! let ctx = colmin_service::ServiceContext::embedded();
//! let body = r#"{
//!   "method": "rule",
//!   "members": [
//!     {"name": "cav1", "position": [-18.25, -1.75], "heading": 0, "speed": 8, "intent": "KEEP",
//!      "route": {"points": [[-40, -1.75], [60, -1.75]]}},
//!     {"name": "cav2", "position": [1.75, -21.75], "heading": 1.5708, "speed": 8, "intent": "KEEP",
//!      "route": {"points": [[1.75, -40], [1.75, 60]]}}
//!   ]
//! }"#;
//! let answer = colmin_service::negotiate(body, &ctx).unwrap();
//! assert_eq!(answer.conflicts.len(), 1);
//! assert_eq!(answer.negotiations.len(), 1);
//! let e = colmin_service::negotiate(r#"{"members": 3}"#, &ctx).unwrap_err();
//! assert_eq!(e.field, "members");
//! ```

pub mod http;
pub mod openapi;
pub mod request;

pub use request::{parse_request, parse_value, GroupRequest, Limits, ModelChoice, RequestError};

use colmin_bench::config::Config;
use colmin_bench::episode::{NegotiationRecord, PlanScores};
use colmin_drive::conflict::{detect_groups, ConflictEdge, ConflictGroup};
use colmin_drive::planner::{plan, Plan};
use colmin_drive::predictor::{predict, Ego};
use colmin_drive::{Direction, Intent, JointPlan, SpeedIntent};
use colmin_llm::ChatModel;
use colmin_negotiate::protocol::NamedPlan;
use colmin_negotiate::reference::{Behaviour, ReferenceModel};
use colmin_negotiate::{
    Backends, EmbeddedModel, Member, MethodConfig, NegotiationRequest, NegotiationStats, RoleModels,
};
use colmin_sim::observation::ObservedObject;
use colmin_sim::{ActorId, ActorKind, Vec2};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Length and width of a member's body, metres (colmin's CAVs; the conflict detection's).
const CAV_LENGTH: f64 = 4.9;
const CAV_WIDTH: f64 = 2.1;

/// What every request is served with: the operator's configuration (driving stack, conflict
/// detection, negotiation and embedded parameters), the models it configures per role (what a
/// request's `server` names) and the request limits. Shared by every worker.
pub struct ServiceContext {
    /// The operator's configuration (`--config`).
    pub config: Config,
    /// The operator's model of each role, built once.
    pub backends: Backends,
    pub limits: Limits,
}

impl std::fmt::Debug for ServiceContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServiceContext").field("backends", &self.backends).field("limits", &self.limits).finish()
    }
}

impl ServiceContext {
    /// A context with the default configuration: the embedded model in every role.
    pub fn embedded() -> ServiceContext {
        let config = Config::default();
        let backends = Backends::embedded(&config.embedded);
        ServiceContext { config, backends, limits: Limits::default() }
    }

    /// A context for `config`, building its models (servers, GGUF files) from its `[models]`;
    /// the message names the role whose model could not be built.
    pub fn from_config(config: Config) -> Result<ServiceContext, String> {
        config.validate()?;
        let backends = config.models.build(&config.embedded, &colmin_models::Recording::None)?;
        Ok(ServiceContext { config, backends, limits: Limits::default() })
    }

    /// A context for `config` with models already built (the command line builds them, with
    /// its recording and replay options).
    pub fn new(config: Config, backends: Backends) -> ServiceContext {
        ServiceContext { config, backends, limits: Limits::default() }
    }

    /// The same context with other limits.
    pub fn with_limits(mut self, limits: Limits) -> ServiceContext {
        self.limits = limits;
        self
    }

    /// The operator's model of each role, by name (for `/health`).
    pub fn model_names(&self) -> BTreeMap<&'static str, String> {
        let m = &self.backends.models;
        let models = [&m.negotiator, &m.candidates, &m.consensus, &m.shallow, &m.deep];
        request::ROLES.iter().zip(models).map(|(r, m)| (*r, m.name().to_string())).collect()
    }

    /// The models a request asks for: the operator's per role for `server`, a built-in model
    /// otherwise; the embedded model with the request's parameters where it overrides them.
    fn role_models(&self, req: &GroupRequest) -> RoleModels {
        let ops = &self.backends.models;
        let operator = [&ops.negotiator, &ops.candidates, &ops.consensus, &ops.shallow, &ops.deep];
        let specs = self.config.models.roles();
        let embedded: Arc<dyn ChatModel> = Arc::new(EmbeddedModel::new(req.embedded.clone()));
        let pick = |k: usize| -> Arc<dyn ChatModel> {
            match req.models[k] {
                ModelChoice::Server if req.embedded_overridden && specs[k].1.builtin() == Some("embedded") => {
                    embedded.clone()
                }
                ModelChoice::Server => operator[k].clone(),
                ModelChoice::Builtin("embedded") => embedded.clone(),
                ModelChoice::Builtin(b) => match Behaviour::parse(b) {
                    Some(behaviour) => Arc::new(ReferenceModel::new(behaviour)),
                    None => embedded.clone(),
                },
            }
        };
        RoleModels { negotiator: pick(0), candidates: pick(1), consensus: pick(2), shallow: pick(3), deep: pick(4) }
    }
}

impl Default for ServiceContext {
    fn default() -> Self {
        ServiceContext::embedded()
    }
}

/// One member in the answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemberAnswer {
    pub name: String,
    /// Its own speed intent (the request's, or the predictor's where the request gave none).
    pub own: SpeedIntent,
    /// What the joint plan gives it (its own where no negotiation included it).
    pub negotiated: SpeedIntent,
    /// What it should drive: the more careful of `negotiated` and `own` (a plan may hold a
    /// vehicle back, never make it bolder than its own view allows).
    pub intent: SpeedIntent,
    pub direction: Direction,
    /// The index in `negotiations` of the negotiation that included it, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub negotiation: Option<usize>,
}

/// A conflict edge between two members' plans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConflictAnswer {
    pub a: String,
    pub b: String,
    /// Pairwise safety, below the threshold (0.75).
    pub safety: f64,
    /// The distance the safety is taken on: clearance between the bodies + 2.5 m.
    pub d_min: f64,
    /// Seconds from now to the closest approach.
    pub time_s: f64,
    /// Where it is.
    pub point: [f64; 2],
}

/// The answer to a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Answer {
    pub method: String,
    pub seed: u64,
    /// Every member, in the request's order.
    pub members: Vec<MemberAnswer>,
    /// Every member's intent to drive (the `intent` of `members`), by name.
    pub plan: BTreeMap<String, SpeedIntent>,
    pub conflicts: Vec<ConflictAnswer>,
    /// One record per negotiated group, as in `transcripts.jsonl`'s `negotiations`.
    pub negotiations: Vec<NegotiationRecord>,
    /// The negotiations' process figures summed (model-driven methods only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stats: Option<NegotiationStats>,
    /// Groups left unnegotiated because the time budget was spent before their turn.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub over_budget: Vec<Vec<String>>,
}

/// Negotiates the group of a request body (JSON): the library call behind `POST /v1/negotiate`,
/// `colmin negotiate FILE` and the Python package's `colmin.negotiate`. A request that cannot be
/// served is refused with the field it is about; a model that fails is a recorded fallback in
/// the answer, never an error.
pub fn negotiate(request_json: &str, ctx: &ServiceContext) -> Result<Answer, RequestError> {
    let req = parse_request(request_json, ctx)?;
    Ok(negotiate_parsed(&req, ctx))
}

/// [`negotiate`] on a request already parsed as JSON.
pub fn negotiate_value(request: &serde_json::Value, ctx: &ServiceContext) -> Result<Answer, RequestError> {
    let req = parse_value(request, ctx)?;
    Ok(negotiate_parsed(&req, ctx))
}

/// What colmin knows of one member before the negotiation: its view, its intent, its plan.
struct Planned {
    observation: Vec<ObservedObject>,
    intent: Intent,
    planner: colmin_drive::planner::PlannerInput,
    plan: Plan,
}

/// [`negotiate`] on a checked request.
pub fn negotiate_parsed(req: &GroupRequest, ctx: &ServiceContext) -> Answer {
    negotiate_since(req, ctx, std::time::Instant::now())
}

/// [`negotiate_parsed`] with the time budget counted from `started` (when the request arrived:
/// the service counts the time it waited for a worker).
pub fn negotiate_since(req: &GroupRequest, ctx: &ServiceContext, started: std::time::Instant) -> Answer {
    let drive = &ctx.config.drive;
    let n = req.members.len();
    let planned: Vec<Planned> = (0..n).map(|k| plan_member(req, k, drive)).collect();
    let bank: Vec<Option<&Plan>> = planned.iter().map(|p| Some(&p.plan)).collect();
    let groups = detect_groups(&bank, &drive.conflict);
    let conflicts = conflict_answers(req, &groups, drive.planner.step_s);

    let config = MethodConfig { negotiation: req.negotiation.clone(), embedded: req.embedded.clone() };
    let backends = Backends { models: ctx.role_models(req) };
    // The method was checked when the request was read; a failure here keeps every own intent.
    let mut coordinator = colmin_negotiate::coordinator_with(&req.method, &config, req.seed, &backends).ok();
    let mut negotiated: Vec<Option<SpeedIntent>> = vec![None; n];
    let mut member_of: Vec<Option<usize>> = vec![None; n];
    let mut negotiations = Vec::new();
    let mut stats: Option<NegotiationStats> = None;
    let mut over_budget = Vec::new();
    for g in &groups {
        let Some(c) = coordinator.as_mut() else { break };
        let left = req.budget_s - started.elapsed().as_secs_f64();
        if left <= 0.0 {
            over_budget.push(g.members.iter().map(|&k| req.members[k].name.clone()).collect());
            continue;
        }
        let request = group_request(req, &planned, g, &drive.planner, left);
        let Some(out) = c.coordinate(&request) else { continue };
        if let Some(st) = &out.stats {
            stats.get_or_insert_with(Default::default).add(st);
        }
        for m in &request.members {
            negotiated[m.vehicle.0 as usize] = Some(out.plan.get(m.vehicle).unwrap_or(m.intent.speed));
            member_of[m.vehicle.0 as usize] = Some(negotiations.len());
        }
        negotiations.push(record(req, &request, out));
    }
    let members = member_answers(req, &planned, &negotiated, &member_of);
    Answer {
        method: req.method.clone(),
        seed: req.seed,
        plan: members.iter().map(|m| (m.name.clone(), m.intent)).collect(),
        members,
        conflicts,
        negotiations,
        stats,
        over_budget,
    }
}

/// Every edge of the conflict groups, by the names of its two members.
fn conflict_answers(req: &GroupRequest, groups: &[ConflictGroup], step: f64) -> Vec<ConflictAnswer> {
    let name = |k: usize| req.members[k].name.clone();
    let mut conflicts: Vec<ConflictAnswer> = groups
        .iter()
        .flat_map(|g| g.edges.iter())
        .map(|e| ConflictAnswer {
            a: name(e.i),
            b: name(e.j),
            safety: e.safety,
            d_min: e.approach.d_min,
            time_s: e.approach.index as f64 * step,
            point: [e.approach.point.x, e.approach.point.y],
        })
        .collect();
    conflicts.sort_by(|x, y| (&x.a, &x.b).cmp(&(&y.a, &y.b)));
    conflicts
}

/// The negotiation request of group `g`: its members as the request shows them, with the
/// views, intents and plans colmin made for them, its edges re-indexed to the group, and the
/// time budget left.
fn group_request<'a>(
    req: &'a GroupRequest,
    planned: &'a [Planned],
    g: &ConflictGroup,
    planner: &'a colmin_drive::planner::PlannerParams,
    left: f64,
) -> NegotiationRequest<'a> {
    let members: Vec<Member> = g
        .members
        .iter()
        .map(|&k| {
            let m = &req.members[k];
            let p = &planned[k];
            Member {
                vehicle: ActorId(k as u32),
                name: &m.name,
                pos: m.position,
                heading: m.heading,
                speed: m.speed,
                intent: p.intent,
                route: &m.route,
                planner: p.planner,
                plan: &p.plan,
                observation: &p.observation,
            }
        })
        .collect();
    let slot = |k: usize| g.members.iter().position(|&m| m == k).unwrap_or(0);
    let edges: Vec<ConflictEdge> = g.edges.iter().map(|e| ConflictEdge { i: slot(e.i), j: slot(e.j), ..*e }).collect();
    // The time left is also the negotiation's limit in wall time: a round that could not end
    // within it is not started (`late_rounds = "skip"`), rather than started and cut off.
    let time_limit = Some(colmin_negotiate::TimeLimit {
        useful_s: left,
        clock: colmin_negotiate::RoundClock { calls: colmin_negotiate::CallTime::Wall, per_round_s: 0.0 },
    });
    NegotiationRequest { time: req.time, members, edges, planner, budget_s: Some(left), time_limit }
}

/// The record of one negotiation, as `transcripts.jsonl` has it: each member's own intent and
/// the plan's, the group's lowest safety before it, the evaluator's scores of what the members
/// will drive and the transcript.
fn record(req: &GroupRequest, request: &NegotiationRequest, out: colmin_negotiate::Coordination) -> NegotiationRecord {
    let mut initial = BTreeMap::new();
    let mut plan = BTreeMap::new();
    for m in &request.members {
        let own = m.intent.speed;
        initial.insert(m.name.to_string(), own);
        plan.insert(m.name.to_string(), out.plan.get(m.vehicle).unwrap_or(own));
    }
    NegotiationRecord {
        time_s: round3(req.time),
        members: request.members.iter().map(|m| m.name.to_string()).collect(),
        initial,
        plan,
        min_safety: request.edges.iter().map(|e| e.safety).fold(1.0, f64::min),
        latency_s: 0.0,
        ahead_s: 0.0,
        silent: Vec::new(),
        interim: BTreeMap::new(),
        arrivals: Vec::new(),
        not_executed: None,
        predicted: Some(predicted_scores(request, &out.plan, &req.negotiation)),
        realised: None,
        transcript: out.transcript,
    }
}

/// Every member of the request, in its order: its own intent, the plan's, and the more careful
/// of the two to drive.
fn member_answers(
    req: &GroupRequest,
    planned: &[Planned],
    negotiated: &[Option<SpeedIntent>],
    member_of: &[Option<usize>],
) -> Vec<MemberAnswer> {
    (0..req.members.len())
        .map(|k| {
            let own = planned[k].intent.speed;
            let got = negotiated[k].unwrap_or(own);
            MemberAnswer {
                name: req.members[k].name.clone(),
                own,
                negotiated: got,
                intent: got.min(own),
                direction: planned[k].intent.direction,
                negotiation: member_of[k],
            }
        })
        .collect()
}

/// Member `k`'s view (the request's objects and the other members, as their broadcasts), its
/// intent (the request's, or the predictor's from that view) and the planner's inputs, and its
/// plan (the request's waypoints, or planned from its intent).
fn plan_member(req: &GroupRequest, k: usize, drive: &colmin_drive::DriveParams) -> Planned {
    let n = req.members.len();
    let m = &req.members[k];
    let mut observation: Vec<ObservedObject> = req
        .members
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != k)
        .map(|(j, o)| ObservedObject {
            id: ActorId(j as u32),
            kind: ActorKind::Cav,
            pos: o.position,
            heading: o.heading,
            speed: o.speed,
            length: CAV_LENGTH,
            width: CAV_WIDTH,
            range: o.position.dist(m.position),
        })
        .collect();
    observation.extend(req.objects.iter().enumerate().map(|(j, o)| ObservedObject {
        id: ActorId((n + j) as u32),
        kind: o.kind,
        pos: o.position,
        heading: o.heading,
        speed: o.speed,
        length: o.length,
        width: o.width,
        range: o.position.dist(m.position),
    }));
    let s = m.route.path.project(m.position).s;
    let ego = Ego { pos: m.position, heading: m.heading, speed: m.speed, length: CAV_LENGTH, width: CAV_WIDTH, s };
    let prediction = predict(&m.route, &ego, &observation, &drive.predictor);
    let intent = Intent {
        speed: m.intent.unwrap_or(prediction.intent.speed),
        direction: m.direction.unwrap_or(prediction.intent.direction),
    };
    let planner = prediction.planner;
    let plan = match &m.waypoints {
        Some(points) => plan_from_waypoints(&m.route, points, drive.planner.step_s),
        None => plan(&m.route, &planner, intent.speed, &drive.planner),
    };
    Planned { observation, intent, planner, plan }
}

/// A plan from a simulator's waypoints at `step` seconds apart: arc lengths by projection on
/// the route, speeds from the distances between waypoints, headings left to the conflict
/// detection (from successive waypoints).
fn plan_from_waypoints(route: &colmin_sim::Route, points: &[Vec2], step: f64) -> Plan {
    let mut prev: Option<Vec2> = None;
    let mut speeds = Vec::with_capacity(points.len());
    for &p in points {
        speeds.push(prev.map_or(0.0, |q| q.dist(p) / step.max(1e-3)));
        prev = Some(p);
    }
    if speeds.len() > 1 {
        speeds[0] = speeds[1];
    }
    Plan {
        points: points.to_vec(),
        speeds,
        s: points.iter().map(|&p| route.path.project(p).s).collect(),
        headings: Vec::new(),
    }
}

/// The evaluator's scores of the plan the members will drive (each member's negotiated intent,
/// capped by its own), from the request: the lowest pairwise safety among the members and the
/// efficiency (as `colmin_bench`'s records have them).
fn predicted_scores(
    request: &NegotiationRequest,
    plan: &JointPlan,
    params: &colmin_negotiate::NegotiationParams,
) -> PlanScores {
    let executed: NamedPlan =
        request.members.iter().map(|m| (m.name.to_string(), plan.get(m.vehicle).unwrap_or(m.intent.speed))).collect();
    PlanScores::predicted(request, &executed, params)
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}
