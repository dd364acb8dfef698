use crate::helpers::{best, connect, contract, spawn_app_with_grid, weighted};
use action_priors::service::grpc::proto::priors_client::PriorsClient;

const CLIENTS: usize = 32;
const POLICIES_PER_CLIENT: usize = 50;

contract! {
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn thirty_two_concurrent_clients_give_exact_counts() {
        let app = spawn_app_with_grid().await;
        let mut clients = Vec::new();
        for client in 0..CLIENTS {
            let mut priors = PriorsClient::new(connect(app.addr).await);
            clients.push(tokio::spawn(async move {
                for i in 0..POLICIES_PER_CLIENT {
                    // Weights 0.5 and 0.25 sum exactly in any order.
                    let weight = if i % 2 == 0 { 0.5 } else { 0.25 };
                    let action = (client % 4) as u32;
                    let request = weighted(
                        &format!("client {client} policy {i}"),
                        weight,
                        vec![best(&[0], &[action]), best(&[1 + i as i64], &[3])],
                    );
                    priors.submit_policy(request).await.unwrap();
                }
            }));
        }
        for client in clients {
            client.await.unwrap();
        }

        // Per client: 25 * 0.5 + 25 * 0.25 = 18.75, and 8 clients per action.
        assert_eq!(app.counts(&[0]).await, [1.0 + 8.0 * 18.75; 4]);
        assert_eq!(app.counts(&[1]).await, [1.0, 1.0, 1.0, 1.0 + 32.0 * 0.5]);
        let domain = app.get_domain("grid").await.unwrap();
        assert_eq!(domain.policy_count, (CLIENTS * POLICIES_PER_CLIENT) as u64);
        assert_eq!(domain.version, (CLIENTS * POLICIES_PER_CLIENT) as u64);
    }
}
