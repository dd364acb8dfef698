//! One structured event per call, for dashboards: the fields are documented in
//! docs/operations.md, so rename none without updating it.

use std::time::Instant;

use tonic::{Code, Response, Status};

/// A call being served: started when the request arrives, logged by
/// [`CallLog::finish`] with the call's outcome.
pub(crate) struct CallLog {
    service: &'static str,
    method: &'static str,
    domain: String,
    entries: Option<usize>,
    keys: Option<usize>,
    run: Option<String>,
    started: Instant,
}

impl CallLog {
    pub fn start(service: &'static str, method: &'static str, domain: &str) -> Self {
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
        let (code, error) = match &result {
            Ok(_) => (Code::Ok, None),
            Err(status) => (status.code(), Some(status.message())),
        };
        tracing::info!(
            target: "action_priors::call",
            service = self.service,
            method = self.method,
            domain = self.domain,
            code = ?code,
            grpc_code = code as i32,
            latency_ms = self.started.elapsed().as_secs_f64() * 1e3,
            entries = self.entries,
            keys = self.keys,
            run = self.run,
            error,
            "call"
        );
        result.map(Response::new)
    }
}
