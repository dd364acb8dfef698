use action_priors::service::grpc::proto::SubmitPolicyRequest;
use tonic::Code;

use crate::helpers::{best, contract, packed_policy, policy, q, spawn_app_with_grid, weighted};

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

    #[tokio::test]
    async fn a_packed_policy_counts_as_its_entries_sent_one_message_each() {
        let app = spawn_app_with_grid().await;
        let flags = [0, 1, 0, 0, /**/ 1, 0, 0, 1, /**/ 0, 0, 1, 0];
        let packed = packed_policy("packed", 2, &[0, 0, 0, 1, 0, 0], &flags);
        let response = app.submit(packed).await.unwrap();
        let listed = policy(
            "listed",
            vec![best(&[0, 0], &[1]), best(&[0, 1], &[0, 3]), best(&[0, 0], &[2])],
        );
        app.submit(listed).await.unwrap();

        assert_eq!(response.entries_applied, 3);
        assert_eq!(app.counts(&[0, 0]).await, [1.0, 3.0, 3.0, 1.0]);
        assert_eq!(app.counts(&[0, 1]).await, [3.0, 1.0, 1.0, 3.0]);
    }

    #[tokio::test]
    async fn a_packed_policy_retried_one_message_per_entry_is_a_duplicate() {
        let app = spawn_app_with_grid().await;
        let packed = packed_policy("p", 1, &[4, 5], &[1, 0, 1, 0, 0, 0, 0, 1]);
        let first = app.submit(packed.clone()).await.unwrap();
        let listed = policy("p", vec![best(&[4], &[0, 2]), best(&[5], &[3])]);
        let retried = app.submit(listed).await.unwrap();
        let unordered = policy("p", vec![best(&[4], &[2, 0]), best(&[5], &[3])]);
        let status = app.submit(unordered).await.unwrap_err();

        assert!(!first.duplicate);
        assert!(retried.duplicate);
        assert!(app.submit(packed).await.unwrap().duplicate);
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
        assert_eq!(app.counts(&[4]).await, [2.0, 1.0, 2.0, 1.0]);
    }

    #[tokio::test]
    async fn packed_columns_that_do_not_fit_are_refused_naming_the_field_and_count_nothing() {
        let app = spawn_app_with_grid().await;
        let before = app.state("grid").await;
        let one_key = [1, 0, 0, 0];
        let both = SubmitPolicyRequest {
            entries: vec![best(&[0], &[1])],
            ..packed_policy("p", 1, &[0], &one_key)
        };
        for (request, field) in [
            (packed_policy("p", 0, &[0], &one_key), "key_width"),
            (packed_policy("p", 2, &[0, 1, 2], &one_key), "packed_keys"),
            (packed_policy("p", 1, &[], &[]), "packed_keys"),
            (packed_policy("p", 1, &[0], &[1, 0, 0]), "packed_best_actions"),
            (packed_policy("p", 1, &[0, 1], &one_key), "packed_best_actions"),
            (packed_policy("p", 1, &[0], &[1, 2, 0, 0]), "packed_best_actions[0]"),
            (packed_policy("p", 1, &[0, 1], &[1, 0, 0, 0, 0, 0, 0, 0]), "packed_best_actions[1]"),
            (both, "entries"),
        ] {
            let status = app.submit(request).await.unwrap_err();
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            let named = status.message().strip_prefix(field).unwrap_or_default();
            assert!(named.starts_with(':'), "{field}: {status:?}");
        }
        assert_eq!(app.state("grid").await, before);
    }
}
