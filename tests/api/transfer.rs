use std::io::Write;
use std::process::{Command, Output, Stdio};

use action_priors::client::transfer::{Existing, TransferError};
use action_priors::client::{self, transfer};
use action_priors::service::grpc::proto::{Domain, Prior};

use crate::helpers::{
    GRID, TestApp, assert_close, best, contract, grid_domain, q, spawn_app, weighted,
};

/// A domain whose counts do not add up exactly in floating point.
async fn spawn_app_with_awkward_counts() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(Domain {
        pseudocount: Some(0.1),
        feature_names: vec!["x".into(), "y".into()],
        ..grid_domain()
    })
    .await
    .unwrap();
    let weights = [0.1, 0.2, 0.7, 1.0 / 3.0, 1e-9, 3.0];
    for (i, weight) in weights.into_iter().enumerate() {
        let i = i as i64;
        let entries = vec![
            best(&[0, 0], &[0, 1]),
            best(&[i, 1], &[(i % 4) as u32]),
            q(&[0, i], &[1.0, 0.5, 1.0, i as f64]),
            best(&[0, 0], &[3]),
        ];
        app.submit(weighted(&format!("p{i}"), weight, entries))
            .await
            .unwrap();
    }
    app
}

fn without_figures((domain, priors): (Domain, Vec<Prior>)) -> (Domain, Vec<Prior>) {
    let definition = Domain {
        version: 0,
        policy_count: 0,
        ..domain
    };
    (definition, priors)
}

/// The binary's output for `args`, whether it succeeded or not.
fn try_cli(args: &[&str], stdin: &[u8]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin).unwrap();
    child.wait_with_output().unwrap()
}

fn run_cli(args: &[&str], stdin: &[u8]) -> Output {
    let output = try_cli(args, stdin);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// `app`'s export of the grid domain.
async fn exported(app: &TestApp) -> Vec<u8> {
    let mut file = Vec::new();
    transfer::export(
        client::authenticated(app.channel.clone(), None).unwrap(),
        GRID,
        &mut file,
    )
    .await
    .unwrap();
    file
}

async fn import(
    app: &TestApp,
    file: &[u8],
    existing: Existing,
) -> Result<transfer::ImportSummary, TransferError> {
    transfer::import(
        client::authenticated(app.channel.clone(), None).unwrap(),
        file,
        existing,
    )
    .await
}

/// The sum of every prior's evidence.
fn total_evidence(priors: &[Prior]) -> f64 {
    priors.iter().flat_map(|prior| &prior.evidence).sum()
}

contract! {
    #[tokio::test]
    async fn export_then_import_into_a_fresh_server_reproduces_every_count_exactly() {
        let source = spawn_app_with_awkward_counts().await;
        let mut file = Vec::new();
        let keys = transfer::export(
            client::authenticated(source.channel.clone(), None).unwrap(),
            GRID,
            &mut file,
        )
        .await
        .unwrap();
        let target = spawn_app().await;

        let summary = import(&target, &file, Existing::Refuse).await.unwrap();

        assert_eq!((summary.keys, summary.duplicates), (keys, 0));
        let expected = without_figures(source.state(GRID).await);
        assert_eq!(without_figures(target.state(GRID).await), expected);
        // Summed in another order than the file's.
        assert_close(&[summary.counts_added], &[total_evidence(&expected.1)]);
    }

    #[tokio::test]
    async fn import_into_a_domain_holding_evidence_is_refused_and_changes_nothing() {
        let app = spawn_app_with_awkward_counts().await;
        let file = exported(&app).await;
        let before = app.state(GRID).await;

        let refused = import(&app, &file, Existing::Refuse).await.unwrap_err();

        let message = refused.to_string();
        assert!(matches!(refused, TransferError::HoldsEvidence { .. }), "{message}");
        assert!(message.contains("--merge") && message.contains("--replace"), "{message}");
        assert_eq!(app.state(GRID).await, before);
    }

    #[tokio::test]
    async fn a_merge_adds_the_files_counts_once_however_often_it_is_repeated() {
        let app = spawn_app_with_awkward_counts().await;
        let file = exported(&app).await;
        let (_, before) = app.state(GRID).await;

        let merged = import(&app, &file, Existing::Merge).await.unwrap();
        let again = import(&app, &file, Existing::Merge).await.unwrap();

        let (_, after) = app.state(GRID).await;
        let doubled: Vec<Vec<f64>> = before
            .iter()
            .map(|prior| prior.evidence.iter().map(|e| 2.0 * e).collect())
            .collect();
        let evidence: Vec<Vec<f64>> = after.iter().map(|prior| prior.evidence.clone()).collect();
        assert_eq!(evidence, doubled);
        assert_close(&[merged.counts_added], &[total_evidence(&before)]);
        assert_eq!((merged.duplicates, merged.replaced), (0, false));
        assert_eq!((again.duplicates, again.counts_added), (again.policies, 0.0));
    }

    #[tokio::test]
    async fn a_replace_leaves_exactly_the_files_evidence_in_the_domain() {
        let source = spawn_app_with_awkward_counts().await;
        let file = exported(&source).await;
        let target = spawn_app().await;
        target.create_domain(grid_domain()).await.unwrap();
        target
            .submit(weighted("other", 2.0, vec![best(&[7, 7], &[2])]))
            .await
            .unwrap();

        let replaced = import(&target, &file, Existing::Replace).await.unwrap();
        let again = import(&target, &file, Existing::Replace).await.unwrap();

        assert!(replaced.replaced && again.replaced);
        assert_eq!(again.counts_added, replaced.counts_added);
        assert_eq!(
            without_figures(target.state(GRID).await),
            without_figures(source.state(GRID).await)
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_cli_exports_and_imports_through_the_binary() {
        let source = spawn_app_with_awkward_counts().await;
        let target = spawn_app().await;
        let (from, to) = (source.url(), target.url());

        let file = tokio::task::spawn_blocking(move || {
            let exported = run_cli(&["export", "--domain", GRID, "--server", &from], b"");
            run_cli(&["import", "--server", &to], &exported.stdout);
            exported.stdout
        })
        .await
        .unwrap();

        let to = target.url();
        let refused = tokio::task::spawn_blocking(move || {
            let refused = try_cli(&["import", "--server", &to], &file);
            let merged = run_cli(&["import", "--merge", "--server", &to], &file);
            (refused, merged, file)
        })
        .await
        .unwrap();
        let (refused, merged, file) = refused;
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert_eq!(refused.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("already holds evidence"), "{stderr}");
        assert!(String::from_utf8_lossy(&merged.stderr).contains("counts_added"));

        let first_line = file.split(|&b| b == b'\n').next().unwrap();
        assert!(first_line.starts_with(br#"{"domain":{"name":"grid""#));
        assert_eq!(
            without_figures(target.state(GRID).await),
            without_figures(source.state(GRID).await)
        );
    }
}
