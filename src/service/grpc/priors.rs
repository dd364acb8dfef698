//! `actionpriors.v1.Priors`.

use std::sync::Arc;

use rand::SeedableRng;
use rand::distr::Distribution;
use rand::distr::weighted::WeightedIndex;
use rand_xoshiro::Xoshiro256PlusPlus;
use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use super::access::Access;
use super::call_log::CallLog;
use super::proto::priors_server::{Priors, PriorsServer};
use super::proto::{
    ExploreRequest, ExploreResponse, ExportPriorsRequest, GetPriorsRequest, GetPriorsResponse,
    ListPoliciesRequest, ListPoliciesResponse, Prior, RetractPolicyRequest, RetractPolicyResponse,
    SubmitPolicyRequest, SubmitPolicyResponse,
};
use super::{blocking, convert};
use crate::engine::prior::{mean, sample_dirichlet};
use crate::service::limits::RequestLimits;
use crate::service::model::{self, DomainName};
use crate::service::store::PriorStore;

const SERVICE: &str = <PriorsServer<PriorsService> as NamedService>::NAME;

/// How far a pmf's total may stray from 1 through rounding.
const PMF_TOLERANCE: f64 = 1e-9;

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
                access?.authorize(&request.domain)?;
                limits.policy_entries(request.entries.len())?;
                let name = DomainName::parse("domain", &request.domain)?;
                let spec = store.get_domain(&name)?.spec;
                let outcome =
                    store.submit_policy(convert::priors::submission(name, request, &spec)?)?;
                Ok(SubmitPolicyResponse {
                    domain_version: outcome.domain_version,
                    entries_applied: outcome.entries_applied,
                    duplicate: outcome.duplicate,
                })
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
                access?.authorize(&request.domain)?;
                let name = DomainName::parse("domain", &request.domain)?;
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
                access?.authorize(&domain)?;
                let name = DomainName::parse("domain", &domain)?;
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
        let log = CallLog::start(SERVICE, "GetPriors", &request.domain).keys(request.keys.len());
        let store = self.store.clone();
        let limits = self.limits;
        log.finish(
            blocking(move || {
                access?.authorize(&request.domain)?;
                limits.keys(request.keys.len())?;
                let name = DomainName::parse("domain", &request.domain)?;
                let spec = store.get_domain(&name)?.spec;
                let keys = convert::keys(request.keys, &spec)?;
                let (domain_version, counts) = store.get_counts(&name, &keys)?;
                // One generator for the whole call, drawing keys in order.
                let mut rng = request.dirichlet_sample.then(|| rng(request.seed));
                let priors = counts
                    .into_iter()
                    .map(|counts| {
                        let sample = match rng.as_mut() {
                            Some(rng) => dirichlet_draw(&counts.counts, rng)?,
                            None => Vec::new(),
                        };
                        Ok(Prior {
                            sample,
                            ..counts.into()
                        })
                    })
                    .collect::<Result<_, Status>>()?;
                Ok(GetPriorsResponse {
                    domain_version,
                    priors,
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
            blocking(move || {
                access?.authorize(&request.domain)?;
                let name = DomainName::parse("domain", &request.domain)?;
                let spec = store.get_domain(&name)?.spec;
                let key = convert::key("key", request.key, &spec)?;
                let (domain_version, counts) = store.get_counts(&name, &[key])?;
                let counts = counts
                    .into_iter()
                    .next()
                    .ok_or_else(|| Status::internal("the store returned no counts for the key"))?
                    .counts;
                let mut rng = rng(request.seed);
                let theta = if request.dirichlet_sample {
                    dirichlet_draw(&counts, &mut rng)?
                } else {
                    mean(&counts)
                };
                let pmf = convert::priors::exploration(&theta, request.epsilon, &request.q_values)?;
                let action = draw_action(&pmf, &mut rng)?;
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

    type ExportPriorsStream = tokio_stream::Iter<std::vec::IntoIter<Result<Prior, Status>>>;

    async fn export_priors(
        &self,
        request: Request<ExportPriorsRequest>,
    ) -> Result<Response<Self::ExportPriorsStream>, Status> {
        let access = Access::of(&request);
        let domain = request.into_inner().domain;
        let log = CallLog::start(SERVICE, "ExportPriors", &domain);
        let store = self.store.clone();
        let priors = blocking(move || {
            access?.authorize(&domain)?;
            let name = DomainName::parse("domain", &domain)?;
            let (_record, table) = store.snapshot(&name)?;
            Ok(convert::priors::exported_priors(&table))
        })
        .await;
        let log = match &priors {
            Ok(priors) => log.keys(priors.len()),
            Err(_) => log,
        };
        log.finish(
            priors.map(|priors| tokio_stream::iter(priors.into_iter().map(Ok).collect::<Vec<_>>())),
        )
    }
}

/// A seeded generator when the client gave a seed, else a fresh one.
fn rng(seed: Option<u64>) -> Xoshiro256PlusPlus {
    match seed {
        Some(seed) => Xoshiro256PlusPlus::seed_from_u64(seed),
        None => Xoshiro256PlusPlus::from_rng(&mut rand::rng()),
    }
}

/// theta ~ Dir(counts). The counts come from the store, which keeps them
/// positive; checking here keeps a damaged store from panicking the draw.
fn dirichlet_draw(counts: &[f64], rng: &mut Xoshiro256PlusPlus) -> Result<Vec<f64>, Status> {
    if counts.iter().any(|c| !(c.is_finite() && *c > 0.0)) {
        return Err(Status::internal(format!(
            "stored counts {counts:?} are not a valid Dirichlet concentration"
        )));
    }
    Ok(sample_dirichlet(counts, rng))
}

/// Draws an action from `pmf` once it is checked to be a distribution.
fn draw_action(pmf: &[f64], rng: &mut Xoshiro256PlusPlus) -> Result<usize, Status> {
    let total: f64 = pmf.iter().sum();
    let valid =
        pmf.iter().all(|p| p.is_finite() && *p >= 0.0) && (total - 1.0).abs() <= PMF_TOLERANCE;
    let invalid = || Status::internal(format!("exploration pmf {pmf:?} is not a distribution"));
    if !valid {
        return Err(invalid());
    }
    Ok(WeightedIndex::new(pmf).map_err(|_| invalid())?.sample(rng))
}
