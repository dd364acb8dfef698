//! What one replica acknowledges, the other serves at once.

use action_priors::service::grpc::proto::{
    GetDomainRequest, GetPriorsRequest, GetPriorsResponse, ListPoliciesRequest,
};

use crate::harness::Cluster;
use crate::requests::{GRID, best, grid_domain, key, weighted};

#[tokio::test]
async fn a_policy_acknowledged_by_one_replica_is_read_by_the_other_at_its_version() {
    let cluster = Cluster::start(2, &[]).await;
    cluster[0].create_domain(grid_domain()).await;
    let request = GetDomainRequest { name: GRID.into() };
    let on_b = cluster[1]
        .domains()
        .await
        .get_domain(request)
        .await
        .unwrap();
    assert_eq!(on_b.into_inner().actions, grid_domain().actions);

    // Alternating writer and reader, each read right after the write's reply.
    let clients = [cluster[0].priors().await, cluster[1].priors().await];
    for i in 0..6_u32 {
        let (writer, reader) = (i as usize % 2, 1 - i as usize % 2);
        let request = weighted(&format!("p{i}"), 0.5, vec![best(&[0], &[i % 4])]);
        let ack = clients[writer]
            .clone()
            .submit_policy(request)
            .await
            .unwrap()
            .into_inner();
        assert_eq!(ack.domain_version, u64::from(i) + 1);

        let request = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[0])],
            ..Default::default()
        };
        let read = clients[reader]
            .clone()
            .get_priors(request)
            .await
            .unwrap()
            .into_inner();
        assert_eq!(read.domain_version, ack.domain_version);
        let expected: Vec<f64> = (0..4)
            .map(|a| 1.0 + 0.5 * (0..=i).filter(|j| j % 4 == a).count() as f64)
            .collect();
        assert_eq!(read.priors[0].counts, expected);

        let request = ListPoliciesRequest {
            domain: GRID.into(),
        };
        let listed = clients[reader]
            .clone()
            .list_policies(request)
            .await
            .unwrap()
            .into_inner();
        let ids: Vec<String> = listed.policies.into_iter().map(|p| p.policy_id).collect();
        let expected: Vec<String> = (0..=i).map(|j| format!("p{j}")).collect();
        assert_eq!(ids, expected);
    }
}

#[tokio::test]
async fn a_read_the_other_replica_serves_from_its_cache_follows_the_next_acknowledged_write() {
    let cluster = Cluster::start(2, &[]).await;
    cluster[0].create_domain(grid_domain()).await;
    let (mut writer, mut reader) = (cluster[0].priors().await, cluster[1].priors().await);
    let request = GetPriorsRequest {
        domain: GRID.into(),
        keys: vec![key(&[0]), key(&[1]), key(&[2])],
        ..Default::default()
    };
    let counts = |reply: tonic::Response<GetPriorsResponse>| {
        let reply = reply.into_inner();
        let counts: Vec<Vec<f64>> = reply.priors.into_iter().map(|p| p.counts).collect();
        (reply.domain_version, counts)
    };
    // The second read is served from the reader's cache.
    let first = counts(reader.get_priors(request.clone()).await.unwrap());
    assert_eq!(
        counts(reader.get_priors(request.clone()).await.unwrap()),
        first
    );
    assert_eq!(first, (0, vec![vec![1.0; 4]; 3]));

    let ack = writer
        .submit_policy(weighted("p", 2.0, vec![best(&[1], &[3])]))
        .await
        .unwrap()
        .into_inner();
    let (version, read) = counts(reader.get_priors(request).await.unwrap());
    assert_eq!(version, ack.domain_version);
    assert_eq!(
        read,
        vec![vec![1.0; 4], vec![1.0, 1.0, 1.0, 3.0], vec![1.0; 4]]
    );
}
