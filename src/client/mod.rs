//! The client side of the API that the command line (and the tests) use: a
//! channel that sends the caller's bearer token, and the JSON Lines transfer
//! of a domain's priors.

pub mod transfer;

use std::path::{Path, PathBuf};

use tonic::Status;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("invalid server address {url:?}: {source}")]
    Url {
        url: String,
        source: tonic::transport::Error,
    },
    #[error("the token is not a valid header value (printable ASCII)")]
    Token,
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid TLS settings: {0}")]
    Tls(tonic::transport::Error),
    #[error("cannot connect to {url}: {source}")]
    Connect {
        url: String,
        source: tonic::transport::Error,
    },
}

/// A refusal as a person reads it: the gRPC code's name and the server's
/// message, e.g. `NOT_FOUND: domain robots not found`.
pub fn status_line(status: &Status) -> String {
    // The code's Debug name is its proto name in CamelCase (NotFound).
    let camel = format!("{:?}", status.code());
    let mut name = String::with_capacity(camel.len() + 4);
    for (i, c) in camel.chars().enumerate() {
        if i > 0 && c.is_ascii_uppercase() {
            name.push('_');
        }
        name.push(c.to_ascii_uppercase());
    }
    if status.message().is_empty() {
        name
    } else {
        format!("{name}: {}", status.message())
    }
}

/// A connection to a server that sends the caller's bearer token, when one
/// is given, with every call.
pub type Connection = InterceptedService<Channel, Bearer>;

/// Adds `authorization: Bearer TOKEN` to every request; nothing without a token.
#[derive(Clone, Debug)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    /// Sends `token`, when there is one.
    pub fn new(token: Option<&str>) -> Result<Self, ConnectError> {
        let value = token
            .map(|token| {
                format!("Bearer {token}")
                    .parse()
                    .map_err(|_| ConnectError::Token)
            })
            .transpose()?;
        Ok(Bearer(value))
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

/// `channel`, authenticating with `token` when there is one.
pub fn authenticated(channel: Channel, token: Option<&str>) -> Result<Connection, ConnectError> {
    Ok(InterceptedService::new(channel, Bearer::new(token)?))
}

/// How a client proves the server (and, for mutual TLS, itself): PEM files.
#[derive(Clone, Debug, Default)]
pub struct TlsFiles {
    /// The CA that signed the server's certificate; TLS is used when given.
    pub ca_cert: Option<PathBuf>,
    /// The client's certificate and key, for a server that asks for one.
    pub identity: Option<(PathBuf, PathBuf)>,
    /// The name the server's certificate must carry (default: the URL's host).
    pub domain_name: Option<String>,
}

impl TlsFiles {
    fn config(&self) -> Result<Option<ClientTlsConfig>, ConnectError> {
        let Some(ca) = &self.ca_cert else {
            return Ok(None);
        };
        let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca)?));
        if let Some((cert, key)) = &self.identity {
            config = config.identity(Identity::from_pem(read(cert)?, read(key)?));
        }
        if let Some(name) = &self.domain_name {
            config = config.domain_name(name);
        }
        Ok(Some(config))
    }
}

fn read(path: &Path) -> Result<Vec<u8>, ConnectError> {
    std::fs::read(path).map_err(|source| ConnectError::Read {
        path: path.to_owned(),
        source,
    })
}

/// `url` with a scheme: a bare `host:port`, as the Python client takes it,
/// is `http://host:port`, or `https://` when a CA is given.
fn with_scheme(url: &str, tls: bool) -> String {
    if url.contains("://") {
        url.to_owned()
    } else if tls {
        format!("https://{url}")
    } else {
        format!("http://{url}")
    }
}

/// Connects to the server at `url` (`http://host:port`, `https://...`, or a
/// bare `host:port`), over TLS when `tls` names a CA,
/// authenticating with `token` if given.
pub async fn connect(
    url: &str,
    tls: &TlsFiles,
    token: Option<&str>,
) -> Result<Connection, ConnectError> {
    let mut endpoint =
        Endpoint::from_shared(with_scheme(url, tls.ca_cert.is_some())).map_err(|source| {
            ConnectError::Url {
                url: url.to_owned(),
                source,
            }
        })?;
    if let Some(config) = tls.config()? {
        endpoint = endpoint.tls_config(config).map_err(ConnectError::Tls)?;
    }
    let channel = endpoint
        .connect()
        .await
        .map_err(|source| ConnectError::Connect {
            url: url.to_owned(),
            source,
        })?;
    authenticated(channel, token)
}

#[cfg(test)]
mod tests {
    use super::with_scheme;

    #[test]
    fn a_bare_address_is_http_without_a_ca_and_https_with_one() {
        assert_eq!(
            with_scheme("127.0.0.1:50051", false),
            "http://127.0.0.1:50051"
        );
        assert_eq!(
            with_scheme("db1.example:50051", true),
            "https://db1.example:50051"
        );
    }

    #[test]
    fn an_address_with_a_scheme_is_kept_as_it_is() {
        assert_eq!(
            with_scheme("http://[::1]:50051", true),
            "http://[::1]:50051"
        );
        assert_eq!(
            with_scheme("https://db1.example", false),
            "https://db1.example"
        );
    }
}
