//! TLS and mutual TLS, with certificates made here: a CA that signs the
//! server's certificate (for `localhost`) and a client's.

use std::net::SocketAddr;
use std::path::Path;

use action_priors::service::grpc::proto::ListDomainsRequest;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

use crate::helpers::{TestApp, spawn_app_with};

struct Pki {
    ca: String,
    server: (String, String),
    client: (String, String),
}

fn pki() -> Pki {
    let mut params = CertificateParams::new(Vec::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap();
    let leaf = |name: &str| {
        let key = KeyPair::generate().unwrap();
        let cert = CertificateParams::new(vec![name.to_owned()])
            .unwrap()
            .signed_by(&key, &ca)
            .unwrap();
        (cert.pem(), key.serialize_pem())
    };
    Pki {
        server: leaf("localhost"),
        client: leaf("client"),
        ca: ca.pem(),
    }
}

/// A server with TLS, asking for client certificates when `mutual`.
async fn spawn_tls(pki: &Pki, mutual: bool) -> TestApp {
    spawn_app_with(|settings, dir| {
        let write = |name: &str, pem: &str| {
            let path = dir.join(name);
            std::fs::write(&path, pem).unwrap();
            path
        };
        settings.tls_cert = Some(write("server.pem", &pki.server.0));
        settings.tls_key = Some(write("server.key", &pki.server.1));
        if mutual {
            settings.tls_client_ca = Some(write("ca.pem", &pki.ca));
        }
    })
    .await
}

/// Lists domains over a TLS channel that trusts `pki`'s CA.
async fn list_over_tls(
    addr: SocketAddr,
    pki: &Pki,
    identity: Option<&(String, String)>,
) -> Result<(), String> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&pki.ca))
        .domain_name("localhost");
    if let Some((cert, key)) = identity {
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    let channel = Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(tls)
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("{e:?}"))?;
    DomainsClient::new(channel)
        .list_domains(ListDomainsRequest {})
        .await
        .map(drop)
        .map_err(|e| e.to_string())
}

#[tokio::test]
async fn a_tls_client_connects_and_a_plaintext_client_fails() {
    let pki = pki();
    let app = spawn_tls(&pki, false).await;
    list_over_tls(app.addr, &pki, None).await.unwrap();
    let plaintext = app
        .domains
        .clone()
        .list_domains(ListDomainsRequest {})
        .await;
    assert!(plaintext.is_err(), "{plaintext:?}");
}

#[tokio::test]
async fn with_a_client_ca_only_a_client_with_a_signed_certificate_gets_in() {
    let pki = pki();
    let app = spawn_tls(&pki, true).await;
    let anonymous = list_over_tls(app.addr, &pki, None).await;
    assert!(anonymous.is_err(), "{anonymous:?}");
    list_over_tls(app.addr, &pki, Some(&pki.client))
        .await
        .unwrap();
}

#[tokio::test]
async fn a_missing_certificate_file_stops_the_server_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = action_priors::service::config::ServeSettings::new(
        "127.0.0.1:0".parse().unwrap(),
        dir.path().to_owned(),
    );
    settings.tls_cert = Some(Path::new("/nonexistent/cert.pem").to_owned());
    settings.tls_key = Some(Path::new("/nonexistent/key.pem").to_owned());
    let error = action_priors::service::server::Application::build(settings)
        .await
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(error.contains("/nonexistent/cert.pem"), "{error:?}");
}

/// `action-priors backup` against `addr` over TLS with the given extra flags.
fn backup_over_tls(addr: SocketAddr, dir: &Path, flags: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["backup", "--server", &format!("https://{addr}")])
        .args(["--ca-cert", dir.join("ca.pem").to_str().unwrap()])
        .args(["--tls-domain", "localhost", "--out"])
        .arg(dir.join("store.backup"))
        .args(flags)
        .output()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_command_line_talks_mutual_tls_with_a_ca_and_a_client_certificate() {
    let pki = pki();
    let app = spawn_tls(&pki, true).await;
    let dir = tempfile::tempdir().unwrap();
    for (name, pem) in [
        ("ca.pem", &pki.ca),
        ("client.pem", &pki.client.0),
        ("client.key", &pki.client.1),
    ] {
        std::fs::write(dir.path().join(name), pem).unwrap();
    }
    let (addr, path) = (app.addr, dir.path().to_owned());
    let (anonymous, identified) = tokio::task::spawn_blocking(move || {
        let anonymous = backup_over_tls(addr, &path, &[]);
        let client = |name: &str| path.join(name).to_str().unwrap().to_owned();
        let identified = backup_over_tls(
            addr,
            &path,
            &[
                "--client-cert",
                &client("client.pem"),
                "--client-key",
                &client("client.key"),
            ],
        );
        (anonymous, identified)
    })
    .await
    .unwrap();

    assert!(
        !anonymous.status.success(),
        "a client without a certificate got in"
    );
    let stderr = String::from_utf8_lossy(&identified.stderr);
    assert!(identified.status.success(), "{stderr}");
    assert!(dir.path().join("store.backup").metadata().unwrap().len() > 0);
}
