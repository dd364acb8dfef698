//! Learning runs as the service keeps them: what a client asked for, and the
//! record of what became of it (state, curve, timings), stored as JSON.

use serde::{Deserialize, Serialize};

use super::DomainName;
use crate::engine::run::Point;
use crate::engine::run::{RunSpec, TaskResult};

/// A validated StartRun: the library's spec and the domains it names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunDefinition {
    pub spec: RunSpec,
    /// The domain a stored prior is read from (set exactly when the prior is stored).
    pub prior_domain: Option<DomainName>,
    /// The domain each task's learned greedy policies are submitted to.
    pub contribute_to: Option<DomainName>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RunState {
    Queued,
    Running,
    Finished,
    Cancelled,
    Failed,
    Interrupted,
}

impl RunState {
    /// The state's name in logs and metric labels.
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Finished => "finished",
            RunState::Cancelled => "cancelled",
            RunState::Failed => "failed",
            RunState::Interrupted => "interrupted",
        }
    }

    /// Whether the run has ended: nothing about it changes any more.
    pub fn is_final(self) -> bool {
        !matches!(self, RunState::Queued | RunState::Running)
    }
}

/// One task of a run: its curve so far; what only the end of the run tells
/// (components, optimal return) is filled in then.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskCurve {
    pub points: Vec<Point>,
    pub optimal_return: Option<f64>,
    /// Each repeat's task, as component indices (0-based).
    pub components: Vec<Vec<u8>>,
}

impl From<TaskResult> for TaskCurve {
    fn from(task: TaskResult) -> Self {
        TaskCurve {
            points: task.curve,
            optimal_return: task.optimal_return,
            components: task.components,
        }
    }
}

/// Everything known about a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub id: String,
    /// The client's idempotency key; empty when none was given.
    pub request_id: String,
    pub definition: RunDefinition,
    pub state: RunState,
    /// While queued: 1 for the next run to start.
    pub queue_position: u32,
    pub tasks: Vec<TaskCurve>,
    /// The version of the stored prior's domain the run reads.
    pub domain_version: Option<u64>,
    /// Milliseconds since the Unix epoch.
    pub created_ms: u64,
    pub started_ms: Option<u64>,
    pub finished_ms: Option<u64>,
    pub steps: u64,
    /// Why a failed run failed; empty otherwise.
    pub error: String,
}

impl RunRecord {
    /// The mean of the tasks' optimal returns, once every task's is known.
    pub fn optimal_return(&self) -> Option<f64> {
        let returns: Option<Vec<f64>> = self.tasks.iter().map(|t| t.optimal_return).collect();
        returns
            .filter(|r| !r.is_empty())
            .map(|r| r.iter().sum::<f64>() / r.len() as f64)
    }

    /// Where the run stands, as of `now_ms`.
    pub fn progress(&self, now_ms: u64) -> RunProgress {
        let task = self.tasks.len().saturating_sub(1);
        let last = self.tasks.last().and_then(|t| t.points.last());
        let running_ms = self.started_ms.map_or(0, |start| {
            self.finished_ms.unwrap_or(now_ms).saturating_sub(start)
        });
        RunProgress {
            state: self.state,
            queue_position: self.queue_position,
            task,
            episode: last.map_or(0, |p| p.x),
            mean: last.map_or(0.0, |p| p.mean),
            std: last.map_or(0.0, |p| p.std),
            steps: self.steps,
            steps_per_second: if running_ms == 0 {
                0.0
            } else {
                self.steps as f64 * 1e3 / running_ms as f64
            },
            error: self.error.clone(),
        }
    }
}

/// A run's progress, as its watchers see it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunProgress {
    pub state: RunState,
    pub queue_position: u32,
    /// The task reached (0-based) and its episodes done.
    pub task: usize,
    pub episode: usize,
    /// The last episode's return over repeats.
    pub mean: f64,
    pub std: f64,
    pub steps: u64,
    pub steps_per_second: f64,
    pub error: String,
}
