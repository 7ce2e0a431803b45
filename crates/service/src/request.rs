//! The request: a conflict group as a simulator sees it, read from JSON field by field so that
//! every refusal names the field it is about (`members[1].route.points[3]`), with the limits
//! that keep one request's work bounded.
//!
//! Unknown fields are refused (a misspelt `budget` must not be ignored silently); `null` is the
//! same as leaving a field out.

use crate::ServiceContext;
use colmin_drive::{Direction, SpeedIntent};
use colmin_negotiate::{EmbeddedParams, NegotiationParams};
use colmin_sim::geometry::Polyline;
use colmin_sim::route::{Maneuver, ManeuverKind};
use colmin_sim::{ActorKind, Route, Vec2};
use serde::Serialize;
use serde_json::{Map, Value};

/// A request that cannot be served: the field it is about (a path into the request, such as
/// `members[0].speed`; `body` for a body that is not JSON) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize, thiserror::Error)]
#[error("{field}: {message}")]
pub struct RequestError {
    pub field: String,
    pub message: String,
}

impl RequestError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        RequestError { field: field.into(), message: message.into() }
    }
}

type Result<T> = std::result::Result<T, RequestError>;

/// The fields of a request.
pub const REQUEST_FIELDS: &[&str] = &["members", "objects", "method", "models", "params", "seed", "budget_s", "time"];
/// The fields of a member.
pub const MEMBER_FIELDS: &[&str] =
    &["name", "position", "heading", "speed", "intent", "direction", "route", "waypoints"];
/// The fields of a perceived object.
pub const OBJECT_FIELDS: &[&str] = &["kind", "position", "heading", "speed", "length", "width"];
/// The five negotiation roles, as `models` names them.
pub const ROLES: [&str; 5] = ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"];

/// Largest absolute coordinate accepted, metres (a map of a thousand kilometres).
pub const MAX_COORDINATE_M: f64 = 1e6;
/// Largest speed accepted, m/s.
pub const MAX_SPEED: f64 = 100.0;
/// How far a member may stand from its route's polyline, metres.
pub const MAX_ROUTE_OFFSET_M: f64 = 20.0;
/// Longest member name (names go into the prompts: letters, digits, `_` and `-` only).
pub const MAX_NAME_CHARS: usize = 32;

/// What one request may ask for at most.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Members of the group: 16.
    pub max_members: usize,
    /// Perceived objects: 256.
    pub max_objects: usize,
    /// Points of one route polyline: 4,096.
    pub max_route_points: usize,
    /// Manoeuvres of one route: 64.
    pub max_maneuvers: usize,
    /// Planned waypoints of one member: 200.
    pub max_waypoints: usize,
    /// The longest time budget a request may ask for, and the budget of one that asks for none,
    /// seconds: 10.
    pub max_budget_s: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_members: 16,
            max_objects: 256,
            max_route_points: 4096,
            max_maneuvers: 64,
            max_waypoints: 200,
            max_budget_s: 10.0,
        }
    }
}

/// Which model answers a role: the operator's (`server`: what `--config` configures for that
/// role, the embedded model by default), or a built-in model by the name after `builtin:`
/// (`embedded`, `random`, `aggressive`, `timid`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelChoice {
    Server,
    Builtin(&'static str),
}

/// One member of the group, as the simulator sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberRequest {
    pub name: String,
    pub position: Vec2,
    /// Radians, counter-clockwise from +x.
    pub heading: f64,
    /// m/s.
    pub speed: f64,
    /// Its own speed intent; `None`: colmin's predictor decides it from what the member sees.
    pub intent: Option<SpeedIntent>,
    /// Its direction intent; `None`: from the route's manoeuvres near it.
    pub direction: Option<Direction>,
    /// Its route from where it is (or from behind it) to where it goes.
    pub route: Route,
    /// Its planned waypoints at the planner's step (0.2 s); `None`: planned from its intent.
    pub waypoints: Option<Vec<Vec2>>,
}

/// A perceived object (the group's shared view: every member perceives it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectRequest {
    pub kind: ActorKind,
    pub position: Vec2,
    pub heading: f64,
    pub speed: f64,
    pub length: f64,
    pub width: f64,
}

