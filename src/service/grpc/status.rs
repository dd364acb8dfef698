//! The one place where errors become gRPC statuses, so handlers can use `?`.
//! Besides its message, a refusal carries gRPC's richer error model in its
//! details (`grpc-status-details-bin`) for programs to read: a
//! `google.rpc.BadRequest` naming the field at fault, a
//! `google.rpc.ResourceInfo` for what was not found (or exists already), a
//! `google.rpc.PreconditionFailure` for a domain that does not fit a run or
//! a feature analysis, and for a session message out of order.

use tonic::{Code, Status};
use tonic_types::{ErrorDetails, StatusExt};

use super::Fault;
use super::sessions::SessionError;
use crate::engine::learner::{LearnerError, OnlineError};
use crate::engine::prior::{PriorError, SamplingError, SelectionError};
use crate::service::auth::AuthError;
use crate::service::limits::LimitError;
use crate::service::model::{FeaturesError, ValidationError};
use crate::service::runner::RunsError;
use crate::service::store::StoreError;

/// The `resource_type` of a `ResourceInfo` for each kind of stored thing.
const DOMAIN: &str = "domain";
const POLICY: &str = "policy";
const RUN: &str = "run";

/// A refusal of `field`: "field: description", with a `BadRequest` naming it.
fn field_status(code: Code, field: &str, description: &str) -> Status {
    Status::with_error_details(
        code,
        format!("{field}: {description}"),
        ErrorDetails::with_bad_request_violation(field, description),
    )
}

/// FAILED_PRECONDITION with a `PreconditionFailure` of one violation of
/// `kind` on `subject` (the request field at fault), described as
/// `description`.
fn precondition_status(kind: &str, subject: &str, description: &str, message: String) -> Status {
    let details = ErrorDetails::with_precondition_failure_violation(kind, subject, description);
    Status::with_error_details(Code::FailedPrecondition, message, details)
}

/// A status about a stored `resource_type` named `name` (of `owner`, the
/// domain a policy belongs to).
fn resource_status(
    code: Code,
    message: String,
    resource_type: &str,
    name: &str,
    owner: &str,
) -> Status {
    let details = ErrorDetails::with_resource_info(resource_type, name, owner, message.clone());
    Status::with_error_details(code, message, details)
}

impl From<AuthError> for Status {
    fn from(error: AuthError) -> Self {
        let message = error.to_string();
        match error {
            AuthError::MissingToken | AuthError::UnknownToken => Status::unauthenticated(message),
            AuthError::Denied { .. } => Status::permission_denied(message),
        }
    }
}

impl From<LimitError> for Status {
    fn from(error: LimitError) -> Self {
        let message = error.to_string();
        match error {
            // A request too big is OUT_OF_RANGE, as tonic answers a message
            // over --max-message-size (before any handler runs).
            LimitError::KeysPerRequest { .. } => field_status(Code::OutOfRange, "keys", &message),
            LimitError::PolicyEntries { .. } => field_status(Code::OutOfRange, "entries", &message),
            LimitError::TrajectorySteps { .. } => field_status(Code::OutOfRange, "steps", &message),
            LimitError::Rate { .. } => Status::resource_exhausted(message),
        }
    }
}

impl From<ValidationError> for Status {
    fn from(error: ValidationError) -> Self {
        field_status(Code::InvalidArgument, &error.field, &error.message)
    }
}

impl From<StoreError> for Status {
    fn from(error: StoreError) -> Self {
        let message = error.to_string();
        match &error {
            StoreError::DomainNotFound(name) => {
                resource_status(Code::NotFound, message, DOMAIN, name, "")
            }
            StoreError::PolicyNotFound { domain, policy_id } => {
                resource_status(Code::NotFound, message, POLICY, policy_id, domain)
            }
            StoreError::RunNotFound(id) => resource_status(Code::NotFound, message, RUN, id, ""),
            StoreError::DomainConflict(name) => {
                resource_status(Code::AlreadyExists, message, DOMAIN, name, "")
            }
            StoreError::PolicyConflict { domain, policy_id }
            | StoreError::PolicyRetracted { domain, policy_id } => {
                resource_status(Code::AlreadyExists, message, POLICY, policy_id, domain)
            }
            // The domain changed under a request validated against it.
            StoreError::InvalidSubmission(_) => Status::invalid_argument(message),
            StoreError::EvidenceOutOfRange { .. } => Status::with_error_details(
                Code::InvalidArgument,
                message.clone(),
                ErrorDetails::with_bad_request_violation("weight", message),
            ),
            StoreError::Corrupt(_) => Status::data_loss(message),
            StoreError::UnsupportedLayout { .. } | StoreError::Io(_) => Status::internal(message),
            StoreError::Unavailable(_) => Status::unavailable(message),
        }
    }
}

