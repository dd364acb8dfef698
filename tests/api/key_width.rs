//! A domain's key width is fixed, declared at creation or by its first
//! policy; every RPC refuses a key of another width, naming its field.

use action_priors::service::grpc::proto::{
    Domain, ExploreRequest, GetPriorsRequest, SubmitTrajectoryRequest, TrajectoryStep,
};
use tonic::{Code, Status};

use crate::helpers::{
    GRID, TestApp, best, contract, grid_domain, key, packed_policy, policy, spawn_app,
    spawn_app_with_grid,
};

fn assert_refused_naming(result: Result<impl std::fmt::Debug, Status>, field: &str) {
    let status = result.expect_err("a key of another width is refused");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().starts_with(field),
        "{field} not named: {status:?}"
    );
}

/// A grid whose first policy fixed its keys at two values.
async fn spawn_app_with_two_value_keys() -> TestApp {
    let app = spawn_app_with_grid().await;
    assert_eq!(app.get_domain(GRID).await.unwrap().key_width, None);
    app.submit(policy("first", vec![best(&[1, 2], &[0])]))
        .await
        .unwrap();
    assert_eq!(app.get_domain(GRID).await.unwrap().key_width, Some(2));
    app
}

contract! {
    #[tokio::test]
    async fn after_the_first_policy_every_rpc_refuses_a_key_of_another_width_naming_it() {
        let app = spawn_app_with_two_value_keys().await;
        let before = app.state(GRID).await;
        let mut priors = app.priors.clone();

        let listed = policy("listed", vec![best(&[3, 4], &[1]), best(&[3], &[1])]);
        assert_refused_naming(app.submit(listed).await, "entries[1].key");
        let packed = packed_policy("packed", 1, &[3], &[0, 1, 0, 0]);
        assert_refused_naming(app.submit(packed).await, "packed_keys[0]");
        let trajectory = SubmitTrajectoryRequest {
            domain: GRID.into(),
            trajectory_id: "t".into(),
            steps: vec![TrajectoryStep {
                key: Some(key(&[3])),
                action: 0,
            }],
            ..Default::default()
        };
        assert_refused_naming(priors.submit_trajectory(trajectory).await, "steps[0].key");
        let read = GetPriorsRequest {
            domain: GRID.into(),
            keys: vec![key(&[1, 2]), key(&[3])],
            ..Default::default()
        };
        assert_refused_naming(priors.get_priors(read).await, "keys[1]");
        let packed_read = GetPriorsRequest {
            domain: GRID.into(),
            packed: true,
            key_width: 3,
            packed_keys: [1i64, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        };
        assert_refused_naming(priors.get_priors(packed_read).await, "packed_keys[0]");
        let explore = ExploreRequest {
            domain: GRID.into(),
            key: Some(key(&[3])),
            ..Default::default()
        };
        assert_refused_naming(priors.explore(explore).await, "key");

        assert_eq!(app.state(GRID).await, before);
    }

    #[tokio::test]
    async fn a_declared_key_width_refuses_a_first_policy_of_another_and_outlives_a_restart() {
        let app = spawn_app().await;
        let declared = Domain {
            key_width: Some(3),
            ..grid_domain()
        };
        assert_eq!(app.create_domain(declared.clone()).await.unwrap().key_width, Some(3));
        let two = policy("two", vec![best(&[1, 2], &[0])]);
        assert_refused_naming(app.submit(two).await, "entries[0].key");
        app.submit(policy("three", vec![best(&[1, 2, 3], &[0])]))
            .await
            .unwrap();

        let app = app.restart().await;
        assert_eq!(app.get_domain(GRID).await.unwrap().key_width, Some(3));
        // Created again as it was, or leaving the width out, it is the same domain.
        app.create_domain(declared).await.unwrap();
        app.create_domain(grid_domain()).await.unwrap();
        let other = Domain {
            key_width: Some(2),
            ..grid_domain()
        };
        let status = app.create_domain(other).await.unwrap_err();
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
    }

    #[tokio::test]
    async fn a_declared_width_must_be_in_range_and_agree_with_the_feature_names() {
        let app = spawn_app().await;
        for (key_width, feature_names) in [(0, vec![]), (65, vec![]), (3, vec!["x".into(), "y".into()])] {
            let domain = Domain {
                key_width: Some(key_width),
                feature_names,
                ..grid_domain()
            };
            assert_refused_naming(app.create_domain(domain).await, "domain.key_width");
        }
        let plane = Domain {
            feature_names: vec!["x".into(), "y".into()],
            ..grid_domain()
        };
        assert_eq!(app.create_domain(plane).await.unwrap().key_width, Some(2));
    }

    #[tokio::test]
    async fn the_keys_of_one_first_policy_must_share_a_width() {
        let app = spawn_app_with_grid().await;
        let mixed = policy("mixed", vec![best(&[1, 2], &[0]), best(&[1], &[0])]);
        assert_refused_naming(app.submit(mixed).await, "entries[1].key");
        assert_eq!(app.get_domain(GRID).await.unwrap().key_width, None);
    }
}
