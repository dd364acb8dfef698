//! The backends the store's contract tests run against, and the macro that
//! runs each test once per backend.

/// A backend every contract test runs against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sled,
    Postgres,
}

/// Runs each named test (a `fn(Backend)`) once per backend, as
/// `on_sled::name` and `on_postgres::name`.
macro_rules! contract {
    ($($name:ident),* $(,)?) => {
        mod on_sled {
            $(#[test]
            fn $name() {
                super::$name(super::Backend::Sled)
            })*
        }
        mod on_postgres {
            $(#[test]
            fn $name() {
                super::$name(super::Backend::Postgres)
            })*
        }
    };
}
