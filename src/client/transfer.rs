//! The JSON Lines format of `action-priors export` and `import`.
//!
//! The first line holds the domain definition, `{"domain": {...}}` (the
//! fields of `actionpriors.v1.Domain` without the output-only ones); every
//! further line one key holding evidence, `{"key": [..], "evidence": [..]}`,
//! its counts minus the pseudocount, exactly as stored (floats are written in
//! shortest round-trip form and parsed back to the same bits).
//!
//! Import recreates the domain (CreateDomain: harmless when it exists with the
//! same definition) and loads the evidence as synthetic policies: for every
//! distinct evidence value `e`, policies of weight `e` whose entries name each
//! (key, action) holding `e` as the sole best action. Every (key, action) is
//! counted by exactly one such policy, so 0 + e reproduces `e` bit for bit.
//! Policy ids are digests of their content, so importing the same file twice
//! counts nothing the second time.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tonic::Status;

use super::{ConnectError, Connection};

use crate::service::grpc::proto::domains_client::DomainsClient;
use crate::service::grpc::proto::priors_client::PriorsClient;
use crate::service::grpc::proto::{
    self, CreateDomainRequest, ExportPriorsRequest, GetDomainRequest, SubmitPolicyRequest,
};

/// Entries per synthetic policy: keeps every request far below the server's
/// message size limit.
const ENTRIES_PER_POLICY: usize = 1000;

const IMPORT_LABEL: &str = "import";

