use tonic::Code;

use action_priors::service::grpc::proto::{DeleteDomainRequest, Domain, ListDomainsRequest};

use crate::helpers::{
    GRID, TestApp, best, contract, grid_domain, policy, spawn_app, spawn_app_with_grid,
};

/// The names of every domain, sorted.
pub async fn domain_names(app: &TestApp) -> Vec<String> {
    let response = app
        .domains
        .clone()
        .list_domains(ListDomainsRequest {})
        .await
        .unwrap();
    let mut names: Vec<_> = response
        .into_inner()
        .domains
        .into_iter()
        .map(|d| d.name)
        .collect();
    names.sort();
    names
}

contract! {
    #[tokio::test]
    async fn a_created_domain_is_returned_with_its_defaults() {
        let app = spawn_app().await;
        let created = app.create_domain(grid_domain()).await.unwrap();

        assert_eq!(created.pseudocount, Some(1.0));
        assert_eq!(created.key_scheme, "custom");
        assert_eq!(
            (created.version, created.policy_count, created.key_count),
            (0, 0, 0)
        );
        assert_eq!(app.get_domain(GRID).await.unwrap(), created);
    }

    #[tokio::test]
    async fn creating_the_same_domain_again_returns_it_even_with_another_description() {
        let app = spawn_app_with_grid().await;
        app.submit(policy("a", vec![best(&[0], &[0])]))
            .await
            .unwrap();
        let existing = app.get_domain(GRID).await.unwrap();

        let redescribed = app
            .create_domain(Domain {
                description: "another text".into(),
                ..grid_domain()
            })
            .await
            .unwrap();
        assert_eq!(redescribed, existing);
    }

    #[tokio::test]
    async fn creating_a_domain_with_another_definition_already_exists() {
        let app = spawn_app_with_grid().await;
        let mut other = grid_domain();
        other.actions.pop();

        let status = app.create_domain(other).await.unwrap_err();
        assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
    }

    #[tokio::test]
    async fn domains_are_listed_and_deleted() {
        let app = spawn_app_with_grid().await;
        let mut maze = grid_domain();
        maze.name = "maze.v2".into();
        app.create_domain(maze).await.unwrap();

        assert_eq!(domain_names(&app).await, ["grid", "maze.v2"]);

        let request = DeleteDomainRequest { name: GRID.into() };
        app.domains.clone().delete_domain(request).await.unwrap();
        assert_eq!(domain_names(&app).await, ["maze.v2"]);
        assert_eq!(
            app.get_domain(GRID).await.unwrap_err().code(),
            Code::NotFound
        );
    }
}