/// A request, read and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupRequest {
    pub members: Vec<MemberRequest>,
    pub objects: Vec<ObjectRequest>,
    pub method: String,
    /// Per role, in [`ROLES`]' order.
    pub models: [ModelChoice; 5],
    /// The operator's negotiation parameters with the request's overrides.
    pub negotiation: NegotiationParams,
    /// The embedded model's parameters with the request's overrides.
    pub embedded: EmbeddedParams,
    /// Whether the request overrode any embedded parameter (the embedded model is then built
    /// afresh with them for the roles it answers).
    pub embedded_overridden: bool,
    pub seed: u64,
    pub budget_s: f64,
    /// Simulated time, seconds (what the embedded model draws from, with the seed).
    pub time: f64,
}

/// Reads and checks a request body.
pub fn parse_request(body: &str, ctx: &ServiceContext) -> Result<GroupRequest> {
    let v: Value = serde_json::from_str(body).map_err(|e| RequestError::new("body", format!("not JSON: {e}")))?;
    parse_value(&v, ctx)
}

/// Reads and checks a request already parsed as JSON.
pub fn parse_value(v: &Value, ctx: &ServiceContext) -> Result<GroupRequest> {
    let limits = &ctx.limits;
    let top = Obj::root(v)?;
    top.known(REQUEST_FIELDS)?;
    let members_v = top.array("members", limits.max_members)?;
    if members_v.len() < 2 {
        return Err(top.err("members", format!("{} member(s): a group needs at least 2", members_v.len())));
    }
    let mut members = Vec::with_capacity(members_v.len());
    for (i, m) in members_v.iter().enumerate() {
        let m = member(m, &format!("members[{i}]"), limits)?;
        if members.iter().any(|o: &MemberRequest| o.name == m.name) {
            return Err(RequestError::new(format!("members[{i}].name"), format!("`{}` is named twice", m.name)));
        }
        members.push(m);
    }
    let objects = match top.opt("objects") {
        None => Vec::new(),
        Some(_) => {
            let arr = top.array("objects", limits.max_objects)?;
            arr.iter().enumerate().map(|(i, o)| object(o, &format!("objects[{i}]"))).collect::<Result<Vec<_>>>()?
        }
    };
    let method = match top.opt("method") {
        None => "colmin".to_string(),
        Some(_) => {
            let m = top.str("method")?;
            colmin_negotiate::coordinator(m).map_err(|e| top.err("method", e.to_string()))?;
            m.to_string()
        }
    };
    let models = models(&top)?;
    let (negotiation, embedded, embedded_overridden) = params(&top, ctx)?;
    let seed = match top.opt("seed") {
        None => 0,
        Some(s) => s.as_u64().ok_or_else(|| top.err("seed", "must be a whole number from 0 to 2^64-1"))?,
    };
    let budget_s = match top.opt("budget_s") {
        None => limits.max_budget_s,
        Some(_) => {
            let b = top.f64("budget_s")?;
            if !(b > 0.0 && b <= limits.max_budget_s) {
                return Err(
                    top.err("budget_s", format!("{b}: must be more than 0 and at most {} s", limits.max_budget_s))
                );
            }
            b
        }
    };
    let time = match top.opt("time") {
        None => 0.0,
        Some(_) => top.f64_in("time", 0.0, 1e9)?,
    };
    Ok(GroupRequest {
        members,
        objects,
        method,
        models,
        negotiation,
        embedded,
        embedded_overridden,
        seed,
        budget_s,
        time,
    })
}

fn member(v: &Value, path: &str, limits: &Limits) -> Result<MemberRequest> {
    let o = Obj::new(v, path)?;
    o.known(MEMBER_FIELDS)?;
    let name = o.str("name")?;
    if name.is_empty()
        || name.chars().count() > MAX_NAME_CHARS
        || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(o.err(
            "name",
            format!("`{}`: 1 to {MAX_NAME_CHARS} letters, digits, `_` or `-` (for example cav1)", clip(name)),
        ));
    }
    let position = o.point("position")?;
    let heading = o.f64_in("heading", -1e3, 1e3)?;
    let speed = o.f64_in("speed", 0.0, MAX_SPEED)?;
    let intent = match o.opt("intent") {
        None => None,
        Some(_) => {
            let s = o.str("intent")?;
            Some(
                SpeedIntent::parse(s)
                    .ok_or_else(|| o.err("intent", format!("`{}`: expected STOP, SLOWER, KEEP or FASTER", clip(s))))?,
            )
        }
    };
    let direction = match o.opt("direction") {
        None => None,
        Some(_) => Some(o.enumerated("direction", &Direction::ALL)?),
    };
    let route = route(o.get("route")?, &o.path("route"), limits)?;
    let offset = route.path.project(position).lateral.abs();
    if offset > MAX_ROUTE_OFFSET_M {
        return Err(o.err(
            "position",
            format!("{offset:.1} m from its route: at most {MAX_ROUTE_OFFSET_M} m (is the route in the same frame?)"),
        ));
    }
    let waypoints = match o.opt("waypoints") {
        None => None,
        Some(_) => {
            let arr = o.array("waypoints", limits.max_waypoints)?;
            if arr.len() < 2 {
                return Err(o.err("waypoints", format!("{} waypoint(s): at least 2, or leave it out", arr.len())));
            }
            let pts = arr
                .iter()
                .enumerate()
                .map(|(k, p)| point(p, &format!("{}[{k}]", o.path("waypoints"))))
                .collect::<Result<Vec<_>>>()?;
            Some(pts)
        }
    };
    Ok(MemberRequest { name: name.to_string(), position, heading, speed, intent, direction, route, waypoints })
}

