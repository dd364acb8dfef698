//! Backup through the Admin service, restore offline: everything comes back,
//! a damaged file is refused, and a backup under load is one point in time.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use action_priors::engine::prior::Key;
use action_priors::service::grpc::proto::admin_client::AdminClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{
    BackupRequest, Domain, ListDomainsRequest, ListPoliciesRequest, PolicyInfo, Prior,
    RetractPolicyRequest,
};
use action_priors::service::model::DomainName;
use action_priors::service::store::{BackupFileError, PriorStore, SledStore};

use crate::counts::get_counts;
use crate::helpers::StorePlace;
use crate::helpers::{
    GRID, TestApp, best, connect, contract, grid_domain, policy, q, spawn_app_in,
    spawn_app_with_grid, weighted,
};

const OTHER: &str = "other";

fn other_domain() -> Domain {
    Domain {
        name: OTHER.into(),
        actions: vec!["a".into(), "b".into()],
        pseudocount: Some(0.5),
        ..grid_domain()
    }
}

/// Everything a client can see of the store: each domain's record, priors
/// and policies.
pub(crate) async fn everything(app: &TestApp) -> Vec<(Domain, Vec<Prior>, Vec<PolicyInfo>)> {
    let domains = app
        .domains
        .clone()
        .list_domains(ListDomainsRequest {})
        .await
        .unwrap()
        .into_inner()
        .domains;
    let mut all = Vec::new();
    for domain in domains {
        let (record, priors) = app.state(&domain.name).await;
        let request = ListPoliciesRequest {
            domain: domain.name.clone(),
        };
        let policies = app.priors.clone().list_policies(request).await;
        all.push((record, priors, policies.unwrap().into_inner().policies));
    }
    all
}

pub async fn backup_bytes(app: &TestApp) -> Vec<u8> {
    let mut stream = AdminClient::new(app.channel.clone())
        .backup(BackupRequest {})
        .await
        .unwrap()
        .into_inner();
    let mut bytes = Vec::new();
    while let Some(chunk) = stream.message().await.unwrap() {
        bytes.extend_from_slice(&chunk.data);
    }
    bytes
}

/// Runs the binary off the runtime's thread, which serves the test's server.
async fn cli(args: &[&str]) -> std::process::Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_action-priors"));
    command.args(args);
    tokio::task::spawn_blocking(move || command.output().expect("the binary runs"))
        .await
        .unwrap()
}

fn path(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// A server over a fresh store of the test's backend restored from a backup
/// of `app`, both through the command line, as an operator would.
pub(crate) async fn backed_up_and_restored(app: &TestApp) -> TestApp {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("store.backup");
    let backed_up = cli(&["backup", "--server", &app.url(), "--out", path(&file)]).await;
    assert!(backed_up.status.success(), "{backed_up:?}");
    let restored = StorePlace::new();
    let [store_flag, store] = restored.args();
    let done = cli(&["restore", &store_flag, &store, path(&file)]).await;
    assert!(done.status.success(), "{done:?}");
    spawn_app_in(restored).await
}

#[tokio::test]
async fn restore_refuses_a_non_empty_data_dir_unless_forced() {
    let app = spawn_app_with_grid().await;
    let bytes = backup_bytes(&app).await;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("unrelated"), b"keep me").unwrap();

    let refused = SledStore::restore(dir.path(), &mut &bytes[..], false);
    assert!(matches!(refused, Err(BackupFileError::NotEmpty(_))));
    assert!(dir.path().join("unrelated").exists());

    let file = dir.path().join("unrelated");
    let cli_refused = cli(&["restore", "--data-dir", path(dir.path()), path(&file)]).await;
    assert_eq!(cli_refused.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&cli_refused.stderr);
    assert!(stderr.contains("is not empty"), "{stderr}");

    let (store, _) = SledStore::restore(dir.path(), &mut &bytes[..], true).unwrap();
    let grid = DomainName::parse("name", GRID).unwrap();
    assert_eq!(store.get_domain(&grid).unwrap().version, 0);
}
#[tokio::test]
async fn restore_into_a_database_it_cannot_reach_is_an_error_not_a_panic() {
    let app = spawn_app_with_grid().await;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("store.backup");
    std::fs::write(&file, backup_bytes(&app).await).unwrap();

    // Port 1 on loopback: nothing listens there, so the connection is refused.
    let unreachable = "postgres://user:secret@127.0.0.1:1/db?connect_timeout=2";
    let refused = cli(&["restore", "--database-url", unreachable, path(&file)]).await;

    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains("error:") && !stderr.contains("secret"),
        "{stderr}"
    );
}

