//! The learner service's wire format: weight broadcast (`WatchWeights`), status, and evaluation
//! reports, and their domain types ([`Weights`], [`LearnerStatus`], [`EvaluationReport`]) with the
//! conversions. Weights travel as opaque `model::Policy` bytes; this crate does not interpret
//! them.
//!
//! The domain types say what the wire cannot: an evaluation report has both straight-line
//! splits of every level (proto3 makes message fields optional). Turning a wire report into a
//! domain one ([`EvaluationReport::try_from`]) refuses one without, naming the level; what a
//! report must satisfy beyond its shape (consistent counts, known levels) is the learner's check.

use bytes::Bytes;

/// Generated messages and the tonic client and server for `hwr.learner.v1`.
pub mod v1 {
    tonic::include_proto!("hwr.learner.v1");
}

/// Largest message the learner's server and clients send or accept (actor weights are about
/// 0.5 MB).
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// One published set of actor weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    /// Increases with every publication, across learner restarts.
    pub version: u64,
    pub learner_step: u64,
    /// `model::Policy` bytes.
    pub actor: Bytes,
}

/// One straight-line test's split of a level's episodes. Fractions in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlSplit {
    /// Episodes the test calls straight-line feasible.
    pub feasible_episodes: u32,
    /// feasible_episodes / episodes.
    pub feasible: f64,
    /// Success on the feasible episodes; None when there are none.
    pub success_sl: Option<f64>,
    /// Success on the other episodes; None when there are none.
    pub success_no_sl: Option<f64>,
}

/// One level of an evaluation report: one row of the report's Tables I–III.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelReport {
    pub level: String,
    pub episodes: u32,
    pub success: f64,
    pub mean_length: f64,
    /// The report's clearance-box test.
    pub sl_box: SlSplit,
    /// The straight policy under the world's collision rule.
    pub sl_physical: SlSplit,
}

/// An evaluation of one set of weights, as the evaluator reports it to the learner.
#[derive(Clone, Debug, PartialEq)]
pub struct EvaluationReport {
    pub learner_step: u64,
    pub weights_version: u64,
    pub levels: Vec<LevelReport>,
    /// The run's last evaluation.
    pub is_final: bool,
}

/// What the learner says about itself (`GetStatus`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnerStatus {
    pub learner_step: u64,
    pub target_updates: u64,
    pub weights_version: u64,
    pub finished: bool,
    pub updates_per_s: f64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    pub latest_evaluation: Option<EvaluationReport>,
}

/// A wire message that does not have the domain type's shape.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("level {level}: {test} is missing")]
    MissingSplit { level: String, test: &'static str },
}

impl From<v1::Weights> for Weights {
    fn from(w: v1::Weights) -> Self {
        Weights {
            version: w.version,
            learner_step: w.learner_step,
            actor: w.actor,
        }
    }
}

impl From<Weights> for v1::Weights {
    fn from(w: Weights) -> Self {
        v1::Weights {
            version: w.version,
            learner_step: w.learner_step,
            actor: w.actor,
        }
    }
}

impl From<v1::SlSplit> for SlSplit {
    fn from(s: v1::SlSplit) -> Self {
        SlSplit {
            feasible_episodes: s.feasible_episodes,
            feasible: s.feasible,
            success_sl: s.success_sl,
            success_no_sl: s.success_no_sl,
        }
    }
}

impl From<SlSplit> for v1::SlSplit {
    fn from(s: SlSplit) -> Self {
        v1::SlSplit {
            feasible_episodes: s.feasible_episodes,
            feasible: s.feasible,
            success_sl: s.success_sl,
            success_no_sl: s.success_no_sl,
        }
    }
}

impl TryFrom<v1::LevelResult> for LevelReport {
    type Error = ShapeError;
    fn try_from(l: v1::LevelResult) -> Result<Self, ShapeError> {
        let split = |s: Option<v1::SlSplit>, test| {
            s.map(SlSplit::from)
                .ok_or_else(|| ShapeError::MissingSplit {
                    level: l.level.clone(),
                    test,
                })
        };
        Ok(LevelReport {
            sl_box: split(l.sl_box, "sl_box")?,
            sl_physical: split(l.sl_physical, "sl_physical")?,
            level: l.level,
            episodes: l.episodes,
            success: l.success,
            mean_length: l.mean_length,
        })
    }
}

