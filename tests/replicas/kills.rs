//! SIGKILLs: of replicas under load, and of replicas still migrating.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{
    GetDomainRequest, GetPriorsRequest, ListPoliciesRequest, SubmitPolicyRequest,
    SubmitPolicyResponse,
};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use tokio::sync::watch;
use tokio::task::JoinSet;
use tonic::Code;
use tonic::transport::{Channel, Endpoint};

use crate::harness::{Cluster, Replica};
use crate::requests::{GRID, best, grid_domain, key, policy};
use crate::serve;
use crate::test_database::TestDatabase;

const KILLS: usize = 20;
const REPLICAS: usize = 3;
const SUBMITTERS: u64 = 6;
/// Keys the submitters write to, so that they contend for the same rows.
const KEYS: u64 = 16;

/// A policy a submitter had acknowledged: its id, its one key and best action.
type Acknowledged = (String, i64, u32);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_acknowledged_policy_is_lost_over_twenty_sigkills_of_random_replicas_under_load() {
    let mut cluster = Cluster::start(REPLICAS, &[]).await;
    cluster[0].create_domain(grid_domain()).await;
    let addrs = |cluster: &Cluster| -> Vec<SocketAddr> {
        (0..cluster.len())
            .filter(|&i| cluster[i].is_running())
            .map(|i| cluster[i].addr())
            .collect()
    };
    let (live, watched) = watch::channel(addrs(&cluster));
    let stop = Arc::new(AtomicBool::new(false));
    let mut submitters = JoinSet::new();
    for submitter in 0..SUBMITTERS {
        let (watched, stop) = (watched.clone(), stop.clone());
        submitters.spawn(submit_until(submitter, watched, stop));
    }

    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    for _ in 0..KILLS {
        tokio::time::sleep(Duration::from_millis(rng.random_range(50..250))).await;
        let victim = rng.random_range(0..REPLICAS);
        cluster[victim].kill();
        live.send_replace(addrs(&cluster));
        tokio::time::sleep(Duration::from_millis(rng.random_range(0..100))).await;
        cluster[victim].restart().await;
        live.send_replace(addrs(&cluster));
    }
    stop.store(true, Ordering::Relaxed);
    let acknowledged: Vec<Acknowledged> = submitters.join_all().await.concat();
    assert!(acknowledged.len() >= KILLS, "only {}", acknowledged.len());

    let ids: BTreeSet<&str> = acknowledged.iter().map(|(id, ..)| id.as_str()).collect();
    let mut expected: BTreeMap<i64, [f64; 4]> = (0..KEYS as i64).map(|k| (k, [1.0; 4])).collect();
    for (_, k, action) in &acknowledged {
        expected.get_mut(k).unwrap()[*action as usize] += 1.0;
    }
    for i in 0..cluster.len() {
        let mut priors = cluster[i].priors().await;
        let request = ListPoliciesRequest {
            domain: GRID.into(),
        };
        let listed = priors.list_policies(request).await.unwrap().into_inner();
        let listed: Vec<String> = listed.policies.into_iter().map(|p| p.policy_id).collect();
        assert_eq!(listed.len(), acknowledged.len(), "each policy once");
        assert_eq!(
            listed.iter().map(String::as_str).collect::<BTreeSet<_>>(),
            ids
        );

        let request = GetPriorsRequest {
            domain: GRID.into(),
            keys: (0..KEYS as i64).map(|k| key(&[k])).collect(),
            ..Default::default()
        };
        let read = priors.get_priors(request).await.unwrap().into_inner();
        assert_eq!(read.domain_version, acknowledged.len() as u64);
        for (prior, counts) in read.priors.iter().zip(expected.values()) {
            assert_eq!(prior.counts, counts, "at {:?}", prior.key);
        }
    }
}

/// Submits policies one after another until `stop`, each retried on the
/// next live replica until one acknowledges it; returns those acknowledged.
async fn submit_until(
    submitter: u64,
    live: watch::Receiver<Vec<SocketAddr>>,
    stop: Arc<AtomicBool>,
) -> Vec<Acknowledged> {
    let mut client = Failover {
        live,
        turn: submitter as usize,
        current: None,
    };
    let mut acknowledged = Vec::new();
    for n in 0.. {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let (k, action) = (((submitter * 5 + n) % KEYS) as i64, (n % 4) as u32);
        let id = format!("s{submitter}-{n}");
        client
            .submit(policy(&id, vec![best(&[k], &[action])]))
            .await;
        acknowledged.push((id, k, action));
    }
    acknowledged
}

/// A client that moves to the next live replica when its call fails.
struct Failover {
    live: watch::Receiver<Vec<SocketAddr>>,
    turn: usize,
    current: Option<PriorsClient<Channel>>,
}

impl Failover {
    async fn submit(&mut self, request: SubmitPolicyRequest) -> SubmitPolicyResponse {
        for _ in 0..500 {
            let client = match &mut self.current {
                Some(client) => client,
                None => {
                    let addr = {
                        let live = self.live.borrow();
                        live[self.turn % live.len()]
                    };
                    self.turn += 1;
                    let endpoint = Endpoint::from_shared(format!("http://{addr}"))
                        .unwrap()
                        .connect_timeout(Duration::from_secs(1))
                        .timeout(Duration::from_secs(10));
                    match endpoint.connect().await {
                        Ok(channel) => self.current.insert(PriorsClient::new(channel)),
                        Err(_) => continue,
                    }
                }
            };
            match client.submit_policy(request.clone()).await {
                Ok(reply) => return reply.into_inner(),
                // What a replica killed before or during the call looks like.
                Err(status)
                    if matches!(
                        status.code(),
                        Code::Unavailable
                            | Code::Unknown
                            | Code::Cancelled
                            | Code::DeadlineExceeded
                    ) =>
                {
                    self.current = None;
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                Err(status) => panic!("{}: {status:?}", request.policy_id),
            }
        }
        panic!("no replica acknowledged {}", request.policy_id);
    }
}

/// Delays after spawn at which a replica on a fresh database is killed:
/// from before it connects to after its migrations have committed.
const MIGRATION_KILLS_MS: [u64; 10] = [0, 5, 10, 15, 20, 30, 40, 60, 90, 150];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_during_its_start_up_migrations_leaves_a_schema_the_next_one_serves_on() {
    // One after another, so that the delays mean the same on a busy machine.
    for delay in MIGRATION_KILLS_MS {
        {
            let database = TestDatabase::create();
            let mut first = serve::spawn(["--database-url", &database.url]);
            tokio::time::sleep(Duration::from_millis(delay)).await;
            first.kill().unwrap();
            first.wait().unwrap();

            let next = Replica::start(&database.url, &[]).await;
            next.create_domain(grid_domain()).await;
            let ack = next
                .priors()
                .await
                .submit_policy(policy("p", vec![best(&[0], &[2])]))
                .await
                .unwrap()
                .into_inner();
            assert_eq!(ack.domain_version, 1, "killed after {delay} ms");
            let request = GetDomainRequest { name: GRID.into() };
            let domain = next.domains().await.get_domain(request).await.unwrap();
            assert_eq!(domain.into_inner().policy_count, 1);
        }
    }
}