fn route(v: &Value, path: &str, limits: &Limits) -> Result<Route> {
    let o = Obj::new(v, path)?;
    o.known(&["points", "maneuvers"])?;
    let arr = o.array("points", limits.max_route_points)?;
    let points = arr
        .iter()
        .enumerate()
        .map(|(k, p)| point(p, &format!("{}[{k}]", o.path("points"))))
        .collect::<Result<Vec<_>>>()?;
    let polyline = Polyline::new(points)
        .ok_or_else(|| o.err("points", "needs at least 2 distinct points (the route from the member onwards)"))?;
    let length = polyline.length();
    let mut maneuvers = Vec::new();
    if o.opt("maneuvers").is_some() {
        for (k, m) in o.array("maneuvers", limits.max_maneuvers)?.iter().enumerate() {
            let mo = Obj::new(m, &format!("{}[{k}]", o.path("maneuvers")))?;
            mo.known(&["kind", "s0", "s1"])?;
            let kind = mo.enumerated("kind", &MANEUVERS)?;
            let s0 = mo.f64_in("s0", 0.0, length)?;
            let s1 = mo.f64_in("s1", 0.0, length)?;
            if s1 < s0 {
                return Err(mo.err("s1", format!("{s1} is before s0 = {s0}")));
            }
            maneuvers.push(Maneuver { s0, s1, kind });
        }
    }
    maneuvers.sort_by(|a, b| a.s0.total_cmp(&b.s0));
    Ok(Route { lanes: Vec::new(), path: polyline, maneuvers })
}

fn object(v: &Value, path: &str) -> Result<ObjectRequest> {
    let o = Obj::new(v, path)?;
    o.known(OBJECT_FIELDS)?;
    let kind = o.enumerated("kind", &KINDS)?;
    let (dl, dw) = match kind {
        ActorKind::Pedestrian => (0.5, 0.5),
        ActorKind::Cyclist => (1.8, 0.6),
        _ => (4.9, 2.1),
    };
    let position = o.point("position")?;
    let heading = match o.opt("heading") {
        None => 0.0,
        Some(_) => o.f64_in("heading", -1e3, 1e3)?,
    };
    let speed = match o.opt("speed") {
        None => 0.0,
        Some(_) => o.f64_in("speed", 0.0, MAX_SPEED)?,
    };
    let length = match o.opt("length") {
        None => dl,
        Some(_) => o.f64_in("length", 0.1, 50.0)?,
    };
    let width = match o.opt("width") {
        None => dw,
        Some(_) => o.f64_in("width", 0.1, 10.0)?,
    };
    Ok(ObjectRequest { kind, position, heading, speed, length, width })
}

fn models(top: &Obj) -> Result<[ModelChoice; 5]> {
    let one = |v: &Value, field: &str| -> Result<ModelChoice> {
        let s = v.as_str().ok_or_else(|| RequestError::new(field, format!("must be a string, not {}", kind_of(v))))?;
        if s == "server" {
            return Ok(ModelChoice::Server);
        }
        match colmin_models::config::builtin(s) {
            Some(b) => Ok(ModelChoice::Builtin(b)),
            None => Err(RequestError::new(
                field,
                format!(
                    "`{}`: expected `server` (the model the operator configured for this role) or a built-in model ({}); a client cannot name servers or files",
                    clip(s),
                    colmin_models::config::BUILTIN.map(|b| format!("builtin:{b}")).join(", ")
                ),
            )),
        }
    };
    match top.opt("models") {
        None => Ok([ModelChoice::Server; 5]),
        Some(v @ Value::String(_)) => Ok([one(v, &top.path("models"))?; 5]),
        Some(Value::Object(_)) => {
            let o = top.child("models")?;
            o.known(&ROLES)?;
            let mut out = [ModelChoice::Server; 5];
            for (k, role) in ROLES.iter().enumerate() {
                if let Some(v) = o.opt(role) {
                    out[k] = one(v, &o.path(role))?;
                }
            }
            Ok(out)
        }
        Some(v) => Err(top.err("models", format!("must be a string or an object of roles, not {}", kind_of(v)))),
    }
}

