//! `action-priors serve` as a child process on 127.0.0.1:0, and the address
//! it announces on its first line of stdout.

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, ChildStdout, Command, Stdio};

/// Starts `serve --listen 127.0.0.1:0 ARGS` without waiting for it; its
/// logs go to stderr only when TEST_LOG is set.
pub fn spawn<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Child {
    Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["serve", "--listen", "127.0.0.1:0"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(if std::env::var_os("TEST_LOG").is_some() {
            Stdio::inherit()
        } else {
            Stdio::null()
        })
        .spawn()
        .expect("the binary starts")
}

/// Blocks until the server whose stdout this is announces where it listens.
pub fn listening_addr(stdout: ChildStdout) -> SocketAddr {
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    line.trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}: did the server start?"))
        .parse()
        .unwrap()
}

/// [`spawn`], then [`listening_addr`].
pub fn serve<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> (Child, SocketAddr) {
    let mut server = spawn(args);
    let addr = listening_addr(server.stdout.take().expect("stdout is piped"));
    (server, addr)
}