impl From<LearnerError> for Status {
    fn from(error: LearnerError) -> Self {
        ValidationError::from_learner("settings", error).into()
    }
}

/// A rejected session step, naming the field of `SessionStep` (or, for a
/// vector step, the entry of `SessionSteps`) at fault; a full session names
/// its flag.
impl From<OnlineError> for Status {
    fn from(error: OnlineError) -> Self {
        let (field, description) = step_field(&error);
        let full = match &error {
            OnlineError::InBatch { source, .. } => source.as_ref(),
            error => error,
        };
        match full {
            OnlineError::TooManyStates(_) => {
                Status::resource_exhausted(format!("{field}: {description} (--max-session-keys)"))
            }
            _ => field_status(Code::InvalidArgument, &field, &description),
        }
    }
}

/// The field of a session step at fault and what is wrong with it.
fn step_field(error: &OnlineError) -> (String, String) {
    match error {
        OnlineError::Key { field, source } => (format!("step.{field}"), source.to_string()),
        OnlineError::Reward(_) => ("step.reward".into(), error.to_string()),
        OnlineError::MaskLength { .. } | OnlineError::EmptyMask => {
            ("step.allowed".into(), error.to_string())
        }
        OnlineError::TooManyStates(_) => ("step.state".into(), error.to_string()),
        OnlineError::NoSuchEnvironment { .. } | OnlineError::RepeatedEnvironment(_) => {
            ("steps.environments".into(), error.to_string())
        }
        OnlineError::InBatch { index, source } => {
            let column = match source.as_ref() {
                OnlineError::Key { field, .. } => format!("{field}s"),
                OnlineError::Reward(_) => "rewards".into(),
                OnlineError::MaskLength { .. } | OnlineError::EmptyMask => "allowed".into(),
                OnlineError::TooManyStates(_) => "states".into(),
                _ => "environments".into(),
            };
            (format!("steps.{column}[{index}]"), source.to_string())
        }
    }
}

impl From<SessionError> for Status {
    fn from(error: SessionError) -> Self {
        let message = error.to_string();
        match error {
            // A session message out of order, or a commit with nothing to commit.
            SessionError::NotOpen | SessionError::AlreadyOpen => {
                precondition_status("SESSION_STATE", "request.kind", &message, message.clone())
            }
            SessionError::NothingToCommit => precondition_status(
                "SESSION_STATE",
                "open.commit_rule",
                &message,
                message.clone(),
            ),
            SessionError::EmptyRequest => Status::with_error_details(
                Code::InvalidArgument,
                message.clone(),
                ErrorDetails::with_bad_request_violation("kind", message),
            ),
            SessionError::TooManySessions(_) | SessionError::OverBudget(_) => {
                Status::resource_exhausted(message)
            }
            SessionError::Idle(_) => Status::deadline_exceeded(message),
            SessionError::ClientGone => Status::cancelled(message),
            SessionError::NoDecision => Status::internal(message),
        }
    }
}

impl From<Fault> for Status {
    fn from(fault: Fault) -> Self {
        Status::internal(fault.to_string())
    }
}

/// Explore's epsilon and Q values are the only request fields sampling
/// checks; bad counts come from a damaged store.
impl From<SamplingError> for Status {
    fn from(error: SamplingError) -> Self {
        match error {
            SamplingError::Request(error) => {
                let field = match error {
                    PriorError::InvalidEpsilon(_) => "epsilon",
                    _ => "q_values",
                };
                ValidationError::from_prior(field, error).into()
            }
            SamplingError::Concentration(_) => Status::internal(format!("stored {error}")),
            SamplingError::Pmf(_) => Status::internal(error.to_string()),
        }
    }
}

impl From<RunsError> for Status {
    fn from(error: RunsError) -> Self {
        match error {
            RunsError::Invalid(error) => error.into(),
            RunsError::Store(error) => error.into(),
            RunsError::DomainNotFound { field, ref name } => {
                let message = error.to_string();
                let mut details =
                    ErrorDetails::with_resource_info(DOMAIN, name, "", message.clone());
                details.add_bad_request_violation(field, format!("domain {name} not found"));
                Status::with_error_details(Code::NotFound, message, details)
            }
            // The violation's subject is the request field naming the domain.
            RunsError::Precondition {
                ref field,
                ref message,
            } => precondition_status("FACTORY_DOMAIN", field, message, error.to_string()),
            RunsError::RequestConflict(_) => Status::already_exists(error.to_string()),
            RunsError::ShuttingDown => Status::unavailable(error.to_string()),
        }
    }
}

