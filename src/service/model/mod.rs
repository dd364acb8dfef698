//! The service's own vocabulary, validated once at construction: a domain's
//! definition, a submitted policy. The gRPC layer converts its generated types
//! into these; the store only ever sees values that passed validation.

mod features;
mod policy;
mod runs;

use serde::{Deserialize, Serialize};

use crate::engine::learner::{CommitRule, LearnerError, OnlineConfig};
pub use features::{FeaturesError, analyze_domain_features, feature_threshold};
pub use policy::Fingerprint;
pub use runs::{RunDefinition, RunProgress, RunRecord, RunState, TaskCurve};

use crate::engine::domain::KeyScheme;
use crate::engine::prior::{Key, KeyKind, MAX_KEY_LEN, PSEUDOCOUNT_RANGE, PriorError};

/// Bad input, naming the request field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ValidationError {
    pub field: String,
    pub message: String,
}

impl ValidationError {
    pub fn new(field: impl Into<String>, message: impl std::fmt::Display) -> Self {
        ValidationError {
            field: field.into(),
            message: message.to_string(),
        }
    }

    pub fn from_prior(field: impl Into<String>, error: PriorError) -> Self {
        ValidationError::new(field, error)
    }

    /// A learner settings error, naming the member of `field` at fault (the
    /// step cap and the prior sit beside the settings, at the top of a run's
    /// spec).
    pub fn from_learner(field: &str, error: LearnerError) -> Self {
        let member = match &error {
            LearnerError::InvalidSchedule {
                name: "epsilon", ..
            } => "epsilon",
            LearnerError::InvalidSchedule { .. } => "learning_rate",
            LearnerError::InvalidGamma(_) => "gamma",
            LearnerError::InvalidInitialQ(_) => "initial_q",
            LearnerError::InvalidPart { .. } | LearnerError::ShapedTrust => "exploration",
            LearnerError::ZeroStepCap => return ValidationError::new("step_cap", error),
            LearnerError::PriorShape { .. } => return ValidationError::new("prior", error),
        };
        ValidationError::new(format!("{field}.{member}"), error)
    }
}

pub const MAX_DOMAIN_NAME_LEN: usize = 64;
pub const MIN_ACTIONS: usize = 2;
pub const MAX_ACTIONS: usize = 256;
/// Longest action or feature name, in bytes.
pub const MAX_NAME_LEN: usize = 128;
/// Longest policy id or run request id, in bytes.
pub const MAX_ID_LEN: usize = 256;
/// Longest policy label, in bytes.
pub const MAX_LABEL_LEN: usize = 1024;
/// Longest domain description, in bytes.
pub const MAX_DESCRIPTION_LEN: usize = 4096;

/// Refuses `value` when it is longer than `max` bytes.
pub fn check_len(field: &str, value: &str, max: usize) -> Result<(), ValidationError> {
    if value.len() > max {
        return Err(ValidationError::new(
            field,
            format!("has {} bytes, at most {max} are allowed", value.len()),
        ));
    }
    Ok(())
}

/// A policy id: 1 to [`MAX_ID_LEN`] bytes.
pub fn policy_id(field: &str, id: &str) -> Result<(), ValidationError> {
    if id.is_empty() {
        return Err(ValidationError::new(field, "must not be empty"));
    }
    check_len(field, id, MAX_ID_LEN)
}

/// A domain name: lowercase letters, digits, `.`, `_`, `-`; 1 to 64 characters.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct DomainName(String);

