use std::process::ExitCode;

use action_priors::cli::{self, Cli, CliError};
use clap::Parser;

fn main() -> ExitCode {
    let outcome = match Cli::try_parse() {
        Ok(cli) => cli::run(cli),
        // --help and --version.
        Err(error) if !error.use_stderr() => error.print().map_err(CliError::Stdout),
        Err(error) => {
            eprintln!("{}", one_line(&error.to_string()));
            return ExitCode::from(2);
        }
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout has what it wanted (`| head`).
        Err(error) if error.is_closed_stdout() => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(error.exit_code())
        }
    }
}

/// Clap's message on one line, as every other argument error: its first
/// paragraph (which names what is wrong, e.g. each missing argument), without
/// the tips and usage after it.
fn one_line(rendered: &str) -> String {
    let first: Vec<&str> = rendered
        .lines()
        .take_while(|line| !line.trim().is_empty())
        .map(str::trim)
        .collect();
    if first.is_empty() {
        "error: invalid arguments".to_owned()
    } else {
        first.join(" ")
    }
}
