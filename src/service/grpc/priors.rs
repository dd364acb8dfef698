//! `actionpriors.v1.Priors`.

use std::future::Future;
use std::sync::Arc;

use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use super::access::Access;
use super::call_log::CallLog;
use super::proto::priors_server::{Priors, PriorsServer};
use super::proto::{
    ExploreRequest, ExploreResponse, ExportPriorsRequest, GetPriorsRequest, GetPriorsResponse,
    ListPoliciesRequest, ListPoliciesResponse, PackedPriors, Prior, RetractPolicyRequest,
    RetractPolicyResponse, SubmitPolicyRequest, SubmitPolicyResponse, SubmitTrajectoryRequest,
};
use super::{blocking, convert};
use crate::engine::prior::{Explored, PriorTable, Sampler, SamplingError};
use crate::service::limits::RequestLimits;
use crate::service::model::{self, DomainSpec, KeyCounts, ValidationError};
use crate::service::store::{CountsReader, PriorStore, ReadKeys};

const SERVICE: &str = <PriorsServer<PriorsService> as NamedService>::NAME;

pub struct PriorsService {
    store: Arc<dyn PriorStore>,
    limits: RequestLimits,
}

impl PriorsService {
    pub fn new(store: Arc<dyn PriorStore>, limits: RequestLimits) -> Self {
        PriorsService { store, limits }
    }
}

