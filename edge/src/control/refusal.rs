//! Why a grant of autonomy is refused: the pick cannot be planned, or its dry run fails.
//!
//! The text of each reason is what the edge reports in its state
//! ([`Autonomy::Refused`](atmas_proto::msg::Autonomy::Refused)) for the operator to read.

use atmas_proto::msg::{GoalId, PickPhase};

/// Why the edge refused to start an autonomous pick.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GrantRefusal {
    /// The driver replays a recording: there is no arm to move.
    #[error("this robot driver replays a recording and cannot execute a pick")]
    Replay,
    /// No intent update has come from the cloud.
    #[error("no prediction has arrived from the cloud")]
    NoPrediction,
    /// The last intent update is older than the pick settings allow.
    #[error("the prediction is stale ({age_s:.2} s old)")]
    StalePrediction {
        /// Its age, s.
        age_s: f64,
    },
    /// The cloud has not yet predicted a goal.
    #[error("the cloud predicts no goal yet")]
    NoGoal,
    /// The prediction's confidence is below the pick settings' minimum.
    #[error(
        "the prediction is not confident enough ({:.0} % < {:.0} %)",
        .confidence * 100.0,
        .min_confidence * 100.0
    )]
    NotConfident {
        /// The prediction's confidence, 0–1.
        confidence: f64,
        /// The minimum, 0–1.
        min_confidence: f64,
    },
    /// The tool pose could not be computed from the joints.
    #[error(transparent)]
    Kinematics(crate::Error),
    /// The predicted goal is not an item of the scene.
    #[error("goal {goal} is not an item of this scene")]
    NotAnItem {
        /// The goal.
        goal: GoalId,
    },
    /// The item was already picked.
    #[error("the {item} is not on the shelf")]
    NotOnShelf {
        /// The item's name.
        item: String,
    },
    /// The servo failed on the dry run.
    #[error("the path cannot be followed: {0}")]
    Unfollowable(crate::Error),
    /// The arm would fall behind the path on the dry run.
    #[error("the arm cannot follow the path during {phase:?} ({:.0} mm off)", .off_m * 1e3)]
    FallsBehind {
        /// The phase it falls behind in.
        phase: PickPhase,
        /// How far off the tool is, m.
        off_m: f64,
    },
    /// The robot's bodies could not be placed on the dry run.
    #[error("the path cannot be checked: {0}")]
    Uncheckable(crate::Error),
    /// A link would touch an obstacle on the dry run.
    #[error("the path collides: {link} would touch {obstacle} during {phase:?}")]
    Collides {
        /// The robot link.
        link: String,
        /// The obstacle, as the operator reads it ("the bin", "shelf part 3", "the mug").
        obstacle: String,
        /// The phase it would touch in.
        phase: PickPhase,
    },
    /// An emergency stop came while the path was checked off the loop.
    #[error("the robot was emergency-stopped while its path was checked")]
    EStoppedWhileChecked,
    /// The arm, stopped for the pick, was still moving when the grant had waited this long.
    #[error("the arm did not come to rest within {timeout_s} s of the grant")]
    StillMoving {
        /// How long the grant waited, s.
        timeout_s: f64,
    },
    /// The arm moved while the path was checked off the loop.
    #[error("the arm moved while its path was checked")]
    MovedWhileChecked,
}
