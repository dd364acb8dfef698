//! `action-priors experiment`: the paper's figures and the experiments beyond
//! it, written as CSV, SVG and PNG.

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::engine::domain::KeyScheme;
use crate::engine::experiment::{self, Figure, Settings};
use crate::engine::learner::{Exploration, ExplorationDraw, Schedule, TieBreak};

#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// fig2, fig3, fig4, fig6 or all (the paper's four), or, beyond the
    /// paper, demos (priors from demonstrations) or features (feature
    /// selection by prior entropy).
    pub figure: String,
    /// Directory for NAME.csv, NAME.svg and NAME.png (created if missing),
    /// and features_selection.csv for features.
    #[arg(long)]
    pub out: PathBuf,
    /// Independent runs per point [default: the paper's, per figure].
    #[arg(long)]
    pub runs: Option<usize>,
    /// Episodes per learning run (per task for fig3 and fig4).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Tasks behind the prior (training policies, or the lifelong sequence).
    #[arg(long)]
    pub tasks: Option<usize>,
    /// Components per task, 1 to 9.
    #[arg(long)]
    pub task_size: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// A reduced protocol that finishes `all` in under a minute.
    #[arg(long)]
    pub quick: bool,
    /// Epsilon schedule: VALUE, exp:START,DECAY[,FLOOR] or linear:START,END,EPISODES
    /// [default: from 0.9, reaching 1% of it halfway through].
    #[arg(long)]
    pub epsilon: Option<Schedule>,
    /// Learning-rate schedule, as for --epsilon [default: from 0.5, reaching 10% at the end].
    #[arg(long)]
    pub learning_rate: Option<Schedule>,
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f64,
    /// Steps after which an episode is cut.
    #[arg(long, default_value_t = crate::engine::learner::DEFAULT_STEP_CAP)]
    pub step_cap: u64,
    /// Initial Q values.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub initial_q: f64,
    /// alpha0 of learned and hand-made priors.
    #[arg(long, default_value_t = 1.0)]
    pub pseudocount: f64,
    /// Key of the fixed factory's learned priors: state or cell_flag.
    #[arg(long, default_value = "state")]
    pub key_scheme: KeyScheme,
    /// Greedy tie-break: uniform (the paper) or prior.
    #[arg(long, default_value = "uniform", value_parser = parse_tie_break)]
    pub tie_break: TieBreak,
    /// Exploratory draw: mean (fast) or dirichlet (theta ~ Dir, then a ~ theta).
    #[arg(long, default_value = "mean", value_parser = parse_draw)]
    pub draw: ExplorationDraw,
    /// How exploratory steps use the prior: paper (epsilon-QSAP), or beyond
    /// the paper parts joined by +: pooled, trust[:PATIENCE], lapse[:STEPS],
    /// fade[:STEPS], ties, shaped[:BETA] (initial Q shaped by the prior),
    /// backed[:EVIDENCE] (the lapse L (1 + e / EVIDENCE) at a state whose
    /// prior holds e counts beyond its smallest), race[:C] (each episode
    /// explores with the prior or uniformly as a bandit on their costs
    /// chooses, a prior episode turning uniform past C times the typical
    /// uniform episode's length);
    /// guarded[:PATIENCE] is pooled+trust, watchful[:STEPS] pooled+lapse,
    /// wary[:STEPS] pooled+fade+ties.
    #[arg(long, default_value = "paper")]
    pub exploration: Exploration,
}

fn parse_tie_break(s: &str) -> Result<TieBreak, String> {
    match s {
        "uniform" => Ok(TieBreak::Uniform),
        "prior" => Ok(TieBreak::Prior),
        _ => Err(format!("{s:?} is not uniform or prior")),
    }
}

fn parse_draw(s: &str) -> Result<ExplorationDraw, String> {
    match s {
        "mean" => Ok(ExplorationDraw::Mean),
        "dirichlet" => Ok(ExplorationDraw::Dirichlet),
        _ => Err(format!("{s:?} is not mean or dirichlet")),
    }
}

impl ExperimentArgs {
    fn figures(&self) -> Result<Vec<Figure>, String> {
        if self.figure == "all" {
            Ok(Figure::ALL.to_vec())
        } else {
            Ok(vec![self.figure.parse()?])
        }
    }

    fn settings(&self) -> Settings {
        Settings {
            runs: self.runs,
            episodes: self.episodes,
            prior_tasks: self.tasks,
            task_size: self.task_size,
            seed: self.seed,
            quick: self.quick,
            epsilon: self.epsilon,
            learning_rate: self.learning_rate,
            gamma: self.gamma,
            step_cap: self.step_cap,
            initial_q: self.initial_q,
            tie_break: self.tie_break,
            draw: self.draw,
            exploration: self.exploration,
            pseudocount: self.pseudocount,
            key_scheme: self.key_scheme,
        }
    }
}

/// Why the command did not run: bad arguments (nothing written) or a failure.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentCommandError {
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Failed(String),
}

pub fn run(args: ExperimentArgs) -> Result<(), ExperimentCommandError> {
    use ExperimentCommandError::{Failed, Usage};
    let figures = args.figures().map_err(Usage)?;
    let settings = args.settings();
    settings
        .validate(&figures)
        .map_err(|e| Usage(e.to_string()))?;
    if args.threads == Some(0) {
        return Err(Usage("--threads must be at least 1".into()));
    }
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Failed(format!("cannot start {threads} threads: {e}")))?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| Failed(format!("cannot create {}: {e}", args.out.display())))?;

    let total: u64 = figures
        .iter()
        .map(|&f| experiment::learning_runs(f, &settings.protocol(f).expect("validated above")))
        .sum();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} learning runs (eta {eta})",
        )
        .expect("the template is valid"),
    );
    let started = Instant::now();
    let names: Vec<&str> = figures.iter().map(|f| f.name()).collect();
    bar.set_prefix(names.join(","));
    let solved = crate::engine::run::SolvedTasks::new();
    // The figures at once, so that the cores left idle by the end of one
    // (its last long runs) work on the others.
    let figure_steps = pool.install(|| {
        figures
            .par_iter()
            .map(|&figure| {
                let data =
                    experiment::run_figure(figure, &settings, &pool, &solved, &|| bar.inc(1))
                        .map_err(|e| Failed(e.to_string()))?;
                data.write_all(&args.out)
                    .map_err(|e| Failed(format!("{}: {e}", figure.name())))?;
                Ok(data.steps)
            })
            .collect::<Result<Vec<u64>, ExperimentCommandError>>()
    })?;
    let steps: u64 = figure_steps.iter().sum();
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    eprintln!(
        "steps={steps} seconds={seconds:.3} steps_per_s={:.0}",
        steps as f64 / seconds
    );
    Ok(())
}
