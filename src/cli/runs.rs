//! `action-priors run start|watch|get|list|cancel`: learning runs on a server.

use std::io::IsTerminal;
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use super::{CliError, ServerArg, print_stdout};
use crate::client::Connection;
use crate::engine::experiment::plot;
use crate::engine::learner::Schedule;
use crate::engine::run::{Point, Series};
use crate::service::grpc::proto::runs_client::RunsClient;
use crate::service::grpc::proto::{
    self, CancelRunRequest, GetRunRequest, ListRunsRequest, Run, RunEvent, RunSpec, RunState,
    WatchRunRequest, task_choice,
};
use crate::service::grpc::{proto_schedule, run_record};

#[derive(Debug, clap::Subcommand)]
pub enum RunCommand {
    /// Start a run; prints its id.
    Start(Box<StartArgs>),
    /// Follow a run until it ends, with a progress bar on stderr when stdout
    /// is a terminal, else one line per progress event; prints its final
    /// state.
    Watch(IdArgs),
    /// Print a run's summary (or with --json its whole record), optionally
    /// drawing its curve.
    Get(GetArgs),
    /// One line per run: id, state, tasks, episodes done, steps.
    List(ServerOnly),
    /// Cancel a queued or running run; prints its state.
    Cancel(IdArgs),
}

#[derive(Debug, clap::Args)]
#[group(id = "task", required = true, multiple = false)]
pub struct StartArgs {
    /// fixed or modified.
    #[arg(long, default_value = "fixed", value_parser = parse_environment)]
    pub environment: proto::Environment,
    /// The task's components, 1 to 9, e.g. 1,4.
    #[arg(long, value_delimiter = ',', group = "task")]
    pub components: Vec<u32>,
    /// A random task of this many components, from the seed.
    #[arg(long, group = "task")]
    pub task_size: Option<u32>,
    /// uniform, expert, incorrect or domain:NAME:SCHEME (e.g. domain:factory:state).
    #[arg(long, default_value = "uniform", value_parser = parse_prior)]
    pub prior: proto::PriorChoice,
    /// The key scheme a lifelong run accumulates and --contribute-to writes
    /// by, when the prior is not a domain's [default: factory.state].
    #[arg(long)]
    pub key_scheme: Option<String>,
    #[arg(long)]
    pub episodes: u32,
    #[arg(long, default_value_t = 1)]
    pub repeats: u32,
    /// Tasks learned in sequence.
    #[arg(long, default_value_t = 1)]
    pub tasks: u32,
    /// Learn each task with the prior accumulated from the ones before.
    #[arg(long)]
    pub lifelong: bool,
    /// Epsilon schedule: VALUE, exp:START,DECAY[,FLOOR] or linear:START,END,EPISODES
    /// [default: from 0.9, reaching 1% of it halfway through].
    #[arg(long)]
    pub epsilon: Option<Schedule>,
    /// Learning-rate schedule, as for --epsilon [default: from 0.5, reaching 10% at the end].
    #[arg(long)]
    pub learning_rate: Option<Schedule>,
    /// [default: 0.99]
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Steps after which an episode is cut [default: 100000].
    #[arg(long)]
    pub step_cap: Option<u64>,
    /// paper (epsilon-QSAP), or beyond the paper trust, pooled, guarded, lapse, watchful, fade,
    /// wary, shaped, wary+shaped, wary+backed+shaped or boltzmann.
    #[arg(long, default_value = "paper", value_parser = parse_exploration)]
    pub exploration: proto::Exploration,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A domain into which each task's learned greedy policies are submitted.
    #[arg(long)]
    pub contribute_to: Option<String>,
    /// Makes a retried start return the same run.
    #[arg(long)]
    pub request_id: Option<String>,
    #[command(flatten)]
    pub server: ServerArg,
}

#[derive(Debug, clap::Args)]
pub struct IdArgs {
    pub id: String,
    #[command(flatten)]
    pub server: ServerArg,
}

#[derive(Debug, clap::Args)]
pub struct GetArgs {
    pub id: String,
    /// Draw the run's curve to this .svg or .png file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print the whole record as JSON, every point of its curves included.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub server: ServerArg,
}

#[derive(Debug, clap::Args)]
pub struct ServerOnly {
    #[command(flatten)]
    pub server: ServerArg,
}

