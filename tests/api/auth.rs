//! Bearer tokens and scopes: who may call what.

use std::process::Command;

use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::{
    CreateDomainRequest, DeleteDomainRequest, Domain, GetDomainRequest, GetPriorsRequest,
    ListDomainsRequest,
};
use action_priors::service::server::{Application, ServerError};
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

use crate::helpers::{
    GRID, TestApp, bearer, best, grid_domain, key, policy, spawn_app_with, spawn_app_with_tokens,
    spawn_app_with_tokens_and,
};

fn named(name: &str) -> Domain {
    Domain {
        name: name.into(),
        ..grid_domain()
    }
}

fn create(name: &str) -> CreateDomainRequest {
    CreateDomainRequest {
        domain: Some(named(name)),
    }
}

fn get(name: &str) -> GetDomainRequest {
    GetDomainRequest { name: name.into() }
}

/// A server with `grid`, `a` and `b` created by an admin token.
async fn spawn_secured(tokens: &[(&str, &str)]) -> TestApp {
    let mut all = vec![("admin", "admin:*")];
    all.extend_from_slice(tokens);
    let app = spawn_app_with_tokens(&all).await;
    let mut admin = app.domains_as("admin");
    for name in [GRID, "a", "b"] {
        admin.create_domain(create(name)).await.unwrap();
    }
    app
}

#[tokio::test]
async fn calls_without_a_token_or_with_an_unknown_one_are_unauthenticated() {
    let app = spawn_secured(&[]).await;
    let status = app.domains.clone().get_domain(get(GRID)).await.unwrap_err();
    assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
    let mut stranger = DomainsClient::with_interceptor(app.channel.clone(), bearer("guess"));
    let status = stranger.get_domain(get(GRID)).await.unwrap_err();
    assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
}

#[tokio::test]
async fn a_read_token_can_read_but_not_write() {
    let app = spawn_secured(&[("reader", "read:*")]).await;
    app.domains_as("reader")
        .get_domain(get(GRID))
        .await
        .unwrap();
    let status = app
        .priors_as("reader")
        .submit_policy(policy("p", vec![best(&[0], &[1])]))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::PermissionDenied, "{status:?}");
    let status = app
        .domains_as("reader")
        .create_domain(create("c"))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::PermissionDenied, "{status:?}");
}

#[tokio::test]
async fn a_token_scoped_to_domain_a_cannot_read_b_and_lists_only_a() {
    let app = spawn_secured(&[("a-only", "read:a,write:a")]).await;
    let mut domains = app.domains_as("a-only");
    domains.get_domain(get("a")).await.unwrap();
    let status = domains.get_domain(get("b")).await.unwrap_err();
    assert_eq!(status.code(), Code::PermissionDenied, "{status:?}");
    assert!(status.message().contains("\"b\""), "{status:?}");
    let request = GetPriorsRequest {
        domain: "b".into(),
        keys: vec![key(&[0])],
        ..Default::default()
    };
    let status = app
        .priors_as("a-only")
        .get_priors(request)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::PermissionDenied, "{status:?}");
    let listed = domains
        .list_domains(ListDomainsRequest {})
        .await
        .unwrap()
        .into_inner();
    let names: Vec<_> = listed.domains.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["a"]);
}

#[tokio::test]
async fn a_wildcard_token_works_on_every_domain() {
    let app = spawn_secured(&[("rw", "read:*,write:*")]).await;
    let mut domains = app.domains_as("rw");
    for name in [GRID, "a", "b"] {
        domains.get_domain(get(name)).await.unwrap();
    }
    domains.create_domain(create("c")).await.unwrap();
    app.priors_as("rw")
        .submit_policy(policy("p", vec![best(&[0], &[1])]))
        .await
        .unwrap();
}

#[tokio::test]
async fn an_admin_token_can_do_everything() {
    let app = spawn_secured(&[]).await;
    let mut domains = app.domains_as("admin");
    app.priors_as("admin")
        .submit_policy(policy("p", vec![best(&[0], &[1])]))
        .await
        .unwrap();
    let listed = domains.list_domains(ListDomainsRequest {}).await.unwrap();
    assert_eq!(listed.into_inner().domains.len(), 3);
    domains
        .delete_domain(DeleteDomainRequest { name: "b".into() })
        .await
        .unwrap();
}

#[tokio::test]
async fn health_stays_open_on_a_server_with_tokens() {
    let app = spawn_secured(&[]).await;
    let request = HealthCheckRequest {
        service: String::new(),
    };
    HealthClient::new(app.channel.clone())
        .check(request)
        .await
        .unwrap();
}

#[tokio::test]
async fn a_server_without_tokens_refuses_to_listen_beyond_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let settings = ServeSettings::new("0.0.0.0:0".parse().unwrap(), dir.path().to_owned());
    let refused = Application::build(settings).await.err();
    assert!(
        matches!(refused, Some(ServerError::OpenToNetwork { .. })),
        "{:?}",
        refused.map(|e| e.to_string())
    );
}

#[tokio::test]
async fn a_server_with_tokens_starts_on_every_interface() {
    let app = spawn_app_with_tokens_and(&[("admin", "admin:*")], |settings, _| {
        settings.listen = "0.0.0.0:0".parse().unwrap();
    })
    .await;
    // The helper connects through loopback.
    app.domains_as("admin")
        .create_domain(create(GRID))
        .await
        .unwrap();
}

#[test]
fn the_binary_refuses_to_start_beyond_loopback_without_tokens_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["serve", "--listen", "0.0.0.0:0", "--data-dir"])
        .arg(dir.path())
        .env_remove("ACTION_PRIORS_TOKENS_FILE")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--tokens-file"), "{stderr}");
}

#[tokio::test]
async fn the_line_printed_by_token_new_added_to_a_tokens_file_authenticates() {
    let output = Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args([
            "token",
            "new",
            "--scopes",
            "read:*,write:grid",
            "--name",
            "ci",
        ])
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let stdout = String::from_utf8(output.stdout).unwrap();
    let [token, line] = stdout.lines().collect::<Vec<_>>()[..] else {
        panic!("expected two lines: {stdout}");
    };
    let (token, line) = (token.to_owned(), line.to_owned());
    let app = spawn_app_with(|settings, dir| {
        let path = dir.join("tokens.toml");
        std::fs::write(&path, format!("# tokens\n{line}\n")).unwrap();
        settings.tokens_file = Some(path);
    })
    .await;
    let mut domains = DomainsClient::with_interceptor(app.channel.clone(), bearer(&token));
    domains.create_domain(create(GRID)).await.unwrap();
    domains.get_domain(get(GRID)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_command_line_clients_call_with_the_token_they_are_given() {
    let app = spawn_secured(&[("reader", "read:*")]).await;
    let export = |token: Option<&str>| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_action-priors"));
        command.args([
            "export",
            "--domain",
            GRID,
            "--server",
            &format!("http://{}", app.addr),
        ]);
        command.env_remove("ACTION_PRIORS_TOKEN");
        if let Some(token) = token {
            command.env("ACTION_PRIORS_TOKEN", token);
        }
        command.output().unwrap()
    };
    let refused = tokio::task::block_in_place(|| export(None));
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("token"), "{stderr}");
    let exported = tokio::task::block_in_place(|| export(Some(&app.tokens["reader"])));
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    let first_line = String::from_utf8(exported.stdout).unwrap();
    assert!(first_line.contains(GRID), "{first_line}");
}
