//! Arbitrary bytes as the requests clients send, through the validation the
//! services run: decoding may fail, validation may refuse, nothing may panic.

#![no_main]

use std::sync::LazyLock;

use action_priors::service::grpc::proto::{
    CreateDomainRequest, ExploreRequest, GetPriorsRequest, SubmitPolicyRequest,
};
use action_priors::service::grpc::validation;
use action_priors::engine::prior::{KeyKind, Sampler};
use action_priors::service::model::{DomainName, DomainSpec};
use libfuzzer_sys::fuzz_target;
use prost::Message;

/// The domain requests are checked against: four actions, keys of 2 values.
static SPEC: LazyLock<DomainSpec> = LazyLock::new(|| {
    let actions = ["up", "down", "left", "right"].map(String::from).to_vec();
    let features = vec!["x".into(), "y".into()];
    DomainSpec::new("grid", actions, KeyKind::State, features, None, "", String::new())
        .expect("a valid domain")
});

fuzz_target!(|data: &[u8]| {
    // The first byte picks the request type, the rest is its encoding.
    let Some((&kind, bytes)) = data.split_first() else {
        return;
    };
    let spec = &*SPEC;
    match kind % 4 {
        0 => {
            if let Ok(request) = CreateDomainRequest::decode(bytes) {
                let _ = validation::domain_spec(request.domain);
            }
        }
        1 => {
            if let Ok(request) = SubmitPolicyRequest::decode(bytes) {
                let _ = DomainName::parse("domain", &request.domain);
                let _ = validation::submission(spec.name.clone(), request, spec);
            }
        }
        2 => {
            if let Ok(mut request) = GetPriorsRequest::decode(bytes) {
                let _ = DomainName::parse("domain", &request.domain);
                let _ = validation::requested_keys(&mut request).check(spec);
            }
        }
        _ => {
            if let Ok(request) = ExploreRequest::decode(bytes) {
                let _ = DomainName::parse("domain", &request.domain);
                if validation::key("key", request.key, spec).is_ok() {
                    let q_values = (!request.q_values.is_empty()).then_some(&request.q_values[..]);
                    let _ = Sampler::new(request.seed.unwrap_or_default()).explore(
                        &[1.0; 4],
                        request.dirichlet_sample,
                        request.epsilon,
                        q_values,
                    );
                }
            }
        }
    }
});
