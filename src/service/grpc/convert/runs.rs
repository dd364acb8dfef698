//! Conversions of `actionpriors.v1.Runs` (runs.proto, and the learner
//! settings of learning.proto) to and from the model and the library's
//! [`run::RunSpec`].

use crate::engine::domain::{KeyScheme, N_COMPONENTS};
use crate::engine::learner::{ExplorationDraw, Schedule, TieBreak};
use crate::engine::run::Point;
use crate::engine::run::{self, Accumulate, Environment, PriorChoice, TaskChoice};
use crate::service::model::{
    DomainName, RunDefinition, RunProgress, RunRecord, RunState, TaskCurve, ValidationError,
};

use super::{learning, proto, timestamp, timestamp_ms};

/// The expert and incorrect priors weigh as many policies as Figure 2's
/// learned prior has.
pub const DEFAULT_HAND_WEIGHT: f64 = 35.0;
pub const DEFAULT_PSEUDOCOUNT: f64 = 1.0;

/// A StartRun request as the model's run definition and its request id. Only
/// the message's shape is checked here; the runner validates the run
/// (`runner::admission`).
pub fn run_definition(spec: proto::RunSpec) -> Result<(RunDefinition, String), ValidationError> {
    let environment = match proto::Environment::try_from(spec.environment) {
        Ok(proto::Environment::Fixed) => Environment::Fixed,
        Ok(proto::Environment::Modified) => Environment::Modified,
        _ => {
            return Err(ValidationError::new(
                "environment",
                "must be ENVIRONMENT_FIXED or ENVIRONMENT_MODIFIED",
            ));
        }
    };
    let task = task_choice(spec.task)?;
    let (prior, scheme, prior_domain) = prior_choice(spec.prior)?;
    let accumulate = match proto::Accumulate::try_from(spec.accumulate) {
        Ok(proto::Accumulate::Unspecified | proto::Accumulate::Solved) => Accumulate::Solved,
        Ok(proto::Accumulate::Learned) => Accumulate::Learned,
        Err(_) => {
            return Err(ValidationError::new(
                "accumulate",
                format!("{} is not an Accumulate value", spec.accumulate),
            ));
        }
    };
    let episodes = spec.episodes as usize;
    let library = run::RunSpec {
        environment,
        task,
        prior,
        accumulate_scheme: scheme,
        hand_weight: spec.hand_weight.unwrap_or(DEFAULT_HAND_WEIGHT),
        pseudocount: spec.pseudocount.unwrap_or(DEFAULT_PSEUDOCOUNT),
        repeats: spec.repeats as usize,
        tasks: spec.tasks.max(1) as usize,
        lifelong: spec.lifelong,
        accumulate,
        learner: learning::learner_config("learner", spec.learner, episodes, spec.step_cap)?,
        seed: spec.seed,
    };
    let contribute_to = match spec.contribute_to.as_str() {
        "" => None,
        name => Some(DomainName::parse("contribute_to", name)?),
    };
    let definition = RunDefinition {
        spec: library,
        prior_domain,
        contribute_to,
    };
    Ok((definition, spec.request_id))
}

/// The prior, the run's key scheme and the domain a stored prior is read from.
fn prior_choice(
    prior: Option<proto::PriorChoice>,
) -> Result<(PriorChoice, KeyScheme, Option<DomainName>), ValidationError> {
    let prior = prior.ok_or_else(|| ValidationError::new("prior", "is required"))?;
    let kind = proto::PriorKind::try_from(prior.kind).unwrap_or(proto::PriorKind::Unspecified);
    let scheme = match prior.key_scheme.as_str() {
        "" if kind == proto::PriorKind::Stored => {
            return Err(ValidationError::new(
                "prior.key_scheme",
                "is required for a stored prior",
            ));
        }
        "" => KeyScheme::State,
        name => name
            .parse()
            .map_err(|e| ValidationError::new("prior.key_scheme", e))?,
    };
    let choice = match kind {
        proto::PriorKind::Stored => {
            let domain = DomainName::parse("prior.domain", &prior.domain)?;
            return Ok((PriorChoice::Stored { scheme }, scheme, Some(domain)));
        }
        proto::PriorKind::Uniform => PriorChoice::Uniform,
        proto::PriorKind::Expert => PriorChoice::Expert,
        proto::PriorKind::Incorrect => PriorChoice::Incorrect,
        proto::PriorKind::Unspecified => {
            return Err(ValidationError::new(
                "prior.kind",
                "must be PRIOR_KIND_UNIFORM, PRIOR_KIND_STORED, PRIOR_KIND_EXPERT or PRIOR_KIND_INCORRECT",
            ));
        }
    };
    if !prior.domain.is_empty() {
        return Err(ValidationError::new(
            "prior.domain",
            "only a stored prior reads a domain",
        ));
    }
    Ok((choice, scheme, None))
}

