//! Stage "external": a CAV driven from outside ([`super::ExternalAction`]) drives what it was
//! told, after the coordination stages (it is in no conflict group, and no negotiated plan that
//! arrives for a group it was in before holds it). An intent is planned for as the CAV's own
//! would be; a control replaces the controller in the stage "control".

use super::agent::Agent;
use super::ExternalAction;
use colmin_drive::planner::plan_into;
use colmin_drive::DriveParams;
use colmin_sim::scenario::CavSlot;

/// Sets the intent and plan of every `active` CAV driven from outside by an intent, and drops
/// the holds of every CAV driven from outside.
pub(super) fn override_intents(cavs: &[CavSlot], agents: &mut [Agent], active: &[usize], dp: &DriveParams) {
    for &k in active {
        let ag = &mut agents[k];
        let Some(action) = ag.external else { continue };
        ag.hold = None;
        if let ExternalAction::Intent(intent) = action {
            let Some(pred) = ag.prediction else { continue };
            plan_into(&cavs[k].route, &pred.planner, intent, &dp.planner, &mut ag.plan);
            ag.intent = intent;
        }
    }
}