impl DomainName {
    pub fn parse(field: &str, name: &str) -> Result<Self, ValidationError> {
        if name.is_empty() {
            return Err(ValidationError::new(field, "must not be empty"));
        }
        if name.len() > MAX_DOMAIN_NAME_LEN {
            return Err(ValidationError::new(
                field,
                format!(
                    "has {} characters, at most {MAX_DOMAIN_NAME_LEN} are allowed",
                    name.len()
                ),
            ));
        }
        if let Some(c) = name.chars().find(|c| {
            !(c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, '.' | '_' | '-'))
        }) {
            return Err(ValidationError::new(
                field,
                format!(
                    "character {c:?} is not allowed (lowercase letters, digits, '.', '_', '-')"
                ),
            ));
        }
        Ok(DomainName(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for DomainName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// What defines a domain; two definitions are "the same" when everything but
/// the description matches.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainSpec {
    pub name: DomainName,
    pub actions: Vec<String>,
    pub key_kind: KeyKind,
    pub feature_names: Vec<String>,
    /// alpha0, added to every action's count.
    pub pseudocount: f64,
    /// `custom`, or a built-in scheme such as `factory.state` or `factory.phi3`.
    pub key_scheme: String,
    pub description: String,
    /// How many values every key holds: declared at creation, the feature
    /// count of a domain with feature names, or else fixed by the first
    /// policy counted; None until then.
    pub key_width: Option<usize>,
}

pub const CUSTOM_KEY_SCHEME: &str = "custom";

impl DomainSpec {
    /// Checks every field; `pseudocount` None means 1, an empty scheme `custom`.
    pub fn new(
        name: &str,
        actions: Vec<String>,
        key_kind: KeyKind,
        feature_names: Vec<String>,
        pseudocount: Option<f64>,
        key_scheme: &str,
        description: String,
    ) -> Result<Self, ValidationError> {
        let name = DomainName::parse("domain.name", name)?;
        if !(MIN_ACTIONS..=MAX_ACTIONS).contains(&actions.len()) {
            return Err(ValidationError::new(
                "domain.actions",
                format!(
                    "has {} actions, {MIN_ACTIONS} to {MAX_ACTIONS} are required",
                    actions.len()
                ),
            ));
        }
        check_names("domain.actions", "action", &actions)?;
        if feature_names.len() > MAX_KEY_LEN {
            return Err(ValidationError::new(
                "domain.feature_names",
                format!(
                    "has {} names but a key holds at most {MAX_KEY_LEN} values",
                    feature_names.len()
                ),
            ));
        }
        check_names("domain.feature_names", "feature", &feature_names)?;
        let pseudocount = pseudocount.unwrap_or(1.0);
        if !PSEUDOCOUNT_RANGE.contains(&pseudocount) {
            return Err(ValidationError::from_prior(
                "domain.pseudocount",
                PriorError::InvalidPseudocount(pseudocount),
            ));
        }
        let key_scheme = if key_scheme.is_empty() {
            CUSTOM_KEY_SCHEME
        } else {
            key_scheme
        };
        if key_scheme != CUSTOM_KEY_SCHEME {
            let scheme = KeyScheme::ALL
                .into_iter()
                .find(|scheme| scheme.name() == key_scheme)
                .ok_or_else(|| {
                    let known: Vec<_> = KeyScheme::ALL.iter().map(KeyScheme::name).collect();
                    ValidationError::new(
                        "domain.key_scheme",
                        format!(
                            "unknown scheme {key_scheme:?}: {CUSTOM_KEY_SCHEME} or one of {}",
                            known.join(", ")
                        ),
                    )
                })?;
            if scheme.key_kind() != key_kind {
                return Err(ValidationError::new(
                    "domain.key_kind",
                    format!("{key_scheme} keys are {:?} keys", scheme.key_kind()),
                ));
            }
        }
        check_len("domain.description", &description, MAX_DESCRIPTION_LEN)?;
        Ok(DomainSpec {
            key_width: DomainSpec::stored_key_width(None, &feature_names),
            name,
            actions,
            key_kind,
            feature_names,
            pseudocount,
            key_scheme: key_scheme.to_owned(),
            description,
        })
    }

    /// The spec with its key width declared (`None`: fixed by the first
    /// policy counted); a domain with feature names has as many.
    pub fn with_key_width(mut self, key_width: Option<u32>) -> Result<Self, ValidationError> {
        let Some(width) = key_width else {
            return Ok(self);
        };
        let width = width as usize;
        if !(1..=MAX_KEY_LEN).contains(&width) {
            return Err(ValidationError::new(
                "domain.key_width",
                format!("is {width}, a key holds 1 to {MAX_KEY_LEN} values"),
            ));
        }
        if self.key_width.is_some_and(|features| features != width) {
            return Err(ValidationError::new(
                "domain.key_width",
                format!(
                    "is {width} but the domain has {} features",
                    self.feature_names.len()
                ),
            ));
        }
        self.key_width = Some(width);
        Ok(self)
    }

    /// A spec's key width: `stored` (None: not fixed yet), or
    /// the feature count of a domain with feature names.
    pub fn stored_key_width(stored: Option<usize>, feature_names: &[String]) -> Option<usize> {
        stored.or((!feature_names.is_empty()).then_some(feature_names.len()))
    }

    /// This spec, or, while its key width is not fixed, a copy whose width
    /// is `key`'s: what a request's other keys must match.
    pub fn with_width_of(&self, key: &[i64]) -> std::borrow::Cow<'_, DomainSpec> {
        match self.key_width {
            Some(_) => std::borrow::Cow::Borrowed(self),
            None => std::borrow::Cow::Owned(DomainSpec {
                key_width: Some(key.len()),
                ..self.clone()
            }),
        }
    }

    pub fn n_actions(&self) -> usize {
        self.actions.len()
    }

    /// Whether `other` defines the same domain (the description may differ,
    /// and a key width that one of them leaves to the first key).
    pub fn same_definition(&self, other: &DomainSpec) -> bool {
        let widths_agree = match (self.key_width, other.key_width) {
            (Some(a), Some(b)) => a == b,
            _ => true,
        };
        widths_agree
            && self.name == other.name
            && self.actions == other.actions
            && self.key_kind == other.key_kind
            && self.feature_names == other.feature_names
            && self.pseudocount.to_bits() == other.pseudocount.to_bits()
            && self.key_scheme == other.key_scheme
    }

    /// Checks a key against the domain: 1..=64 values, and as many as there
    /// are feature names when those are given, or as the domain's key width
    /// once fixed.
    pub fn check_key(&self, field: &str, key: &[i64]) -> Result<(), ValidationError> {
        crate::engine::prior::validate_key(key)
            .map_err(|e| ValidationError::from_prior(field, e))?;
        match self.key_width {
            Some(width) if key.len() != width => {
                let expected = if self.feature_names.is_empty() {
                    format!("the domain's keys have {width}")
                } else {
                    format!("the domain has {width} features")
                };
                Err(ValidationError::new(
                    field,
                    format!("has {} values but {expected}", key.len()),
                ))
            }
            _ => Ok(()),
        }
    }
}

/// Names (of actions or features) that are non-empty, bounded and distinct.
fn check_names(field: &str, what: &str, names: &[String]) -> Result<(), ValidationError> {
    for (i, name) in names.iter().enumerate() {
        let field = format!("{field}[{i}]");
        if name.is_empty() {
            return Err(ValidationError::new(field, "must not be empty"));
        }
        check_len(&field, name, MAX_NAME_LEN)?;
        if names[..i].contains(name) {
            return Err(ValidationError::new(
                field,
                format!("duplicate {what} name {name:?}"),
            ));
        }
    }
    Ok(())
}

/// A stored domain: its definition and the figures the store keeps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainRecord {
    pub spec: DomainSpec,
    /// Incremented by every change to the domain's counts.
    pub version: u64,
    /// Policies counted now (retracted ones excluded).
    pub policy_count: u64,
    /// Keys holding evidence.
    pub key_count: u64,
}

