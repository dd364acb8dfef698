use action_priors::service::grpc::proto::{
    DeleteDomainRequest, Domain, ExploreRequest, ExportPriorsRequest, GetPriorsRequest,
    GetPriorsResponse, Key, PackedPriors,
};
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
        ..Default::default()
    };
    app.priors
        .clone()
        .get_priors(request)
        .await
        .unwrap()
        .into_inner()
}

/// GetPriors of `keys` as one packed column, answered packed.
async fn get_packed(
    app: &TestApp,
    width: u32,
    keys: &[i64],
    seed: Option<u64>,
) -> Result<PackedPriors, tonic::Status> {
    let request = GetPriorsRequest {
        domain: GRID.into(),
        packed: true,
        key_width: width,
        packed_keys: keys.iter().flat_map(|v| v.to_le_bytes()).collect(),
        dirichlet_sample: seed.is_some(),
        seed,
        ..Default::default()
    };
    let response = app.priors.clone().get_priors(request).await?.into_inner();
    assert!(response.priors.is_empty());
    let packed = response.packed.expect("a packed answer");
    assert_eq!(packed.domain_version, response.domain_version);
    Ok(packed)
}

/// Every block ExportPackedPriors streams for the grid.
async fn packed_export(app: &TestApp) -> Vec<PackedPriors> {
    let request = ExportPriorsRequest {
        domain: GRID.into(),
    };
    let mut stream = app
        .priors
        .clone()
        .export_packed_priors(request)
        .await
        .unwrap()
        .into_inner();
    let mut blocks = Vec::new();
    while let Some(block) = stream.message().await.unwrap() {
        blocks.push(block);
    }
    blocks
}

