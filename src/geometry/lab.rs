//! The built-in lab, laid out like the paper's hutch (source frame, mm).
//!
//! The source frame's +y (increasing detector row) points **down**, towards the floor, so
//! row 0 of a frame is its top edge and an upright holder (w = −y, docs/formats.md's Rx(90°))
//! stands upright on the image. The beam runs along +z at height y = 0; the object sits at
//! the isocentre [0, 0, 400] (source–object 400 mm, object–detector 1760 mm). The Panda
//! stands on a table beside the beam, at x = −450 mm, 400 mm below the beam, and holds the
//! holder from above: the holder's axis w points up, to the hand (the built-in URDF's
//! convention), so the upright pose Rx(90°) of docs/formats.md has the hand above the sample.
//!
//! | obstacle | centre (mm) | size (mm) | notes |
//! |---|---|---|---|
//! | `source` | [0, 0, −160] | 220 × 220 × 300 | tube housing; its window at z = −10 |
//! | `detector` | [0, 0, 2185] | 520 × 520 × 70 | flat panel; front face at z = 2150 |
//! | `table` | [−450, 425, 400] | 800 × 50 × 800 | top at y = 400; the robot's base stands on it |
//! | `floor` | [0, 1250, 900] | 3200 × 100 × 3600 | top at y = 1200 (a 750 mm table) |
//! | `wall_robot_side` | [−1550, 300, 900] | 100 × 2400 × 3600 | inner face at x = −1500 |
//! | `wall_far_side` | [1150, 300, 900] | 100 × 2400 × 3600 | inner face at x = 1100 |
//! | `wall_behind_source` | [0, 300, −600] | 3200 × 2400 × 100 | inner face at z = −550 |
//! | `wall_behind_detector` | [0, 300, 2600] | 3200 × 2400 × 100 | inner face at z = 2550 |

use super::{Obstacle, PoseJson, RobotSetup};

/// Where the Panda's base frame sits in the built-in lab: base z up (source −y), base x
/// towards the beam (source +x), on a table 400 mm below the beam and 450 mm beside the
/// isocentre: the isocentre is at (450, 0, 400) mm in the base frame, where the arm turns
/// the holder through a full circle with the hand above it.
pub const PAPER_BASE_POSE: PoseJson = PoseJson {
    rz_ry_rx_deg: [0.0, 0.0, 90.0],
    t_mm: [-450.0, 400.0, 400.0],
};

/// The built-in holder mount, as `assets/panda.urdf` encodes it: the Franka Hand turned
/// −45° on the flange, the holder's w axis pointing back to the hand and tilted 30° from
/// the flange axis (so a circle about w is shared by the wrist and arm instead of resting
/// on joint 7 alone), the cylinder centre 199 mm out along the hand axis.
pub const PAPER_HOLDER_IN_FLANGE: PoseJson = PoseJson {
    rz_ry_rx_deg: [-45.0, 30.0, 180.0],
    t_mm: [9.899494936611669, -9.899494936611662, 199.24871130596398],
};

impl RobotSetup {
    /// The built-in Panda (`urdf: null`) placed as in the paper-like lab.
    pub fn paper() -> Self {
        RobotSetup {
            urdf: None,
            base_pose: PAPER_BASE_POSE,
            holder_in_flange: PAPER_HOLDER_IN_FLANGE,
            joint_corrections: Vec::new(),
        }
    }
}

/// The obstacles of the built-in lab (see the module table).
pub fn paper_obstacles() -> Vec<Obstacle> {
    let mut table = Obstacle::cuboid("table", [-450.0, 425.0, 400.0], [800.0, 50.0, 800.0]);
    table.allowed_links = vec!["panda_link0".to_string(), "panda_link1".to_string()];
    vec![
        Obstacle::cuboid("source", [0.0, 0.0, -160.0], [220.0, 220.0, 300.0]),
        Obstacle::cuboid("detector", [0.0, 0.0, 2185.0], [520.0, 520.0, 70.0]),
        table,
        Obstacle::cuboid("floor", [0.0, 1250.0, 900.0], [3200.0, 100.0, 3600.0]),
        Obstacle::cuboid(
            "wall_robot_side",
            [-1550.0, 300.0, 900.0],
            [100.0, 2400.0, 3600.0],
        ),
        Obstacle::cuboid(
            "wall_far_side",
            [1150.0, 300.0, 900.0],
            [100.0, 2400.0, 3600.0],
        ),
        Obstacle::cuboid(
            "wall_behind_source",
            [0.0, 300.0, -600.0],
            [3200.0, 2400.0, 100.0],
        ),
        Obstacle::cuboid(
            "wall_behind_detector",
            [0.0, 300.0, 2600.0],
            [3200.0, 2400.0, 100.0],
        ),
    ]
}