impl From<LevelReport> for v1::LevelResult {
    fn from(l: LevelReport) -> Self {
        v1::LevelResult {
            level: l.level,
            episodes: l.episodes,
            success: l.success,
            mean_length: l.mean_length,
            sl_box: Some(l.sl_box.into()),
            sl_physical: Some(l.sl_physical.into()),
        }
    }
}

impl TryFrom<v1::Evaluation> for EvaluationReport {
    type Error = ShapeError;
    fn try_from(e: v1::Evaluation) -> Result<Self, ShapeError> {
        Ok(EvaluationReport {
            learner_step: e.learner_step,
            weights_version: e.weights_version,
            levels: e
                .levels
                .into_iter()
                .map(LevelReport::try_from)
                .collect::<Result<_, _>>()?,
            is_final: e.r#final,
        })
    }
}

impl From<EvaluationReport> for v1::Evaluation {
    fn from(e: EvaluationReport) -> Self {
        v1::Evaluation {
            learner_step: e.learner_step,
            weights_version: e.weights_version,
            levels: e.levels.into_iter().map(Into::into).collect(),
            r#final: e.is_final,
        }
    }
}

/// `$to { … }` with the scalar fields [`LearnerStatus`] and its wire twin share copied from
/// `$from`, then the fields given.
macro_rules! status_with_scalars {
    ($from:ident => $($to:ident)::+ { $($rest:tt)* }) => {
        $($to)::+ {
            learner_step: $from.learner_step,
            target_updates: $from.target_updates,
            weights_version: $from.weights_version,
            finished: $from.finished,
            updates_per_s: $from.updates_per_s,
            critic_loss: $from.critic_loss,
            actor_loss: $from.actor_loss,
            mean_q: $from.mean_q,
            $($rest)*
        }
    };
}

impl TryFrom<v1::LearnerStatus> for LearnerStatus {
    type Error = ShapeError;
    fn try_from(s: v1::LearnerStatus) -> Result<Self, ShapeError> {
        let latest_evaluation = s
            .latest_evaluation
            .map(EvaluationReport::try_from)
            .transpose()?;
        Ok(status_with_scalars!(s => LearnerStatus { latest_evaluation }))
    }
}

impl From<LearnerStatus> for v1::LearnerStatus {
    fn from(s: LearnerStatus) -> Self {
        let latest_evaluation = s.latest_evaluation.map(Into::into);
        status_with_scalars!(s => v1::LearnerStatus { latest_evaluation })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report() -> EvaluationReport {
        let split = SlSplit {
            feasible_episodes: 4,
            feasible: 0.4,
            success_sl: Some(0.75),
            success_no_sl: None,
        };
        EvaluationReport {
            learner_step: 7,
            weights_version: 3,
            levels: vec![LevelReport {
                level: "medium".into(),
                episodes: 10,
                success: 0.3,
                mean_length: 12.5,
                sl_box: split,
                sl_physical: SlSplit {
                    feasible_episodes: 0,
                    ..split
                },
            }],
            is_final: true,
        }
    }

    #[test]
    fn domain_types_round_trip_through_the_wire() {
        let e = report();
        assert_eq!(
            EvaluationReport::try_from(v1::Evaluation::from(e.clone())),
            Ok(e.clone())
        );
        let s = LearnerStatus {
            learner_step: 9,
            latest_evaluation: Some(e),
            ..LearnerStatus::default()
        };
        assert_eq!(
            LearnerStatus::try_from(v1::LearnerStatus::from(s.clone())),
            Ok(s)
        );
        let w = Weights {
            version: 2,
            learner_step: 5,
            actor: Bytes::from_static(b"abc"),
        };
        assert_eq!(Weights::from(v1::Weights::from(w.clone())), w);
    }

    #[test]
    fn a_wire_report_without_a_split_is_refused_naming_the_level() {
        let mut wire = v1::Evaluation::from(report());
        wire.levels[0].sl_physical = None;
        let e = EvaluationReport::try_from(wire).unwrap_err();
        assert_eq!(e.to_string(), "level medium: sl_physical is missing");
    }
}
