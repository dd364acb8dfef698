use action_priors::service::grpc::proto::{Domain, GetPriorsRequest, GetPriorsResponse, Key};
use tonic::Code;

use crate::helpers::{
    GRID, TestApp, assert_close, best, contract, grid_domain, key, spawn_app, weighted,
};

async fn get_priors(app: &TestApp, keys: Vec<Key>, seed: Option<u64>) -> GetPriorsResponse {
    let request = GetPriorsRequest {
        domain: GRID.into(),
        keys,
        dirichlet_sample: seed.is_some(),
        seed,
    };
    app.priors
        .clone()
        .get_priors(request)
        .await
        .unwrap()
        .into_inner()
}

async fn spawn_app_with_half_pseudocount() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(Domain {
        pseudocount: Some(0.5),
        ..grid_domain()
    })
    .await
    .unwrap();
    app.submit(weighted("a", 3.0, vec![best(&[4, 2], &[0, 3])]))
        .await
        .unwrap();
    app
}

contract! {
    #[tokio::test]
    async fn an_unseen_key_gets_the_hyperprior_and_is_not_observed() {
        let app = spawn_app_with_half_pseudocount().await;
        let response = get_priors(&app, vec![key(&[9, 9]), key(&[4, 2])], None).await;

        let [unseen, seen] = &response.priors[..] else {
            panic!("two priors expected: {response:?}");
        };
        assert_eq!(unseen.key, Some(key(&[9, 9])));
        assert_eq!(unseen.counts, [0.5; 4]);
        assert_eq!(unseen.probabilities, [0.25; 4]);
        assert!(!unseen.observed);
        assert!(unseen.sample.is_empty());
        assert_eq!(seen.counts, [3.5, 0.5, 0.5, 3.5]);
        assert_close(
            &seen.probabilities,
            &[3.5 / 8.0, 0.5 / 8.0, 0.5 / 8.0, 3.5 / 8.0],
        );
        assert!(seen.observed);
        assert_eq!(response.domain_version, 1);
    }

    #[tokio::test]
    async fn a_dirichlet_sample_is_reproducible_with_a_seed_and_sums_to_one() {
        let app = spawn_app_with_half_pseudocount().await;
        let keys = vec![key(&[4, 2]), key(&[0, 0])];
        let first = get_priors(&app, keys.clone(), Some(7)).await;
        let again = get_priors(&app, keys.clone(), Some(7)).await;
        let other = get_priors(&app, keys, Some(8)).await;

        assert_eq!(first.priors, again.priors);
        assert_ne!(first.priors[0].sample, other.priors[0].sample);
        // One generator drawing keys in order: the two keys get different draws.
        assert_ne!(first.priors[0].sample, first.priors[1].sample);
        for prior in &first.priors {
            assert_eq!(prior.sample.len(), 4);
            assert!(prior.sample.iter().all(|&t| (0.0..=1.0).contains(&t)));
            assert!((prior.sample.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[tokio::test]
    async fn a_key_without_a_value_per_feature_is_invalid() {
        let app = spawn_app().await;
        app.create_domain(Domain {
            feature_names: vec!["x".into(), "y".into()],
            ..grid_domain()
        })
        .await
        .unwrap();
        let request = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[1, 2]), key(&[1, 2, 3])],
            ..Default::default()
        };
        let status = app.priors.clone().get_priors(request).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument);
        assert!(status.message().contains("keys[1]"), "{status:?}");
    }
}
