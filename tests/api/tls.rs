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
