//! A fresh PostgreSQL database per test, dropped when the test ends, on the
//! server whose URL is in `ACTION_PRIORS_TEST_DATABASE_URL` or else on a
//! throwaway cluster that the test process starts once, on first use, and a
//! watchdog removes when the process exits, however it ends.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use sqlx::Connection;

pub const URL_VARIABLE: &str = "ACTION_PRIORS_TEST_DATABASE_URL";

/// The server the tests create their databases on.
fn server_url() -> &'static str {
    static SERVER: OnceLock<String> = OnceLock::new();
    SERVER.get_or_init(|| std::env::var(URL_VARIABLE).unwrap_or_else(|_| start_cluster()))
}

/// The directory holding `initdb` and `pg_ctl`: on PATH, or the newest
/// PostgreSQL's under /usr/lib/postgresql.
fn postgres_bin_dir() -> PathBuf {
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|path| std::env::split_paths(&path).collect::<Vec<_>>())
        .find(|dir| dir.join("initdb").is_file() && dir.join("pg_ctl").is_file());
    let packaged = || {
        let mut dirs: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
            .into_iter()
            .flatten()
            .filter_map(|entry| {
                let entry = entry.ok()?;
                let version = entry.file_name().to_str()?.parse().ok()?;
                let bin = entry.path().join("bin");
                bin.join("initdb").is_file().then_some((version, bin))
            })
            .collect();
        dirs.sort();
        dirs.pop().map(|(_, bin)| bin)
    };
    on_path.or_else(packaged).unwrap_or_else(|| {
        panic!(
            "the PostgreSQL tests need PostgreSQL's server binaries (initdb, pg_ctl), on PATH \
             or in /usr/lib/postgresql/*/bin: install them (`apt-get install postgresql-15`), \
             or set {URL_VARIABLE} to the URL of a server the tests may create databases on"
        )
    })
}

/// Starts a cluster in a temporary directory on a free loopback port, with
/// trust authentication (never for real data), and a watchdog that stops it
/// and removes the directory once this process is gone; returns its URL.
fn start_cluster() -> String {
    let bin = postgres_bin_dir();
    let dir = tempfile::Builder::new()
        .prefix("action-priors-postgres.")
        .tempdir()
        .expect("a temporary directory")
        .keep();
    let (data, socket) = (dir.join("data"), dir.join("socket"));
    for made in [&data, &socket] {
        std::fs::create_dir(made).unwrap();
    }
    // PostgreSQL refuses to run as root: then the cluster runs as `postgres`.
    let as_root = run_output(Command::new("id").arg("-u")).trim() == "0";
    if as_root {
        run_output(Command::new("chmod").arg("755").arg(&dir));
        run_output(
            Command::new("chown")
                .arg("postgres")
                .arg(&data)
                .arg(&socket),
        );
    }
    let as_owner = |program: &str| {
        let program = bin.join(program);
        let mut command = if as_root {
            let mut runuser = Command::new("runuser");
            runuser.args(["-u", "postgres", "--"]).arg(program);
            runuser
        } else {
            Command::new(program)
        };
        // Out of the test's process group: an interrupt of the tests leaves
        // the cluster to the watchdog's orderly stop.
        std::os::unix::process::CommandExt::process_group(&mut command, 0);
        command
    };
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .expect("a free loopback port")
        .port();

    let mut watchdog = as_owner("pg_ctl");
    watchdog
        .args(["--mode", "immediate", "stop", "--pgdata"])
        .arg(&data);
    spawn_watchdog(&dir, &watchdog);

    run_output(
        as_owner("initdb")
            .arg("--pgdata")
            .arg(&data)
            .args([
                "--username",
                "postgres",
                "--auth",
                "trust",
                "--encoding",
                "UTF8",
            ])
            .arg("--no-instructions"),
    );
    // Each test's server keeps a small pool, and tests run in parallel.
    let options = format!(
        "-c listen_addresses=127.0.0.1 -c port={port} -c unix_socket_directories={} \
         -c max_connections=400",
        socket.display()
    );
    run_output(
        as_owner("pg_ctl")
            .arg("--pgdata")
            .arg(&data)
            .arg("--log")
            .arg(data.join("server.log"))
            .args(["--options", &options, "--wait", "start"]),
    );
    format!("postgres://postgres@127.0.0.1:{port}/postgres")
}

/// A shell, in a session of its own and holding none of the test's output,
/// that waits for this process to end, then runs `stop` and removes `dir`.
#[expect(
    clippy::zombie_processes,
    reason = "the watchdog outlives this process, which must not wait for it"
)]
fn spawn_watchdog(dir: &Path, stop: &Command) {
    let quoted =
        |arg: &std::ffi::OsStr| format!("'{}'", arg.to_string_lossy().replace('\'', "'\\''"));
    let stop: Vec<String> = std::iter::once(stop.get_program())
        .chain(stop.get_args())
        .map(quoted)
        .collect();
    let script = format!(
        "while kill -0 {pid} 2>/dev/null; do sleep 1; done; {stop} >/dev/null 2>&1; rm -rf {dir}",
        pid = std::process::id(),
        stop = stop.join(" "),
        dir = quoted(dir.as_os_str()),
    );
    // A session of its own: whatever ends the tests' session or process
    // group (an interrupt, a runner stopping the job) leaves it running.
    Command::new("setsid")
        .args(["sh", "-c", &script])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the watchdog starts (setsid, from util-linux)");
}

/// Runs `command` to its end and returns its stdout; panics with its output
/// when it fails.
fn run_output(command: &mut Command) -> String {
    let output = command
        .output()
        .unwrap_or_else(|e| panic!("cannot run {command:?}: {e}"));
    assert!(
        output.status.success(),
        "{command:?} failed:\n{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

pub struct TestDatabase {
    /// The new database's URL.
    pub url: String,
    server: String,
    name: String,
}

impl TestDatabase {
    /// A new empty database.
    pub fn create() -> TestDatabase {
        let server = server_url().to_owned();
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
        // effort: a throwaway cluster goes with the test process.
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
