use std::io::Write;
use std::process::{Command, Output, Stdio};

use action_priors::client::{self, transfer};
use action_priors::service::grpc::proto::Domain;

use crate::helpers::{GRID, TestApp, best, contract, grid_domain, q, spawn_app, weighted};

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

fn without_figures(
    (domain, priors): (Domain, Vec<action_priors::service::grpc::proto::Prior>),
) -> (Domain, Vec<action_priors::service::grpc::proto::Prior>) {
    let definition = Domain {
        version: 0,
        policy_count: 0,
        ..domain
    };
    (definition, priors)
}

fn run_cli(args: &[&str], stdin: &[u8]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin).unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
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

        let summary = transfer::import(
            client::authenticated(target.channel.clone(), None).unwrap(),
            &file[..],
        )
        .await
        .unwrap();

        assert_eq!((summary.keys, summary.duplicates), (keys, 0));
        let expected = without_figures(source.state(GRID).await);
        assert_eq!(without_figures(target.state(GRID).await), expected);

        let again = transfer::import(
            client::authenticated(target.channel.clone(), None).unwrap(),
            &file[..],
        )
        .await
        .unwrap();
        assert_eq!(again.duplicates, again.policies);
        assert_eq!(without_figures(target.state(GRID).await), expected);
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

        let first_line = file.split(|&b| b == b'\n').next().unwrap();
        assert!(first_line.starts_with(br#"{"domain":{"name":"grid""#));
        assert_eq!(
            without_figures(target.state(GRID).await),
            without_figures(source.state(GRID).await)
        );
    }
}
