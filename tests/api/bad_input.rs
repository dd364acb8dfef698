//! Every kind of bad input gets a status naming the field and changes nothing.

use action_priors::service::grpc::proto::{Domain, ExploreRequest, KeyKind, SubmitPolicyRequest};
use tonic::{Code, Status};

use crate::domains::domain_names;
use crate::helpers::{
    GRID, TestApp, best, grid_domain, key, policy, q, spawn_app_with_grid, weighted,
};

/// A grid that already holds evidence, so "unchanged" means something.
async fn spawn_app_with_evidence() -> TestApp {
    let app = spawn_app_with_grid().await;
    app.submit(weighted(
        "seed",
        2.0,
        vec![best(&[0], &[1]), best(&[1], &[2])],
    ))
    .await
    .unwrap();
    app
}

fn assert_names_field(status: &Status, code: Code, field: &str) {
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().contains(field),
        "{field} not named: {status:?}"
    );
}

async fn assert_submission_rejected(request: SubmitPolicyRequest, code: Code, field: &str) {
    let app = spawn_app_with_evidence().await;
    let before = app.state(GRID).await;
    let status = app.submit(request).await.unwrap_err();
    assert_names_field(&status, code, field);
    assert_eq!(app.state(GRID).await, before);
}

async fn assert_domain_rejected(domain: Domain, field: &str) {
    let app = spawn_app_with_evidence().await;
    let before = app.state(GRID).await;
    let status = app.create_domain(domain).await.unwrap_err();
    assert_names_field(&status, Code::InvalidArgument, field);
    assert_eq!(domain_names(&app).await, [GRID]);
    assert_eq!(app.state(GRID).await, before);
}

async fn assert_epsilon_rejected(epsilon: f64) {
    let app = spawn_app_with_evidence().await;
    let before = app.state(GRID).await;
    let request = ExploreRequest {
        domain: GRID.into(),
        key: Some(key(&[0])),
        epsilon,
        ..Default::default()
    };
    let status = app.priors.clone().explore(request).await.unwrap_err();
    assert_names_field(&status, Code::InvalidArgument, "epsilon");
    assert_eq!(app.state(GRID).await, before);
}

fn other_domain(change: impl FnOnce(&mut Domain)) -> Domain {
    let mut domain = Domain {
        name: "other".into(),
        ..grid_domain()
    };
    change(&mut domain);
    domain
}

#[tokio::test]
async fn a_policy_for_an_unknown_domain_is_not_found() {
    let request = SubmitPolicyRequest {
        domain: "nowhere".into(),
        ..policy("p", vec![best(&[0], &[0])])
    };
    assert_submission_rejected(request, Code::NotFound, "nowhere").await;
}

#[tokio::test]
async fn an_action_index_out_of_range_is_invalid() {
    let request = policy("p", vec![best(&[0], &[0]), best(&[2], &[4])]);
    assert_submission_rejected(request, Code::InvalidArgument, "entries[1].best_actions").await;
}

