//! The schema's migrations (`migrations/postgres/`), embedded in the binary
//! and applied by sqlx's migrator under its advisory lock.

use std::borrow::Cow;
use std::future::Future;
use std::pin::Pin;

use sqlx::PgPool;
use sqlx::error::BoxDynError;
use sqlx::migrate::{MigrateError, Migration, MigrationSource, MigrationType, Migrator};

use crate::service::store::StoreError;

/// (version, description, SQL), in order.
const MIGRATIONS: [(i64, &str, &str); 5] = [
    (
        1,
        "initial",
        include_str!("../../../../migrations/postgres/0001_initial.sql"),
    ),
    (
        2,
        "run queue",
        include_str!("../../../../migrations/postgres/0002_run_queue.sql"),
    ),
    (
        3,
        "evidence fillfactor",
        include_str!("../../../../migrations/postgres/0003_evidence_fillfactor.sql"),
    ),
    (
        4,
        "contributions lz4",
        include_str!("../../../../migrations/postgres/0004_contributions_lz4.sql"),
    ),
    (
        5,
        "domain key width",
        include_str!("../../../../migrations/postgres/0005_domain_key_width.sql"),
    ),
];

/// The newest schema this build knows: the last migration's version.
pub const SCHEMA_VERSION: u32 = MIGRATIONS[MIGRATIONS.len() - 1].0 as u32;

#[derive(Debug)]
struct Embedded;

impl MigrationSource<'static> for Embedded {
    fn resolve(
        self,
    ) -> Pin<Box<dyn Future<Output = Result<Vec<Migration>, BoxDynError>> + Send + 'static>> {
        Box::pin(async {
            Ok(MIGRATIONS
                .iter()
                .map(|&(version, description, sql)| {
                    Migration::new(
                        version,
                        Cow::Borrowed(description),
                        MigrationType::Simple,
                        Cow::Borrowed(sql),
                        false,
                    )
                })
                .collect())
        })
    }
}

/// Brings the database to [`SCHEMA_VERSION`], refusing one that holds a
/// migration this build does not know.
pub(super) async fn migrate(pool: &PgPool) -> Result<(), StoreError> {
    let migrator = Migrator::new(Embedded)
        .await
        .map_err(|e| StoreError::Io(format!("cannot read the migrations: {e}")))?;
    migrator.run(pool).await.map_err(|e| match e {
        MigrateError::VersionMissing(found) => StoreError::UnsupportedLayout {
            found: u32::try_from(found).unwrap_or(u32::MAX),
            supported: SCHEMA_VERSION,
        },
        other => StoreError::Io(format!("cannot migrate the database schema: {other}")),
    })
}
