//! Refusals carry gRPC's richer error model in their details, decoded here
//! as a client program would (tonic-types' `StatusExt`): the field at fault,
//! the resource not found or already there, the precondition a domain fails.

use action_priors::service::grpc::proto::runs_client::RunsClient;
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::{
    self, Domain, GetDomainRequest, PriorChoice, PriorKind, RetractPolicyRequest, RunSpec,
    SessionOpen, SessionRequest, SessionStep, TaskChoice, task_choice,
};
use tonic::{Code, Status};
use tonic_types::StatusExt;

use crate::helpers::{GRID, best, key, policy, spawn_app_with, spawn_app_with_grid, weighted};

/// The fields a status's `BadRequest` names.
pub(crate) fn violated_fields(status: &Status) -> Vec<String> {
    let request = status
        .get_details_bad_request()
        .unwrap_or_else(|| panic!("no BadRequest in {status:?}"));
    request
        .field_violations
        .into_iter()
        .map(|violation| violation.field)
        .collect()
}

/// The (type, name, owner) of a status's `ResourceInfo`.
fn resource(status: &Status) -> (String, String, String) {
    let info = status
        .get_details_resource_info()
        .unwrap_or_else(|| panic!("no ResourceInfo in {status:?}"));
    (info.resource_type, info.resource_name, info.owner)
}

#[tokio::test]
async fn an_invalid_argument_names_its_field_in_a_bad_request() {
    let app = spawn_app_with_grid().await;
    let status = app
        .submit(weighted("p", f64::NAN, vec![best(&[0], &[0])]))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&status), ["weight"]);
    let status = app
        .submit(policy("p", vec![best(&[0], &[0]), best(&[2], &[4])]))
        .await
        .unwrap_err();
    assert_eq!(violated_fields(&status), ["entries[1].best_actions"]);
}

#[tokio::test]
async fn a_request_too_big_names_its_field_in_a_bad_request() {
    let app = spawn_app_with(|settings, _| settings.max_policy_entries = 1).await;
    app.create_domain(crate::helpers::grid_domain())
        .await
        .unwrap();
    let status = app
        .submit(policy("p", vec![best(&[0], &[1]), best(&[1], &[1])]))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::OutOfRange);
    assert_eq!(violated_fields(&status), ["entries"]);
}

#[tokio::test]
async fn what_is_not_found_is_named_in_a_resource_info() {
    let app = spawn_app_with_grid().await;
    let status = app
        .domains
        .clone()
        .get_domain(GetDomainRequest {
            name: "nowhere".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::NotFound);
    assert_eq!(
        resource(&status),
        ("domain".into(), "nowhere".into(), "".into())
    );

    let request = RetractPolicyRequest {
        domain: GRID.into(),
        policy_id: "never".into(),
    };
    let status = app
        .priors
        .clone()
        .retract_policy(request)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::NotFound);
    assert_eq!(
        resource(&status),
        ("policy".into(), "never".into(), GRID.into())
    );
}

#[tokio::test]
async fn a_domain_defined_otherwise_is_named_in_a_resource_info() {
    let app = spawn_app_with_grid().await;
    let other = Domain {
        actions: vec!["a".into(), "b".into()],
        ..crate::helpers::grid_domain()
    };
    let status = app.create_domain(other).await.unwrap_err();
    assert_eq!(status.code(), Code::AlreadyExists);
    assert_eq!(resource(&status), ("domain".into(), GRID.into(), "".into()));
}

fn run_on(prior: PriorChoice) -> RunSpec {
    RunSpec {
        environment: proto::Environment::Fixed.into(),
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::RandomSize(2)),
        }),
        prior: Some(prior),
        episodes: 5,
        repeats: 1,
        ..Default::default()
    }
}

#[tokio::test]
async fn an_unknown_domain_in_a_run_spec_is_named_as_resource_and_field() {
    let app = spawn_app_with_grid().await;
    let spec = run_on(PriorChoice {
        kind: PriorKind::Stored.into(),
        domain: "nowhere".into(),
        key_scheme: "factory.state".into(),
    });
    let status = RunsClient::new(app.channel.clone())
        .start_run(spec)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::NotFound);
    assert_eq!(resource(&status).1, "nowhere");
    assert_eq!(violated_fields(&status), ["prior.domain"]);
}

#[tokio::test]
async fn a_domain_unfit_for_a_run_is_a_precondition_failure_on_its_field() {
    let app = spawn_app_with_grid().await;
    let spec = run_on(PriorChoice {
        kind: PriorKind::Stored.into(),
        domain: GRID.into(),
        key_scheme: "factory.state".into(),
    });
    let status = RunsClient::new(app.channel.clone())
        .start_run(spec)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::FailedPrecondition);
    let failure = status.get_details_precondition_failure().unwrap();
    let subjects: Vec<_> = failure.violations.iter().map(|v| &v.subject).collect();
    assert_eq!(subjects, ["prior.domain"]);
    assert!(failure.violations[0].description.contains("4 actions"));
}

#[tokio::test]
async fn a_bad_session_step_names_its_field_in_a_bad_request() {
    let app = spawn_app_with_grid().await;
    let messages = [
        Kind::Open(SessionOpen {
            domain: GRID.into(),
            ..Default::default()
        }),
        Kind::Step(SessionStep {
            state: Some(key(&[0])),
            reward: f64::NAN,
            ..Default::default()
        }),
    ]
    .map(|kind| SessionRequest { kind: Some(kind) });
    let mut replies = SessionsClient::new(app.channel.clone())
        .learn(tokio_stream::iter(messages))
        .await
        .unwrap()
        .into_inner();
    let status = loop {
        match replies.message().await {
            Ok(Some(_)) => continue,
            Ok(None) => panic!("the step was accepted"),
            Err(status) => break status,
        }
    };
    assert_eq!(status.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&status), ["step.reward"]);
}

#[tokio::test]
async fn a_session_message_out_of_order_is_a_precondition_failure_on_the_session_state() {
    let app = spawn_app_with_grid().await;
    let step = Kind::Step(SessionStep {
        state: Some(key(&[0])),
        ..Default::default()
    });
    let mut replies = SessionsClient::new(app.channel.clone())
        .learn(tokio_stream::iter([SessionRequest { kind: Some(step) }]))
        .await
        .unwrap()
        .into_inner();
    let status = replies.message().await.expect_err("a step before the open");
    assert_eq!(status.code(), Code::FailedPrecondition);
    let failure = status.get_details_precondition_failure().unwrap();
    let violations: Vec<_> = failure
        .violations
        .iter()
        .map(|v| (v.r#type.as_str(), v.subject.as_str()))
        .collect();
    assert_eq!(violations, [("SESSION_STATE", "request.kind")]);
}