fn task_choice(task: Option<proto::TaskChoice>) -> Result<TaskChoice, ValidationError> {
    match task.and_then(|t| t.kind) {
        Some(proto::task_choice::Kind::Components(task)) => task
            .components
            .iter()
            .map(|&c| {
                c.checked_sub(1)
                    .and_then(|index| u8::try_from(index).ok())
                    .filter(|&index| usize::from(index) < N_COMPONENTS)
                    .ok_or_else(|| {
                        ValidationError::new(
                            "task.components",
                            format!("component {c} is out of range (1 to {N_COMPONENTS})"),
                        )
                    })
            })
            .collect::<Result<_, _>>()
            .map(TaskChoice::Components),
        Some(proto::task_choice::Kind::RandomSize(size)) => Ok(TaskChoice::Random {
            size: size as usize,
        }),
        None => Err(ValidationError::new(
            "task",
            "give components or random_size",
        )),
    }
}

/// The spec as the run executes it: every default filled in.
fn run_spec(definition: &RunDefinition, request_id: &str) -> proto::RunSpec {
    let spec = &definition.spec;
    let learner = &spec.learner;
    let name =
        |domain: &Option<DomainName>| domain.as_ref().map_or(String::new(), |d| d.to_string());
    let (kind, scheme) = match spec.prior {
        PriorChoice::Uniform => (proto::PriorKind::Uniform, spec.accumulate_scheme),
        PriorChoice::Stored { scheme } => (proto::PriorKind::Stored, scheme),
        PriorChoice::Expert => (proto::PriorKind::Expert, spec.accumulate_scheme),
        PriorChoice::Incorrect => (proto::PriorKind::Incorrect, spec.accumulate_scheme),
    };
    proto::RunSpec {
        environment: match spec.environment {
            Environment::Fixed => proto::Environment::Fixed,
            Environment::Modified => proto::Environment::Modified,
        }
        .into(),
        task: Some(proto::TaskChoice {
            kind: Some(match &spec.task {
                TaskChoice::Components(components) => {
                    proto::task_choice::Kind::Components(task_components(components))
                }
                TaskChoice::Random { size } => proto::task_choice::Kind::RandomSize(*size as u32),
            }),
        }),
        prior: Some(proto::PriorChoice {
            kind: kind.into(),
            domain: name(&definition.prior_domain),
            key_scheme: scheme.name().into(),
        }),
        episodes: learner.episodes as u32,
        repeats: spec.repeats as u32,
        tasks: spec.tasks as u32,
        lifelong: spec.lifelong,
        accumulate: match spec.accumulate {
            Accumulate::Solved => proto::Accumulate::Solved,
            Accumulate::Learned => proto::Accumulate::Learned,
        }
        .into(),
        learner: Some(proto::LearnerSettings {
            epsilon: Some(proto_schedule(learner.epsilon)),
            learning_rate: Some(proto_schedule(learner.learning_rate)),
            gamma: Some(learner.gamma),
            initial_q: Some(learner.initial_q),
            tie_break: match learner.tie_break {
                TieBreak::Uniform => proto::TieBreak::Uniform,
                TieBreak::Prior => proto::TieBreak::Prior,
            }
            .into(),
            draw: match learner.draw {
                ExplorationDraw::Mean => proto::ExplorationDraw::Mean,
                ExplorationDraw::Dirichlet => proto::ExplorationDraw::Dirichlet,
            }
            .into(),
            exploration: super::learning::proto_exploration(learner.exploration).into(),
        }),
        step_cap: Some(learner.step_cap),
        seed: spec.seed,
        contribute_to: name(&definition.contribute_to),
        request_id: request_id.into(),
        hand_weight: Some(spec.hand_weight),
        pseudocount: Some(spec.pseudocount),
    }
}