/// A domain whose features cannot be analysed fails a precondition on the
/// request field naming it; a bad threshold names the field.
impl From<FeaturesError> for Status {
    fn from(error: FeaturesError) -> Self {
        let message = error.to_string();
        match &error {
            FeaturesError::Selection {
                source: source @ SelectionError::Threshold(_),
                ..
            } => field_status(Code::InvalidArgument, "threshold", &source.to_string()),
            // Submissions are checked against the features: a stored key of
            // another length is damage.
            FeaturesError::Selection {
                source: SelectionError::KeyLength { .. },
                ..
            } => Status::data_loss(message),
            FeaturesError::StateKeyed(_)
            | FeaturesError::Selection {
                source: SelectionError::NoFeatures | SelectionError::NoEvidence,
                ..
            } => precondition_status("OBSERVATION_FEATURES", "domain", &message, message.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use tonic::Code;

    use super::*;
    use crate::service::budget::OverBudget;

    #[test]
    fn a_validation_error_is_invalid_argument_naming_the_field() {
        let status = Status::from(ValidationError::new("entries[2].key", "key has no values"));
        assert_eq!(status.code(), Code::InvalidArgument);
        assert_eq!(status.message(), "entries[2].key: key has no values");
    }

    #[test]
    fn store_errors_map_to_their_codes() {
        let cases = [
            (StoreError::DomainNotFound("d".into()), Code::NotFound),
            (
                StoreError::PolicyNotFound {
                    domain: "d".into(),
                    policy_id: "p".into(),
                },
                Code::NotFound,
            ),
            (StoreError::RunNotFound("r".into()), Code::NotFound),
            (StoreError::DomainConflict("d".into()), Code::AlreadyExists),
            (
                StoreError::PolicyRetracted {
                    domain: "d".into(),
                    policy_id: "p".into(),
                },
                Code::AlreadyExists,
            ),
            (StoreError::Corrupt("bad".into()), Code::DataLoss),
            (StoreError::Io("disk".into()), Code::Internal),
            (
                StoreError::Unavailable("failover".into()),
                Code::Unavailable,
            ),
        ];
        for (error, code) in cases {
            assert_eq!(Status::from(error).code(), code);
        }
    }

    #[test]
    fn a_rejected_step_names_the_step_field_and_a_full_session_its_flag() {
        let cases = [
            (
                OnlineError::Reward(f64::NAN),
                Code::InvalidArgument,
                "step.reward: ",
            ),
            (
                OnlineError::EmptyMask,
                Code::InvalidArgument,
                "step.allowed: ",
            ),
            (
                OnlineError::Key {
                    field: "observation",
                    source: crate::engine::prior::PriorError::EmptyKey,
                },
                Code::InvalidArgument,
                "step.observation: ",
            ),
            (
                OnlineError::TooManyStates(2),
                Code::ResourceExhausted,
                "step.state: ",
            ),
        ];
        for (error, code, prefix) in cases {
            let status = Status::from(error);
            assert_eq!(status.code(), code);
            assert!(status.message().starts_with(prefix), "{status:?}");
        }
    }

    #[test]
    fn session_errors_map_to_their_codes() {
        let cases = [
            (SessionError::NotOpen, Code::FailedPrecondition),
            (SessionError::AlreadyOpen, Code::FailedPrecondition),
            (SessionError::NothingToCommit, Code::FailedPrecondition),
            (SessionError::EmptyRequest, Code::InvalidArgument),
            (SessionError::TooManySessions(1), Code::ResourceExhausted),
            (SessionError::Idle(1), Code::DeadlineExceeded),
            (SessionError::ClientGone, Code::Cancelled),
            (SessionError::NoDecision, Code::Internal),
            (
                SessionError::OverBudget(OverBudget {
                    mib: 1,
                    short_kib: 1,
                }),
                Code::ResourceExhausted,
            ),
        ];
        for (error, code) in cases {
            assert_eq!(Status::from(error).code(), code);
        }
    }

    #[test]
    fn auth_and_limit_errors_map_to_their_codes() {
        assert_eq!(
            Status::from(AuthError::MissingToken).code(),
            Code::Unauthenticated
        );
        assert_eq!(
            Status::from(AuthError::UnknownToken).code(),
            Code::Unauthenticated
        );
        let denied = AuthError::Denied {
            principal: "ci".into(),
            scope: crate::service::auth::Scope::Write,
            target: "domain \"a\"".into(),
        };
        assert_eq!(Status::from(denied).code(), Code::PermissionDenied);
        let status = Status::from(LimitError::KeysPerRequest { count: 3, limit: 2 });
        assert_eq!(status.code(), Code::OutOfRange);
        assert!(status.message().contains("--max-keys-per-request"));
        let status = Status::from(LimitError::PolicyEntries { count: 3, limit: 2 });
        assert_eq!(status.code(), Code::OutOfRange);
        let rate = LimitError::Rate {
            principal: "ci".into(),
            per_second: 1,
            burst: 1,
        };
        assert_eq!(Status::from(rate).code(), Code::ResourceExhausted);
    }
}
