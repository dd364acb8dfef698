//! Prometheus metrics, served on `--metrics-listen` at `GET /metrics`. The
//! names and labels are documented in docs/operations.md: rename none
//! without updating it.
//!
//! Recording goes through the `metrics` facade, so it costs nothing when the
//! endpoint is off (no recorder is installed). The Runs and Sessions services
//! report through [`runs_queued`], [`runs_running`], [`run_finished`],
//! [`run_lease_expired`], [`session_opened`] and the session memory's
//! [`session_memory_drawn`] and [`session_memory_returned`].
//!
//! Every series the dashboards and alerts in deploy/ query exists from the
//! moment the recorder is installed (at zero), so a fresh server's scrape
//! shows it and `rate()` sees the first increment.

use std::convert::Infallible;
use std::future::Future;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use metrics::Unit;
use metrics_exporter_prometheus::{BuildError, Matcher, PrometheusBuilder, PrometheusHandle};
use tokio::net::TcpListener;
use tonic::Code;

use crate::service::model::RunState;
use crate::service::store::{PriorStore, StoreStats};

const CALLS: &str = "action_priors_calls_total";
const CALL_DURATION: &str = "action_priors_call_duration_seconds";
const STORE_DOMAINS: &str = "action_priors_store_domains";
const STORE_KEYS: &str = "action_priors_store_keys";
const STORE_POLICIES: &str = "action_priors_store_policies";
const STORE_BYTES: &str = "action_priors_store_bytes_on_disk";
const RUNS_QUEUED: &str = "action_priors_runs_queued";
const RUNS_RUNNING: &str = "action_priors_runs_running";
const RUNS_FINISHED: &str = "action_priors_runs_finished_total";
const RUN_LEASE_EXPIRIES: &str = "action_priors_run_lease_expiries_total";
const SESSIONS_OPEN: &str = "action_priors_sessions_open";
const SESSION_MEMORY: &str = "action_priors_session_memory_bytes";
const PRIOR_CACHE_KEYS: &str = "action_priors_prior_cache_keys_total";

/// The codes the server-fault alerts watch, registered at zero for every
/// method beside `Ok`.
const FAULT_CODES: [Code; 3] = [Code::Internal, Code::DataLoss, Code::Unavailable];

/// The states a run can end in, each a label value of [`RUNS_FINISHED`].
const OUTCOMES: [RunState; 4] = [
    RunState::Finished,
    RunState::Cancelled,
    RunState::Failed,
    RunState::Interrupted,
];

/// Latency buckets in seconds: from a cached read to a large policy write.
const CALL_DURATION_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

/// How often histograms are compacted when nobody scrapes.
const UPKEEP_INTERVAL: Duration = Duration::from_secs(5);

/// Pause after a failed accept, so a persistent failure does not spin.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// The process's recorder: the facade holds one for the whole process, so
/// every server in it (tests start many) shares it.
static HANDLE: Mutex<Option<PrometheusHandle>> = Mutex::new(None);

/// Installs the Prometheus recorder, once per process, with a call series at
/// zero for each (service, method) in `methods` (the gRPC layer's list: this
/// module knows nothing of the API).
pub fn install(methods: &[(String, String)]) -> Result<PrometheusHandle, BuildError> {
    let mut handle = HANDLE.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(handle) = handle.as_ref() {
        return Ok(handle.clone());
    }
    let installed = PrometheusBuilder::new()
        .set_buckets_for_metric(Matcher::Full(CALL_DURATION.into()), CALL_DURATION_BUCKETS)?
        .install_recorder()?;
    *handle = Some(installed.clone());
    register_at_zero(methods);
    Ok(installed)
}