/// The operator's negotiation and embedded parameters with the request's `params` overrides.
fn params(top: &Obj, ctx: &ServiceContext) -> Result<(NegotiationParams, EmbeddedParams, bool)> {
    let mut negotiation = ctx.config.negotiation.clone();
    let mut embedded = ctx.config.embedded.clone();
    let mut overridden = false;
    if top.opt("params").is_none() {
        return Ok((negotiation, embedded, overridden));
    }
    let p = top.child("params")?;
    p.known(&["negotiation", "embedded"])?;
    if p.opt("negotiation").is_some() {
        negotiation = overlay(&p.child("negotiation")?, &negotiation)?;
        negotiation
            .validate()
            .map_err(|e| RequestError::new(validation_field("params.", &e, "params.negotiation"), e))?;
    }
    if p.opt("embedded").is_some() {
        let o = p.child("embedded")?;
        embedded = overlay(&o, &embedded)?;
        overridden = true;
        let e = &embedded;
        for (name, x, max) in [
            ("self_priority_bias", e.self_priority_bias, 1.0),
            ("feedback_compliance", e.feedback_compliance, 1.0),
            ("rule_compliance", e.rule_compliance, 1.0),
            ("right_turn_penalty_s", e.right_turn_penalty_s, 60.0),
            ("lane_change_penalty_s", e.lane_change_penalty_s, 60.0),
            ("left_turn_penalty_s", e.left_turn_penalty_s, 60.0),
        ] {
            if !(x.is_finite() && (0.0..=max).contains(&x)) {
                return Err(RequestError::new(o.path(name), format!("{x}: must be in [0, {max}]")));
            }
        }
    }
    Ok((negotiation, embedded, overridden))
}

/// `base` with the fields of `o` replaced, each checked on its own so that a wrong one is
/// named (unknown fields are refused with the known ones listed).
fn overlay<T: serde::Serialize + serde::de::DeserializeOwned>(o: &Obj, base: &T) -> Result<T> {
    let Ok(Value::Object(mut merged)) = serde_json::to_value(base) else {
        return Err(RequestError::new(o.path.clone(), "cannot be overridden"));
    };
    let known: Vec<String> = merged.keys().cloned().collect();
    for (k, v) in o.map {
        if !merged.contains_key(k) {
            return Err(RequestError::new(o.path(k), format!("unknown field (known: {})", known.join(", "))));
        }
        let mut one = merged.clone();
        one.insert(k.clone(), v.clone());
        serde_json::from_value::<T>(Value::Object(one)).map_err(|e| RequestError::new(o.path(k), e.to_string()))?;
        merged.insert(k.clone(), v.clone());
    }
    serde_json::from_value(Value::Object(merged)).map_err(|e| RequestError::new(o.path.clone(), e.to_string()))
}

/// The field a validation message (`negotiation.tau = 2: ...`) is about, under `prefix`;
/// `fallback` when the message names none.
fn validation_field(prefix: &str, message: &str, fallback: &str) -> String {
    let head = message.split([' ', ':']).next().unwrap_or("");
    if head.contains('.') && head.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '.') {
        format!("{prefix}{head}")
    } else {
        fallback.to_string()
    }
}

/// The values a request may name (besides `Direction::ALL`), in the order errors and the
/// OpenAPI document list them; their names are their serde names (the ones transcripts and
/// results files use).
const MANEUVERS: [ManeuverKind; 6] = [
    ManeuverKind::TurnLeft,
    ManeuverKind::TurnRight,
    ManeuverKind::GoStraight,
    ManeuverKind::Merge,
    ManeuverKind::ChangeLeft,
    ManeuverKind::ChangeRight,
];

const KINDS: [ActorKind; 5] =
    [ActorKind::Vehicle, ActorKind::Pedestrian, ActorKind::Cyclist, ActorKind::Static, ActorKind::Cav];

/// A unit variant's serde name (`"turn_left"`).
fn serde_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(Value::String(s)) => s,
        _ => String::new(),
    }
}

/// The names a field of an enumerated kind takes (for the OpenAPI document).
pub fn names_of(field: &str) -> Vec<String> {
    match field {
        "direction" => Direction::ALL.iter().map(serde_name).collect(),
        "maneuver" => MANEUVERS.iter().map(serde_name).collect(),
        "kind" => KINDS.iter().map(serde_name).collect(),
        _ => Vec::new(),
    }
}

