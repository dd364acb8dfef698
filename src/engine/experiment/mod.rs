//! The paper's experiments (Figures 2, 3, 4 and 6), reproduced on the factory
//! domains, and experiments beyond it (`demos`: priors from
//! demonstrations; `features`: observation features chosen by prior
//! entropy): protocols, parallel independent runs, aggregated curves, and
//! the CSV and plots they are written to.
//!
//! Every run's randomness comes from a seed derived from the experiment seed,
//! the figure, the run and the purpose, so results do not depend on the
//! number of threads or the order in which runs finish.

pub mod demos;
mod features;
mod figures;
pub mod plot;

use std::io::Write;
use std::path::Path;

use crate::engine::domain::{KeyScheme, N_COMPONENTS};
use crate::engine::learner::{Exploration, ExplorationDraw, LearnerConfig, Schedule, TieBreak};
use crate::engine::prior::{FeatureAnalysis, PSEUDOCOUNT_RANGE};
use crate::engine::run::{Series, SolvedTasks};

/// A figure of the paper, or an experiment beyond it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Figure {
    Fig2,
    Fig3,
    Fig4,
    Fig6,
    /// Figure 6 with features chosen by prior entropy (the journal version).
    Features,
    /// Priors from demonstrations on Figure 2's protocol (issue 14).
    Demos,
}

impl Figure {
    /// The paper's figures: what `experiment all` runs.
    pub const ALL: [Figure; 4] = [Figure::Fig2, Figure::Fig3, Figure::Fig4, Figure::Fig6];
    /// The experiments beyond the paper, run only by name.
    pub const BEYOND: [Figure; 2] = [Figure::Demos, Figure::Features];

    pub fn name(self) -> &'static str {
        match self {
            Figure::Fig2 => "fig2",
            Figure::Fig3 => "fig3",
            Figure::Fig4 => "fig4",
            Figure::Fig6 => "fig6",
            Figure::Features => "features",
            Figure::Demos => "demos",
        }
    }

    /// The methods compared, in the order of the CSV and the legend.
    pub fn methods(self) -> &'static [&'static str] {
        match self {
            Figure::Fig2 => &["uniform", "learned", "expert", "incorrect"],
            Figure::Fig3 | Figure::Fig4 => &["uniform", "prior", "optimal"],
            Figure::Fig6 => &["uniform", "state", "phi1", "phi2", "phi3", "phi4"],
            Figure::Features => &["uniform", "phi3", "selected", "rich"],
            // One demonstration method per entry of `demos::NOISE_LEVELS`.
            Figure::Demos => &[
                "uniform", "policies", "demos0", "demos0.1", "demos0.3", "demos0.5",
            ],
        }
    }

    /// Whether x is the episode (else the number of prior tasks).
    pub fn x_is_episode(self) -> bool {
        matches!(
            self,
            Figure::Fig2 | Figure::Fig6 | Figure::Features | Figure::Demos
        )
    }

    /// The paper's protocol (docs/factory.md), or the reduced one of `--quick`.
    pub fn protocol(self, quick: bool) -> Protocol {
        let (runs, episodes, prior_tasks, task_size) = match (self, quick) {
            (Figure::Fig2, false) => (15, 10_000, 35, 4),
            (Figure::Fig3, false) => (10, 1_000, 40, 1),
            (Figure::Fig4, false) => (10, 1_000, 40, 4),
            (Figure::Fig6 | Figure::Features, false) => (10, 10_000, 80, 4),
            (Figure::Fig2, true) => (6, 300, 35, 4),
            (Figure::Fig3, true) => (3, 100, 8, 1),
            (Figure::Fig4, true) => (3, 100, 8, 4),
            (Figure::Fig6 | Figure::Features, true) => (3, 300, 20, 4),
            // Figure 2's protocol with 40 training tasks, as issue 14 asks.
            (Figure::Demos, false) => (15, 10_000, 40, 4),
            (Figure::Demos, true) => (3, 300, 40, 4),
        };
        Protocol {
            runs,
            episodes,
            prior_tasks,
            task_size,
        }
    }
}

impl std::str::FromStr for Figure {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Figure::ALL
            .into_iter()
            .chain(Figure::BEYOND)
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                format!("unknown figure {s:?} (fig2, fig3, fig4, fig6, all, demos or features)")
            })
    }
}

