//! `actionpriors.v1.Domains` messages to and from the model.

use crate::engine::prior::{FeatureAnalysis, KeyKind};
use crate::service::grpc::proto;
use crate::service::model::{DomainRecord, DomainSpec, ValidationError};

/// A domain definition from CreateDomain; output-only fields are ignored.
pub fn domain_spec(domain: Option<proto::Domain>) -> Result<DomainSpec, ValidationError> {
    let domain = domain.ok_or_else(|| ValidationError::new("domain", "is required"))?;
    let key_kind = match proto::KeyKind::try_from(domain.key_kind) {
        Ok(proto::KeyKind::State) => KeyKind::State,
        Ok(proto::KeyKind::Observation) => KeyKind::Observation,
        Ok(proto::KeyKind::Unspecified) | Err(_) => {
            return Err(ValidationError::new(
                "domain.key_kind",
                "must be KEY_KIND_STATE or KEY_KIND_OBSERVATION",
            ));
        }
    };
    DomainSpec::new(
        &domain.name,
        domain.actions,
        key_kind,
        domain.feature_names,
        domain.pseudocount,
        &domain.key_scheme,
        domain.description,
    )?
    .with_key_width(domain.key_width)
}

impl From<DomainRecord> for proto::Domain {
    fn from(record: DomainRecord) -> Self {
        let spec = record.spec;
        let key_kind = match spec.key_kind {
            KeyKind::State => proto::KeyKind::State,
            KeyKind::Observation => proto::KeyKind::Observation,
        };
        proto::Domain {
            name: spec.name.to_string(),
            actions: spec.actions,
            key_kind: key_kind.into(),
            feature_names: spec.feature_names,
            pseudocount: Some(spec.pseudocount),
            key_scheme: spec.key_scheme,
            description: spec.description,
            version: record.version,
            policy_count: record.policy_count,
            key_count: record.key_count,
            // At most MAX_KEY_LEN (64).
            key_width: spec.key_width.map(|width| width as u32),
        }
    }
}

/// AnalyzeFeatures' answer: `analysis` of `record`'s evidence, each score
/// named after the domain's feature.
pub fn feature_analysis(
    record: &DomainRecord,
    analysis: FeatureAnalysis,
) -> proto::AnalyzeFeaturesResponse {
    let features = record
        .spec
        .feature_names
        .iter()
        .zip(analysis.features)
        .map(|(name, score)| proto::FeatureScore {
            name: name.clone(),
            entropy_without: score.entropy_without,
            delta: score.delta,
            kept: score.kept,
        })
        .collect();
    proto::AnalyzeFeaturesResponse {
        version: record.version,
        entropy: analysis.entropy,
        features,
        threshold: analysis.threshold,
    }
}
