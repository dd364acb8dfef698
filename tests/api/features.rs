//! AnalyzeFeatures: a domain's observation features scored by the entropy of
//! its priors at one version, and the `features` command.

use std::process::Command;

use action_priors::service::grpc::proto::{
    AnalyzeFeaturesRequest, AnalyzeFeaturesResponse, Domain, KeyKind, SubmitPolicyRequest,
};
use tonic::{Code, Status};
use tonic_types::StatusExt;

use crate::helpers::{
    TestApp, best, contract, grid_domain, policy, spawn_app, spawn_app_with_grid,
};

const SENSORS: &str = "sensors";

/// Two features: the first decides the action, the second is noise.
fn sensors() -> Domain {
    Domain {
        name: SENSORS.into(),
        actions: ["left", "right"].map(String::from).to_vec(),
        key_kind: KeyKind::Observation.into(),
        feature_names: ["decisive", "noise"].map(String::from).to_vec(),
        ..Default::default()
    }
}

fn on_sensors(request: SubmitPolicyRequest) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        domain: SENSORS.into(),
        ..request
    }
}

/// Evidence [0,0]: (2, 0), [0,1]: (2, 0), [1,0]: (0, 1), [1,1]: (1, 2).
async fn spawn_app_with_sensors() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(sensors()).await.unwrap();
    let first = vec![
        best(&[0, 0], &[0]),
        best(&[0, 1], &[0]),
        best(&[1, 0], &[1]),
        best(&[1, 1], &[1]),
    ];
    let second = vec![
        best(&[0, 0], &[0]),
        best(&[0, 1], &[0]),
        best(&[1, 1], &[0, 1]),
    ];
    app.submit(on_sensors(policy("first", first)))
        .await
        .unwrap();
    app.submit(on_sensors(policy("second", second)))
        .await
        .unwrap();
    app
}

async fn analyze(
    app: &TestApp,
    domain: &str,
    threshold: Option<f64>,
) -> Result<AnalyzeFeaturesResponse, Status> {
    let request = AnalyzeFeaturesRequest {
        domain: domain.into(),
        threshold,
    };
    Ok(app
        .domains
        .clone()
        .analyze_features(request)
        .await?
        .into_inner())
}

/// H of a distribution, in nats.
fn h(p: &[f64]) -> f64 {
    p.iter().filter(|&&p| p > 0.0).map(|p| -p * p.ln()).sum()
}

fn assert_near(actual: f64, expected: f64) {
    assert!((actual - expected).abs() < 1e-12, "{actual} vs {expected}");
}

contract! {
    #[tokio::test]
    async fn the_analysis_scores_each_feature_from_the_evidence_at_the_version_it_read() {
        let app = spawn_app_with_sensors().await;
        let analysis = analyze(&app, SENSORS, None).await.unwrap();

        assert_eq!(analysis.version, app.get_domain(SENSORS).await.unwrap().version);
        let full = 3.0 / 8.0 * h(&[1.0 / 3.0, 2.0 / 3.0]);
        let without_decisive = 3.0 / 8.0 * h(&[2.0 / 3.0, 1.0 / 3.0]) + 5.0 / 8.0 * h(&[0.6, 0.4]);
        let without_noise = 4.0 / 8.0 * h(&[0.25, 0.75]);
        assert_near(analysis.entropy, full);
        let names: Vec<_> = analysis.features.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["decisive", "noise"]);
        assert_near(analysis.features[0].entropy_without, without_decisive);
        assert_near(analysis.features[1].entropy_without, without_noise);
        assert_near(analysis.features[1].delta, without_noise - full);
        assert_near(analysis.threshold, (without_decisive + without_noise) / 2.0 - full);
        let kept: Vec<_> = analysis.features.iter().map(|f| f.kept).collect();
        assert_eq!(kept, [true, false]);
    }

    #[tokio::test]
    async fn a_given_threshold_is_the_one_used_and_a_bad_one_names_the_field() {
        let app = spawn_app_with_sensors().await;
        let analysis = analyze(&app, SENSORS, Some(0.0)).await.unwrap();
        assert_eq!(analysis.threshold, 0.0);
        assert!(analysis.features.iter().all(|f| f.kept));

        for bad in [f64::NAN, f64::INFINITY, -0.1] {
            let status = analyze(&app, SENSORS, Some(bad)).await.unwrap_err();
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            assert!(status.message().starts_with("threshold: "), "{status:?}");
            let violations = status.get_details_bad_request().unwrap().field_violations;
            assert_eq!(violations[0].field, "threshold");
        }
    }

    #[tokio::test]
    async fn domains_without_observation_features_or_evidence_fail_a_precondition() {
        let app = spawn_app_with_grid().await;
        let bare = Domain {
            name: "bare".into(),
            feature_names: vec![],
            ..sensors()
        };
        app.create_domain(bare).await.unwrap();
        app.create_domain(sensors()).await.unwrap();
        for (domain, says) in [
            (grid_domain().name, "keyed by states"),
            ("bare".to_owned(), "no named features"),
            (SENSORS.to_owned(), "no evidence"),
        ] {
            let status = analyze(&app, &domain, None).await.unwrap_err();
            assert_eq!(status.code(), Code::FailedPrecondition, "{domain}: {status:?}");
            assert!(status.message().contains(says), "{domain}: {status:?}");
            let failure = status.get_details_precondition_failure().unwrap();
            assert_eq!(failure.violations[0].subject, "domain");
        }
        let status = analyze(&app, "nowhere", None).await.unwrap_err();
        assert_eq!(status.code(), Code::NotFound);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_prints_the_analysis_as_a_table_and_as_json() {
    let app = spawn_app_with_sensors().await;
    let expected = analyze(&app, SENSORS, None).await.unwrap();
    let url = app.url();
    let (table, json) = tokio::task::spawn_blocking(move || {
        let cli = |args: &[&str]| {
            let output = Command::new(env!("CARGO_BIN_EXE_action-priors"))
                .args(["features", "--domain", SENSORS, "--server", &url])
                .args(args)
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(output.status.success(), "{args:?}: {stderr}");
            String::from_utf8(output.stdout).unwrap()
        };
        (cli(&[]), cli(&["--json", "--threshold", "0"]))
    })
    .await
    .unwrap();

    let lines: Vec<_> = table.lines().collect();
    assert!(lines[0].contains("the mean delta"), "{table}");
    let rows: Vec<Vec<&str>> = lines[2..]
        .iter()
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert_eq!(rows[0][0], "decisive");
    assert_eq!(rows[0][3], "yes");
    assert_eq!(rows[1][0], "noise");
    assert_eq!(rows[1][3], "no");
    assert_eq!(rows.len(), 2, "{table}");

    let json: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(json["domain"], SENSORS);
    assert_eq!(json["version"], expected.version);
    assert_eq!(json["threshold"], 0.0);
    assert_eq!(json["entropy"], expected.entropy);
    let features = json["features"].as_array().unwrap();
    assert_eq!(features[1]["name"], "noise");
    assert_eq!(features[1]["kept"], true);
    assert_eq!(features[1]["delta"], expected.features[1].delta);
}