#[tonic::async_trait]
impl Priors for PriorsService {
    async fn submit_policy(
        &self,
        request: Request<SubmitPolicyRequest>,
    ) -> Result<Response<SubmitPolicyResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let entries = convert::submissions::entry_count(&request);
        let log = CallLog::start(SERVICE, "SubmitPolicy", &request.domain).entries(entries);
        let store = self.store.clone();
        let limits = self.limits;
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &request.domain)?;
                limits.policy_entries(entries)?;
                let spec = store.get_domain(&name)?.spec;
                let outcome =
                    store.submit_policy(convert::submissions::submission(name, request, &spec)?)?;
                Ok(submitted(outcome))
            })
            .await,
        )
    }

    async fn submit_trajectory(
        &self,
        request: Request<SubmitTrajectoryRequest>,
    ) -> Result<Response<SubmitPolicyResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let log = CallLog::start(SERVICE, "SubmitTrajectory", &request.domain)
            .entries(request.steps.len());
        let store = self.store.clone();
        let limits = self.limits;
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &request.domain)?;
                limits.trajectory_steps(request.steps.len())?;
                let spec = store.get_domain(&name)?.spec;
                let outcome =
                    store.submit_policy(convert::submissions::trajectory(name, request, &spec)?)?;
                Ok(submitted(outcome))
            })
            .await,
        )
    }

    async fn retract_policy(
        &self,
        request: Request<RetractPolicyRequest>,
    ) -> Result<Response<RetractPolicyResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let log = CallLog::start(SERVICE, "RetractPolicy", &request.domain);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &request.domain)?;
                model::policy_id("policy_id", &request.policy_id)?;
                let domain_version = store.retract_policy(&name, &request.policy_id)?;
                Ok(RetractPolicyResponse { domain_version })
            })
            .await,
        )
    }

    async fn list_policies(
        &self,
        request: Request<ListPoliciesRequest>,
    ) -> Result<Response<ListPoliciesResponse>, Status> {
        let access = Access::of(&request);
        let domain = request.into_inner().domain;
        let log = CallLog::start(SERVICE, "ListPolicies", &domain);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &domain)?;
                let policies = store.list_policies(&name)?;
                Ok(ListPoliciesResponse {
                    policies: policies.into_iter().map(Into::into).collect(),
                })
            })
            .await,
        )
    }

    async fn get_priors(
        &self,
        request: Request<GetPriorsRequest>,
    ) -> Result<Response<GetPriorsResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let log = CallLog::start(SERVICE, "GetPriors", &request.domain)
            .keys(convert::read_keys::key_count(&request));
        let store = self.store.clone();
        let limits = self.limits;
        let small =
            !request.dirichlet_sample && convert::read_keys::key_count(&request) <= IN_PLACE_KEYS;
        log.finish(
            read(small, async move {
                let mut request = request;
                let name = access?.domain("domain", &request.domain)?;
                limits.keys(convert::read_keys::key_count(&request))?;
                let sampler = request
                    .dirichlet_sample
                    .then(|| Sampler::new(request.seed.unwrap_or_else(rand::random)));
                if request.packed {
                    let (requested, column) = convert::read_keys::requested_key_rows(&mut request);
                    let mut read = PackedRead {
                        requested: &requested,
                        n_actions: 0,
                        column,
                        sampler,
                        answer: None,
                    };
                    let keys = ReadKeys::Rows(&requested.rows);
                    let domain_version = store.read_counts_async(&name, keys, &mut read).await??;
                    return Ok(GetPriorsResponse {
                        domain_version,
                        priors: Vec::new(),
                        packed: Some(read.finish(domain_version)?),
                    });
                }
                let requested = convert::read_keys::requested_keys(&mut request);
                let mut read = Collected::new(
                    |spec: &DomainSpec| requested.check(spec),
                    requested.keys.len(),
                );
                let keys = ReadKeys::Listed(&requested.keys);
                let domain_version = store.read_counts_async(&name, keys, &mut read).await??;
                let found = read.found;
                let counts: Vec<KeyCounts> = requested
                    .keys
                    .into_iter()
                    .zip(found)
                    .map(|(key, (counts, observed))| KeyCounts {
                        key,
                        counts,
                        observed,
                    })
                    .collect();
                let samples = match sampler {
                    Some(mut sampler) => {
                        let samples = counts.iter().map(|c| sampler.dirichlet(&c.counts));
                        Some(samples.collect::<Result<Vec<_>, SamplingError>>()?)
                    }
                    None => None,
                };
                let mut samples = samples.into_iter().flatten();
                let priors = counts
                    .into_iter()
                    .map(|counts| Prior {
                        sample: samples.next().unwrap_or_default(),
                        ..counts.into()
                    })
                    .collect();
                Ok(GetPriorsResponse {
                    domain_version,
                    priors,
                    packed: None,
                })
            })
            .await,
        )
    }

    async fn explore(
        &self,
        request: Request<ExploreRequest>,
    ) -> Result<Response<ExploreResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let log = CallLog::start(SERVICE, "Explore", &request.domain).keys(1);
        let store = self.store.clone();
        log.finish(
            read(true, async move {
                let name = access?.domain("domain", &request.domain)?;
                let key = convert::unchecked_key(request.key);
                let mut read =
                    Collected::new(|spec: &DomainSpec| spec.check_key("key", key.values()), 1);
                let keys = ReadKeys::Listed(std::slice::from_ref(&key));
                let domain_version = store.read_counts_async(&name, keys, &mut read).await??;
                let counts = read.found.first().map_or(&[][..], |(c, _)| c.as_slice());
                let q_values = (!request.q_values.is_empty()).then_some(&request.q_values[..]);
                let Explored { pmf, action } =
                    Sampler::new(request.seed.unwrap_or_else(rand::random)).explore(
                        counts,
                        request.dirichlet_sample,
                        request.epsilon,
                        q_values,
                    )?;
                Ok(ExploreResponse {
                    probability: pmf[action],
                    action: action as u32,
                    pmf,
                    domain_version,
                })
            })
            .await,
        )
    }

    type ExportPriorsStream = Messages<Prior>;

    async fn export_priors(
        &self,
        request: Request<ExportPriorsRequest>,
    ) -> Result<Response<Self::ExportPriorsStream>, Status> {
        self.export(request, "ExportPriors", |_, table| {
            let priors = convert::priors::exported_priors(table);
            (priors.len(), priors)
        })
        .await
    }

    type ExportPackedPriorsStream = Messages<PackedPriors>;

    async fn export_packed_priors(
        &self,
        request: Request<ExportPriorsRequest>,
    ) -> Result<Response<Self::ExportPackedPriorsStream>, Status> {
        self.export(request, "ExportPackedPriors", |version, table| {
            let blocks = convert::priors::exported_packed_priors(version, table);
            (table.key_count(), blocks)
        })
        .await
    }
}

