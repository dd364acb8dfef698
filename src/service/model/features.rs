//! AnalyzeFeatures on a stored domain: which domains have features to
//! choose from, and the analysis of their evidence at one version.

use super::{DomainName, DomainRecord, ValidationError};
use crate::engine::prior::{
    FeatureAnalysis, KeyKind, PriorTable, SelectionError, analyze_features, validate_threshold,
};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeaturesError {
    #[error("domain {0} is keyed by states; features are chosen for observation keys")]
    StateKeyed(DomainName),
    #[error("domain {domain}: {source}")]
    Selection {
        domain: DomainName,
        source: SelectionError,
    },
}

/// The request's threshold, if any, checked.
pub fn feature_threshold(threshold: Option<f64>) -> Result<Option<f64>, ValidationError> {
    threshold
        .map(|t| validate_threshold(t).map_err(|e| ValidationError::new("threshold", e)))
        .transpose()
}

/// The analysis of `table`, the evidence of `record`'s domain at its version.
pub fn analyze_domain_features(
    record: &DomainRecord,
    table: &PriorTable,
    threshold: Option<f64>,
) -> Result<FeatureAnalysis, FeaturesError> {
    let spec = &record.spec;
    if spec.key_kind == KeyKind::State {
        return Err(FeaturesError::StateKeyed(spec.name.clone()));
    }
    analyze_features(table, spec.feature_names.len(), threshold).map_err(|source| {
        FeaturesError::Selection {
            domain: spec.name.clone(),
            source,
        }
    })
}