#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error("the server refused: {0}")]
    Rpc(#[from] Status),
    #[error("i/o failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("line {line}: {message}")]
    Line { line: usize, message: String },
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DomainLine {
    domain: DomainDefinition,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DomainDefinition {
    name: String,
    actions: Vec<String>,
    /// The proto enum's name, e.g. `KEY_KIND_STATE`.
    key_kind: String,
    feature_names: Vec<String>,
    pseudocount: Option<f64>,
    key_scheme: String,
    description: String,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyLine {
    key: Vec<i64>,
    evidence: Vec<f64>,
}

/// What an import did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImportSummary {
    pub domain: String,
    pub keys: usize,
    pub policies: usize,
    /// Synthetic policies the domain already held (a repeated import).
    pub duplicates: usize,
}

/// Writes `domain` and its priors to `out`; returns the number of keys.
pub async fn export(
    channel: Connection,
    domain: &str,
    out: &mut impl Write,
) -> Result<usize, TransferError> {
    let definition = DomainsClient::new(channel.clone())
        .get_domain(GetDomainRequest {
            name: domain.to_owned(),
        })
        .await?
        .into_inner();
    write_line(
        out,
        &DomainLine {
            domain: definition.into(),
        },
    )?;
    let mut priors = PriorsClient::new(channel)
        .export_priors(ExportPriorsRequest {
            domain: domain.to_owned(),
        })
        .await?
        .into_inner();
    let mut keys = 0;
    while let Some(prior) = priors.message().await? {
        write_line(
            out,
            &KeyLine {
                key: prior.key.unwrap_or_default().values,
                evidence: prior.evidence,
            },
        )?;
        keys += 1;
    }
    out.flush()?;
    Ok(keys)
}

/// Recreates the domain written by [`export`] and loads its evidence.
pub async fn import(
    channel: Connection,
    input: impl BufRead,
) -> Result<ImportSummary, TransferError> {
    let mut lines = input.lines().enumerate().map(|(i, line)| (i + 1, line));
    let (line, first) = lines.next().ok_or(TransferError::Line {
        line: 1,
        message: "the input is empty; the first line must define the domain".into(),
    })?;
    let DomainLine { domain: definition } = parse_line(line, &first?)?;
    let domain = DomainsClient::new(channel.clone())
        .create_domain(CreateDomainRequest {
            domain: Some(
                definition
                    .try_into()
                    .map_err(|message| TransferError::Line { line, message })?,
            ),
        })
        .await?
        .into_inner();

    // Every (key, action) holding evidence, grouped by the evidence's bits.
    let mut groups: BTreeMap<u64, Vec<(Vec<i64>, u32)>> = BTreeMap::new();
    let mut keys = 0;
    for (line, text) in lines {
        let KeyLine { key, evidence } = parse_line(line, &text?)?;
        if evidence.len() != domain.actions.len() {
            return Err(TransferError::Line {
                line,
                message: format!(
                    "evidence has {} values but the domain has {} actions",
                    evidence.len(),
                    domain.actions.len()
                ),
            });
        }
        for (action, e) in (0u32..).zip(evidence) {
            if !(e.is_finite() && e >= 0.0) {
                return Err(TransferError::Line {
                    line,
                    message: format!("evidence must be finite and non-negative, got {e}"),
                });
            }
            if e > 0.0 {
                groups
                    .entry(e.to_bits())
                    .or_default()
                    .push((key.clone(), action));
            }
        }
        keys += 1;
    }

    let mut priors = PriorsClient::new(channel);
    let mut summary = ImportSummary {
        domain: domain.name.clone(),
        keys,
        policies: 0,
        duplicates: 0,
    };
    for (bits, mut entries) in groups {
        // Sorted, so the same evidence always makes the same policies.
        entries.sort_unstable();
        for chunk in entries.chunks(ENTRIES_PER_POLICY) {
            let outcome = priors
                .submit_policy(synthetic_policy(&domain.name, f64::from_bits(bits), chunk))
                .await?
                .into_inner();
            summary.policies += 1;
            summary.duplicates += usize::from(outcome.duplicate);
        }
    }
    Ok(summary)
}

/// A policy of weight `weight` naming each (key, action) as the best action,
/// its id a digest of its content.
fn synthetic_policy(domain: &str, weight: f64, entries: &[(Vec<i64>, u32)]) -> SubmitPolicyRequest {
    let mut hasher = Sha256::new();
    hasher.update(weight.to_bits().to_le_bytes());
    for (key, action) in entries {
        hasher.update((key.len() as u64).to_le_bytes());
        for v in key {
            hasher.update(v.to_le_bytes());
        }
        hasher.update(action.to_le_bytes());
    }
    let digest = hasher.finalize();
    let id: String = digest[..16].iter().map(|b| format!("{b:02x}")).collect();
    SubmitPolicyRequest {
        domain: domain.to_owned(),
        policy_id: format!("import-{id}"),
        weight: Some(weight),
        label: IMPORT_LABEL.to_owned(),
        entries: entries
            .iter()
            .map(|(key, action)| proto::PolicyEntry {
                key: Some(proto::Key {
                    values: key.clone(),
                }),
                best_actions: vec![*action],
                q_values: Vec::new(),
            })
            .collect(),
        ..Default::default()
    }
}

fn write_line(out: &mut impl Write, line: &impl Serialize) -> Result<(), TransferError> {
    serde_json::to_writer(&mut *out, line).map_err(std::io::Error::from)?;
    out.write_all(b"\n")?;
    Ok(())
}

fn parse_line<T: for<'de> Deserialize<'de>>(line: usize, text: &str) -> Result<T, TransferError> {
    serde_json::from_str(text).map_err(|e| TransferError::Line {
        line,
        message: e.to_string(),
    })
}

impl From<proto::Domain> for DomainDefinition {
    fn from(domain: proto::Domain) -> Self {
        DomainDefinition {
            key_kind: domain.key_kind().as_str_name().to_owned(),
            name: domain.name,
            actions: domain.actions,
            feature_names: domain.feature_names,
            pseudocount: domain.pseudocount,
            key_scheme: domain.key_scheme,
            description: domain.description,
        }
    }
}

impl TryFrom<DomainDefinition> for proto::Domain {
    type Error = String;

    fn try_from(definition: DomainDefinition) -> Result<Self, String> {
        let key_kind = proto::KeyKind::from_str_name(&definition.key_kind)
            .ok_or_else(|| format!("unknown key_kind {:?}", definition.key_kind))?;
        Ok(proto::Domain {
            name: definition.name,
            actions: definition.actions,
            key_kind: key_kind.into(),
            feature_names: definition.feature_names,
            pseudocount: definition.pseudocount,
            key_scheme: definition.key_scheme,
            description: definition.description,
            ..Default::default()
        })
    }
}
