//! The driving stack's state for one CAV between control steps: where it is on its route, what
//! it plans, what a negotiation holds it to, and whom it does not trust. Plain data, evolved by
//! the stages in the sibling modules.

use crate::config::{AdversaryMode, Config};
use colmin_drive::controller::Controller;
use colmin_drive::planner::Plan;
use colmin_drive::predictor::Prediction;
use colmin_drive::SpeedIntent;
use colmin_sim::metrics::{RouteMonitor, RouteStatus};
use colmin_sim::observation::ObservedObject;
use colmin_sim::route::RouteTracker;
use colmin_sim::scenario::CavSlot;
use colmin_sim::{ActorId, ActorKind, Vec2, World};

/// A negotiated speed intent that caps the CAV's own until `until`, and after that for as long
/// as the CAV's own plan would still conflict with the others' current plans, up to `limit`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hold {
    pub intent: SpeedIntent,
    pub until: f64,
    /// When the hold ends whatever the conflict (nobody waits forever).
    pub limit: f64,
    /// An interim plan's, held while a negotiation is on its way (not an arrived plan's).
    pub interim: bool,
}

impl Hold {
    /// A hold of `intent` until `until`, extended while unresolved by at most `max_extension_s`.
    pub fn new(intent: SpeedIntent, until: f64, max_extension_s: f64) -> Hold {
        Hold { intent, until, limit: until + max_extension_s.max(0.0), interim: false }
    }
}

/// One CAV's driving stack.
pub(super) struct Agent {
    pub actor: ActorId,
    pub tracker: RouteTracker,
    pub monitor: RouteMonitor,
    pub controller: Controller,
    pub plan: Plan,
    /// The speed intent `plan` was made for (its own, capped by a negotiated plan it holds).
    pub intent: SpeedIntent,
    pub prediction: Option<Prediction>,
    pub hold: Option<Hold>,
    pub last_pos: Vec2,
    pub s: f64,
    /// Signed offset from the route where `s` was projected (positive left), for the controller.
    pub lateral: f64,
    /// Whether this is the adversarial CAV (it never holds a negotiated plan).
    pub adversary: bool,
    /// The speed intent it tells the others instead of its own (an adversary that lies).
    pub claim: Option<SpeedIntent>,
    /// The plan for `claim`, shown to the conflict check and the negotiation in place of `plan`.
    pub claimed: Option<Plan>,
    /// CAVs this one could not negotiate with (V2X loss), treated as traffic participants
    /// (obstacles it predicts and keeps clear of) until the time given.
    pub untrusted: Vec<(ActorId, f64)>,
    /// What drives it from outside ([`super::EpisodeRun::set_external`]), in place of its own
    /// decision; `None` for its own driving stack.
    pub external: Option<super::ExternalAction>,
}

impl Agent {
    /// The plan the others are shown: the adversary's claimed plan where it lies, else its own.
    pub fn shown_plan(&self) -> &Plan {
        self.claimed.as_ref().unwrap_or(&self.plan)
    }

    /// Whether its route is still being driven.
    pub fn running(&self) -> bool {
        self.monitor.status() == RouteStatus::Running
    }

    /// What it perceives, `merged` (own sensor and V2X), with the partners it could not
    /// negotiate with relabelled as traffic participants (into `scratch` when there are any).
    pub fn seen<'a>(&self, merged: &'a [ObservedObject], scratch: &'a mut Vec<ObservedObject>) -> &'a [ObservedObject] {
        if self.untrusted.is_empty() {
            return merged;
        }
        scratch.clear();
        scratch.extend(merged.iter().map(|o| {
            let mut o = *o;
            if o.kind == ActorKind::Cav && self.untrusted.iter().any(|&(id, _)| id == o.id) {
                o.kind = ActorKind::Vehicle;
            }
            o
        }));
        scratch
    }
}

/// The CAVs' driving stacks at the start of an episode (the adversary marked as configured).
pub(super) fn spawn(world: &World, cavs: &[CavSlot], config: &Config) -> Vec<Agent> {
    let mut agents: Vec<Agent> = cavs
        .iter()
        .map(|c| Agent {
            actor: c.actor,
            tracker: RouteTracker::new(),
            monitor: RouteMonitor::new(c.route.length()),
            controller: Controller::new(config.drive.controller.clone()),
            plan: Plan::default(),
            intent: SpeedIntent::Stop,
            prediction: None,
            hold: None,
            last_pos: world.actor(c.actor).pos,
            s: 0.0,
            lateral: 0.0,
            adversary: false,
            claim: None,
            claimed: None,
            untrusted: Vec::new(),
            external: None,
        })
        .collect();
    if config.adversary.mode != AdversaryMode::None {
        if let Some(a) = agents.get_mut(config.adversary.cav) {
            a.adversary = true;
            a.claim = config.adversary.mode.claimed();
        }
    }
    agents
}
