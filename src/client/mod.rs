//! The client side of the API that the command line (and the tests) use: a
//! channel that sends the caller's bearer token, and the JSON Lines transfer
//! of a domain's priors.

pub mod transfer;

use tonic::Status;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("invalid server address {url:?}: {source}")]
    Url {
        url: String,
        source: tonic::transport::Error,
    },
    #[error("the token is not a valid header value (printable ASCII)")]
    Token,
    #[error("cannot connect to {url}: {source}")]
    Connect {
        url: String,
        source: tonic::transport::Error,
    },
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

/// Connects to the server at `url`, authenticating with `token` if given.
pub async fn connect(url: &str, token: Option<&str>) -> Result<Connection, ConnectError> {
    let endpoint = Endpoint::from_shared(url.to_owned()).map_err(|source| ConnectError::Url {
        url: url.to_owned(),
        source,
    })?;
    let channel = endpoint
        .connect()
        .await
        .map_err(|source| ConnectError::Connect {
            url: url.to_owned(),
            source,
        })?;
    authenticated(channel, token)
}