fn point(v: &Value, path: &str) -> Result<Vec2> {
    let bad = || RequestError::new(path, format!("must be [x, y] in metres, not {}", kind_of(v)));
    let Value::Array(a) = v else { return Err(bad()) };
    if a.len() != 2 {
        return Err(RequestError::new(path, format!("must be [x, y]: {} numbers given", a.len())));
    }
    let (Some(x), Some(y)) = (a[0].as_f64(), a[1].as_f64()) else { return Err(bad()) };
    if !(x.abs() <= MAX_COORDINATE_M && y.abs() <= MAX_COORDINATE_M) {
        return Err(RequestError::new(path, format!("[{x}, {y}]: coordinates must be within {MAX_COORDINATE_M} m")));
    }
    Ok(Vec2::new(x, y))
}

/// What a JSON value is, for messages.
fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// At most 40 characters of a client's string, for messages.
fn clip(s: &str) -> String {
    let mut out: String = s.chars().take(40).collect();
    if s.chars().count() > 40 {
        out.push_str("...");
    }
    out
}

/// A JSON object being read, with its path in the request.
struct Obj<'v> {
    path: String,
    map: &'v Map<String, Value>,
}

impl<'v> Obj<'v> {
    fn root(v: &'v Value) -> Result<Obj<'v>> {
        match v {
            Value::Object(map) => Ok(Obj { path: String::new(), map }),
            other => Err(RequestError::new("body", format!("must be a JSON object, not {}", kind_of(other)))),
        }
    }

    fn new(v: &'v Value, path: &str) -> Result<Obj<'v>> {
        match v {
            Value::Object(map) => Ok(Obj { path: path.to_string(), map }),
            other => Err(RequestError::new(path, format!("must be an object, not {}", kind_of(other)))),
        }
    }

    fn path(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.path)
        }
    }

    fn err(&self, key: &str, message: impl Into<String>) -> RequestError {
        RequestError::new(self.path(key), message)
    }

    /// Refuses fields not in `allowed`.
    fn known(&self, allowed: &[&str]) -> Result<()> {
        match self.map.keys().find(|k| !allowed.contains(&k.as_str())) {
            Some(k) => {
                Err(RequestError::new(self.path(&clip(k)), format!("unknown field (known: {})", allowed.join(", "))))
            }
            None => Ok(()),
        }
    }

    /// The field, `None` when absent or null.
    fn opt(&self, key: &str) -> Option<&'v Value> {
        self.map.get(key).filter(|v| !v.is_null())
    }

    fn get(&self, key: &str) -> Result<&'v Value> {
        self.opt(key).ok_or_else(|| self.err(key, "missing"))
    }

    fn child(&self, key: &str) -> Result<Obj<'v>> {
        Obj::new(self.get(key)?, &self.path(key))
    }

    fn str(&self, key: &str) -> Result<&'v str> {
        let v = self.get(key)?;
        v.as_str().ok_or_else(|| self.err(key, format!("must be a string, not {}", kind_of(v))))
    }

    fn f64(&self, key: &str) -> Result<f64> {
        let v = self.get(key)?;
        v.as_f64().ok_or_else(|| self.err(key, format!("must be a number, not {}", kind_of(v))))
    }

    fn f64_in(&self, key: &str, min: f64, max: f64) -> Result<f64> {
        let x = self.f64(key)?;
        if !(x >= min && x <= max) {
            return Err(self.err(key, format!("{x}: must be from {min} to {max}")));
        }
        Ok(x)
    }

    fn point(&self, key: &str) -> Result<Vec2> {
        point(self.get(key)?, &self.path(key))
    }

    fn array(&self, key: &str, max: usize) -> Result<&'v Vec<Value>> {
        let v = self.get(key)?;
        let a = v.as_array().ok_or_else(|| self.err(key, format!("must be an array, not {}", kind_of(v))))?;
        if a.len() > max {
            return Err(self.err(key, format!("{} entries: at most {max}", a.len())));
        }
        Ok(a)
    }

    fn enumerated<T: Copy + Serialize>(&self, key: &str, values: &[T]) -> Result<T> {
        let s = self.str(key)?;
        values.iter().find(|v| serde_name(*v) == s).copied().ok_or_else(|| {
            let names: Vec<String> = values.iter().map(serde_name).collect();
            self.err(key, format!("`{}`: expected one of {}", clip(s), names.join(", ")))
        })
    }
}
