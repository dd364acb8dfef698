//! A fresh PostgreSQL database per test, created on the server whose URL is
//! in `ACTION_PRIORS_TEST_DATABASE_URL` and dropped when the test ends.

use std::sync::atomic::{AtomicU64, Ordering};

use sqlx::Connection;

pub const URL_VARIABLE: &str = "ACTION_PRIORS_TEST_DATABASE_URL";

/// Whether the PostgreSQL tests can run. Without a server they must not in
/// CI (`CI=true`): this panics there; elsewhere it says how to start one and
/// returns false, and the test passes untested.
pub fn configured() -> bool {
    if std::env::var_os(URL_VARIABLE).is_some() {
        return true;
    }
    let how = format!(
        "{URL_VARIABLE} is not set: start a throwaway server with \
         `eval \"$(scripts/postgres-test-server start)\"` (stop it with \
         `scripts/postgres-test-server stop`)"
    );
    if std::env::var("CI").is_ok_and(|ci| ci == "true") {
        panic!("CI must run the PostgreSQL tests, but {how}");
    }
    eprintln!("skipping a PostgreSQL test: {how}");
    false
}

pub struct TestDatabase {
    /// The new database's URL.
    pub url: String,
    server: String,
    name: String,
}

impl TestDatabase {
    /// A new empty database; panics unless [`configured`].
    pub fn create() -> TestDatabase {
        let server = std::env::var(URL_VARIABLE).expect("a PostgreSQL server is configured");
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let name = format!(
            "action_priors_test_{}_{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        if let Err(e) = execute(&server, format!("CREATE DATABASE {name}")) {
            panic!("cannot create a test database on {URL_VARIABLE}: {e}");
        }
        TestDatabase {
            url: with_database(&server, &name),
            server,
            name,
        }
    }
}

impl TestDatabase {
    /// Runs `sql` (one or more statements) in this database.
    pub fn execute(&self, sql: &str) {
        if let Err(e) = execute(&self.url, sql.to_owned()) {
            panic!("{e}");
        }
    }
}

impl Drop for TestDatabase {
    fn drop(&mut self) {
        // FORCE: a server under test may still hold connections. Best
        // effort: the whole cluster is thrown away after the tests.
        let _ = execute(
            &self.server,
            format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name),
        );
    }
}

/// `url` with its database replaced by `name`.
fn with_database(url: &str, name: &str) -> String {
    let host_start = url.find("://").map_or(0, |i| i + 3);
    let (base, query) = match url.find('?') {
        Some(q) => (&url[..q], &url[q..]),
        None => (url, ""),
    };
    let base = match base[host_start..].find('/') {
        Some(slash) => &base[..host_start + slash],
        None => base,
    };
    format!("{base}/{name}{query}")
}

/// Runs one statement on the server, off any runtime the caller is in.
fn execute(url: &str, sql: String) -> Result<(), String> {
    let url = url.to_owned();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| e.to_string())?;
        runtime.block_on(async {
            let mut conn = sqlx::PgConnection::connect(&url)
                .await
                .map_err(|e| e.to_string())?;
            sqlx::raw_sql(&sql)
                .execute(&mut conn)
                .await
                .map_err(|e| format!("{sql}: {e}"))?;
            Ok(())
        })
    })
    .join()
    .map_err(|_| "the statement's thread panicked".to_owned())?
}