fn f64s(column: &[u8]) -> Vec<f64> {
    column
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn i64s(column: &[u8]) -> Vec<i64> {
    column
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
        .collect()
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

    #[tokio::test]
    async fn reads_check_keys_against_the_domain_as_created_again_and_find_no_deleted_one() {
        let app = spawn_app().await;
        app.create_domain(grid_domain()).await.unwrap();
        get_priors(&app, vec![key(&[1])], None).await;
        let delete = || DeleteDomainRequest { name: GRID.into() };
        app.domains.clone().delete_domain(delete()).await.unwrap();
        app.create_domain(Domain {
            feature_names: vec!["x".into(), "y".into()],
            ..grid_domain()
        })
        .await
        .unwrap();
        let one_value = || GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[1])],
            ..Default::default()
        };
        let explore = || ExploreRequest {
            domain: GRID.into(),
            key: Some(key(&[1])),
            ..Default::default()
        };
        let packed = GetPriorsRequest {
            packed: true,
            ..one_value()
        };
        let mut priors = app.priors.clone();
        for (status, field) in [
            (priors.get_priors(one_value()).await.unwrap_err(), "keys[0]"),
            (priors.get_priors(packed.clone()).await.unwrap_err(), "keys[0]"),
            (priors.explore(explore()).await.unwrap_err(), "key"),
        ] {
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            assert!(status.message().starts_with(field), "{status:?}");
        }
        let two_values = get_priors(&app, vec![key(&[1, 2])], None).await;
        assert_eq!(two_values.priors[0].counts, [1.0; 4]);

        app.domains.clone().delete_domain(delete()).await.unwrap();
        let half_a_key = GetPriorsRequest {
            keys: Vec::new(),
            key_width: 2,
            packed_keys: vec![0; 8],
            ..one_value()
        };
        for status in [
            priors.get_priors(one_value()).await.unwrap_err(),
            priors.get_priors(packed).await.unwrap_err(),
            priors.get_priors(half_a_key).await.unwrap_err(),
            priors.explore(explore()).await.unwrap_err(),
        ] {
            assert_eq!(status.code(), Code::NotFound, "{status:?}");
        }
    }

    #[tokio::test]
    async fn a_packed_answer_holds_the_per_key_answer_as_columns() {
        let app = spawn_app_with_half_pseudocount().await;
        let values = [9, 9, 4, 2, 0, 0];
        let keys = values.chunks(2).map(key).collect();
        let per_key = get_priors(&app, keys, Some(5)).await;
        let packed = get_packed(&app, 2, &values, Some(5)).await.unwrap();

        assert_eq!((packed.n_actions, packed.key_width), (4, 2));
        assert_eq!(i64s(&packed.keys), values);
        assert_eq!(packed.observed, [0, 1, 0]);
        let column = |field: fn(&_) -> &Vec<f64>| -> Vec<f64> {
            per_key.priors.iter().flat_map(|p| field(p).clone()).collect()
        };
        assert_eq!(f64s(&packed.counts), column(|p| &p.counts));
        assert_eq!(f64s(&packed.samples), column(|p| &p.sample));
        assert!(packed.evidence.is_empty());
        assert_eq!(packed.domain_version, per_key.domain_version);

        // Keys sent one message each may be answered packed too.
        let request = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[4, 2])],
            packed: true,
            ..Default::default()
        };
        let response = app.priors.clone().get_priors(request).await.unwrap();
        let packed = response.into_inner().packed.unwrap();
        assert_eq!(f64s(&packed.counts), [3.5, 0.5, 0.5, 3.5]);
        assert!(packed.samples.is_empty());
    }

    #[tokio::test]
    async fn a_packed_read_after_a_submit_sees_it_at_the_new_version() {
        let app = spawn_app_with_half_pseudocount().await;
        let keys = [4, 2, 1, 1];
        let before = get_packed(&app, 2, &keys, None).await.unwrap();
        app.submit(weighted("b", 1.0, vec![best(&[1, 1], &[2])]))
            .await
            .unwrap();
        let after = get_packed(&app, 2, &keys, None).await.unwrap();

        assert_eq!((before.domain_version, after.domain_version), (1, 2));
        assert_eq!((before.observed, after.observed), (vec![1, 0], vec![1, 1]));
        let seen = [3.5, 0.5, 0.5, 3.5];
        assert_eq!(f64s(&before.counts), [seen, [0.5; 4]].concat());
        assert_eq!(f64s(&after.counts), [seen, [0.5, 0.5, 1.5, 0.5]].concat());
    }

    #[tokio::test]
    async fn packed_keys_that_do_not_make_whole_keys_are_invalid_naming_the_field() {
        let app = spawn_app_with_half_pseudocount().await;
        let bytes = |n: usize| GetPriorsRequest {
            domain: GRID.into(),
            key_width: 2,
            packed_keys: vec![0; n],
            ..Default::default()
        };
        let both = GetPriorsRequest {
            keys: vec![key(&[1, 2])],
            ..bytes(16)
        };
        let no_width = GetPriorsRequest {
            key_width: 0,
            ..bytes(16)
        };
        let mixed_widths = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[1, 2]), key(&[1])],
            packed: true,
            ..Default::default()
        };
        for (request, field) in [
            (bytes(12), "packed_keys"),
            (bytes(24), "packed_keys"),
            (both, "keys"),
            (no_width, "key_width"),
            (mixed_widths, "keys"),
        ] {
            let status = app.priors.clone().get_priors(request).await.unwrap_err();
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            assert!(status.message().starts_with(field), "{status:?}");
        }
        let status = get_packed(&app, 65, &[0; 65], None).await.unwrap_err();
        assert!(status.message().starts_with("packed_keys[0]"), "{status:?}");
    }

    #[tokio::test]
    async fn the_packed_export_holds_what_the_per_key_export_holds_at_the_domain_version() {
        let app = spawn_app_with_half_pseudocount().await;
        app.submit(weighted("b", 0.25, vec![best(&[1, 3], &[2]), best(&[0, 7], &[1])]))
            .await
            .unwrap();
        let (record, priors) = app.state(GRID).await;
        let blocks = packed_export(&app).await;

        // The domain's keys have one width: one block.
        assert_eq!(blocks.len(), 1, "{blocks:?}");
        let mut rows = Vec::new();
        for block in &blocks {
            assert_eq!((block.domain_version, block.n_actions), (record.version, 4));
            let width = block.key_width as usize;
            let keys = i64s(&block.keys);
            let (counts, evidence) = (f64s(&block.counts), f64s(&block.evidence));
            for (i, observed) in block.observed.iter().enumerate() {
                assert_eq!(*observed, 1);
                rows.push((
                    keys[i * width..(i + 1) * width].to_vec(),
                    counts[i * 4..(i + 1) * 4].to_vec(),
                    evidence[i * 4..(i + 1) * 4].to_vec(),
                ));
            }
        }
        let expected: Vec<_> = priors
            .into_iter()
            .map(|p| (p.key.unwrap().values, p.counts, p.evidence))
            .collect();
        assert_eq!(rows, expected);
    }

    #[tokio::test]
    async fn the_packed_export_of_a_domain_without_evidence_is_one_empty_block() {
        let app = spawn_app().await;
        app.create_domain(grid_domain()).await.unwrap();
        let empty = PackedPriors {
            n_actions: 4,
            ..Default::default()
        };
        assert_eq!(packed_export(&app).await, [empty]);
    }
}
