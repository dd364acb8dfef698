use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::helpers::{GRID, grid_domain, spawn_app};

#[tokio::test]
async fn health_reports_serving_for_the_server_and_each_service() {
    let app = spawn_app().await;
    let mut health = HealthClient::new(app.channel.clone());
    for service in [
        "",
        "actionpriors.v1.Domains",
        "actionpriors.v1.Priors",
        "actionpriors.v1.Runs",
    ] {
        let request = HealthCheckRequest {
            service: service.into(),
        };
        let response = health.check(request).await.unwrap().into_inner();
        assert_eq!(response.status(), ServingStatus::Serving, "{service:?}");
    }
}

/// The services a reflection client of version `$version` lists.
macro_rules! list_services {
    ($version:ident, $channel:expr) => {{
        use tonic_reflection::pb::$version::ServerReflectionRequest;
        use tonic_reflection::pb::$version::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::$version::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::$version::server_reflection_response::MessageResponse;

        let request = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut client = ServerReflectionClient::new($channel);
        let mut responses = client
            .server_reflection_info(tokio_stream::once(request))
            .await
            .unwrap()
            .into_inner();
        let response = responses.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = response.message_response else {
            panic!("not a service list: {response:?}");
        };
        let mut names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        names.sort();
        names
    }};
}

fn assert_lists_the_api(names: &[String]) {
    for service in [
        "actionpriors.v1.Domains",
        "actionpriors.v1.Priors",
        "actionpriors.v1.Runs",
        "grpc.health.v1.Health",
    ] {
        assert!(
            names.iter().any(|n| n == service),
            "{service} missing from {names:?}"
        );
    }
}

#[tokio::test]
async fn reflection_v1_lists_the_services() {
    let app = spawn_app().await;
    let channel: Channel = app.channel.clone();
    assert_lists_the_api(&list_services!(v1, channel));
}

#[tokio::test]
async fn reflection_v1alpha_lists_the_services() {
    let app = spawn_app().await;
    let channel: Channel = app.channel.clone();
    assert_lists_the_api(&list_services!(v1alpha, channel));
}

#[test]
fn serve_logs_json_without_colour_codes_when_stderr_is_not_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path())
        .env_remove("ACTION_PRIORS_LOG_FORMAT")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stderr.take().unwrap()),
        &mut first,
    )
    .unwrap();
    server.kill().unwrap();
    server.wait().unwrap();

    assert!(!first.contains('\u{1b}'), "colour codes in {first:?}");
    let event: serde_json::Value = serde_json::from_str(&first).expect("a JSON log line");
    assert_eq!(event["message"], "server started");
}

/// A pipe whose reader is already gone: every write to it fails with a
/// broken pipe, as when `| head` has read what it wanted. Its reader was a
/// process that has exited.
fn closed_pipe() -> std::process::Stdio {
    let mut reader = std::process::Command::new("true")
        .stdin(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let writer = reader.stdin.take().unwrap();
    reader.wait().unwrap();
    writer.into()
}

#[test]
fn commands_end_quietly_and_successfully_when_the_reader_of_their_output_has_gone() {
    let commands: [&[&str]; 4] = [
        &["--help"],
        &["experiment", "--help"],
        &["--version"],
        &["token", "new", "--scopes", "read:*"],
    ];
    for args in commands {
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
            .args(args)
            .stdout(closed_pipe())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{args:?}: {stderr}");
        assert!(stderr.is_empty(), "{args:?}: {stderr}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_export_whose_reader_has_gone_ends_quietly_and_successfully() {
    let app = spawn_app().await;
    app.create_domain(grid_domain()).await.unwrap();
    let url = app.url();
    let output = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
            .args(["export", "--domain", GRID, "--server", &url])
            .stdout(closed_pipe())
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(!stderr.contains("error"), "{stderr}");
}

#[test]
fn a_failed_write_of_a_commands_output_is_an_error_not_a_success() {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["token", "new", "--scopes", "read:*"])
        .stdout(full)
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("standard output"), "{stderr}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_keeps_serving_when_nobody_reads_the_address_it_announces() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["serve", "--log-format", "json", "--listen", "127.0.0.1:0"])
        .arg("--data-dir")
        .arg(dir.path())
        .stdout(closed_pipe())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut events =
        std::io::BufRead::lines(std::io::BufReader::new(server.stderr.take().unwrap()))
            .map(|line| serde_json::from_str::<serde_json::Value>(&line.unwrap()).unwrap());
    let mut next_event = || tokio::task::block_in_place(|| events.next().expect("a log line"));
    let warned = next_event();
    assert_eq!(
        warned["message"], "could not announce the address on stdout",
        "{warned}"
    );
    let started = next_event();
    assert_eq!(started["message"], "server started");

    let addr = started["listen"].as_str().unwrap();
    let mut health = HealthClient::new(
        Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap(),
    );
    let status = health
        .check(HealthCheckRequest::default())
        .await
        .unwrap()
        .into_inner()
        .status();
    server.kill().unwrap();
    server.wait().unwrap();
    assert_eq!(status, ServingStatus::Serving);
}
