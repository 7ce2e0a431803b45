//! Stages "control" and "safety layer": each running CAV's controller tracks its plan, and the
//! emergency-braking layer, which trusts no message (own sensor only), brakes when contact is
//! imminent along the plan. A CAV driven from outside by a control takes that control as it is.

use super::agent::Agent;
use crate::trace::Trace;
use colmin_drive::safety::{emergency_brake, EgoPose};
use colmin_drive::DriveParams;
use colmin_sim::observation::Perception;
use colmin_sim::scenario::CavSlot;
use colmin_sim::{Control, World};

/// The anti-deadlock push is held back while something stands closer than this in the path.
const PUSH_CLEARANCE_M: f64 = 4.0;

/// Sets every `active` CAV's control for the next control period; returns how many the
/// emergency-braking layer braked (each marked in the trace's current frame).
#[allow(clippy::too_many_arguments)] // the stage's inputs, each named; a struct would only rename them
pub(super) fn control_all(
    world: &mut World,
    cavs: &[CavSlot],
    agents: &mut [Agent],
    active: &[usize],
    perception: &Perception,
    dp: &DriveParams,
    control_dt: f64,
    mut trace: Option<&mut Trace>,
) -> usize {
    let mut braked = 0;
    for (slot, &k) in active.iter().enumerate() {
        let ag = &mut agents[k];
        if let Some(super::ExternalAction::Control { accel, steer }) = ag.external {
            world.set_control(ag.actor, super::ExternalAction::control(accel, steer));
            continue;
        }
        let a = world.actor(ag.actor);
        let clear = ag.prediction.and_then(|p| p.obstacle).is_none_or(|o| o.gap > PUSH_CLEARANCE_M);
        let step = control_dt.min(dp.planner.step_s);
        let mut control = ag
            .controller
            .control(&cavs[k].route, ag.s, ag.lateral, a.pos, a.heading, a.speed, &ag.plan, step, clear)
            .control;
        if dp.aeb.enabled {
            let ego = EgoPose { pos: a.pos, heading: a.heading, speed: a.speed, length: a.length, width: a.width };
            if let Some(tr) = emergency_brake(&ego, &ag.plan, dp.planner.step_s, perception.own(slot), &dp.aeb) {
                if super::debug() {
                    let (t, name) = (world.time(), &cavs[k].name);
                    eprintln!("t={t:.1} {name} emergency brake for #{} (contact in {:.2} s)", tr.id.0, tr.ttc);
                }
                control = Control { throttle: 0.0, brake: 1.0, steer: control.steer };
                braked += 1;
                mark_aeb(trace.as_deref_mut(), k);
            }
        }
        world.set_control(ag.actor, control);
    }
    braked
}

/// Marks CAV `k` as braked by the emergency layer in the trace's current frame.
fn mark_aeb(trace: Option<&mut Trace>, k: usize) {
    if let Some(c) = trace.and_then(Trace::current).and_then(|f| f.cavs.iter_mut().find(|c| c.cav == k)) {
        c.aeb = true;
    }
}
