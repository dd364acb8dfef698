//! The same submission arriving at two replicas at once counts once.

use action_priors::service::grpc::proto::{
    GetPriorsRequest, ListPoliciesRequest, SubmitPolicyResponse,
};
use tokio::task::JoinSet;

use crate::harness::Cluster;
use crate::requests::{GRID, best, grid_domain, key, weighted};

/// Copies of each request, half sent to each replica.
const COPIES: usize = 6;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identical_retries_split_over_two_replicas_count_once() {
    let cluster = Cluster::start(2, &[]).await;
    cluster[0].create_domain(grid_domain()).await;
    let clients = [cluster[0].priors().await, cluster[1].priors().await];

    let policies = 12_u32;
    for i in 0..policies {
        // Two tied-best actions and a weight of 0.5: eq. (5) adds 0.5 to each,
        // exactly representable, so the sums are exact.
        let entries = vec![
            best(&[0, -1], &[i % 4, (i + 1) % 4]),
            best(&[1, i64::from(i)], &[0, 1]),
        ];
        let request = weighted(&format!("p{i}"), 0.5, entries);
        let mut copies = JoinSet::new();
        for copy in 0..COPIES {
            let mut client = clients[copy % 2].clone();
            let request = request.clone();
            copies.spawn(async move { client.submit_policy(request).await.unwrap().into_inner() });
        }
        let replies: Vec<SubmitPolicyResponse> = copies.join_all().await;
        let counted: Vec<_> = replies.iter().filter(|reply| !reply.duplicate).collect();
        assert_eq!(counted.len(), 1, "{replies:?}");
        assert!(
            replies
                .iter()
                .all(|reply| reply.domain_version == u64::from(i) + 1),
            "{replies:?}"
        );
    }

    let request = GetPriorsRequest {
        domain: GRID.into(),
        keys: vec![key(&[0, -1]), key(&[1, 0])],
        ..Default::default()
    };
    let read = clients[1]
        .clone()
        .get_priors(request)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(read.domain_version, u64::from(policies));
    // Each action is one of the two best in 6 of the 12 policies at key [0, -1].
    assert_eq!(read.priors[0].counts, [1.0 + 6.0 * 0.5; 4]);
    assert_eq!(read.priors[1].counts, [1.5, 1.5, 1.0, 1.0]);

    let request = ListPoliciesRequest {
        domain: GRID.into(),
    };
    let listed = clients[0]
        .clone()
        .list_policies(request)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.policies.len(), policies as usize);
}