fn parse_environment(s: &str) -> Result<proto::Environment, String> {
    match s {
        "fixed" => Ok(proto::Environment::Fixed),
        "modified" => Ok(proto::Environment::Modified),
        _ => Err(format!("{s:?} is not fixed or modified")),
    }
}

fn parse_exploration(s: &str) -> Result<proto::Exploration, String> {
    let name = s.to_uppercase().replace('+', "_");
    proto::Exploration::from_str_name(&format!("EXPLORATION_{name}"))
        .filter(|e| *e != proto::Exploration::Unspecified)
        .ok_or_else(|| {
            format!(
                "{s:?} is not paper, trust, pooled, guarded, lapse, watchful, fade, wary, shaped, \
                 wary+shaped, wary+backed+shaped or boltzmann"
            )
        })
}

fn parse_prior(s: &str) -> Result<proto::PriorChoice, String> {
    let (kind, domain, key_scheme) = match s.split(':').collect::<Vec<_>>().as_slice() {
        ["uniform"] => (proto::PriorKind::Uniform, "", ""),
        ["expert"] => (proto::PriorKind::Expert, "", ""),
        ["incorrect"] => (proto::PriorKind::Incorrect, "", ""),
        ["domain", name, scheme] => (proto::PriorKind::Stored, *name, *scheme),
        _ => {
            return Err(format!(
                "{s:?} is not uniform, expert, incorrect or domain:NAME:SCHEME"
            ));
        }
    };
    Ok(proto::PriorChoice {
        kind: kind.into(),
        domain: domain.into(),
        key_scheme: key_scheme.into(),
    })
}

impl StartArgs {
    fn spec(self: Box<Self>) -> RunSpec {
        let kind = match self.task_size {
            Some(size) => task_choice::Kind::RandomSize(size),
            None => task_choice::Kind::Components(proto::TaskComponents {
                components: self.components,
            }),
        };
        let mut prior = self.prior;
        if let Some(scheme) = self.key_scheme {
            prior.key_scheme = scheme;
        }
        RunSpec {
            environment: self.environment.into(),
            task: Some(proto::TaskChoice { kind: Some(kind) }),
            prior: Some(prior),
            episodes: self.episodes,
            repeats: self.repeats,
            tasks: self.tasks,
            lifelong: self.lifelong,
            learner: Some(proto::LearnerSettings {
                epsilon: self.epsilon.map(proto_schedule),
                learning_rate: self.learning_rate.map(proto_schedule),
                gamma: self.gamma,
                exploration: self.exploration.into(),
                ..Default::default()
            }),
            step_cap: self.step_cap,
            seed: self.seed,
            contribute_to: self.contribute_to.unwrap_or_default(),
            request_id: self.request_id.unwrap_or_default(),
            ..Default::default()
        }
    }
}

async fn client(server: &ServerArg) -> Result<RunsClient<Connection>, CliError> {
    Ok(RunsClient::new(server.connect().await?))
}

pub async fn run(command: RunCommand) -> Result<(), CliError> {
    match command {
        RunCommand::Start(args) => {
            let mut runs = client(&args.server).await?;
            let run = runs.start_run(args.spec()).await?.into_inner();
            print_stdout(format_args!("{}\n", run.id))?;
        }
        RunCommand::Watch(args) => {
            let mut runs = client(&args.server).await?;
            let state = watch(&mut runs, args.id).await?;
            print_stdout(format_args!("{}\n", state_name(state)))?;
            if state == RunState::Failed {
                return Err(CliError::Run("the run failed".into()));
            }
        }
        RunCommand::Get(args) => {
            let mut runs = client(&args.server).await?;
            let request = GetRunRequest { id: args.id };
            let run = runs.get_run(request).await?.into_inner();
            if let Some(path) = &args.plot {
                draw(&run, path)?;
            }
            if args.json {
                print_stdout(format_args!("{}\n", record_json(run)?))?;
            } else {
                print_stdout(format_args!("{}", summary(&run)))?;
            }
        }
        RunCommand::List(args) => {
            let mut runs = client(&args.server).await?;
            for run in runs.list_runs(ListRunsRequest {}).await?.into_inner().runs {
                let episodes: usize = run.tasks.iter().map(|t| t.points.len()).sum();
                print_stdout(format_args!(
                    "{} {} tasks={} episodes={} steps={}\n",
                    run.id,
                    state_name(run.state()),
                    run.tasks.len(),
                    episodes,
                    run.steps
                ))?;
            }
        }
        RunCommand::Cancel(args) => {
            let mut runs = client(&args.server).await?;
            let run = runs
                .cancel_run(CancelRunRequest { id: args.id })
                .await?
                .into_inner();
            print_stdout(format_args!("{}\n", state_name(run.state())))?;
        }
    }
    Ok(())
}