/// A validated policy's entries, each a key and its tied-best actions
/// (sorted, distinct, in range), kept as flat columns: a policy of many
/// entries costs no allocation per entry.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyEntries {
    values: Vec<i64>,
    actions: Vec<usize>,
    /// Per entry, where its key ends in `values` and its actions in `actions`.
    ends: Vec<(usize, usize)>,
}

impl PolicyEntries {
    /// Room for `entries` entries whose keys hold `key_values` values in all.
    pub fn with_capacity(entries: usize, key_values: usize) -> Self {
        PolicyEntries {
            values: Vec::with_capacity(key_values),
            actions: Vec::with_capacity(entries),
            ends: Vec::with_capacity(entries),
        }
    }

    pub fn push(&mut self, key: &[i64], best_actions: &[usize]) {
        self.values.extend_from_slice(key);
        self.actions.extend_from_slice(best_actions);
        self.ends.push((self.values.len(), self.actions.len()));
    }

    pub fn len(&self) -> usize {
        self.ends.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// Each entry's key values and tied-best actions, in order.
    pub fn iter(&self) -> impl Iterator<Item = (&[i64], &[usize])> {
        let starts = std::iter::once((0, 0)).chain(self.ends.iter().copied());
        starts
            .zip(&self.ends)
            .map(|((key, actions), &(key_end, actions_end))| {
                (
                    &self.values[key..key_end],
                    &self.actions[actions..actions_end],
                )
            })
    }
}

impl<'a> FromIterator<(&'a [i64], &'a [usize])> for PolicyEntries {
    fn from_iter<I: IntoIterator<Item = (&'a [i64], &'a [usize])>>(entries: I) -> Self {
        let mut collected = PolicyEntries::default();
        for (key, best_actions) in entries {
            collected.push(key, best_actions);
        }
        collected
    }
}

/// A policy that passed validation against its domain.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySubmission {
    pub domain: DomainName,
    pub policy_id: String,
    pub weight: f64,
    pub label: String,
    pub entries: PolicyEntries,
    /// A digest of the request's content (entries as sent, weight, tolerance;
    /// [`Fingerprint`]): a retry with the same id must carry the same
    /// fingerprint.
    pub fingerprint: [u8; 32],
    /// The fingerprint an earlier build gave this same submission, which a
    /// stored policy may carry ([`PolicySubmission::matches`]).
    pub earlier_fingerprint: Option<[u8; 32]>,
}

/// What a submission did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubmitOutcome {
    pub domain_version: u64,
    pub entries_applied: u64,
    /// The same policy was submitted before: nothing was counted this time.
    pub duplicate: bool,
}

/// A stored policy, as ListPolicies shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyInfo {
    pub policy_id: String,
    pub weight: f64,
    pub label: String,
    pub entry_count: u64,
    /// Milliseconds since the Unix epoch.
    pub submitted_at_ms: u64,
    pub retracted: bool,
}

/// The Dirichlet counts at one key, pseudocount included.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyCounts {
    pub key: Key,
    pub counts: Vec<f64>,
    /// False when no policy has counted here: `counts` is then the hyperprior.
    pub observed: bool,
}

/// How a learning session opens, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionOpening {
    pub domain: DomainName,
    pub config: OnlineConfig,
    /// None: a random seed.
    pub seed: Option<u64>,
    /// What to submit at the close; None: nothing.
    pub commit: Option<CommitPlan>,
    /// The environments stepping the session, at least 1.
    pub environments: usize,
    /// Which states the greedy policy covers at the close.
    pub commit_rule: CommitRule,
}

/// The policy a session submits when it closes.
#[derive(Clone, Debug, PartialEq)]
pub struct CommitPlan {
    pub policy_id: String,
    pub weight: f64,
    pub label: String,
}
