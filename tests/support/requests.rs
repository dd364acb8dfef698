//! Requests the tests build over and over: the `grid` domain, keys, policy
//! entries and submissions.

use action_priors::service::grpc::proto::{Domain, Key, KeyKind, PolicyEntry, SubmitPolicyRequest};

/// The domain most tests use: four actions, pseudocount 1.
pub const GRID: &str = "grid";

pub fn grid_domain() -> Domain {
    Domain {
        name: GRID.into(),
        actions: ["up", "down", "left", "right"].map(String::from).to_vec(),
        key_kind: KeyKind::State.into(),
        description: "a 4-action grid world".into(),
        ..Default::default()
    }
}

pub fn key(values: &[i64]) -> Key {
    Key {
        values: values.to_vec(),
    }
}

pub fn best(key: &[i64], actions: &[u32]) -> PolicyEntry {
    PolicyEntry {
        key: Some(self::key(key)),
        best_actions: actions.to_vec(),
        q_values: Vec::new(),
    }
}

pub fn q(key: &[i64], q_values: &[f64]) -> PolicyEntry {
    PolicyEntry {
        key: Some(self::key(key)),
        best_actions: Vec::new(),
        q_values: q_values.to_vec(),
    }
}

/// A policy for `grid`; the weight is left at its default of 1.
pub fn policy(id: &str, entries: Vec<PolicyEntry>) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        domain: GRID.into(),
        policy_id: id.into(),
        entries,
        ..Default::default()
    }
}

pub fn weighted(id: &str, weight: f64, entries: Vec<PolicyEntry>) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        weight: Some(weight),
        ..policy(id, entries)
    }
}

/// A policy for `grid` as packed columns: keys of `key_width` values each,
/// and for each key a flag (0 or 1) per action.
pub fn packed_policy(id: &str, key_width: u32, keys: &[i64], flags: &[u8]) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        key_width,
        packed_keys: keys.iter().flat_map(|v| v.to_le_bytes()).collect(),
        packed_best_actions: flags.to_vec(),
        ..policy(id, Vec::new())
    }
}
