//! SubmitTrajectory: demonstrations counted per step, kept as policies (one
//! entry per step) so that retraction, listing, export and backup are the
//! policies'.

use action_priors::service::grpc::proto::{
    ListPoliciesRequest, PolicyInfo, RetractPolicyRequest, SubmitPolicyResponse,
    SubmitTrajectoryRequest, TrajectoryNormalisation, TrajectoryStep,
};
use tonic::{Code, Status};

use crate::backup::{backed_up_and_restored, everything};
use crate::error_details::violated_fields;
use crate::helpers::{
    GRID, TestApp, best, contract, key, policy, spawn_app_with, spawn_app_with_grid, weighted,
};

/// A demonstration in `grid` of `(key, action)` steps, weighted `weight`.
fn trajectory(id: &str, weight: f64, steps: &[(&[i64], u32)]) -> SubmitTrajectoryRequest {
    SubmitTrajectoryRequest {
        domain: GRID.into(),
        trajectory_id: id.into(),
        weight: Some(weight),
        label: "demonstration".into(),
        steps: steps
            .iter()
            .map(|&(k, action)| TrajectoryStep {
                key: Some(key(k)),
                action,
            })
            .collect(),
        normalisation: TrajectoryNormalisation::Unspecified.into(),
    }
}

fn spread(request: SubmitTrajectoryRequest) -> SubmitTrajectoryRequest {
    SubmitTrajectoryRequest {
        normalisation: TrajectoryNormalisation::Spread.into(),
        ..request
    }
}

async fn demonstrate(
    app: &TestApp,
    request: SubmitTrajectoryRequest,
) -> Result<SubmitPolicyResponse, Status> {
    let response = app.priors.clone().submit_trajectory(request).await?;
    Ok(response.into_inner())
}

async fn listed(app: &TestApp) -> Vec<PolicyInfo> {
    let request = ListPoliciesRequest {
        domain: GRID.into(),
    };
    let response = app.priors.clone().list_policies(request).await.unwrap();
    response.into_inner().policies
}

/// Three steps, two of them the same action at the same key.
const STEPS: [(&[i64], u32); 3] = [(&[0], 1), (&[0], 1), (&[1], 3)];

