use std::net::SocketAddr;
use std::process::{Child, Command};

use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{CreateDomainRequest, GetPriorsRequest};

use crate::helpers::StorePlace;
use crate::helpers::{
    GRID, best, connect, contract, grid_domain, key, spawn_app_with_grid, weighted,
};
use crate::serve;

/// `action-priors serve` on port 0 over `store`, and the address it reports.
fn spawn_binary(store: &StorePlace, extra_args: &[&str]) -> (Child, SocketAddr) {
    let args = store.args();
    serve::serve(
        args.iter()
            .map(String::as_str)
            .chain(extra_args.iter().copied()),
    )
}

fn terminate(server: &Child) {
    let status = Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

async fn counts_at(addr: SocketAddr, values: &[i64]) -> Vec<f64> {
    let request = GetPriorsRequest {
        domain: GRID.into(),
        keys: vec![key(values)],
        ..Default::default()
    };
    let mut priors = PriorsClient::new(connect(addr).await);
    priors
        .get_priors(request)
        .await
        .unwrap()
        .into_inner()
        .priors
        .remove(0)
        .counts
}

#[tokio::test]
async fn a_client_that_never_closes_its_connection_holds_shutdown_only_for_the_grace_period() {
    let store = StorePlace::new();
    let (mut server, addr) = spawn_binary(&store, &["--shutdown-grace-secs", "1"]);
    let _connected = connect(addr).await;

    terminate(&server);
    // Blocking this single-threaded runtime keeps the client from ever
    // answering the server's GOAWAY.
    let started = std::time::Instant::now();
    assert!(server.wait().unwrap().success());
    assert!(started.elapsed() < std::time::Duration::from_secs(10));
}

contract! {
    #[tokio::test]
    async fn a_server_killed_right_after_acknowledging_reopens_with_every_submission() {
        let store = StorePlace::new();
        let (mut server, addr) = spawn_binary(&store, &[]);
        let channel = connect(addr).await;
        let request = CreateDomainRequest {
            domain: Some(grid_domain()),
        };
        DomainsClient::new(channel.clone())
            .create_domain(request)
            .await
            .unwrap();
        let mut priors = PriorsClient::new(channel);
        for i in 0..20 {
            let request = weighted(&format!("p{i}"), 0.5, vec![best(&[0], &[i % 4])]);
            priors.submit_policy(request).await.unwrap();
        }
        server.kill().unwrap(); // SIGKILL: no shutdown, no flush
        server.wait().unwrap();

        let (mut server, addr) = spawn_binary(&store, &[]);
        assert_eq!(counts_at(addr, &[0]).await, [3.5; 4]);

        // SIGTERM shuts down gracefully with exit code 0.
        terminate(&server);
        // Waiting off the runtime lets the client answer the server's GOAWAY.
        let exit = tokio::task::spawn_blocking(move || server.wait())
            .await
            .unwrap();
        assert!(exit.unwrap().success());
    }

    #[tokio::test]
    async fn a_store_reopened_after_a_graceful_restart_keeps_everything() {
        let app = spawn_app_with_grid().await;
        app.submit(weighted(
            "a",
            0.3,
            vec![best(&[0], &[1]), best(&[11], &[2, 3])],
        ))
        .await
        .unwrap();
        app.submit(weighted("b", 0.7, vec![best(&[0], &[1, 2])]))
            .await
            .unwrap();
        let before = app.state(GRID).await;

        let app = app.restart().await;

        assert_eq!(app.state(GRID).await, before);
        assert!(
            app.submit(weighted("a", 0.3, vec![best(&[0], &[1])]))
                .await
                .is_err()
        );
    }
}
