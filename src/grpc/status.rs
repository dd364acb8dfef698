//! The one place where errors become gRPC statuses, so handlers can use `?`.

use tonic::Status;

use crate::model::ValidationError;
use crate::runner::RunsError;
use crate::store::StoreError;

impl From<ValidationError> for Status {
    fn from(error: ValidationError) -> Self {
        Status::invalid_argument(error.to_string())
    }
}

impl From<StoreError> for Status {
    fn from(error: StoreError) -> Self {
        let message = error.to_string();
        match error {
            StoreError::DomainNotFound(_)
            | StoreError::PolicyNotFound { .. }
            | StoreError::RunNotFound(_) => Status::not_found(message),
            StoreError::DomainConflict(_)
            | StoreError::PolicyConflict { .. }
            | StoreError::PolicyRetracted { .. } => Status::already_exists(message),
            // The domain changed under a request validated against it.
            StoreError::InvalidSubmission(_) => Status::invalid_argument(message),
            StoreError::Corrupt(_) => Status::data_loss(message),
            StoreError::UnsupportedLayout { .. } | StoreError::Io(_) => Status::internal(message),
        }
    }
}

impl From<RunsError> for Status {
    fn from(error: RunsError) -> Self {
        match error {
            RunsError::Invalid(error) => error.into(),
            RunsError::Store(error) => error.into(),
            RunsError::Precondition(_) => Status::failed_precondition(error.to_string()),
            RunsError::RequestConflict(_) => Status::already_exists(error.to_string()),
            RunsError::ShuttingDown => Status::unavailable(error.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use tonic::Code;

    use super::*;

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
        ];
        for (error, code) in cases {
            assert_eq!(Status::from(error).code(), code);
        }
    }
}
