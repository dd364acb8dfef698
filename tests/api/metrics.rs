//! The Prometheus endpoint. The recorder is per process, so these tests look
//! for series of their own calls, not for exact totals.

use std::net::SocketAddr;

use action_priors::service::grpc::proto::GetDomainRequest;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::helpers::{TestApp, best, grid_domain, policy, spawn_app_with};

pub async fn spawn_with_metrics() -> TestApp {
    spawn_app_with(|settings, _| settings.metrics_listen = Some("127.0.0.1:0".parse().unwrap()))
        .await
}

/// `GET path` over HTTP/1.1: the status line and the body.
pub async fn http_get(addr: SocketAddr, path: &str) -> (String, String) {
    let mut stream = TcpStream::connect(addr).await.unwrap();
    let request = format!("GET {path} HTTP/1.1\r\nHost: metrics\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).await.unwrap();
    let (head, body) = response.split_once("\r\n\r\n").unwrap();
    (head.lines().next().unwrap().to_owned(), body.to_owned())
}

#[tokio::test]
async fn metrics_show_call_counters_by_code_latencies_and_store_gauges() {
    let app = spawn_with_metrics().await;
    app.create_domain(grid_domain()).await.unwrap();
    app.submit(policy("p", vec![best(&[0], &[1]), best(&[1], &[2])]))
        .await
        .unwrap();
    let missing = GetDomainRequest {
        name: "missing".into(),
    };
    app.domains.clone().get_domain(missing).await.unwrap_err();

    let (status, body) = http_get(app.metrics_addr.unwrap(), "/metrics").await;
    assert!(status.contains("200"), "{status}");
    for series in [
        r#"action_priors_calls_total{service="actionpriors.v1.Domains",method="CreateDomain",code="Ok"}"#,
        r#"action_priors_calls_total{service="actionpriors.v1.Priors",method="SubmitPolicy",code="Ok"}"#,
        r#"action_priors_calls_total{service="actionpriors.v1.Domains",method="GetDomain",code="NotFound"}"#,
        r#"action_priors_call_duration_seconds_bucket{service="actionpriors.v1.Priors",method="SubmitPolicy",le="0.005"}"#,
        "action_priors_store_domains 1",
        "action_priors_store_keys 2",
        "action_priors_store_policies 1",
        "action_priors_store_bytes_on_disk ",
    ] {
        assert!(body.contains(series), "{series} missing from\n{body}");
    }
}

#[tokio::test]
async fn the_metrics_endpoint_serves_only_metrics() {
    let app = spawn_with_metrics().await;
    let (status, _) = http_get(app.metrics_addr.unwrap(), "/other").await;
    assert!(status.contains("404"), "{status}");
}

#[tokio::test]
async fn a_lease_expiry_is_counted_under_the_name_the_dashboard_queries() {
    let app = spawn_with_metrics().await;
    action_priors::service::metrics::run_lease_expired();
    let (_, body) = http_get(app.metrics_addr.unwrap(), "/metrics").await;
    let count = body
        .lines()
        .find_map(|line| line.strip_prefix("action_priors_run_lease_expiries_total "))
        .and_then(|value| value.parse::<f64>().ok());
    // Other tests of this process may count some too.
    assert!(count.is_some_and(|n| n >= 1.0), "{count:?} in\n{body}");
}
