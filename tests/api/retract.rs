use tonic::Code;

use action_priors::service::grpc::proto::{ListPoliciesRequest, RetractPolicyRequest};

use crate::helpers::{GRID, TestApp, best, contract, policy, spawn_app_with_grid, weighted};

async fn retract(app: &TestApp, id: &str) -> Result<u64, tonic::Status> {
    let request = RetractPolicyRequest {
        domain: GRID.into(),
        policy_id: id.into(),
    };
    Ok(app
        .priors
        .clone()
        .retract_policy(request)
        .await?
        .into_inner()
        .domain_version)
}

contract! {
    #[tokio::test]
    async fn retracting_a_policy_restores_the_counts_exactly() {
        let app = spawn_app_with_grid().await;
        app.submit(weighted("a", 0.1, vec![best(&[0], &[0, 1])]))
            .await
            .unwrap();
        let (record, priors) = app.state(GRID).await;
        app.submit(weighted("b", 0.2, vec![best(&[0], &[1]), best(&[9], &[3])]))
            .await
            .unwrap();

        retract(&app, "b").await.unwrap();

        let (after, priors_after) = app.state(GRID).await;
        assert_eq!(priors_after, priors);
        assert_eq!(after.policy_count, record.policy_count);
        assert_eq!(after.key_count, record.key_count);
    }

    #[tokio::test]
    async fn retracting_twice_is_harmless() {
        let app = spawn_app_with_grid().await;
        app.submit(policy("a", vec![best(&[0], &[0])]))
            .await
            .unwrap();
        let version = retract(&app, "a").await.unwrap();
        let state = app.state(GRID).await;

        assert_eq!(retract(&app, "a").await.unwrap(), version);
        assert_eq!(app.state(GRID).await, state);
    }

    #[tokio::test]
    async fn a_retracted_id_stays_reserved() {
        let app = spawn_app_with_grid().await;
        let request = policy("a", vec![best(&[0], &[0])]);
        app.submit(request.clone()).await.unwrap();
        retract(&app, "a").await.unwrap();

        let status = app.submit(request).await.unwrap_err();
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
        assert_eq!(app.counts(&[0]).await, [1.0; 4]);
    }

    #[tokio::test]
    async fn retracting_an_unknown_policy_is_not_found() {
        let app = spawn_app_with_grid().await;
        let status = retract(&app, "never submitted").await.unwrap_err();
        assert_eq!(status.code(), Code::NotFound, "{status:?}");
    }

    #[tokio::test]
    async fn policies_are_listed_with_their_figures() {
        let app = spawn_app_with_grid().await;
        let mut request = weighted("a", 2.5, vec![best(&[0], &[0]), best(&[1], &[1])]);
        request.label = "task 1".into();
        app.submit(request).await.unwrap();
        app.submit(policy("b", vec![best(&[0], &[0])]))
            .await
            .unwrap();
        retract(&app, "b").await.unwrap();

        let request = ListPoliciesRequest {
            domain: GRID.into(),
        };
        let policies = app
            .priors
            .clone()
            .list_policies(request)
            .await
            .unwrap()
            .into_inner()
            .policies;

        assert_eq!(policies.len(), 2);
        let a = policies.iter().find(|p| p.policy_id == "a").unwrap();
        assert_eq!(
            (a.weight, a.label.as_str(), a.entry_count, a.retracted),
            (2.5, "task 1", 2, false)
        );
        assert!(a.submitted_at.unwrap().seconds > 1_600_000_000);
        assert!(
            policies
                .iter()
                .find(|p| p.policy_id == "b")
                .unwrap()
                .retracted
        );
    }
}

#[tokio::test]
async fn retracting_an_empty_policy_id_is_invalid_and_names_the_field() {
    let app = spawn_app_with_grid().await;
    app.submit(policy("kept", vec![best(&[0], &[1])]))
        .await
        .unwrap();
    let before = app.state(GRID).await;
    let status = retract(&app, "").await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("policy_id"), "{status:?}");
    assert_eq!(app.state(GRID).await, before);
}
