use tonic::Code;

use crate::helpers::{best, contract, policy, q, spawn_app_with_grid, weighted};

contract! {
    #[tokio::test]
    async fn counts_are_the_pseudocount_plus_the_weights_of_the_best_actions() {
        let app = spawn_app_with_grid().await;
        app.submit(weighted("a", 2.0, vec![best(&[0, 0], &[1])]))
            .await
            .unwrap();
        app.submit(weighted("b", 0.5, vec![best(&[0, 0], &[1, 3])]))
            .await
            .unwrap();

        assert_eq!(app.counts(&[0, 0]).await, [1.0, 3.5, 1.0, 1.5]);
    }

    #[tokio::test]
    async fn q_values_count_every_action_tied_within_the_tolerance() {
        let app = spawn_app_with_grid().await;
        let entry = q(&[1], &[0.5, 2.0, 2.0 - 1e-12, 1.0]);
        app.submit(policy("default tolerance", vec![entry.clone()]))
            .await
            .unwrap();
        let mut tolerant = weighted("wide tolerance", 4.0, vec![entry]);
        tolerant.tie_tolerance = Some(1.0);
        app.submit(tolerant).await.unwrap();

        assert_eq!(app.counts(&[1]).await, [1.0, 6.0, 6.0, 5.0]);
    }

    #[tokio::test]
    async fn entries_sharing_a_key_each_count() {
        let app = spawn_app_with_grid().await;
        let response = app
            .submit(weighted(
                "pooled",
                1.5,
                vec![best(&[7], &[0]), best(&[7], &[0, 2])],
            ))
            .await
            .unwrap();

        assert_eq!(response.entries_applied, 2);
        assert_eq!(app.counts(&[7]).await, [4.0, 1.0, 2.5, 1.0]);
    }

    #[tokio::test]
    async fn a_retry_is_a_duplicate_and_counts_nothing() {
        let app = spawn_app_with_grid().await;
        let request = weighted(
            "p",
            2.0,
            vec![best(&[0], &[2]), q(&[1], &[0.0, 1.0, 0.0, 0.0])],
        );
        let first = app.submit(request.clone()).await.unwrap();
        let retry = app.submit(request).await.unwrap();

        assert!(!first.duplicate);
        assert!(retry.duplicate);
        assert_eq!(retry.domain_version, first.domain_version);
        assert_eq!(retry.entries_applied, first.entries_applied);
        assert_eq!(app.counts(&[0]).await, [1.0, 1.0, 3.0, 1.0]);
    }

    #[tokio::test]
    async fn the_same_id_with_other_content_already_exists() {
        let app = spawn_app_with_grid().await;
        app.submit(policy("p", vec![best(&[0], &[2])]))
            .await
            .unwrap();
        let before = app.state("grid").await;

        for other in [
            policy("p", vec![best(&[0], &[1])]),
            weighted("p", 3.0, vec![best(&[0], &[2])]),
        ] {
            let status = app.submit(other).await.unwrap_err();
            assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
        }
        assert_eq!(app.state("grid").await, before);
    }
}
