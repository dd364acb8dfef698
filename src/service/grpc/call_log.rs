//! One structured event per call, for dashboards, and the call metrics: the
//! fields are documented in docs/operations.md, so rename none without
//! updating it.

use std::time::Instant;

use prost::Message;
use prost_types::FileDescriptorSet;
use tonic::{Code, Response, Status};

use super::proto::FILE_DESCRIPTOR_SET;
use crate::service::metrics;

/// The package whose RPCs are logged (health and reflection are not).
const API_PACKAGE: &str = "actionpriors.v1";

/// A call being served: started when the request arrives, logged by
/// [`CallLog::finish`] with the call's outcome.
pub(crate) struct CallLog<'a> {
    service: &'a str,
    method: &'a str,
    domain: String,
    entries: Option<usize>,
    keys: Option<usize>,
    run: Option<String>,
    started: Instant,
}

impl<'a> CallLog<'a> {
    pub fn start(service: &'a str, method: &'a str, domain: &str) -> Self {
        CallLog {
            service,
            method,
            domain: domain.to_owned(),
            entries: None,
            keys: None,
            run: None,
            started: Instant::now(),
        }
    }

    /// The number of policy entries the call carries.
    pub fn entries(self, entries: usize) -> Self {
        CallLog {
            entries: Some(entries),
            ..self
        }
    }

    /// The number of keys the call reads or returns.
    pub fn keys(self, keys: usize) -> Self {
        CallLog {
            keys: Some(keys),
            ..self
        }
    }

    /// The learning run the call is about.
    pub fn run(self, id: &str) -> Self {
        CallLog {
            run: Some(id.to_owned()),
            ..self
        }
    }

    /// Logs the call and wraps its result for tonic.
    pub fn finish<T>(self, result: Result<T, Status>) -> Result<Response<T>, Status> {
        record(&self, result.as_ref().err());
        result.map(Response::new)
    }
}

/// Logs a call to `path` (`/package.Service/Method`) refused before any
/// handler saw it.
pub fn refused(path: &str, status: &Status, started: Instant) {
    let (service, method) = path
        .trim_start_matches('/')
        .split_once('/')
        .unwrap_or((path, ""));
    let call = CallLog {
        started,
        ..CallLog::start(service, method, "")
    };
    record(&call, Some(status));
}

fn record(call: &CallLog<'_>, error: Option<&Status>) {
    let code = error.map_or(Code::Ok, Status::code);
    let latency = call.started.elapsed();
    metrics::call(call.service, call.method, code, latency);
    tracing::info!(
        target: "action_priors::call",
        service = call.service,
        method = call.method,
        domain = call.domain,
        code = ?code,
        grpc_code = code as i32,
        latency_ms = latency.as_secs_f64() * 1e3,
        entries = call.entries,
        keys = call.keys,
        run = call.run,
        error = error.map(Status::message),
        "call"
    );
}

/// Every RPC of the API, as (full service name, method, whether it takes a
/// stream of requests), read from the API's descriptors so that a new RPC
/// is included.
pub fn api_methods() -> Vec<(String, String, bool)> {
    let set = match FileDescriptorSet::decode(FILE_DESCRIPTOR_SET) {
        Ok(set) => set,
        Err(error) => {
            tracing::warn!(%error, "cannot read the API's descriptors");
            return Vec::new();
        }
    };
    set.file
        .into_iter()
        .filter(|file| file.package() == API_PACKAGE)
        .flat_map(|file| file.service)
        .flat_map(|service| {
            let name = format!("{API_PACKAGE}.{}", service.name());
            service.method.into_iter().map(move |method| {
                let streams = method.client_streaming();
                (name.clone(), method.name().to_owned(), streams)
            })
        })
        .collect()
}

/// Every RPC whose calls are counted, as (full service name, method): all
/// of the API's. A method taking a request stream (`Sessions.Learn`) logs a
/// session event instead of a call event, and is counted when it ends.
pub fn logged_methods() -> Vec<(String, String)> {
    api_methods()
        .into_iter()
        .map(|(service, method, _)| (service, method))
        .collect()
}
