//! The colours every picture uses, in one place: the replay's JavaScript receives them with the
//! data, the SVG scenes and the plots read them here.

use colmin_drive::SpeedIntent;
use serde::Serialize;

/// Colour of a CAV driving a speed intent.
pub fn intent(i: SpeedIntent) -> &'static str {
    match i {
        SpeedIntent::Stop => "#d62728",
        SpeedIntent::Slower => "#ff7f0e",
        SpeedIntent::Keep => "#1f77b4",
        SpeedIntent::Faster => "#2ca02c",
    }
}

pub const BACKGROUND: &str = "#f4f4f0";
pub const ROAD: &str = "#c9c9c9";
pub const JUNCTION: &str = "#bdbdbd";
pub const LANE_LINE: &str = "#ffffff";
pub const CROSSWALK: &str = "#fafafa";
pub const CYCLE_PATH: &str = "#b7d7a8";
pub const VEHICLE: &str = "#7f7f7f";
pub const PEDESTRIAN: &str = "#9467bd";
pub const CYCLIST: &str = "#17becf";
pub const STATIC: &str = "#3b3b3b";
pub const CONFLICT: &str = "#e4007c";
pub const COLLISION: &str = "#ffd400";
pub const TEXT: &str = "#222222";

/// Series colours of plots, one per method in order.
pub const SERIES: [&str; 10] =
    ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c", "#ccb974", "#64b5cd"];

/// The palette as the replay's JavaScript reads it.
#[derive(Debug, Clone, Serialize)]
pub struct Palette {
    /// STOP, SLOWER, KEEP, FASTER.
    pub intents: [&'static str; 4],
    pub background: &'static str,
    pub road: &'static str,
    pub junction: &'static str,
    pub lane_line: &'static str,
    pub crosswalk: &'static str,
    pub cycle_path: &'static str,
    pub vehicle: &'static str,
    pub pedestrian: &'static str,
    pub cyclist: &'static str,
    #[serde(rename = "static")]
    pub static_: &'static str,
    pub conflict: &'static str,
    pub collision: &'static str,
    pub text: &'static str,
}

impl Default for Palette {
    fn default() -> Self {
        Palette {
            intents: SpeedIntent::ALL.map(intent),
            background: BACKGROUND,
            road: ROAD,
            junction: JUNCTION,
            lane_line: LANE_LINE,
            crosswalk: CROSSWALK,
            cycle_path: CYCLE_PATH,
            vehicle: VEHICLE,
            pedestrian: PEDESTRIAN,
            cyclist: CYCLIST,
            static_: STATIC,
            conflict: CONFLICT,
            collision: COLLISION,
            text: TEXT,
        }
    }
}