fn submitted(outcome: model::SubmitOutcome) -> SubmitPolicyResponse {
    SubmitPolicyResponse {
        domain_version: outcome.domain_version,
        entries_applied: outcome.entries_applied,
        duplicate: outcome.duplicate,
    }
}

/// A read that checks the domain's definition with `check` and keeps each
/// key's counts and whether it is observed.
struct Collected<C> {
    check: C,
    found: Vec<(Vec<f64>, bool)>,
}

impl<C: FnMut(&DomainSpec) -> Result<(), ValidationError>> Collected<C> {
    fn new(check: C, keys: usize) -> Self {
        Collected {
            check,
            found: Vec::with_capacity(keys),
        }
    }
}

impl<C: FnMut(&DomainSpec) -> Result<(), ValidationError>> CountsReader for Collected<C> {
    fn check(&mut self, spec: &DomainSpec) -> Result<(), ValidationError> {
        (self.check)(spec)
    }

    fn visit(&mut self, counts: &[f64], observed: bool) {
        self.found.push((counts.to_vec(), observed));
    }
}

/// A read filling a packed answer, which is started at the first key (or
/// at the end, for no keys): only then is the domain's definition final.
struct PackedRead<'a> {
    requested: &'a convert::read_keys::RequestedRows,
    n_actions: usize,
    column: Vec<u8>,
    sampler: Option<Sampler>,
    answer: Option<convert::priors::PackedAnswer>,
}

impl PackedRead<'_> {
    fn start(&mut self) -> convert::priors::PackedAnswer {
        convert::priors::PackedAnswer::new(
            &self.requested.rows,
            std::mem::take(&mut self.column),
            self.n_actions,
            self.sampler.take(),
        )
    }

    fn finish(mut self, version: u64) -> Result<PackedPriors, SamplingError> {
        let answer = match self.answer.take() {
            Some(answer) => answer,
            None => self.start(),
        };
        answer.finish(version)
    }
}

impl CountsReader for PackedRead<'_> {
    fn check(&mut self, spec: &DomainSpec) -> Result<(), ValidationError> {
        self.requested.check(spec)?;
        self.n_actions = spec.n_actions();
        Ok(())
    }

    fn visit(&mut self, counts: &[f64], observed: bool) {
        if self.answer.is_none() {
            self.answer = Some(self.start());
        }
        if let Some(answer) = &mut self.answer {
            answer.push(counts, observed);
        }
    }
}

/// A server stream of messages already built.
type Messages<T> = tokio_stream::Iter<std::vec::IntoIter<Result<T, Status>>>;

/// Keys a read without draws answers in place, on the call's task:
/// handing it to the blocking pool (a thread woken, then the call's task)
/// costs more than answering that many keys.
const IN_PLACE_KEYS: usize = 1024;

/// Runs `read` in place when it is `small` (a store whose reads wait on I/O
/// awaits them there, holding no thread), else on the blocking pool.
async fn read<T: Send + 'static>(
    small: bool,
    read: impl Future<Output = Result<T, Status>> + Send + 'static,
) -> Result<T, Status> {
    match small {
        true => read.await,
        false => {
            let runtime = tokio::runtime::Handle::current();
            blocking(move || runtime.block_on(read)).await
        }
    }
}

impl PriorsService {
    /// An export of a domain's snapshot as the messages `convert` makes of
    /// it (and the count of keys they hold).
    async fn export<T: Send + 'static>(
        &self,
        request: Request<ExportPriorsRequest>,
        method: &'static str,
        convert: impl FnOnce(u64, &PriorTable) -> (usize, Vec<T>) + Send + 'static,
    ) -> Result<Response<Messages<T>>, Status> {
        let access = Access::of(&request);
        let domain = request.into_inner().domain;
        let log = CallLog::start(SERVICE, method, &domain);
        let store = self.store.clone();
        let messages = blocking(move || {
            let name = access?.domain("domain", &domain)?;
            let (record, table) = store.snapshot(&name)?;
            Ok(convert(record.version, &table))
        })
        .await;
        let log = match &messages {
            Ok((keys, _)) => log.keys(*keys),
            Err(_) => log,
        };
        log.finish(messages.map(|(_, messages)| {
            tokio_stream::iter(messages.into_iter().map(Ok).collect::<Vec<_>>())
        }))
    }
}