pub fn proto_schedule(schedule: Schedule) -> proto::Schedule {
    use proto::schedule::Kind;
    proto::Schedule {
        kind: Some(match schedule {
            Schedule::Constant(value) => Kind::Constant(value),
            Schedule::Exponential {
                start,
                decay,
                floor,
            } => Kind::Exponential(proto::ExponentialSchedule {
                start,
                decay,
                floor,
            }),
            Schedule::Linear {
                start,
                end,
                episodes,
            } => Kind::Linear(proto::LinearSchedule {
                start,
                end,
                episodes,
            }),
        }),
    }
}

/// Component indices as the API numbers them (1 to 9).
fn task_components(components: &[u8]) -> proto::TaskComponents {
    proto::TaskComponents {
        components: components.iter().map(|&c| u32::from(c) + 1).collect(),
    }
}

impl From<RunState> for proto::RunState {
    fn from(state: RunState) -> Self {
        match state {
            RunState::Queued => proto::RunState::Queued,
            RunState::Running => proto::RunState::Running,
            RunState::Finished => proto::RunState::Finished,
            RunState::Cancelled => proto::RunState::Cancelled,
            RunState::Failed => proto::RunState::Failed,
            RunState::Interrupted => proto::RunState::Interrupted,
        }
    }
}

impl From<RunRecord> for proto::Run {
    fn from(record: RunRecord) -> Self {
        let optimal_return = record.optimal_return();
        proto::Run {
            spec: Some(run_spec(&record.definition, &record.request_id)),
            state: proto::RunState::from(record.state).into(),
            queue_position: record.queue_position,
            optimal_return,
            domain_version: record.domain_version,
            created: Some(timestamp(record.created_ms)),
            started: record.started_ms.map(timestamp),
            finished: record.finished_ms.map(timestamp),
            steps: record.steps,
            tasks: record
                .tasks
                .into_iter()
                .map(|task| proto::TaskCurve {
                    points: task
                        .points
                        .iter()
                        .map(|p| proto::CurvePoint {
                            episode: p.x as u32,
                            mean: p.mean,
                            std: p.std,
                        })
                        .collect(),
                    optimal_return: task.optimal_return,
                    components: task.components.iter().map(|c| task_components(c)).collect(),
                })
                .collect(),
            error: record.error,
            id: record.id,
        }
    }
}

pub fn run_event(run_id: &str, progress: RunProgress) -> proto::RunEvent {
    proto::RunEvent {
        run_id: run_id.into(),
        state: proto::RunState::from(progress.state).into(),
        queue_position: progress.queue_position,
        task: progress.task as u32,
        episode: progress.episode as u32,
        mean_return: progress.mean,
        std_return: progress.std,
        steps: progress.steps,
        steps_per_second: progress.steps_per_second,
        error: progress.error,
    }
}

/// A Run as the server sent it, back in the model's form (for the command
/// line's JSON): the inverse of `From<RunRecord>`.
pub fn run_record(run: proto::Run) -> Result<RunRecord, ValidationError> {
    let (definition, request_id) = run_definition(
        run.spec
            .ok_or_else(|| ValidationError::new("spec", "is required"))?,
    )?;
    let state = match proto::RunState::try_from(run.state) {
        Ok(proto::RunState::Queued) => RunState::Queued,
        Ok(proto::RunState::Running) => RunState::Running,
        Ok(proto::RunState::Finished) => RunState::Finished,
        Ok(proto::RunState::Cancelled) => RunState::Cancelled,
        Ok(proto::RunState::Failed) => RunState::Failed,
        Ok(proto::RunState::Interrupted) => RunState::Interrupted,
        _ => return Err(ValidationError::new("state", "is not a run state")),
    };
    let repeats = definition.spec.repeats;
    Ok(RunRecord {
        id: run.id,
        request_id,
        definition,
        state,
        queue_position: run.queue_position,
        tasks: run
            .tasks
            .into_iter()
            .map(|task| TaskCurve {
                points: task
                    .points
                    .iter()
                    .map(|p| Point {
                        x: p.episode as usize,
                        mean: p.mean,
                        std: p.std,
                        runs: repeats,
                    })
                    .collect(),
                optimal_return: task.optimal_return,
                components: task
                    .components
                    .iter()
                    .map(|c| {
                        c.components
                            .iter()
                            .map(|&c| c.saturating_sub(1) as u8)
                            .collect()
                    })
                    .collect(),
            })
            .collect(),
        domain_version: run.domain_version,
        created_ms: run.created.map_or(0, timestamp_ms),
        started_ms: run.started.map(timestamp_ms),
        finished_ms: run.finished.map(timestamp_ms),
        steps: run.steps,
        error: run.error,
    })
}
