//! The learning runs' records and the queue they wait in, behind one trait
//! that both backends implement: sled in the memory of its one process,
//! PostgreSQL in the database, where any replica claims any queued run.
//!
//! A run is queued with what it was admitted with ([`RunInputs`]), claimed
//! by one holder (a replica id) under a lease the holder renews, written
//! only while that holder still holds it, and ended interrupted by anyone
//! once the lease has expired.

use std::time::Duration;

use super::StoreError;
use super::sled_store::codec::{self, Reader};
use crate::engine::prior::{Key, PriorTable, Pseudocount};
use crate::service::model::{DomainRecord, DomainSpec, RunRecord};

/// What a run was admitted with, read from the store when it was started
/// and handed to whichever process executes it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunInputs {
    /// The stored prior it reads, as it stood then.
    pub snapshot: Option<PriorTable>,
    /// The definition of the domain it contributes to.
    pub contribute_to: Option<DomainSpec>,
}

/// What [`RunStore::enqueue`] did.
#[derive(Debug)]
pub enum Enqueued {
    /// The run was queued.
    New,
    /// A run of the same request id exists (nothing was queued): that one.
    Existing(Box<RunRecord>),
}

/// A run claimed for execution: its record (running, started) and inputs.
pub struct Claimed {
    pub record: RunRecord,
    pub inputs: RunInputs,
}

/// What a holder learns when it renews its leases.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Renewal {
    /// Runs whose cancellation was asked for (on any replica).
    pub cancelled: Vec<String>,
    /// Runs it no longer holds: they were ended elsewhere after its lease
    /// expired.
    pub lost: Vec<String>,
}

/// Synchronous like [`PriorStore`](super::PriorStore); every write is
/// durable before it returns. `holder` names the process executing a run.
pub trait RunStore: Send + Sync + 'static {
    /// Records a queued run, unless its request id (when not empty) names a
    /// run already: then returns that one and records nothing, atomically
    /// across processes.
    fn enqueue(&self, record: &RunRecord, inputs: &RunInputs) -> Result<Enqueued, StoreError>;
    /// Claims up to `limit` queued runs, oldest first, for `holder`: each
    /// is recorded running, started now, under a lease of `lease`.
    fn claim(
        &self,
        holder: &str,
        limit: usize,
        lease: Duration,
    ) -> Result<Vec<Claimed>, StoreError>;
    /// Extends `holder`'s leases on the runs `ids`.
    fn renew(&self, holder: &str, ids: &[String], lease: Duration) -> Result<Renewal, StoreError>;
    /// Writes the record of a run `holder` executes (its progress, or its
    /// end); false, writing nothing, when it holds the run no more.
    fn update_run(&self, holder: &str, record: &RunRecord) -> Result<bool, StoreError>;
    /// Cancels a run: a queued one ends cancelled at once, the holder of a
    /// running one learns it at its next renewal, an ended one stays as it
    /// is. Returns the record as it stands then.
    fn cancel_run(&self, id: &str) -> Result<RunRecord, StoreError>;
    /// Ends interrupted every running run whose lease has expired; returns
    /// them. (Never any on sled: one process holds every lease.)
    fn expire_leases(&self) -> Result<Vec<RunRecord>, StoreError>;
    /// Before this process stops: ends interrupted the queued runs no other
    /// process will claim (on sled all of them; on PostgreSQL none, the
    /// other replicas run them) and returns them.
    fn abandon_queued(&self) -> Result<Vec<RunRecord>, StoreError>;
    /// The run, its place in the queue filled in while queued.
    fn get_run(&self, id: &str) -> Result<RunRecord, StoreError>;
    /// Every run, oldest first, places in the queue filled in.
    fn list_runs(&self) -> Result<Vec<RunRecord>, StoreError>;
    /// How many runs are queued.
    fn queued(&self) -> Result<usize, StoreError>;
}

const INPUTS: &str = "run inputs";

/// The inputs as bytes: a flag byte per part present (snapshot, then
/// contributed domain); a snapshot is its action count, pseudocount per
/// action, policy count and per key its values and evidence; a domain is
/// its sled domain record. Integers and floats little-endian.
pub(crate) fn encode_inputs(inputs: &RunInputs) -> Vec<u8> {
    let mut buf = Vec::new();
    buf.push(inputs.snapshot.is_some() as u8);
    if let Some(table) = &inputs.snapshot {
        buf.extend_from_slice(&(table.n_actions() as u32).to_le_bytes());
        for p in table.pseudocount() {
            buf.extend_from_slice(&p.to_le_bytes());
        }
        buf.extend_from_slice(&table.policy_count().to_le_bytes());
        buf.extend_from_slice(&(table.key_count() as u64).to_le_bytes());
        for (key, evidence) in table.evidence() {
            buf.extend_from_slice(&(key.0.len() as u32).to_le_bytes());
            for v in &key.0 {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            for e in evidence {
                buf.extend_from_slice(&e.to_le_bytes());
            }
        }
    }
    buf.push(inputs.contribute_to.is_some() as u8);
    if let Some(spec) = &inputs.contribute_to {
        buf.extend_from_slice(&codec::encode_domain(&DomainRecord {
            spec: spec.clone(),
            version: 0,
            policy_count: 0,
            key_count: 0,
        }));
    }
    buf
}

pub(crate) fn decode_inputs(bytes: &[u8]) -> Result<RunInputs, StoreError> {
    let mut r = Reader::new(bytes, INPUTS);
    let snapshot = match r.u8()? {
        0 => None,
        _ => {
            let n_actions = r.u32()? as usize;
            let pseudocount = (0..n_actions).map(|_| r.f64()).collect::<Result<_, _>>()?;
            let policies = r.u64()?;
            let keys = r.u64()?;
            let mut evidence = Vec::new();
            for _ in 0..keys {
                let len = r.u32()?;
                let key = (0..len)
                    .map(|_| r.u64().map(|v| v as i64))
                    .collect::<Result<Vec<_>, _>>()?;
                let counts = (0..n_actions).map(|_| r.f64()).collect::<Result<_, _>>()?;
                evidence.push((Key(key), counts));
            }
            let pseudocount = Pseudocount::PerAction(pseudocount);
            let table = PriorTable::from_evidence(n_actions, &pseudocount, evidence, policies)
                .map_err(|e| codec::corrupt(INPUTS, e))?;
            Some(table)
        }
    };
    let contribute_to = match r.u8()? {
        0 => None,
        _ => Some(codec::decode_domain(r.rest_bytes())?.spec),
    };
    r.finish()?;
    Ok(RunInputs {
        snapshot,
        contribute_to,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::prior::KeyKind;

    #[test]
    fn run_inputs_come_back_from_their_bytes_value_for_value() {
        let evidence = [
            (Key(vec![-3, 9]), vec![0.5, 2.0]),
            (Key(vec![]), vec![1.0, 0.0]),
        ];
        let table =
            PriorTable::from_evidence(2, &Pseudocount::PerAction(vec![1.0, 0.25]), evidence, 7)
                .unwrap();
        let spec = DomainSpec::new(
            "factory",
            vec!["a".into(), "b".into()],
            KeyKind::State,
            Vec::new(),
            Some(2.0),
            "factory.state",
            "described".into(),
        )
        .unwrap();
        for inputs in [
            RunInputs::default(),
            RunInputs {
                snapshot: Some(table),
                contribute_to: Some(spec),
            },
        ] {
            let bytes = encode_inputs(&inputs);
            assert_eq!(decode_inputs(&bytes).unwrap(), inputs);
            assert!(decode_inputs(&bytes[..bytes.len() - 1]).is_err());
        }
    }
}