const CLIENTS: usize = 8;
const POLICIES_PER_CLIENT: usize = 25;

/// Client `c`'s policy `i`: one key of its own and one shared, with weights
/// that sum exactly in any order.
fn client_policy(client: usize, i: usize) -> (f64, Vec<i64>, u32) {
    let weight = if i % 2 == 0 { 0.5 } else { 0.25 };
    (weight, vec![client as i64, i as i64], (client % 4) as u32)
}

/// The domain's version, figures and counts are exactly those of the policies
/// it lists (`per_client[c]` = how many of client c's policies).
fn assert_consistent(store: &SledStore, name: &DomainName, per_client: &BTreeMap<usize, usize>) {
    let record = store.get_domain(name).unwrap();
    let policies: usize = per_client.values().sum();
    assert_eq!(record.version, policies as u64);
    assert_eq!(record.policy_count, policies as u64);
    let mut shared = [1.0; 4];
    let mut own = Vec::new();
    for (&client, &n) in per_client {
        for i in 0..n {
            let (weight, key, action) = client_policy(client, i);
            shared[action as usize] += weight;
            own.push((Key::new(key), weight));
        }
    }
    assert_eq!(record.key_count, own.len() as u64 + u64::from(policies > 0));
    let (_, counts) = get_counts(store, name, &[Key::new(vec![-1, -1])]).unwrap();
    assert_eq!(counts[0].counts, shared);
    let keys: Vec<Key> = own.iter().map(|(k, _)| k.clone()).collect();
    let (_, counts) = get_counts(store, name, &keys).unwrap();
    for ((_, weight), counts) in own.iter().zip(counts) {
        assert_eq!(counts.counts, [1.0, 1.0, 1.0, 1.0 + weight]);
    }
}

