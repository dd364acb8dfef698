//! `LearnerSettings` (learning.proto), shared by runs and sessions.

use crate::engine::learner::{
    DEFAULT_STEP_CAP, Decay, Exploration, ExplorationDraw, Guard, LearnerConfig, OnlineConfig,
    Schedule, TieBreak,
};
use crate::service::grpc::proto;
use crate::service::model::ValidationError;

/// The session defaults that learning.proto documents.
const SESSION_EPSILON: Schedule = Schedule::Exponential {
    start: 0.9,
    decay: 0.999,
    floor: 0.0,
};
const SESSION_LEARNING_RATE: Schedule = Schedule::Constant(0.5);
const DEFAULT_GAMMA: f64 = 0.99;
const DEFAULT_INITIAL_Q: f64 = 0.0;

/// The settings as given, checked field by field; None where absent.
struct Given {
    epsilon: Option<Schedule>,
    learning_rate: Option<Schedule>,
    gamma: Option<f64>,
    initial_q: Option<f64>,
    tie_break: TieBreak,
    draw: ExplorationDraw,
    exploration: Exploration,
}

impl Given {
    fn parse(
        field: &str,
        settings: Option<proto::LearnerSettings>,
    ) -> Result<Self, ValidationError> {
        let settings = settings.unwrap_or_default();
        Ok(Given {
            epsilon: schedule(&format!("{field}.epsilon"), settings.epsilon)?,
            learning_rate: schedule(&format!("{field}.learning_rate"), settings.learning_rate)?,
            gamma: settings.gamma,
            initial_q: settings.initial_q,
            tie_break: tie_break(field, settings.tie_break)?,
            draw: draw(field, settings.draw)?,
            exploration: exploration(field, settings.exploration)?,
        })
    }
}

/// A session's learner settings (`field` names the message), defaulted and
/// checked.
pub fn online_config(
    field: &str,
    settings: Option<proto::LearnerSettings>,
    max_states: usize,
) -> Result<OnlineConfig, ValidationError> {
    let given = Given::parse(field, settings)?;
    let config = OnlineConfig {
        epsilon: given.epsilon.unwrap_or(SESSION_EPSILON),
        learning_rate: given.learning_rate.unwrap_or(SESSION_LEARNING_RATE),
        gamma: given.gamma.unwrap_or(DEFAULT_GAMMA),
        initial_q: given.initial_q.unwrap_or(DEFAULT_INITIAL_Q),
        tie_break: given.tie_break,
        draw: given.draw,
        exploration: given.exploration,
        max_states,
    };
    config
        .validate()
        .map_err(|e| ValidationError::from_learner(field, e))?;
    Ok(config)
}

/// The learner of a run of `episodes` episodes: a run's defaults
/// ([`LearnerConfig::paper`]) with the settings given. Checked when the run
/// is admitted.
pub fn learner_config(
    field: &str,
    settings: Option<proto::LearnerSettings>,
    episodes: usize,
    step_cap: Option<u64>,
) -> Result<LearnerConfig, ValidationError> {
    let given = Given::parse(field, settings)?;
    let defaults = LearnerConfig::paper(episodes);
    Ok(LearnerConfig {
        episodes,
        epsilon: given.epsilon.unwrap_or(defaults.epsilon),
        learning_rate: given.learning_rate.unwrap_or(defaults.learning_rate),
        gamma: given.gamma.unwrap_or(defaults.gamma),
        step_cap: step_cap.unwrap_or(DEFAULT_STEP_CAP),
        initial_q: given.initial_q.unwrap_or(defaults.initial_q),
        tie_break: given.tie_break,
        draw: given.draw,
        exploration: given.exploration,
    })
}