/// Describes every metric and creates its series without changing a value.
fn register_at_zero(methods: &[(String, String)]) {
    ::metrics::describe_counter!(CALLS, Unit::Count, "Calls finished, by status code.");
    ::metrics::describe_histogram!(CALL_DURATION, Unit::Seconds, "Handler time of a call.");
    for (service, method) in methods {
        for code in [Code::Ok].into_iter().chain(FAULT_CODES) {
            calls(service, method, code).increment(0);
        }
        // Registering alone creates the (empty) histogram.
        drop(
            ::metrics::histogram!(CALL_DURATION, "service" => service.clone(), "method" => method.clone()),
        );
    }
    for (name, help) in [
        (STORE_DOMAINS, "Domains in the store."),
        (STORE_KEYS, "Keys holding evidence, over all domains."),
        (
            STORE_POLICIES,
            "Counted (non-retracted) policies, over all domains.",
        ),
        (RUNS_QUEUED, "Learning runs waiting to start."),
        (RUNS_RUNNING, "Learning runs executing."),
        (SESSIONS_OPEN, "Open learning sessions."),
    ] {
        ::metrics::describe_gauge!(name, Unit::Count, help);
        ::metrics::gauge!(name).increment(0.0);
    }
    ::metrics::describe_gauge!(STORE_BYTES, Unit::Bytes, "Size of the store on disk.");
    ::metrics::gauge!(STORE_BYTES).increment(0.0);
    ::metrics::describe_gauge!(
        SESSION_MEMORY,
        Unit::Bytes,
        "Session memory the open sessions reserve (--max-session-memory-mib)."
    );
    ::metrics::gauge!(SESSION_MEMORY).increment(0.0);
    ::metrics::describe_counter!(
        RUNS_FINISHED,
        Unit::Count,
        "Runs that ended, by final state."
    );
    for outcome in OUTCOMES {
        ::metrics::counter!(RUNS_FINISHED, "outcome" => outcome.as_str()).increment(0);
    }
    ::metrics::describe_counter!(
        RUN_LEASE_EXPIRIES,
        Unit::Count,
        "Runs whose replica's lease expired before the run ended."
    );
    ::metrics::counter!(RUN_LEASE_EXPIRIES).increment(0);
    ::metrics::describe_counter!(
        PRIOR_CACHE_KEYS,
        Unit::Count,
        "Keys read by GetPriors on PostgreSQL, by whether the replica's prior cache held them."
    );
    for result in ["hit", "miss"] {
        ::metrics::counter!(PRIOR_CACHE_KEYS, "result" => result).increment(0);
    }
}

fn calls(service: &str, method: &str, code: Code) -> ::metrics::Counter {
    ::metrics::counter!(
        CALLS,
        "service" => service.to_owned(),
        "method" => method.to_owned(),
        "code" => format!("{code:?}")
    )
}

/// One finished call (from the call log, the one place calls end).
pub(crate) fn call(service: &str, method: &str, code: Code, latency: Duration) {
    calls(service, method, code).increment(1);
    ::metrics::histogram!(
        CALL_DURATION,
        "service" => service.to_owned(),
        "method" => method.to_owned()
    )
    .record(latency.as_secs_f64());
}

fn store(stats: &StoreStats) {
    // Gauges are f64; store figures stay far below 2^53.
    ::metrics::gauge!(STORE_DOMAINS).set(stats.domains as f64);
    ::metrics::gauge!(STORE_KEYS).set(stats.keys as f64);
    ::metrics::gauge!(STORE_POLICIES).set(stats.policies as f64);
    ::metrics::gauge!(STORE_BYTES).set(stats.bytes_on_disk as f64);
    ::metrics::counter!(PRIOR_CACHE_KEYS, "result" => "hit").absolute(stats.prior_cache_hits);
    ::metrics::counter!(PRIOR_CACHE_KEYS, "result" => "miss").absolute(stats.prior_cache_misses);
}

/// Runs waiting to start, as the runs queue counts them now.
pub fn runs_queued(count: usize) {
    ::metrics::gauge!(RUNS_QUEUED).set(count as f64);
}

/// Runs executing now.
pub fn runs_running(count: usize) {
    ::metrics::gauge!(RUNS_RUNNING).set(count as f64);
}