contract! {
    #[tokio::test]
    async fn a_restored_backup_holds_every_domain_policy_and_count() {
        let app = spawn_app_with_grid().await;
        app.create_domain(other_domain()).await.unwrap();
        app.submit(weighted(
            "a",
            0.3,
            vec![best(&[0], &[1]), best(&[1], &[0, 3])],
        ))
        .await
        .unwrap();
        app.submit(policy(
            "b",
            vec![q(&[0], &[1.0, 2.0, 2.0, 0.0]), best(&[-7], &[2])],
        ))
        .await
        .unwrap();
        app.submit(policy("c", vec![best(&[5], &[3])]))
            .await
            .unwrap();
        let request = RetractPolicyRequest {
            domain: GRID.into(),
            policy_id: "c".into(),
        };
        app.priors.clone().retract_policy(request).await.unwrap();
        let mut other = policy("d", vec![best(&[2], &[1])]);
        other.domain = OTHER.into();
        app.submit(other).await.unwrap();
        let before = everything(&app).await;

        let app = backed_up_and_restored(&app).await;
        assert_eq!(everything(&app).await, before);
        // The restored store goes on from where the backup left it.
        let outcome = app
            .submit(policy("e", vec![best(&[0], &[0])]))
            .await
            .unwrap();
        assert_eq!(outcome.domain_version, before[0].0.version + 1);
    }

    #[tokio::test]
    async fn a_truncated_or_corrupted_backup_is_refused_and_restores_nothing() {
        let app = spawn_app_with_grid().await;
        app.submit(policy("a", vec![best(&[0], &[1])]))
            .await
            .unwrap();
        let bytes = backup_bytes(&app).await;

        let mut flipped = bytes.clone();
        let middle = bytes.len() / 2;
        flipped[middle] ^= 1;
        let cases: [(&[u8], &str); 4] = [
            (&bytes[..bytes.len() - 1], "truncated"),
            (&bytes[..middle], "truncated"),
            (&flipped, "corrupt"),
            (b"not a backup at all", "not an action-priors backup"),
        ];
        for (damaged, expected) in cases {
            let dir = tempfile::tempdir().unwrap();
            let error = SledStore::restore(dir.path(), &mut &damaged[..], false)
                .err()
                .expect("a damaged backup is refused");
            assert!(error.to_string().contains(expected), "{error}");
            assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        }

        // The command line says why, and leaves no partial file behind.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("damaged.backup");
        std::fs::write(&file, &flipped).unwrap();
        let target = dir.path().join("store");
        let refused = cli(&["restore", "--data-dir", path(&target), path(&file)]).await;
        assert_eq!(refused.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(stderr.contains("checksum does not match"), "{stderr}");
        assert!(!target.exists());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_backup_under_concurrent_writes_is_one_point_in_time() {
        let app = spawn_app_with_grid().await;
        let mut second = grid_domain();
        second.name = OTHER.into();
        app.create_domain(second).await.unwrap();

        let mut clients = Vec::new();
        for client in 0..CLIENTS {
            let mut priors = PriorsClient::new(connect(app.addr).await);
            clients.push(tokio::spawn(async move {
                for i in 0..POLICIES_PER_CLIENT {
                    // Each policy goes to grid, then to other: at any one moment
                    // other holds the same policies as grid, or one fewer.
                    for domain in [GRID, OTHER] {
                        let (weight, key, action) = client_policy(client, i);
                        let mut request = weighted(
                            &format!("{client}/{i}"),
                            weight,
                            vec![best(&[-1, -1], &[action]), best(&key, &[3])],
                        );
                        request.domain = domain.into();
                        priors.submit_policy(request).await.unwrap();
                    }
                }
            }));
        }
        let mut backups = Vec::new();
        while clients.iter().any(|c| !c.is_finished()) {
            backups.push(backup_bytes(&app).await);
        }
        for client in clients {
            client.await.unwrap();
        }
        backups.push(backup_bytes(&app).await);
        assert!(backups.len() >= 2, "no backup ran during the writes");

        for bytes in &backups {
            let dir = tempfile::tempdir().unwrap();
            let (store, _) = SledStore::restore(dir.path(), &mut &bytes[..], false).unwrap();
            let present = |domain: &str| {
                let name = DomainName::parse("name", domain).unwrap();
                let policies = store.list_policies(&name).unwrap();
                let mut per_client = BTreeMap::<usize, usize>::new();
                for info in &policies {
                    let (client, i) = info.policy_id.split_once('/').unwrap();
                    let (client, i): (usize, usize) = (client.parse().unwrap(), i.parse().unwrap());
                    // Each client's policies are a prefix of what it sent.
                    let seen = per_client.entry(client).or_default();
                    assert_eq!(*seen, i, "client {client} skipped a policy");
                    *seen += 1;
                }
                assert_consistent(&store, &name, &per_client);
                per_client
            };
            let grid = present(GRID);
            let other = present(OTHER);
            for client in 0..CLIENTS {
                let g = grid.get(&client).copied().unwrap_or(0);
                let o = other.get(&client).copied().unwrap_or(0);
                assert!(o <= g && g <= o + 1, "client {client}: grid {g}, other {o}");
            }
        }
        let last = backups.last().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = SledStore::restore(dir.path(), &mut &last[..], false).unwrap();
        let grid = DomainName::parse("name", GRID).unwrap();
        let total = (CLIENTS * POLICIES_PER_CLIENT) as u64;
        assert_eq!(store.get_domain(&grid).unwrap().policy_count, total);
    }
}