/// None when the schedule is absent; a schedule without a kind is an error.
fn schedule(
    field: &str,
    schedule: Option<proto::Schedule>,
) -> Result<Option<Schedule>, ValidationError> {
    use proto::schedule::Kind;
    let Some(schedule) = schedule else {
        return Ok(None);
    };
    Ok(Some(match schedule.kind {
        Some(Kind::Constant(value)) => Schedule::Constant(value),
        Some(Kind::Exponential(e)) => Schedule::Exponential {
            start: e.start,
            decay: e.decay,
            floor: e.floor,
        },
        Some(Kind::Linear(l)) => Schedule::Linear {
            start: l.start,
            end: l.end,
            episodes: l.episodes,
        },
        None => {
            return Err(ValidationError::new(
                field,
                "give constant, exponential or linear",
            ));
        }
    }))
}

fn tie_break(field: &str, value: i32) -> Result<TieBreak, ValidationError> {
    match proto::TieBreak::try_from(value) {
        Ok(proto::TieBreak::Unspecified | proto::TieBreak::Uniform) => Ok(TieBreak::Uniform),
        Ok(proto::TieBreak::Prior) => Ok(TieBreak::Prior),
        Err(_) => Err(ValidationError::new(
            format!("{field}.tie_break"),
            format!("{value} is not a TieBreak"),
        )),
    }
}

fn draw(field: &str, value: i32) -> Result<ExplorationDraw, ValidationError> {
    match proto::ExplorationDraw::try_from(value) {
        Ok(proto::ExplorationDraw::Unspecified | proto::ExplorationDraw::Mean) => {
            Ok(ExplorationDraw::Mean)
        }
        Ok(proto::ExplorationDraw::Dirichlet) => Ok(ExplorationDraw::Dirichlet),
        Err(_) => Err(ValidationError::new(
            format!("{field}.draw"),
            format!("{value} is not an ExplorationDraw"),
        )),
    }
}

fn exploration(field: &str, value: i32) -> Result<Exploration, ValidationError> {
    match proto::Exploration::try_from(value) {
        Ok(proto::Exploration::Unspecified | proto::Exploration::Paper) => Ok(Exploration::Paper),
        Ok(proto::Exploration::Trust) => Ok(Exploration::TRUST),
        Ok(proto::Exploration::Pooled) => Ok(Exploration::POOLED),
        Ok(proto::Exploration::Guarded) => Ok(Exploration::GUARDED),
        Ok(proto::Exploration::Lapse) => Ok(Exploration::LAPSE),
        Ok(proto::Exploration::Watchful) => Ok(Exploration::WATCHFUL),
        Ok(proto::Exploration::Fade) => Ok(Exploration::FADE),
        Ok(proto::Exploration::Wary) => Ok(Exploration::WARY),
        Ok(proto::Exploration::Shaped) => Ok(Exploration::SHAPED),
        Ok(proto::Exploration::WaryShaped) => Ok(Exploration::WARY_SHAPED),
        Ok(proto::Exploration::WaryBackedShaped) => Ok(Exploration::WARY_BACKED_SHAPED),
        Ok(proto::Exploration::Boltzmann) => Ok(Exploration::BOLTZMANN),
        Err(_) => Err(ValidationError::new(
            format!("{field}.exploration"),
            format!("{value} is not an Exploration"),
        )),
    }
}

