//! Driving intents, the vocabulary shared by the driving stack and the negotiation: a speed
//! intent (STOP, SLOWER, KEEP, FASTER) and a direction intent from the route (REFERENCE
//! section 2), and a joint plan that maps each vehicle of a group to a speed intent.

use colmin_sim::route::ManeuverKind;
use colmin_sim::ActorId;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Speed intent, ordered from most to least cautious.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum SpeedIntent {
    Stop,
    Slower,
    Keep,
    Faster,
}

impl SpeedIntent {
    pub const ALL: [SpeedIntent; 4] = [SpeedIntent::Stop, SpeedIntent::Slower, SpeedIntent::Keep, SpeedIntent::Faster];
    /// The paper's word for it.
    pub fn as_str(self) -> &'static str {
        match self {
            SpeedIntent::Stop => "STOP",
            SpeedIntent::Slower => "SLOWER",
            SpeedIntent::Keep => "KEEP",
            SpeedIntent::Faster => "FASTER",
        }
    }
    /// Parses the paper's word (case-insensitive).
    pub fn parse(s: &str) -> Option<SpeedIntent> {
        SpeedIntent::ALL.into_iter().find(|i| i.as_str().eq_ignore_ascii_case(s.trim()))
    }
    /// The acceleration bounds (a_l, a_h) of the planner for this intent, m/s^2
    /// (REFERENCE section 2: STOP (-10, -10), SLOWER (-8, -1), KEEP (0, 0), FASTER (1, 5)).
    pub fn accel_bounds(self) -> (f64, f64) {
        match self {
            SpeedIntent::Stop => (-10.0, -10.0),
            SpeedIntent::Slower => (-8.0, -1.0),
            SpeedIntent::Keep => (0.0, 0.0),
            SpeedIntent::Faster => (1.0, 5.0),
        }
    }
}

/// Direction intent, from the route (the CARLA route commands of REFERENCE section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    TurnLeft,
    TurnRight,
    GoStraight,
    FollowLane,
    ChangeLaneLeft,
    ChangeLaneRight,
}

impl Direction {
    /// Every direction, in declaration order.
    pub const ALL: [Direction; 6] = [
        Direction::TurnLeft,
        Direction::TurnRight,
        Direction::GoStraight,
        Direction::FollowLane,
        Direction::ChangeLaneLeft,
        Direction::ChangeLaneRight,
    ];

    /// From the route's manoeuvre near the vehicle. A ramp merge joins the lane to its left, so
    /// it is the CARLA command for it, a change to the left lane (and merging yields to straight
    /// traffic under the rules given to the negotiators).
    pub fn from_maneuver(m: Option<ManeuverKind>) -> Direction {
        match m {
            Some(ManeuverKind::TurnLeft) => Direction::TurnLeft,
            Some(ManeuverKind::TurnRight) => Direction::TurnRight,
            Some(ManeuverKind::GoStraight) => Direction::GoStraight,
            Some(ManeuverKind::ChangeLeft) | Some(ManeuverKind::Merge) => Direction::ChangeLaneLeft,
            Some(ManeuverKind::ChangeRight) => Direction::ChangeLaneRight,
            None => Direction::FollowLane,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::TurnLeft => "turn left",
            Direction::TurnRight => "turn right",
            Direction::GoStraight => "go straight",
            Direction::FollowLane => "follow lane",
            Direction::ChangeLaneLeft => "change lane left",
            Direction::ChangeLaneRight => "change lane right",
        }
    }
}

/// A vehicle's intent: speed and direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Intent {
    pub speed: SpeedIntent,
    pub direction: Direction,
}

/// A joint plan: one speed intent per vehicle of a group.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct JointPlan(pub BTreeMap<ActorId, SpeedIntent>);

impl JointPlan {
    pub fn get(&self, v: ActorId) -> Option<SpeedIntent> {
        self.0.get(&v).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intents_order_from_cautious_to_bold_and_parse_case_insensitively() {
        assert!(SpeedIntent::Stop < SpeedIntent::Slower && SpeedIntent::Keep < SpeedIntent::Faster);
        assert_eq!(SpeedIntent::parse(" faster "), Some(SpeedIntent::Faster));
        assert_eq!(SpeedIntent::parse("REVERSE"), None);
        assert_eq!(Direction::from_maneuver(Some(ManeuverKind::Merge)), Direction::ChangeLaneLeft);
        assert_eq!(Direction::from_maneuver(None), Direction::FollowLane);
    }
}
