//! `actionpriors.v1.Domains`.

use std::sync::Arc;

use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use super::access::Access;
use super::call_log::CallLog;
use super::proto::domains_server::{Domains, DomainsServer};
use super::proto::{
    AnalyzeFeaturesRequest, AnalyzeFeaturesResponse, CreateDomainRequest, DeleteDomainRequest,
    DeleteDomainResponse, Domain, GetDomainRequest, ListDomainsRequest, ListDomainsResponse,
};
use super::{blocking, convert};
use crate::service::model::{analyze_domain_features, feature_threshold};
use crate::service::store::PriorStore;

const SERVICE: &str = <DomainsServer<DomainsService> as NamedService>::NAME;

pub struct DomainsService {
    store: Arc<dyn PriorStore>,
}

impl DomainsService {
    pub fn new(store: Arc<dyn PriorStore>) -> Self {
        DomainsService { store }
    }
}

#[tonic::async_trait]
impl Domains for DomainsService {
    async fn create_domain(
        &self,
        request: Request<CreateDomainRequest>,
    ) -> Result<Response<Domain>, Status> {
        let access = Access::of(&request);
        let domain = request.into_inner().domain;
        let name = domain.as_ref().map_or_else(String::new, |d| d.name.clone());
        let log = CallLog::start(SERVICE, "CreateDomain", &name);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                access?.authorize(&name)?;
                let spec = convert::domains::domain_spec(domain)?;
                let (record, _created) = store.create_domain(spec)?;
                Ok(record.into())
            })
            .await,
        )
    }

    async fn get_domain(
        &self,
        request: Request<GetDomainRequest>,
    ) -> Result<Response<Domain>, Status> {
        let access = Access::of(&request);
        let name = request.into_inner().name;
        let log = CallLog::start(SERVICE, "GetDomain", &name);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let name = access?.domain("name", &name)?;
                Ok(store.get_domain(&name)?.into())
            })
            .await,
        )
    }

    async fn list_domains(
        &self,
        request: Request<ListDomainsRequest>,
    ) -> Result<Response<ListDomainsResponse>, Status> {
        let access = Access::of(&request);
        let log = CallLog::start(SERVICE, "ListDomains", "");
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let access = access?;
                let domains = store.list_domains()?;
                Ok(ListDomainsResponse {
                    domains: domains
                        .into_iter()
                        .filter(|record| access.may(record.spec.name.as_str()))
                        .map(Domain::from)
                        .collect(),
                })
            })
            .await,
        )
    }

    async fn delete_domain(
        &self,
        request: Request<DeleteDomainRequest>,
    ) -> Result<Response<DeleteDomainResponse>, Status> {
        let access = Access::of(&request);
        let name = request.into_inner().name;
        let log = CallLog::start(SERVICE, "DeleteDomain", &name);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let name = access?.domain("name", &name)?;
                store.delete_domain(&name)?;
                Ok(DeleteDomainResponse {})
            })
            .await,
        )
    }

    async fn analyze_features(
        &self,
        request: Request<AnalyzeFeaturesRequest>,
    ) -> Result<Response<AnalyzeFeaturesResponse>, Status> {
        let access = Access::of(&request);
        let request = request.into_inner();
        let log = CallLog::start(SERVICE, "AnalyzeFeatures", &request.domain);
        let store = self.store.clone();
        log.finish(
            blocking(move || {
                let name = access?.domain("domain", &request.domain)?;
                let threshold = feature_threshold(request.threshold)?;
                // One snapshot: the evidence and the version it is at.
                let (record, table) = store.snapshot(&name)?;
                let analysis = analyze_domain_features(&record, &table, threshold)?;
                Ok(convert::domains::feature_analysis(&record, analysis))
            })
            .await,
        )
    }
}