/// How many runs, episodes and tasks a figure uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Protocol {
    /// Independent runs averaged per point.
    pub runs: usize,
    /// Episodes per learning run (per task for Figures 3 and 4).
    pub episodes: usize,
    /// Tasks behind the prior: training policies (Figures 2 and 6), or the
    /// length of the task sequence (Figures 3 and 4).
    pub prior_tasks: usize,
    /// Components per task.
    pub task_size: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentError {
    #[error("--runs must be at least 1")]
    ZeroRuns,
    #[error("--episodes must be at least 1")]
    ZeroEpisodes,
    #[error("--tasks must be at least 1")]
    ZeroTasks,
    #[error("--task-size must lie in 1..={N_COMPONENTS}, got {0}")]
    TaskSize(usize),
    #[error(
        "--pseudocount must be from {lo} to {hi}, got {0}",
        lo = PSEUDOCOUNT_RANGE.start(),
        hi = PSEUDOCOUNT_RANGE.end()
    )]
    Pseudocount(f64),
    #[error(
        "--key-scheme must be state or cell_flag for the fixed factory's state priors, got {0}"
    )]
    KeyScheme(&'static str),
    #[error("{0}")]
    Learner(#[from] crate::engine::learner::LearnerError),
}

/// Everything a figure's run may override, with the paper's defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub runs: Option<usize>,
    pub episodes: Option<usize>,
    pub prior_tasks: Option<usize>,
    pub task_size: Option<usize>,
    pub seed: u64,
    pub quick: bool,
    pub epsilon: Option<Schedule>,
    pub learning_rate: Option<Schedule>,
    pub gamma: f64,
    pub step_cap: u64,
    pub initial_q: f64,
    pub tie_break: TieBreak,
    pub draw: ExplorationDraw,
    /// The paper's epsilon-QSAP, or guarded exploration (beyond the paper).
    pub exploration: Exploration,
    /// alpha0 of learned and hand-made priors.
    pub pseudocount: f64,
    /// The key of the fixed factory's learned priors (Figures 2 to 4).
    pub key_scheme: KeyScheme,
}

impl Default for Settings {
    fn default() -> Self {
        let paper = LearnerConfig::paper(1);
        Settings {
            runs: None,
            episodes: None,
            prior_tasks: None,
            task_size: None,
            seed: 1,
            quick: false,
            epsilon: None,
            learning_rate: None,
            gamma: paper.gamma,
            step_cap: paper.step_cap,
            initial_q: paper.initial_q,
            tie_break: paper.tie_break,
            draw: paper.draw,
            exploration: paper.exploration,
            pseudocount: 1.0,
            key_scheme: KeyScheme::State,
        }
    }
}

impl Settings {
    /// The figure's protocol with the overrides applied, checked.
    pub fn protocol(&self, figure: Figure) -> Result<Protocol, ExperimentError> {
        let base = figure.protocol(self.quick);
        let protocol = Protocol {
            runs: self.runs.unwrap_or(base.runs),
            episodes: self.episodes.unwrap_or(base.episodes),
            prior_tasks: self.prior_tasks.unwrap_or(base.prior_tasks),
            task_size: self.task_size.unwrap_or(base.task_size),
        };
        if protocol.runs == 0 {
            return Err(ExperimentError::ZeroRuns);
        }
        if protocol.episodes == 0 {
            return Err(ExperimentError::ZeroEpisodes);
        }
        if protocol.prior_tasks == 0 {
            return Err(ExperimentError::ZeroTasks);
        }
        if !(1..=N_COMPONENTS).contains(&protocol.task_size) {
            return Err(ExperimentError::TaskSize(protocol.task_size));
        }
        Ok(protocol)
    }

