//! Limits on requests and callers, and deadlines.

use std::num::NonZeroU32;
use std::time::Duration;

use action_priors::service::grpc::proto::{GetDomainRequest, GetPriorsRequest};
use tonic::{Code, Request};

use crate::helpers::{
    GRID, best, grid_domain, key, packed_policy, policy, spawn_app_with, spawn_app_with_grid,
};

#[tokio::test]
async fn get_priors_over_the_keys_limit_is_out_of_range_naming_it() {
    let app = spawn_app_with(|settings, _| settings.max_keys_per_request = 2).await;
    app.create_domain(grid_domain()).await.unwrap();
    let request = |n: i64| GetPriorsRequest {
        domain: GRID.into(),
        keys: (0..n).map(|i| key(&[i])).collect(),
        ..Default::default()
    };
    app.priors.clone().get_priors(request(2)).await.unwrap();
    let status = app.priors.clone().get_priors(request(3)).await.unwrap_err();
    assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
    assert!(
        status.message().contains("--max-keys-per-request"),
        "{status:?}"
    );
}

#[tokio::test]
async fn a_message_over_the_size_limit_is_out_of_range_like_every_request_too_big() {
    let app = spawn_app_with(|settings, _| settings.max_message_size = 1024).await;
    app.create_domain(grid_domain()).await.unwrap();
    let request = GetPriorsRequest {
        domain: GRID.into(),
        keys: (0..200).map(|i| key(&[i])).collect(),
        ..Default::default()
    };
    let status = app.priors.clone().get_priors(request).await.unwrap_err();
    assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
}

#[tokio::test]
async fn a_policy_over_the_entries_limit_listed_or_packed_is_out_of_range_and_changes_nothing() {
    let app = spawn_app_with(|settings, _| settings.max_policy_entries = 1).await;
    app.create_domain(grid_domain()).await.unwrap();
    let before = app.state(GRID).await;
    for request in [
        policy("p", vec![best(&[0], &[1]), best(&[1], &[1])]),
        packed_policy("p", 1, &[0, 1], &[0, 1, 0, 0, 0, 1, 0, 0]),
    ] {
        let status = app.submit(request).await.unwrap_err();
        assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
        assert!(
            status.message().contains("--max-policy-entries"),
            "{status:?}"
        );
    }
    assert_eq!(app.state(GRID).await, before);
}

#[tokio::test]
async fn calls_beyond_the_burst_are_resource_exhausted_by_the_rate_limit() {
    let app = spawn_app_with(|settings, _| {
        settings.rate_limit_per_second = Some(NonZeroU32::MIN);
        settings.rate_limit_burst = NonZeroU32::new(3);
    })
    .await;
    let get = || GetDomainRequest { name: GRID.into() };
    let mut domains = app.domains.clone();
    for _ in 0..3 {
        // NOT_FOUND: admitted, the domain does not exist.
        let status = domains.get_domain(get()).await.unwrap_err();
        assert_eq!(status.code(), Code::NotFound, "{status:?}");
    }
    let status = domains.get_domain(get()).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status.message().contains("--rate-limit-per-second"),
        "{status:?}"
    );
}

/// tonic enforces `grpc-timeout` on both ends (the client's timer fires
/// first) and reports an expired deadline as CANCELLED "Timeout expired"
/// rather than DEADLINE_EXCEEDED; either code is accepted here.
#[tokio::test]
async fn a_call_past_its_deadline_ends_with_a_timeout_status() {
    let app = spawn_app_with_grid().await;
    // A large policy: encoding, decoding and writing it takes far longer
    // than the deadline.
    let entries = (0..200_000).map(|i| best(&[i], &[1])).collect();
    let mut request = Request::new(policy("slow", entries));
    request.set_timeout(Duration::from_millis(1));
    let status = app.priors.clone().submit_policy(request).await.unwrap_err();
    assert!(
        matches!(status.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{status:?}"
    );
    assert!(status.message().contains("Timeout expired"), "{status:?}");
}
