//! The JSON Lines format of `action-priors export` and `import`.
//!
//! The first line holds the domain definition, `{"domain": {...}}` (the
//! fields of `actionpriors.v1.Domain` without the output-only ones); every
//! further line one key holding evidence, `{"key": [..], "evidence": [..]}`,
//! its counts minus the pseudocount, exactly as stored (floats are written in
//! shortest round-trip form and parsed back to the same bits).
//!
//! Import reads the whole file first, recreates the domain (CreateDomain:
//! harmless when it exists with the same definition) and loads the evidence
//! as synthetic policies: for every distinct evidence value `e`, policies of
//! weight `e` whose entries name each (key, action) holding `e` as the sole
//! best action. Every (key, action) is counted by exactly one such policy, so
//! 0 + e reproduces `e` bit for bit. Policy ids are digests of their content,
//! so importing the same file twice counts nothing the second time.
//!
//! A domain that already holds evidence is refused unless the caller says
//! what to do with it ([`Existing`]): counts added to counts are no longer
//! the file's.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tonic::Status;

use super::{ConnectError, Connection};

use crate::service::grpc::proto::domains_client::DomainsClient;
use crate::service::grpc::proto::priors_client::PriorsClient;
use crate::service::grpc::proto::{
    self, CreateDomainRequest, DeleteDomainRequest, ExportPriorsRequest, GetDomainRequest,
    SubmitPolicyRequest,
};

/// Entries per synthetic policy: keeps every request far below the server's
/// message size limit.
const ENTRIES_PER_POLICY: usize = 1000;

const IMPORT_LABEL: &str = "import";

#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error("{}", super::status_line(.0))]
    Rpc(#[from] Status),
    #[error("i/o failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("line {line}: {message}")]
    Line { line: usize, message: String },
    #[error(
        "domain {domain:?} already holds evidence ({keys} keys from {policies} policies): \
         importing would add the file's counts to it; pass --merge to add them \
         or --replace to replace the domain with the file's"
    )]
    HoldsEvidence {
        domain: String,
        keys: u64,
        policies: u64,
    },
}

/// What an import does to a domain that already holds evidence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Existing {
    /// Change nothing and fail with [`TransferError::HoldsEvidence`].
    Refuse,
    /// Add the file's counts to the domain's (a file imported before adds
    /// nothing again).
    Merge,
    /// Delete the domain, its policies and definition, and load the file's.
    Replace,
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
    /// Absent from files written before domains had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    key_width: Option<u32>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyLine {
    key: Vec<i64>,
    evidence: Vec<f64>,
}

/// What an import did.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportSummary {
    pub domain: String,
    pub keys: usize,
    pub policies: usize,
    /// Synthetic policies the domain already held (a repeated import).
    pub duplicates: usize,
    /// The evidence the import added: the sum of its new policies' counts.
    pub counts_added: f64,
    /// Whether a domain that held evidence was deleted first.
    pub replaced: bool,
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

/// Recreates the domain written by [`export`] and loads its evidence; what
/// happens to evidence the domain already holds is `existing`'s.
pub async fn import(
    channel: Connection,
    input: impl BufRead,
    existing: Existing,
) -> Result<ImportSummary, TransferError> {
    // All of it first: a bad line must not leave half an import, or a
    // replaced domain deleted.
    let (line, definition, groups, keys) = read_file(input)?;
    let definition: proto::Domain = definition
        .try_into()
        .map_err(|message| TransferError::Line { line, message })?;
    let name = definition.name.clone();

    let mut domains = DomainsClient::new(channel.clone());
    let held = match domains
        .get_domain(GetDomainRequest { name: name.clone() })
        .await
    {
        Ok(domain) => Some(domain.into_inner()),
        Err(status) if status.code() == tonic::Code::NotFound => None,
        Err(status) => return Err(status.into()),
    };
    let held = held.filter(|domain| domain.key_count > 0 || domain.policy_count > 0);
    let replaced = match (held, existing) {
        (None, _) | (Some(_), Existing::Merge) => false,
        (Some(domain), Existing::Refuse) => {
            return Err(TransferError::HoldsEvidence {
                domain: name,
                keys: domain.key_count,
                policies: domain.policy_count,
            });
        }
        (Some(_), Existing::Replace) => {
            domains
                .delete_domain(DeleteDomainRequest { name: name.clone() })
                .await?;
            true
        }
    };
    domains
        .create_domain(CreateDomainRequest {
            domain: Some(definition),
        })
        .await?;

    let mut priors = PriorsClient::new(channel);
    let mut summary = ImportSummary {
        domain: name,
        keys,
        policies: 0,
        duplicates: 0,
        counts_added: 0.0,
        replaced,
    };
    for (bits, mut entries) in groups {
        // Sorted, so the same evidence always makes the same policies.
        entries.sort_unstable();
        let weight = f64::from_bits(bits);
        for chunk in entries.chunks(ENTRIES_PER_POLICY) {
            let outcome = priors
                .submit_policy(synthetic_policy(&summary.domain, weight, chunk))
                .await?
                .into_inner();
            summary.policies += 1;
            if outcome.duplicate {
                summary.duplicates += 1;
            } else {
                summary.counts_added += weight * chunk.len() as f64;
            }
        }
    }
    Ok(summary)
}

/// Every (key, action) holding evidence, grouped by the evidence's bits.
type Groups = BTreeMap<u64, Vec<(Vec<i64>, u32)>>;

/// An export file: the line of its definition, the definition, its evidence
/// and its number of keys.
fn read_file(
    input: impl BufRead,
) -> Result<(usize, DomainDefinition, Groups, usize), TransferError> {
    let mut lines = input.lines().enumerate().map(|(i, line)| (i + 1, line));
    let (line, first) = lines.next().ok_or(TransferError::Line {
        line: 1,
        message: "the input is empty; the first line must define the domain".into(),
    })?;
    let DomainLine { domain: definition } = parse_line(line, &first?)?;
    let mut groups = Groups::new();
    let mut keys = 0;
    for (line, text) in lines {
        let KeyLine { key, evidence } = parse_line(line, &text?)?;
        if evidence.len() != definition.actions.len() {
            return Err(TransferError::Line {
                line,
                message: format!(
                    "evidence has {} values but the domain has {} actions",
                    evidence.len(),
                    definition.actions.len()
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
    Ok((line, definition, groups, keys))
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
            key_width: domain.key_width,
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
            key_width: definition.key_width,
            ..Default::default()
        })
    }
}
