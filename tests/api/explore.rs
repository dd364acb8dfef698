use action_priors::service::grpc::proto::{ExploreRequest, ExploreResponse};

use crate::helpers::{
    GRID, TestApp, assert_close, best, contract, key, spawn_app_with_grid, weighted,
};

/// counts at [5] are [1, 3, 1, 1]: theta = [1, 3, 1, 1] / 6.
async fn spawn_app_with_evidence() -> TestApp {
    let app = spawn_app_with_grid().await;
    app.submit(weighted("a", 2.0, vec![best(&[5], &[1])]))
        .await
        .unwrap();
    app
}

fn request(epsilon: f64, q_values: &[f64], seed: u64) -> ExploreRequest {
    ExploreRequest {
        domain: GRID.into(),
        key: Some(key(&[5])),
        epsilon,
        q_values: q_values.to_vec(),
        dirichlet_sample: false,
        seed: Some(seed),
    }
}

async fn explore(app: &TestApp, request: ExploreRequest) -> ExploreResponse {
    app.priors
        .clone()
        .explore(request)
        .await
        .unwrap()
        .into_inner()
}

contract! {
    #[tokio::test]
    async fn the_pmf_mixes_the_greedy_actions_with_the_prior_mean() {
        let app = spawn_app_with_evidence().await;
        let response = explore(&app, request(0.3, &[0.0, 5.0, 5.0, 1.0], 1)).await;

        // 0.3 * theta, plus (1 - 0.3) / 2 on each of the two greedy actions.
        assert_close(&response.pmf, &[0.05, 0.15 + 0.35, 0.05 + 0.35, 0.05]);
        assert_eq!(response.probability, response.pmf[response.action as usize]);
        assert_eq!(response.domain_version, 1);
    }

    #[tokio::test]
    async fn without_q_values_the_pmf_is_the_prior_mean() {
        let app = spawn_app_with_evidence().await;
        let response = explore(&app, request(0.3, &[], 1)).await;
        assert_close(&response.pmf, &[1.0 / 6.0, 0.5, 1.0 / 6.0, 1.0 / 6.0]);
    }

    #[tokio::test]
    async fn epsilon_zero_is_greedy_and_epsilon_one_is_the_prior() {
        let app = spawn_app_with_evidence().await;
        let q = [0.0, 0.0, 9.0, 1.0];
        assert_close(
            &explore(&app, request(0.0, &q, 1)).await.pmf,
            &[0.0, 0.0, 1.0, 0.0],
        );
        assert_close(
            &explore(&app, request(1.0, &q, 1)).await.pmf,
            &[1.0 / 6.0, 0.5, 1.0 / 6.0, 1.0 / 6.0],
        );
    }

    #[tokio::test]
    async fn a_dirichlet_draw_replaces_the_mean_reproducibly() {
        let app = spawn_app_with_evidence().await;
        let sampled = |seed| ExploreRequest {
            dirichlet_sample: true,
            ..request(1.0, &[], seed)
        };
        let first = explore(&app, sampled(3)).await;
        let again = explore(&app, sampled(3)).await;

        assert_eq!(first, again);
        assert_ne!(first.pmf, explore(&app, request(1.0, &[], 3)).await.pmf);
        assert!((first.pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[tokio::test]
    async fn actions_are_drawn_from_the_pmf() {
        let app = spawn_app_with_evidence().await;
        let q = [0.0, 0.0, 9.0, 1.0];
        let draws = 400;
        let mut frequencies = [0.0; 4];
        for seed in 0..draws {
            let response = explore(&app, request(0.4, &q, seed)).await;
            assert_eq!(response, explore(&app, request(0.4, &q, seed)).await);
            frequencies[response.action as usize] += 1.0 / draws as f64;
        }
        // pmf = 0.4 * [1, 3, 1, 1] / 6 + [0, 0, 0.6, 0]: each within 4 standard errors.
        let pmf = [0.4 / 6.0, 0.2, 0.4 / 6.0 + 0.6, 0.4 / 6.0];
        for (f, p) in frequencies.iter().zip(pmf) {
            let standard_error = (p * (1.0 - p) / draws as f64).sqrt();
            assert!(
                (f - p).abs() < 4.0 * standard_error,
                "{frequencies:?} vs {pmf:?}"
            );
        }
    }
}