contract! {
    #[tokio::test]
    async fn each_step_adds_the_weight_to_the_action_taken_at_its_key() {
        let app = spawn_app_with_grid().await;
        let response = demonstrate(&app, trajectory("t", 2.0, &STEPS)).await.unwrap();

        assert_eq!(response.entries_applied, 3);
        assert!(!response.duplicate);
        assert_eq!(app.counts(&[0]).await, [1.0, 5.0, 1.0, 1.0]);
        assert_eq!(app.counts(&[1]).await, [1.0, 1.0, 1.0, 3.0]);
    }

    #[tokio::test]
    async fn spread_normalisation_shares_the_weight_among_the_steps() {
        let app = spawn_app_with_grid().await;
        demonstrate(&app, spread(trajectory("t", 3.0, &STEPS))).await.unwrap();

        assert_eq!(app.counts(&[0]).await, [1.0, 3.0, 1.0, 1.0]);
        assert_eq!(app.counts(&[1]).await, [1.0, 1.0, 1.0, 2.0]);
        assert_eq!(listed(&app).await[0].weight, 1.0);
    }

    #[tokio::test]
    async fn a_retried_trajectory_is_a_duplicate_and_counts_nothing() {
        let app = spawn_app_with_grid().await;
        let first = demonstrate(&app, trajectory("t", 2.0, &STEPS)).await.unwrap();
        let mut retry = trajectory("t", 2.0, &STEPS);
        // The default normalisation spelt out is the same request.
        retry.normalisation = TrajectoryNormalisation::PerOccurrence.into();
        let retried = demonstrate(&app, retry).await.unwrap();

        assert!(retried.duplicate);
        assert_eq!(retried.domain_version, first.domain_version);
        assert_eq!(retried.entries_applied, first.entries_applied);
        assert_eq!(app.counts(&[0]).await, [1.0, 5.0, 1.0, 1.0]);
    }

    #[tokio::test]
    async fn an_id_taken_by_other_content_or_by_a_policy_already_exists() {
        let app = spawn_app_with_grid().await;
        demonstrate(&app, trajectory("t", 2.0, &STEPS)).await.unwrap();
        // The policy of the same entries and weight, under the same id.
        app.submit(policy("p", vec![best(&[0], &[1])])).await.unwrap();
        let before = app.state(GRID).await;

        for other in [
            trajectory("t", 2.0, &STEPS[..2]),
            trajectory("t", 1.0, &STEPS),
            spread(trajectory("t", 2.0, &STEPS)),
            trajectory("p", 1.0, &[(&[0], 1)]),
        ] {
            let status = demonstrate(&app, other).await.unwrap_err();
            assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
        }
        let taken = weighted("t", 2.0, vec![best(&[0], &[1]), best(&[0], &[1]), best(&[1], &[3])]);
        let status = app.submit(taken).await.unwrap_err();
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
        assert_eq!(app.state(GRID).await, before);
    }

    #[tokio::test]
    async fn retracting_a_trajectory_restores_the_counts_exactly() {
        let app = spawn_app_with_grid().await;
        app.submit(weighted("p", 0.1, vec![best(&[0], &[1, 2])])).await.unwrap();
        let (_, before) = app.state(GRID).await;
        demonstrate(&app, spread(trajectory("t", 0.7, &STEPS))).await.unwrap();
        let request = RetractPolicyRequest {
            domain: GRID.into(),
            policy_id: "t".into(),
        };
        app.priors.clone().retract_policy(request).await.unwrap();

        assert_eq!(app.state(GRID).await.1, before);
        let status = demonstrate(&app, spread(trajectory("t", 0.7, &STEPS))).await.unwrap_err();
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
    }

    #[tokio::test]
    async fn a_trajectory_is_listed_exported_and_restored_from_a_backup() {
        let app = spawn_app_with_grid().await;
        demonstrate(&app, trajectory("t", 2.0, &STEPS)).await.unwrap();

        let listed = listed(&app).await;
        assert_eq!(listed.len(), 1);
        let info = &listed[0];
        assert_eq!(
            (&info.policy_id[..], info.weight, &info.label[..], info.entry_count),
            ("t", 2.0, "demonstration", 3)
        );
        let (_, exported) = app.state(GRID).await;
        let evidence: Vec<_> = exported.iter().map(|p| p.evidence.clone()).collect();
        assert_eq!(evidence, [[0.0, 4.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0]]);

        let before = everything(&app).await;
        let app = backed_up_and_restored(&app).await;
        assert_eq!(everything(&app).await, before);
        let retry = demonstrate(&app, trajectory("t", 2.0, &STEPS)).await.unwrap();
        assert!(retry.duplicate);
    }
}

#[tokio::test]
async fn a_refused_trajectory_names_the_field_at_fault_and_counts_nothing() {
    let app = spawn_app_with_grid().await;
    let mut unknown = trajectory("t", 1.0, &STEPS);
    unknown.normalisation = 9;
    let mut no_id = trajectory("", 1.0, &STEPS);
    no_id.label = String::new();
    let cases = [
        (trajectory("t", 1.0, &[]), "steps"),
        (
            trajectory("t", 1.0, &[(&[0], 1), (&[0], 4)]),
            "steps[1].action",
        ),
        (trajectory("t", 1.0, &[(&[], 1)]), "steps[0].key"),
        (trajectory("t", -1.0, &STEPS), "weight"),
        (unknown, "normalisation"),
        (no_id, "trajectory_id"),
    ];
    for (request, field) in cases {
        let status = demonstrate(&app, request).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert_eq!(violated_fields(&status), [field]);
    }
    let mut elsewhere = trajectory("t", 1.0, &STEPS);
    elsewhere.domain = "nowhere".into();
    let status = demonstrate(&app, elsewhere).await.unwrap_err();
    assert_eq!(status.code(), Code::NotFound, "{status:?}");
    assert!(listed(&app).await.is_empty());
}

#[tokio::test]
async fn a_trajectory_longer_than_max_policy_entries_is_out_of_range() {
    let app = spawn_app_with(|settings, _| settings.max_policy_entries = 2).await;
    app.create_domain(crate::helpers::grid_domain())
        .await
        .unwrap();
    let status = demonstrate(&app, trajectory("t", 1.0, &STEPS))
        .await
        .unwrap_err();

    assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
    assert_eq!(violated_fields(&status), ["steps"]);
    assert!(
        status.message().contains("--max-policy-entries"),
        "{status:?}"
    );
    demonstrate(&app, trajectory("t", 1.0, &STEPS[..2]))
        .await
        .unwrap();
}