/// A run ended; `outcome` is its final state (`finished`, `failed`, ...:
/// each value is a label, so never put ids in it).
pub fn run_finished(outcome: &'static str) {
    ::metrics::counter!(RUNS_FINISHED, "outcome" => outcome).increment(1);
}

/// A run's lease expired while it was queued or running elsewhere (its
/// replica died or lost the database): counted once, by the replica that
/// records the run as ended.
pub fn run_lease_expired() {
    ::metrics::counter!(RUN_LEASE_EXPIRIES).increment(1);
}

/// Counts a session as open until the guard is dropped, however the session
/// ends.
#[must_use = "the session counts as open only while the guard lives"]
pub fn session_opened() -> OpenSession {
    ::metrics::gauge!(SESSIONS_OPEN).increment(1.0);
    OpenSession(())
}

#[derive(Debug)]
pub struct OpenSession(());

/// A session reserved `kib` more of the session memory budget.
pub fn session_memory_drawn(kib: usize) {
    ::metrics::gauge!(SESSION_MEMORY).increment(kib as f64 * 1024.0);
}

/// A session that ended gave its `kib` back.
pub fn session_memory_returned(kib: usize) {
    ::metrics::gauge!(SESSION_MEMORY).decrement(kib as f64 * 1024.0);
}

impl Drop for OpenSession {
    fn drop(&mut self) {
        ::metrics::gauge!(SESSIONS_OPEN).decrement(1.0);
    }
}

/// The `/metrics` endpoint on a bound listener.
pub(crate) struct Exporter {
    pub listener: TcpListener,
    pub handle: PrometheusHandle,
    pub store: Arc<dyn PriorStore>,
}

impl Exporter {
    /// Serves scrapes for ever (the server aborts it when it stops).
    pub fn serve(self) -> impl Future<Output = ()> + Send + 'static {
        let Exporter {
            listener,
            handle,
            store,
        } = self;
        let upkeep = {
            let handle = handle.clone();
            async move {
                let mut interval = tokio::time::interval(UPKEEP_INTERVAL);
                loop {
                    interval.tick().await;
                    handle.run_upkeep();
                }
            }
        };
        let accept = async move {
            loop {
                let stream = match listener.accept().await {
                    Ok((stream, _peer)) => stream,
                    Err(error) => {
                        tracing::warn!(%error, "metrics endpoint cannot accept a connection");
                        // E.g. out of file descriptors: let some close.
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                        continue;
                    }
                };
                let handle = handle.clone();
                let store = store.clone();
                let scrape =
                    service_fn(move |request| respond(request, handle.clone(), store.clone()));
                tokio::spawn(async move {
                    if let Err(error) = http1::Builder::new()
                        .serve_connection(TokioIo::new(stream), scrape)
                        .await
                    {
                        tracing::debug!(%error, "metrics connection failed");
                    }
                });
            }
        };
        async move {
            tokio::join!(upkeep, accept);
        }
    }
}

/// `GET /metrics`; the store figures are read at scrape time, so they are
/// as fresh as the scrape.
async fn respond(
    request: Request<hyper::body::Incoming>,
    handle: PrometheusHandle,
    store: Arc<dyn PriorStore>,
) -> Result<Response<String>, Infallible> {
    if request.method() != Method::GET || request.uri().path() != "/metrics" {
        return Ok(plain(
            StatusCode::NOT_FOUND,
            "only GET /metrics is served\n".into(),
        ));
    }
    match tokio::task::spawn_blocking(move || store.stats()).await {
        Ok(Ok(stats)) => self::store(&stats),
        Ok(Err(error)) => tracing::warn!(%error, "cannot read the store figures for metrics"),
        Err(error) => tracing::warn!(%error, "the store figures task failed"),
    }
    Ok(plain(StatusCode::OK, handle.render()))
}

fn plain(status: StatusCode, body: String) -> Response<String> {
    let mut response = Response::new(body);
    *response.status_mut() = status;
    response.headers_mut().insert(
        hyper::header::CONTENT_TYPE,
        hyper::header::HeaderValue::from_static("text/plain; version=0.0.4"),
    );
    response
}
