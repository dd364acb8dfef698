use std::process::ExitCode;

use action_priors::cli::experiment::{self, ExperimentArgs, ExperimentCommandError};
use clap::Parser;

#[derive(Parser)]
enum Cli {
    Experiment(ExperimentArgs),
}

fn main() -> ExitCode {
    let Cli::Experiment(args) = Cli::parse();
    match experiment::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ ExperimentCommandError::Usage(_)) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
