//! The one place where errors become gRPC statuses, so handlers can use `?`.

use tonic::Status;

use crate::auth::AuthError;
use crate::limits::LimitError;
use crate::model::ValidationError;
use crate::store::StoreError;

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
        Status::resource_exhausted(error.to_string())
    }
}

impl From<ValidationError> for Status {
    fn from(error: ValidationError) -> Self {
        Status::invalid_argument(error.to_string())
    }
}

impl From<StoreError> for Status {
    fn from(error: StoreError) -> Self {
        let message = error.to_string();
        match error {
            StoreError::DomainNotFound(_) | StoreError::PolicyNotFound { .. } => {
                Status::not_found(message)
            }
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
            scope: crate::auth::Scope::Write,
            target: "domain \"a\"".into(),
        };
        assert_eq!(Status::from(denied).code(), Code::PermissionDenied);
        let status = Status::from(LimitError::KeysPerRequest { count: 3, limit: 2 });
        assert_eq!(status.code(), Code::ResourceExhausted);
        assert!(status.message().contains("--max-keys-per-request"));
    }
}
