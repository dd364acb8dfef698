//! `actionpriors.v1.Runs`.

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use super::blocking;
use super::call_log::CallLog;
use super::convert::runs as convert;
use super::proto::runs_server::{Runs, RunsServer};
use super::proto::{
    CancelRunRequest, GetRunRequest, ListRunsRequest, ListRunsResponse, Run, RunEvent, RunSpec,
    WatchRunRequest,
};
use crate::service::model::{MAX_ID_LEN, check_len};
use crate::service::runner::{Runner, Watch};

const SERVICE: &str = <RunsServer<RunsService> as NamedService>::NAME;

pub struct RunsService {
    runner: Runner,
}

impl RunsService {
    pub fn new(runner: Runner) -> Self {
        RunsService { runner }
    }
}

#[tonic::async_trait]
impl Runs for RunsService {
    async fn start_run(&self, request: Request<RunSpec>) -> Result<Response<Run>, Status> {
        let spec = request.into_inner();
        let domain = spec.prior.as_ref().map_or("", |p| p.domain.as_str());
        let log = CallLog::start(SERVICE, "StartRun", domain);
        let runner = self.runner.clone();
        let run = blocking(move || {
            let (definition, request_id) = convert::run_definition(spec)?;
            Ok(runner.start(definition, request_id)?)
        })
        .await;
        let log = match &run {
            Ok(run) => log.run(&run.id),
            Err(_) => log,
        };
        log.finish(run.map(Run::from))
    }

    type WatchRunStream = ReceiverStream<Result<RunEvent, Status>>;

    async fn watch_run(
        &self,
        request: Request<WatchRunRequest>,
    ) -> Result<Response<Self::WatchRunStream>, Status> {
        let id = request.into_inner().id;
        let log = CallLog::start(SERVICE, "WatchRun", "").run(&id);
        if let Err(error) = check_len("id", &id, MAX_ID_LEN) {
            return log.finish(Err(error.into()));
        }
        let runner = self.runner.clone();
        let watch_id = id.clone();
        let watch = blocking(move || Ok(runner.watch(&watch_id)?)).await;
        log.finish(watch.map(|watch| {
            let (events, stream) = mpsc::channel(4);
            tokio::spawn(forward(id, watch, events));
            ReceiverStream::new(stream)
        }))
    }

    async fn get_run(&self, request: Request<GetRunRequest>) -> Result<Response<Run>, Status> {
        let id = request.into_inner().id;
        let log = CallLog::start(SERVICE, "GetRun", "").run(&id);
        if let Err(error) = check_len("id", &id, MAX_ID_LEN) {
            return log.finish(Err(error.into()));
        }
        let runner = self.runner.clone();
        log.finish(blocking(move || Ok(runner.get(&id)?.into())).await)
    }

    async fn list_runs(
        &self,
        _request: Request<ListRunsRequest>,
    ) -> Result<Response<ListRunsResponse>, Status> {
        let log = CallLog::start(SERVICE, "ListRuns", "");
        let runner = self.runner.clone();
        log.finish(
            blocking(move || {
                let runs = runner.list()?;
                Ok(ListRunsResponse {
                    runs: runs.into_iter().map(Run::from).collect(),
                })
            })
            .await,
        )
    }

    async fn cancel_run(
        &self,
        request: Request<CancelRunRequest>,
    ) -> Result<Response<Run>, Status> {
        let id = request.into_inner().id;
        let log = CallLog::start(SERVICE, "CancelRun", "").run(&id);
        if let Err(error) = check_len("id", &id, MAX_ID_LEN) {
            return log.finish(Err(error.into()));
        }
        let runner = self.runner.clone();
        let cancel_id = id.clone();
        let stopping = blocking(move || Ok(runner.cancel(&cancel_id)?)).await;
        let run = match stopping {
            Ok(stopping) => {
                if let Some(mut progress) = stopping {
                    // The run stops after its current episode; an error means
                    // it has ended already.
                    let _ = progress.wait_for(|p| p.state.is_final()).await;
                }
                let runner = self.runner.clone();
                blocking(move || Ok(runner.get(&id)?.into())).await
            }
            Err(status) => Err(status),
        };
        log.finish(run)
    }
}

/// Sends a run's progress until it ends (or the watcher goes away).
async fn forward(id: String, watch: Watch, events: mpsc::Sender<Result<RunEvent, Status>>) {
    let mut progress = match watch {
        Watch::Ended(progress) => {
            let _ = events.send(Ok(convert::run_event(&id, progress))).await;
            return;
        }
        Watch::Live(progress) => progress,
    };
    loop {
        let current = progress.borrow_and_update().clone();
        let ended = current.state.is_final();
        if events
            .send(Ok(convert::run_event(&id, current)))
            .await
            .is_err()
            || ended
        {
            return;
        }
        if progress.changed().await.is_err() {
            return;
        }
    }
}