/// A run state as a person reads it: its proto name without the prefix.
fn state_name(state: RunState) -> String {
    lower_name(state.as_str_name(), "RUN_STATE_")
}

/// The run's record as JSON, its components numbered 1 to 9 as they are
/// given: the record keeps the engine's 0-based indices.
fn record_json(run: Run) -> Result<String, CliError> {
    let record = run_record(run).map_err(|e| CliError::Run(e.to_string()))?;
    let mut json = serde_json::to_value(&record).map_err(|e| CliError::Run(e.to_string()))?;
    let from_one = |components: &mut serde_json::Value| {
        for c in components.as_array_mut().into_iter().flatten() {
            if let Some(index) = c.as_u64() {
                *c = (index + 1).into();
            }
        }
    };
    if let Some(task) = json.pointer_mut("/definition/spec/task/Components") {
        from_one(task);
    }
    if let Some(tasks) = json.pointer_mut("/tasks").and_then(|t| t.as_array_mut()) {
        for task in tasks {
            for repeat in task["components"].as_array_mut().into_iter().flatten() {
                from_one(repeat);
            }
        }
    }
    serde_json::to_string_pretty(&json).map_err(|e| CliError::Run(e.to_string()))
}

/// A few lines a person reads first: state, spec, each task's last return,
/// steps, time, error.
fn summary(run: &Run) -> String {
    let spec = run.spec.clone().unwrap_or_default();
    let mut lines = vec![
        format!("run {}: {}", run.id, state_name(run.state())),
        format!("spec: {}", describe_spec(&spec)),
    ];
    for (n, task) in (1..).zip(&run.tasks) {
        let mut line = format!("task {n}");
        let mut tasks: Vec<String> = task.components.iter().map(components_text).collect();
        tasks.dedup();
        match tasks.as_slice() {
            [] => {}
            [one] => line += &format!(": components {one}"),
            many => line += &format!(": components {}", many.join(" / ")),
        }
        if let Some(last) = task.points.last() {
            line += &format!(
                "; return {:.2} ± {:.2} at episode {}",
                last.mean, last.std, last.episode
            );
        }
        if let Some(optimal) = task.optimal_return {
            line += &format!("; optimal {optimal:.2}");
        }
        lines.push(line);
    }
    lines.push(format!("steps: {}", run.steps));
    if let (Some(started), Some(finished)) = (&run.started, &run.finished) {
        let seconds = (finished.seconds - started.seconds) as f64
            + f64::from(finished.nanos - started.nanos) * 1e-9;
        lines.push(format!("ran for {seconds:.1} s"));
    }
    if !run.error.is_empty() {
        lines.push(format!("error: {}", run.error));
    }
    lines.iter().map(|line| format!("{line}\n")).collect()
}

fn components_text(task: &proto::TaskComponents) -> String {
    let numbers: Vec<String> = task.components.iter().map(u32::to_string).collect();
    numbers.join(",")
}

/// A spec in the words of `run start`'s flags.
fn describe_spec(spec: &RunSpec) -> String {
    let task = match spec.task.as_ref().and_then(|t| t.kind.as_ref()) {
        Some(task_choice::Kind::Components(task)) => {
            format!("components {}", components_text(task))
        }
        Some(task_choice::Kind::RandomSize(size)) => format!("random tasks of {size} components"),
        None => "no task".into(),
    };
    let prior = spec.prior.clone().unwrap_or_default();
    let prior = match prior.kind() {
        proto::PriorKind::Stored => format!("domain:{}:{}", prior.domain, prior.key_scheme),
        kind => lower_name(kind.as_str_name(), "PRIOR_KIND_"),
    };
    let exploration = spec
        .learner
        .as_ref()
        .map_or(proto::Exploration::Unspecified, |l| l.exploration());
    let exploration = match exploration {
        proto::Exploration::Unspecified => "paper".to_owned(),
        e => lower_name(e.as_str_name(), "EXPLORATION_").replace('_', "+"),
    };
    let mut text = format!(
        "{} factory, {task}, prior {prior}, exploration {exploration}, {} episodes x {} repeats, \
         {} task(s){}, seed {}",
        lower_name(spec.environment().as_str_name(), "ENVIRONMENT_"),
        spec.episodes,
        spec.repeats,
        spec.tasks.max(1),
        if spec.lifelong { " lifelong" } else { "" },
        spec.seed
    );
    if !spec.contribute_to.is_empty() {
        text += &format!(", contributing to {}", spec.contribute_to);
    }
    text
}

