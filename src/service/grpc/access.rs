//! Authentication, scopes and rate limits for every call to the API, as one
//! tower layer over the whole router: a new service needs only its rows in
//! [`RULES`] (an RPC without a row needs `admin`).
//!
//! The layer authenticates the bearer token, checks the method's scope (on
//! `*`, or on some domain when the method names one) and the caller's rate,
//! then attaches an [`Access`] to the request. A handler whose method names a
//! domain calls [`Access::authorize`] with it before anything else. Health
//! and reflection stay open.

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;

use http::header::AUTHORIZATION;
use tonic::{Request, Status};
use tower::{Layer, Service};

use super::codec::{Framed, Framing};
use super::{Fault, call_log, codec};
use crate::service::auth::{AuthError, Principal, Scope, Tokens};
use crate::service::limits::RateLimiter;
use crate::service::model::DomainName;

/// Paths under this prefix are the API; the others (health, reflection) are
/// open.
const API_PREFIX: &str = "/actionpriors.v1.";

/// Whether a method's scope is checked per domain by its handler.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Target {
    /// The handler names the domain: the layer checks the scope is granted
    /// on some domain, the handler on the request's.
    Domain,
    /// The call concerns no single domain: the scope must be granted on `*`.
    Server,
}

/// The scope of each RPC, by full gRPC path; a path ending in `/` covers
/// every method of its service that has no row of its own.
const RULES: &[(&str, Scope, Target)] = &[
    (
        "/actionpriors.v1.Domains/CreateDomain",
        Scope::Write,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Domains/DeleteDomain",
        Scope::Write,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Domains/GetDomain",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Domains/AnalyzeFeatures",
        Scope::Read,
        Target::Domain,
    ),
    // Lists only the domains the token may read.
    (
        "/actionpriors.v1.Domains/ListDomains",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/SubmitPolicy",
        Scope::Write,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/SubmitTrajectory",
        Scope::Write,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/RetractPolicy",
        Scope::Write,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/ListPolicies",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/GetPriors",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/Explore",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/ExportPriors",
        Scope::Read,
        Target::Domain,
    ),
    (
        "/actionpriors.v1.Priors/ExportPackedPriors",
        Scope::Read,
        Target::Domain,
    ),
    ("/actionpriors.v1.Runs/", Scope::Run, Target::Server),
    (
        "/actionpriors.v1.Sessions/Learn",
        Scope::Run,
        Target::Domain,
    ),
    ("/actionpriors.v1.Sessions/", Scope::Run, Target::Server),
];

fn rule(path: &str) -> (Scope, Target) {
    let service = path.rfind('/').map_or(path, |slash| &path[..=slash]);
    RULES
        .iter()
        .find(|(key, _, _)| *key == path)
        .or_else(|| RULES.iter().find(|(key, _, _)| *key == service))
        .map_or((Scope::Admin, Target::Server), |&(_, scope, target)| {
            (scope, target)
        })
}

/// What the caller of one call may do; attached to its request by the layer.
#[derive(Clone, Debug)]
pub struct Access {
    principal: Arc<Principal>,
    scope: Scope,
}

impl Access {
    /// The access the layer attached to `request`. Its absence is a server
    /// bug (the layer was not applied), refused rather than let through.
    pub fn of<T>(request: &Request<T>) -> Result<Access, Status> {
        request
            .extensions()
            .get::<Access>()
            .cloned()
            .ok_or_else(|| Fault::Unguarded.into())
    }

    /// Authorizes the call on the domain a request names, then parses the
    /// name (`field` is the request's field).
    pub fn domain(&self, field: &str, name: &str) -> Result<DomainName, Status> {
        self.authorize(name)?;
        Ok(DomainName::parse(field, name)?)
    }

    /// Allows the call on `domain`, the name as the request gives it.
    pub fn authorize(&self, domain: &str) -> Result<(), AuthError> {
        if self.may(domain) {
            Ok(())
        } else {
            Err(AuthError::denied(
                &self.principal,
                self.scope,
                format!("domain {domain:?}"),
            ))
        }
    }

    /// Whether the call's scope is granted on `domain` (to filter listings).
    pub fn may(&self, domain: &str) -> bool {
        self.principal.may(self.scope, Some(domain))
    }
}

/// Who is let in, and how often.
#[derive(Debug)]
pub struct Gate {
    /// `None`: no tokens file, every caller is [`Principal::local`].
    tokens: Option<Tokens>,
    rate: Option<RateLimiter>,
    local: Arc<Principal>,
}