#[tokio::test]
async fn a_wrong_number_of_q_values_is_invalid() {
    let request = policy("p", vec![q(&[0], &[1.0, 0.0, 0.0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "entries[0].q_values").await;
}

#[tokio::test]
async fn a_key_of_no_values_is_invalid() {
    let request = policy("p", vec![best(&[0], &[0]), best(&[], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "entries[1].key").await;
}

#[tokio::test]
async fn a_key_of_more_than_64_values_is_invalid() {
    let request = policy("p", vec![best(&[3; 65], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "entries[0].key").await;
}

#[tokio::test]
async fn a_nan_weight_is_invalid() {
    let request = weighted("p", f64::NAN, vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "weight").await;
}

#[tokio::test]
async fn an_infinite_weight_is_invalid() {
    let request = weighted("p", f64::INFINITY, vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "weight").await;
}

#[tokio::test]
async fn a_zero_weight_is_invalid() {
    let request = weighted("p", 0.0, vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "weight").await;
}

#[tokio::test]
async fn a_negative_weight_is_invalid() {
    let request = weighted("p", -1.0, vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "weight").await;
}

#[tokio::test]
async fn an_empty_policy_is_invalid() {
    assert_submission_rejected(policy("p", vec![]), Code::InvalidArgument, "entries").await;
}

#[tokio::test]
async fn an_empty_policy_id_is_invalid() {
    let request = policy("", vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "policy_id").await;
}

#[tokio::test]
async fn a_nan_pseudocount_is_invalid() {
    let domain = other_domain(|d| d.pseudocount = Some(f64::NAN));
    assert_domain_rejected(domain, "domain.pseudocount").await;
}

#[tokio::test]
async fn a_zero_pseudocount_is_invalid() {
    let domain = other_domain(|d| d.pseudocount = Some(0.0));
    assert_domain_rejected(domain, "domain.pseudocount").await;
}

#[tokio::test]
async fn a_negative_pseudocount_is_invalid() {
    let domain = other_domain(|d| d.pseudocount = Some(-0.5));
    assert_domain_rejected(domain, "domain.pseudocount").await;
}

#[tokio::test]
async fn duplicate_action_names_are_invalid() {
    let domain = other_domain(|d| d.actions[3] = "up".into());
    assert_domain_rejected(domain, "domain.actions[3]").await;
}

#[tokio::test]
async fn an_unspecified_key_kind_is_invalid() {
    let domain = other_domain(|d| d.key_kind = KeyKind::Unspecified.into());
    assert_domain_rejected(domain, "domain.key_kind").await;
}

#[tokio::test]
async fn a_negative_epsilon_is_invalid() {
    assert_epsilon_rejected(-0.01).await;
}

#[tokio::test]
async fn an_epsilon_above_one_is_invalid() {
    assert_epsilon_rejected(1.01).await;
}

#[tokio::test]
async fn a_nan_epsilon_is_invalid() {
    assert_epsilon_rejected(f64::NAN).await;
}

#[tokio::test]
async fn a_weight_near_the_largest_double_is_out_of_range() {
    let request = weighted("p", f64::MAX / 2.0, vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "weight").await;
}

#[tokio::test]
async fn pseudocounts_at_either_edge_of_the_doubles_are_out_of_range() {
    for pseudocount in [1e308, 5e-324] {
        let domain = other_domain(|d| d.pseudocount = Some(pseudocount));
        assert_domain_rejected(domain, "domain.pseudocount").await;
    }
}

#[tokio::test]
async fn an_unknown_key_scheme_is_invalid() {
    let domain = other_domain(|d| d.key_scheme = "factory.phi9".into());
    assert_domain_rejected(domain, "domain.key_scheme").await;
}

#[tokio::test]
async fn a_built_in_key_scheme_of_the_other_key_kind_is_invalid() {
    let domain = other_domain(|d| d.key_scheme = "factory.phi3".into());
    assert_domain_rejected(domain, "domain.key_kind").await;
}

#[tokio::test]
async fn duplicate_feature_names_are_invalid() {
    let domain = other_domain(|d| d.feature_names = vec!["x".into(), "y".into(), "x".into()]);
    assert_domain_rejected(domain, "domain.feature_names[2]").await;
}

#[tokio::test]
async fn more_feature_names_than_a_key_holds_are_invalid() {
    let domain = other_domain(|d| d.feature_names = (0..65).map(|i| format!("f{i}")).collect());
    assert_domain_rejected(domain, "domain.feature_names").await;
}

#[tokio::test]
async fn a_description_past_its_limit_is_invalid() {
    let domain = other_domain(|d| d.description = "d".repeat(4097));
    assert_domain_rejected(domain, "domain.description").await;
}

#[tokio::test]
async fn a_policy_id_past_its_limit_is_invalid() {
    let request = policy(&"p".repeat(100_000), vec![best(&[0], &[0])]);
    assert_submission_rejected(request, Code::InvalidArgument, "policy_id").await;
}

#[tokio::test]
async fn a_label_past_its_limit_is_invalid() {
    let request = SubmitPolicyRequest {
        label: "l".repeat(1025),
        ..policy("p", vec![best(&[0], &[0])])
    };
    assert_submission_rejected(request, Code::InvalidArgument, "label").await;
}