/// A proto enum value's name without its prefix, in lowercase.
fn lower_name(name: &str, prefix: &str) -> String {
    name.strip_prefix(prefix).unwrap_or(name).to_lowercase()
}

/// One progress event as a line: the state, the task and episode reached,
/// the last return, the steps.
fn event_line(event: &RunEvent, episodes: u32, tasks: u32) -> String {
    match event.state() {
        RunState::Queued => format!("queued at position {}", event.queue_position),
        state => format!(
            "{} task {}/{} episode {}/{episodes} return {:.2} ± {:.2} steps {} ({:.0} steps/s)",
            state_name(state),
            event.task + 1,
            tasks.max(1),
            event.episode,
            event.mean_return,
            event.std_return,
            event.steps,
            event.steps_per_second
        ),
    }
}

/// Follows a run, with a progress bar over all its episodes on a terminal
/// and a line per event otherwise; returns its final state.
async fn watch(runs: &mut RunsClient<Connection>, id: String) -> Result<RunState, CliError> {
    let run = runs
        .get_run(GetRunRequest { id: id.clone() })
        .await?
        .into_inner();
    let mut state = run.state();
    let spec = run.spec.unwrap_or_default();
    let episodes = u64::from(spec.episodes);
    let bar = ProgressBar::new(episodes * u64::from(spec.tasks.max(1)));
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} episodes {msg} (eta {eta})",
        )
        .expect("the template is valid"),
    );
    bar.set_prefix(id.clone());
    let lines = !std::io::stdout().is_terminal();
    if lines {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut events = runs.watch_run(WatchRunRequest { id }).await?.into_inner();
    while let Some(event) = events.message().await? {
        state = event.state();
        if lines {
            print_stdout(format_args!(
                "{}\n",
                event_line(&event, spec.episodes, spec.tasks)
            ))?;
        }
        bar.set_position(u64::from(event.task) * episodes + u64::from(event.episode));
        bar.set_message(match state {
            RunState::Queued => format!("queued at {}", event.queue_position),
            _ => format!(
                "return {:.1} ± {:.1}, {:.0} steps/s",
                event.mean_return, event.std_return, event.steps_per_second
            ),
        });
    }
    bar.finish_and_clear();
    Ok(state)
}

/// The run's curves (one per task) and, for one task, its optimal return,
/// drawn as the experiments draw theirs.
fn draw(run: &Run, path: &std::path::Path) -> Result<(), CliError> {
    let points = |task: &proto::TaskCurve| -> Vec<Point> {
        task.points
            .iter()
            .map(|p| Point {
                x: p.episode as usize,
                mean: p.mean,
                std: p.std,
                runs: run.spec.as_ref().map_or(1, |s| s.repeats as usize),
            })
            .collect()
    };
    let mut series: Vec<Series> = run
        .tasks
        .iter()
        .enumerate()
        .map(|(n, task)| Series {
            method: format!("task {}", n + 1),
            points: points(task),
        })
        .collect();
    if let [
        task @ proto::TaskCurve {
            optimal_return: Some(optimal),
            ..
        },
    ] = run.tasks.as_slice()
    {
        let optimal = *optimal;
        let mut line = points(task);
        for point in &mut line {
            (point.mean, point.std) = (optimal, 0.0);
        }
        series.push(Series {
            method: "optimal".into(),
            points: line,
        });
    }
    let title = format!("Run {}: mean return over repeats", run.id);
    plot::draw_curves(&title, "episode", true, &series, path)
        .map_err(|e| CliError::Run(format!("{}: {e}", path.display())))
}