/// The named strategy of `exploration`, as the API knows them.
pub fn proto_exploration(exploration: Exploration) -> proto::Exploration {
    match exploration {
        Exploration::Paper => proto::Exploration::Paper,
        Exploration::Guarded(Guard {
            valued: Some(_), ..
        }) => proto::Exploration::Boltzmann,
        Exploration::Guarded(Guard {
            shape: Some(_),
            lapse,
            backing,
            ..
        }) => match (lapse, backing) {
            (Some(_), Some(_)) => proto::Exploration::WaryBackedShaped,
            (Some(_), None) => proto::Exploration::WaryShaped,
            (None, _) => proto::Exploration::Shaped,
        },
        Exploration::Guarded(Guard {
            lapse: Some(_),
            pool,
            decay,
            ..
        }) => match (pool, decay) {
            (true, Decay::Hyperbolic) => proto::Exploration::Watchful,
            (false, Decay::Hyperbolic) => proto::Exploration::Lapse,
            (true, Decay::Exponential) => proto::Exploration::Wary,
            (false, Decay::Exponential) => proto::Exploration::Fade,
        },
        Exploration::Guarded(Guard { patience: None, .. }) => proto::Exploration::Pooled,
        Exploration::Guarded(Guard { pool: false, .. }) => proto::Exploration::Trust,
        Exploration::Guarded(Guard { pool: true, .. }) => proto::Exploration::Guarded,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(settings: proto::LearnerSettings) -> Result<OnlineConfig, ValidationError> {
        online_config("open.settings", Some(settings), 10)
    }

    #[test]
    fn absent_settings_take_the_session_defaults() {
        let config = online_config("open.settings", None, 10).unwrap();
        assert_eq!(config.epsilon, SESSION_EPSILON);
        assert_eq!(config.learning_rate, SESSION_LEARNING_RATE);
        assert_eq!((config.gamma, config.initial_q), (0.99, 0.0));
        assert_eq!(config.max_states, 10);
    }

    #[test]
    fn a_schedule_is_converted_kind_for_kind() {
        let linear = proto::Schedule {
            kind: Some(proto::schedule::Kind::Linear(proto::LinearSchedule {
                start: 0.9,
                end: 0.0,
                episodes: 100,
            })),
        };
        let config = with(proto::LearnerSettings {
            epsilon: Some(linear),
            tie_break: proto::TieBreak::Prior.into(),
            ..Default::default()
        })
        .unwrap();
        assert_eq!(
            config.epsilon,
            Schedule::Linear {
                start: 0.9,
                end: 0.0,
                episodes: 100
            }
        );
        assert_eq!(config.tie_break, TieBreak::Prior);
    }

    #[test]
    fn each_bad_setting_names_its_field() {
        let constant = |v| proto::Schedule {
            kind: Some(proto::schedule::Kind::Constant(v)),
        };
        let cases = [
            (
                proto::LearnerSettings {
                    epsilon: Some(constant(1.5)),
                    ..Default::default()
                },
                "open.settings.epsilon",
            ),
            (
                proto::LearnerSettings {
                    learning_rate: Some(constant(f64::NAN)),
                    ..Default::default()
                },
                "open.settings.learning_rate",
            ),
            (
                proto::LearnerSettings {
                    gamma: Some(1.0),
                    ..Default::default()
                },
                "open.settings.gamma",
            ),
            (
                proto::LearnerSettings {
                    initial_q: Some(f64::INFINITY),
                    ..Default::default()
                },
                "open.settings.initial_q",
            ),
            (
                proto::LearnerSettings {
                    draw: 7,
                    ..Default::default()
                },
                "open.settings.draw",
            ),
            (
                proto::LearnerSettings {
                    exploration: 99,
                    ..Default::default()
                },
                "open.settings.exploration",
            ),
        ];
        for (settings, field) in cases {
            assert_eq!(with(settings).unwrap_err().field, field);
        }
    }

    #[test]
    fn each_named_exploration_comes_back_as_it_went() {
        for kind in [
            proto::Exploration::Paper,
            proto::Exploration::Trust,
            proto::Exploration::Pooled,
            proto::Exploration::Guarded,
            proto::Exploration::Lapse,
            proto::Exploration::Watchful,
            proto::Exploration::Fade,
            proto::Exploration::Wary,
            proto::Exploration::Shaped,
            proto::Exploration::WaryShaped,
            proto::Exploration::WaryBackedShaped,
            proto::Exploration::Boltzmann,
        ] {
            let settings = proto::LearnerSettings {
                exploration: kind.into(),
                ..Default::default()
            };
            let config = learner_config("spec.learner", Some(settings), 10, None).unwrap();
            assert_eq!(proto_exploration(config.exploration), kind);
        }
        let absent = online_config("open.settings", None, 10).unwrap();
        assert_eq!(absent.exploration, Exploration::Paper);
    }
}