    /// The learner of every run of a figure.
    pub fn learner(&self, episodes: usize) -> Result<LearnerConfig, ExperimentError> {
        let paper = LearnerConfig::paper(episodes);
        let config = LearnerConfig {
            episodes,
            epsilon: self.epsilon.unwrap_or(paper.epsilon),
            learning_rate: self.learning_rate.unwrap_or(paper.learning_rate),
            gamma: self.gamma,
            step_cap: self.step_cap,
            initial_q: self.initial_q,
            tie_break: self.tie_break,
            draw: self.draw,
            exploration: self.exploration,
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks everything a run of `figures` depends on, before any work.
    pub fn validate(&self, figures: &[Figure]) -> Result<(), ExperimentError> {
        if !PSEUDOCOUNT_RANGE.contains(&self.pseudocount) {
            return Err(ExperimentError::Pseudocount(self.pseudocount));
        }
        if !matches!(self.key_scheme, KeyScheme::State | KeyScheme::CellFlag) {
            return Err(ExperimentError::KeyScheme(self.key_scheme.name()));
        }
        for &figure in figures {
            let protocol = self.protocol(figure)?;
            self.learner(protocol.episodes)?;
        }
        Ok(())
    }
}

/// A figure's aggregated curves, and the environment steps it took.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureData {
    pub figure: Figure,
    pub protocol: Protocol,
    pub series: Vec<Series>,
    pub steps: u64,
    /// The features experiment's analysis of its candidate features.
    pub selection: Option<Selection>,
}

/// Named features and their analysis.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    pub names: Vec<&'static str>,
    pub analysis: FeatureAnalysis,
}

impl Selection {
    /// `feature,entropy_without,delta,kept,entropy,threshold`, one row per
    /// feature (the last two the same in every row).
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "feature,entropy_without,delta,kept,entropy,threshold")?;
        let a = &self.analysis;
        for (name, f) in self.names.iter().zip(&a.features) {
            writeln!(
                out,
                "{name},{},{},{},{},{}",
                f.entropy_without, f.delta, f.kept, a.entropy, a.threshold
            )?;
        }
        Ok(())
    }
}

impl FigureData {
    pub fn series(&self, method: &str) -> Option<&Series> {
        self.series.iter().find(|s| s.method == method)
    }

    /// `method,x,mean,std,runs`, one row per method and point.
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "method,x,mean,std,runs")?;
        for series in &self.series {
            for p in &series.points {
                writeln!(
                    out,
                    "{},{},{},{},{}",
                    series.method, p.x, p.mean, p.std, p.runs
                )?;
            }
        }
        Ok(())
    }

    /// Writes `figN.csv`, `figN.svg` and `figN.png` into `dir`, and the
    /// analysis of a selection as `figN_selection.csv`.
    pub fn write_all(&self, dir: &Path) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let name = self.figure.name();
        let create = |file: String| -> std::io::Result<_> {
            Ok(std::io::BufWriter::new(std::fs::File::create(
                dir.join(file),
            )?))
        };
        let mut csv = create(format!("{name}.csv"))?;
        self.write_csv(&mut csv)?;
        csv.flush()?;
        if let Some(selection) = &self.selection {
            let mut csv = create(format!("{name}_selection.csv"))?;
            selection.write_csv(&mut csv)?;
            csv.flush()?;
        }
        plot::draw(self, &dir.join(format!("{name}.svg")))?;
        plot::draw(self, &dir.join(format!("{name}.png")))?;
        Ok(())
    }
}

/// Runs one figure on `pool`, calling `on_learning_run` after each learning
/// run; `solved` keeps the tasks it solves for the figures that follow.
pub fn run_figure(
    figure: Figure,
    settings: &Settings,
    pool: &rayon::ThreadPool,
    solved: &SolvedTasks,
    on_learning_run: &(dyn Fn() + Sync),
) -> Result<FigureData, ExperimentError> {
    settings.validate(&[figure])?;
    let protocol = settings.protocol(figure)?;
    let learner = settings.learner(protocol.episodes)?;
    let context = figures::Context {
        figure,
        protocol,
        learner,
        settings,
        on_learning_run,
        solved,
    };
    Ok(pool.install(|| match figure {
        Figure::Fig2 => figures::fig2(&context),
        Figure::Fig3 | Figure::Fig4 => figures::lifelong(&context),
        Figure::Fig6 => figures::fig6(&context),
        Figure::Features => features::features(&context),
        Figure::Demos => demos::demos(&context),
    }))
}

/// The number of learning runs a figure makes (for a progress bar).
pub fn learning_runs(figure: Figure, protocol: &Protocol) -> u64 {
    let methods = figure.methods().len() as u64;
    match figure {
        Figure::Fig2 | Figure::Fig6 | Figure::Features | Figure::Demos => {
            protocol.runs as u64 * methods
        }
        // "optimal" is solved, not learned.
        Figure::Fig3 | Figure::Fig4 => {
            protocol.runs as u64 * (methods - 1) * (protocol.prior_tasks as u64 + 1)
        }
    }
}
