//! Whether a run may start: the one place a run's definition is validated
//! (the library's rules for its spec, the bounds on its size, this server's
//! step limit), then the stored domains it names are checked to be factory
//! domains of its key scheme and its stored prior is snapshotted.

use crate::engine::domain::{ACTION_NAMES, KeyScheme, N_ACTIONS};
use crate::engine::run::RunError;
use crate::service::model::{DomainRecord, RunDefinition, ValidationError};
use crate::service::store::{PriorStore, RunInputs, StoreError};

use super::{RunLimits, RunsError};

/// Longest request_id accepted.
const MAX_REQUEST_ID_LEN: usize = 128;
/// Bounds on what a run holds in memory and in its record, whatever the
/// step budget allows: repeats and tasks, and points on the curve.
const MAX_REPEATS: usize = 1000;
const MAX_TASKS: usize = 1000;
const MAX_CURVE_POINTS: usize = 1_000_000;

/// What an admitted run starts with.
pub(super) struct Admission {
    /// The stored prior it reads and the domain it contributes to.
    pub(super) inputs: RunInputs,
    pub(super) domain_version: Option<u64>,
}

/// Validates the run, then checks and reads the domains it names. Blocks on
/// the store.
pub(super) fn admit(
    definition: &RunDefinition,
    request_id: &str,
    limits: &RunLimits,
    priors: &dyn PriorStore,
) -> Result<Admission, RunsError> {
    validate(definition, request_id, limits.max_steps)?;
    let scheme = definition.spec.scheme();
    let (snapshot, domain_version) = match &definition.prior_domain {
        Some(name) => {
            let (record, table) = priors
                .snapshot(name)
                .map_err(|e| named_in("prior.domain", e))?;
            check_factory_domain(&record, scheme, "prior.domain")?;
            (Some(table), Some(record.version))
        }
        None => (None, None),
    };
    let contribute_to = match &definition.contribute_to {
        Some(name) => {
            let record = priors
                .get_domain(name)
                .map_err(|e| named_in("contribute_to", e))?;
            check_factory_domain(&record, scheme, "contribute_to")?;
            Some(record.spec)
        }
        None => None,
    };
    Ok(Admission {
        inputs: RunInputs {
            snapshot,
            contribute_to,
        },
        domain_version,
    })
}

/// A store error reading the domain named by `field`, naming the field when
/// the domain is missing.
fn named_in(field: &'static str, error: StoreError) -> RunsError {
    match error {
        StoreError::DomainNotFound(name) => RunsError::DomainNotFound { field, name },
        error => error.into(),
    }
}

/// Everything about a run that needs no store, each error naming the
/// StartRun field at fault.
fn validate(
    definition: &RunDefinition,
    request_id: &str,
    max_steps: u64,
) -> Result<(), ValidationError> {
    let spec = &definition.spec;
    let too_many =
        |field, limit: usize| ValidationError::new(field, format!("must be at most {limit}"));
    if spec.repeats > MAX_REPEATS {
        return Err(too_many("repeats", MAX_REPEATS));
    }
    if spec.tasks > MAX_TASKS {
        return Err(too_many("tasks", MAX_TASKS));
    }
    if spec.learner.episodes.saturating_mul(spec.tasks) > MAX_CURVE_POINTS {
        return Err(ValidationError::new(
            "episodes",
            format!("episodes x tasks must be at most {MAX_CURVE_POINTS} (points of the curve)"),
        ));
    }
    spec.validate().map_err(|e| match e {
        RunError::Invalid { field, message } => ValidationError::new(field, message),
        RunError::Learner(e) => ValidationError::from_learner("learner", e),
    })?;
    let budget = spec.step_budget();
    if budget > u128::from(max_steps) {
        return Err(ValidationError::new(
            "episodes",
            format!(
                "episodes x repeats x tasks x step_cap is {budget} steps, above this server's limit of {max_steps} (--max-run-steps)"
            ),
        ));
    }
    if request_id.len() > MAX_REQUEST_ID_LEN {
        return Err(ValidationError::new(
            "request_id",
            format!(
                "has {} bytes, at most {MAX_REQUEST_ID_LEN} are allowed",
                request_id.len()
            ),
        ));
    }
    Ok(())
}

/// A stored domain a run reads or writes must be a factory domain of the
/// run's key scheme: the factory's actions, named and ordered as the engine
/// numbers them, since priors are read by action index.
fn check_factory_domain(
    record: &DomainRecord,
    scheme: KeyScheme,
    field: &str,
) -> Result<(), RunsError> {
    let name = &record.spec.name;
    if record.spec.n_actions() != N_ACTIONS {
        return Err(precondition(
            field,
            format!(
                "domain {name} has {} actions, the factory has {N_ACTIONS}",
                record.spec.n_actions()
            ),
        ));
    }
    let differing: Vec<String> = record
        .spec
        .actions
        .iter()
        .zip(ACTION_NAMES)
        .enumerate()
        .filter(|(_, (stored, factory))| stored.as_str() != *factory)
        .map(|(i, (stored, factory))| format!("action {i} is {stored:?}, not {factory:?}"))
        .collect();
    if !differing.is_empty() {
        return Err(precondition(
            field,
            format!(
                "domain {name} does not list the factory's actions {ACTION_NAMES:?} in order: {}",
                differing.join(", ")
            ),
        ));
    }
    if record.spec.key_scheme != scheme.name() {
        return Err(precondition(
            field,
            format!(
                "domain {name} has key scheme {:?}, the run uses {:?}",
                record.spec.key_scheme,
                scheme.name()
            ),
        ));
    }
    Ok(())
}

fn precondition(field: &str, message: String) -> RunsError {
    RunsError::Precondition {
        field: field.to_owned(),
        message,
    }
}