impl Gate {
    pub fn new(tokens: Option<Tokens>, rate: Option<RateLimiter>) -> Self {
        Gate {
            tokens,
            rate,
            local: Arc::new(Principal::local()),
        }
    }

    /// The access of a call to `path`, `None` for the open services.
    fn admit(&self, path: &str, headers: &http::HeaderMap) -> Result<Option<Access>, Status> {
        if !path.starts_with(API_PREFIX) {
            return Ok(None);
        }
        let principal = match &self.tokens {
            None => self.local.clone(),
            Some(tokens) => tokens.authenticate(bearer(headers)?)?,
        };
        // Before the scope check: a caller retrying refused calls in a loop
        // is throttled too.
        if let Some(rate) = &self.rate {
            rate.admit(principal.name())?;
        }
        let (scope, target) = rule(path);
        let allowed = match target {
            Target::Domain => principal.may_somewhere(scope),
            Target::Server => principal.may(scope, None),
        };
        if !allowed {
            let on = match target {
                Target::Domain => "any domain",
                Target::Server => "every domain (*)",
            };
            return Err(AuthError::denied(&principal, scope, on).into());
        }
        Ok(Some(Access { principal, scope }))
    }
}

fn bearer(headers: &http::HeaderMap) -> Result<&str, AuthError> {
    let value = headers
        .get(AUTHORIZATION)
        .ok_or(AuthError::MissingToken)?
        .to_str()
        .map_err(|_| AuthError::UnknownToken)?;
    match value.split_once(' ') {
        Some((scheme, token)) if scheme.eq_ignore_ascii_case("bearer") => Ok(token.trim()),
        _ => Err(AuthError::MissingToken),
    }
}

/// The layer over the router.
#[derive(Clone, Debug)]
pub struct AccessLayer {
    gate: Arc<Gate>,
    /// The framing each API method's request body must have, by path.
    framings: Arc<HashMap<String, Framing>>,
}

impl AccessLayer {
    /// `max_message` is `--max-message-size`.
    pub fn new(gate: Gate, max_message: usize) -> Self {
        let framings = call_log::api_methods()
            .into_iter()
            .map(|(service, method, streams)| {
                let framing = Framing {
                    single: !streams,
                    max_message,
                };
                (format!("/{service}/{method}"), framing)
            })
            .collect();
        AccessLayer {
            gate: Arc::new(gate),
            framings: Arc::new(framings),
        }
    }
}

impl<S> Layer<S> for AccessLayer {
    type Service = AccessService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        AccessService {
            gate: self.gate.clone(),
            framings: self.framings.clone(),
            inner,
        }
    }
}

#[derive(Clone, Debug)]
pub struct AccessService<S> {
    gate: Arc<Gate>,
    framings: Arc<HashMap<String, Framing>>,
    inner: S,
}

impl<S, B, R> Service<http::Request<B>> for AccessService<S>
where
    S: Service<http::Request<Framed<B>>, Response = http::Response<R>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    R: Default + Send + 'static,
{
    type Response = http::Response<R>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: http::Request<B>) -> Self::Future {
        let started = Instant::now();
        let path = request.uri().path().to_owned();
        match self.gate.admit(&path, request.headers()) {
            Ok(access) => {
                if let Some(access) = access {
                    request.extensions_mut().insert(access);
                }
                let framing = self.framings.get(&path).copied();
                let request = request.map(|body| Framed::new(body, framing));
                Box::pin(codec::serve(path, started, self.inner.call(request)))
            }
            Err(status) => {
                // Refused calls never reach a handler: log them here.
                call_log::refused(&path, &status, started);
                Box::pin(std::future::ready(Ok(status.into_http())))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_match_full_paths_then_services_then_need_admin() {
        assert_eq!(
            rule("/actionpriors.v1.Priors/GetPriors"),
            (Scope::Read, Target::Domain)
        );
        assert_eq!(
            rule("/actionpriors.v1.Sessions/Learn"),
            (Scope::Run, Target::Domain)
        );
        assert_eq!(
            rule("/actionpriors.v1.Runs/StartRun"),
            (Scope::Run, Target::Server)
        );
        assert_eq!(
            rule("/actionpriors.v1.Admin/Backup"),
            (Scope::Admin, Target::Server)
        );
    }
}
