//! `actionpriors.v1.Priors`.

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
use crate::service::model;
use crate::service::store::PriorStore;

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
        let log =
            CallLog::start(SERVICE, "SubmitPolicy", &request.domain).entries(request.entries.len());
        let store = self.store.clone();
        let limits = self.limits;
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &request.domain)?;
                limits.policy_entries(request.entries.len())?;
                let spec = store.get_domain(&name)?.spec;
                let outcome =
                    store.submit_policy(convert::priors::submission(name, request, &spec)?)?;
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
                    store.submit_policy(convert::priors::trajectory(name, request, &spec)?)?;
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
            .keys(convert::priors::key_count(&request));
        let store = self.store.clone();
        let limits = self.limits;
        let small =
            !request.dirichlet_sample && convert::priors::key_count(&request) <= IN_PLACE_KEYS;
        log.finish(
            self.read(small, move || {
                let mut request = request;
                let name = access?.domain("domain", &request.domain)?;
                limits.keys(convert::priors::key_count(&request))?;
                let spec = store.get_domain(&name)?.spec;
                let sampler = request
                    .dirichlet_sample
                    .then(|| Sampler::new(request.seed.unwrap_or_else(rand::random)));
                if request.packed {
                    let (keys, column) = convert::priors::requested_key_rows(&mut request, &spec)?;
                    let mut answer = convert::priors::PackedAnswer::new(
                        &keys,
                        column,
                        spec.n_actions(),
                        sampler,
                    );
                    let domain_version =
                        store.visit_counts(&name, &keys, &mut |counts, observed| {
                            answer.push(counts, observed)
                        })?;
                    return Ok(GetPriorsResponse {
                        domain_version,
                        priors: Vec::new(),
                        packed: Some(answer.finish(domain_version)?),
                    });
                }
                let keys = convert::priors::requested_keys(&mut request, &spec)?;
                let (domain_version, counts) = store.get_counts(&name, &keys)?;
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
            self.read(true, move || {
                let name = access?.domain("domain", &request.domain)?;
                let spec = store.get_domain(&name)?.spec;
                let key = convert::key("key", request.key, &spec)?;
                let (domain_version, counts) = store.get_counts(&name, &[key])?;
                let counts = counts.first().map_or(&[][..], |c| c.counts.as_slice());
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

/// A server stream of messages already built.
type Messages<T> = tokio_stream::Iter<std::vec::IntoIter<Result<T, Status>>>;

/// Keys a read without draws answers in place when the store reads only its
/// own memory: handing it to the blocking pool (a thread woken, then the
/// call's task) costs more than looking up that many keys.
const IN_PLACE_KEYS: usize = 1024;

impl PriorsService {
    /// Runs `read` in place when it is `small` and the store's reads never
    /// wait on I/O, else on the blocking pool.
    async fn read<T: Send + 'static>(
        &self,
        small: bool,
        read: impl FnOnce() -> Result<T, Status> + Send + 'static,
    ) -> Result<T, Status> {
        match small && !self.store.reads_wait() {
            true => read(),
            false => blocking(read).await,
        }
    }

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
