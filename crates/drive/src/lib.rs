//! # colmin-drive
//!
//! colmin's driving stack, run for every CAV at 5 Hz: the initial intent from the CAV's
//! observation ([`predictor`]), the intent-conditioned waypoint planner ([`planner`]: 20
//! waypoints at 0.2 s), the PID controller with the anti-deadlock rule ([`controller`]), and
//! conflict detection on the planning bank into negotiation groups ([`conflict`]). It knows
//! nothing of models or prompts; the negotiation plugs in where a group goes in and a
//! [`JointPlan`] comes out.
//!
//! ```
//! use colmin_drive::planner::{intent_accel, plan, PlannerInput, PlannerParams};
//! use colmin_drive::SpeedIntent;
//! use colmin_sim::builders::{highway, HighwayParams};
//! use colmin_sim::Route;
//!
//! let map = highway(&HighwayParams::default()).unwrap();
//! let route = Route::build(&map, "h_0", 0.0, &[], None).unwrap();
//! let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 20.0, n_objects: 3, leader: None };
//! let stop = plan(&route, &input, SpeedIntent::Stop, &PlannerParams::default());
//! assert_eq!(stop.speeds[3], 0.0); // -10 m/s^2 from 8 m/s
//! assert_eq!(intent_accel(SpeedIntent::Keep, 20.0, 3), 0.0);
//! ```

pub mod conflict;
pub mod controller;
pub mod intent;
pub mod planner;
pub mod predictor;
pub mod safety;

pub use intent::{Direction, Intent, JointPlan, SpeedIntent};

use serde::{Deserialize, Serialize};

/// All driving-stack parameters in one place.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveParams {
    pub planner: planner::PlannerParams,
    pub predictor: predictor::PredictorParams,
    pub controller: controller::ControllerParams,
    pub conflict: conflict::ConflictParams,
    /// The emergency-braking layer.
    pub aeb: safety::AebParams,
}
