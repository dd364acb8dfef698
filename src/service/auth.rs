//! Who may call what. Callers present bearer tokens; the tokens file keeps
//! only their SHA-256 digests, each with a name and the grants it carries: a
//! [`Scope`] on a domain or on every domain (`*`). Nothing here knows gRPC:
//! `grpc::access` applies it to calls and `grpc::status` maps its errors.
//!
//! The file is TOML, one line per token, keyed by the token's name:
//!
//! ```toml
//! ci = { sha256 = "9f86d0…", scopes = ["read:*", "write:robots"] }
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

use rand::TryRngCore;
use rand::rngs::OsRng;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::service::model::DomainName;

/// Random bytes in a token: 256 bits, beyond guessing.
const TOKEN_BYTES: usize = 32;
/// Token names are bare TOML keys, so the file line needs no quoting.
const MAX_TOKEN_NAME_LEN: usize = 64;

/// What a grant allows. Scopes do not imply each other, except that `admin`
/// allows everything.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Scope {
    /// GetPriors, Explore, ExportPriors, ExportPackedPriors, ListPolicies,
    /// GetDomain, ListDomains, AnalyzeFeatures.
    Read,
    /// SubmitPolicy, RetractPolicy, CreateDomain, DeleteDomain.
    Write,
    /// Learning runs and sessions.
    Run,
    /// Everything, including administrative calls.
    Admin,
}

impl Scope {
    fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
            Scope::Run => "run",
            Scope::Admin => "admin",
        }
    }

    fn allows(self, wanted: Scope) -> bool {
        self == wanted || self == Scope::Admin
    }
}

impl fmt::Display for Scope {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The domains a grant covers.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Domains {
    /// `*`: every domain, and calls that concern no single domain.
    All,
    One(DomainName),
}

/// One `SCOPE:DOMAIN` of a token, e.g. `write:robots` or `read:*`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grant {
    pub scope: Scope,
    pub domains: Domains,
}

#[derive(Debug, thiserror::Error)]
#[error(
    "invalid scope {0:?}: expected SCOPE:DOMAIN, SCOPE one of read, write, run, admin \
     and DOMAIN a domain name or *"
)]
pub struct InvalidGrant(String);

impl FromStr for Grant {
    type Err = InvalidGrant;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let invalid = || InvalidGrant(text.to_owned());
        let (scope, domain) = text.split_once(':').ok_or_else(invalid)?;
        let scope = match scope {
            "read" => Scope::Read,
            "write" => Scope::Write,
            "run" => Scope::Run,
            "admin" => Scope::Admin,
            _ => return Err(invalid()),
        };
        let domains = match domain {
            "*" => Domains::All,
            name => Domains::One(DomainName::parse("scope", name).map_err(|_| invalid())?),
        };
        Ok(Grant { scope, domains })
    }
}

impl fmt::Display for Grant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.domains {
            Domains::All => write!(f, "{}:*", self.scope),
            Domains::One(name) => write!(f, "{}:{}", self.scope, name.as_str()),
        }
    }
}

/// An authenticated caller: a token's name and grants.
#[derive(Debug)]
pub struct Principal {
    name: String,
    grants: Vec<Grant>,
}

impl Principal {
    /// The caller of a server without tokens, which listens on loopback only:
    /// whoever can reach it is trusted with everything.
    pub fn local() -> Self {
        Principal {
            name: "local".into(),
            grants: vec![Grant {
                scope: Scope::Admin,
                domains: Domains::All,
            }],
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether `scope` is granted on `domain`; `None` asks for a grant on `*`
    /// (a call that concerns no single domain).
    pub fn may(&self, scope: Scope, domain: Option<&str>) -> bool {
        self.grants.iter().any(|grant| {
            grant.scope.allows(scope)
                && match (&grant.domains, domain) {
                    (Domains::All, _) => true,
                    (Domains::One(name), Some(domain)) => name.as_str() == domain,
                    (Domains::One(_), None) => false,
                }
        })
    }

    /// Whether `scope` is granted on at least one domain.
    pub fn may_somewhere(&self, scope: Scope) -> bool {
        self.grants.iter().any(|grant| grant.scope.allows(scope))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("no bearer token: send the header `authorization: Bearer TOKEN`")]
    MissingToken,
    #[error("unknown bearer token")]
    UnknownToken,
    #[error("token {principal:?} lacks the {scope} scope on {target}")]
    Denied {
        principal: String,
        scope: Scope,
        /// `domain NAME`, `any domain` or `every domain (*)`.
        target: String,
    },
}

impl AuthError {
    pub fn denied(principal: &Principal, scope: Scope, target: impl Into<String>) -> Self {
        AuthError::Denied {
            principal: principal.name.clone(),
            scope,
            target: target.into(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TokensFileError {
    #[error("cannot read the tokens file {path}: {source}", path = .path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the tokens file {path} is not valid: {message}", path = .path.display())]
    Invalid { path: PathBuf, message: String },
}

/// The tokens a server accepts.
#[derive(Debug)]
pub struct Tokens {
    /// Lowercase hex SHA-256 digests, compared in constant time.
    digests: Vec<(String, Arc<Principal>)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenEntry {
    sha256: String,
    scopes: Vec<String>,
}

impl Tokens {
    pub fn load(path: &Path) -> Result<Self, TokensFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| TokensFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        Tokens::parse(&text).map_err(|message| TokensFileError::Invalid {
            path: path.to_owned(),
            message,
        })
    }

    /// The tokens of a tokens file's text; the error says what is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        let entries: BTreeMap<String, TokenEntry> = toml::from_str(text).map_err(|e| {
            // serde's message alone ("invalid type: ...") does not say what
            // the file should look like.
            format!(
                "{}{}: expected one line per token, NAME = {{ sha256 = \"<64 hex digits>\", \
                 scopes = [\"read:*\", ...] }}, as `action-priors token new` prints",
                e.message(),
                e.span()
                    .map(|span| format!(" at line {}", line_of(text, span.start)))
                    .unwrap_or_default()
            )
        })?;
        let digests = entries
            .into_iter()
            .map(|(name, entry)| {
                let digest = entry.sha256.to_ascii_lowercase();
                if digest.len() != 64 || !digest.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return Err(format!("{name}: sha256 must be 64 hex digits"));
                }
                let grants = entry
                    .scopes
                    .iter()
                    .map(|s| s.parse())
                    .collect::<Result<Vec<Grant>, _>>()
                    .map_err(|e| format!("{name}: {e}"))?;
                Ok((digest, Arc::new(Principal { name, grants })))
            })
            .collect::<Result<_, String>>()?;
        Ok(Tokens { digests })
    }

    /// The tokens' names, in the order of their digests' lookup.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.digests.iter().map(|(_, principal)| principal.name())
    }

    /// The caller holding `token`. Every digest is compared, in constant time,
    /// so the time taken tells nothing about which one matched.
    pub fn authenticate(&self, token: &str) -> Result<Arc<Principal>, AuthError> {
        let digest = sha256_hex(token.as_bytes());
        self.digests
            .iter()
            .fold(None, |found, (known, principal)| {
                let matches = bool::from(known.as_bytes().ct_eq(digest.as_bytes()));
                found.or(matches.then(|| principal.clone()))
            })
            .ok_or(AuthError::UnknownToken)
    }
}

/// A token made by `action-priors token new`.
#[derive(Debug)]
pub struct NewToken {
    /// What the client sends; shown once, stored nowhere.
    pub token: String,
    /// The tokens file line that accepts it.
    pub line: String,
}

#[derive(Debug, thiserror::Error)]
pub enum NewTokenError {
    #[error(
        "invalid token name {0:?}: use 1 to {MAX_TOKEN_NAME_LEN} ASCII letters, digits, '_' or '-'"
    )]
    Name(String),
    #[error("the operating system's random generator failed: {0}")]
    Random(#[from] rand::rand_core::OsError),
}

/// A fresh random token from the OS generator, named `name` (by default after
/// the start of its digest) with `grants`.
pub fn new_token(name: Option<&str>, grants: &[Grant]) -> Result<NewToken, NewTokenError> {
    let mut bytes = [0u8; TOKEN_BYTES];
    OsRng.try_fill_bytes(&mut bytes)?;
    let token = hex(&bytes);
    let digest = sha256_hex(token.as_bytes());
    let name = match name {
        Some(name) => name.to_owned(),
        None => format!("token-{}", &digest[..8]),
    };
    let valid = (1..=MAX_TOKEN_NAME_LEN).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !valid {
        return Err(NewTokenError::Name(name));
    }
    // Grants print as `scope:name` with name in [a-z0-9._-] or `*`: no
    // character needs escaping in a TOML string.
    let scopes = grants
        .iter()
        .map(|g| format!("\"{g}\""))
        .collect::<Vec<_>>()
        .join(", ");
    let line = format!("{name} = {{ sha256 = \"{digest}\", scopes = [{scopes}] }}");
    Ok(NewToken { token, line })
}

/// The 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    1 + text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grants(scopes: &[&str]) -> Vec<Grant> {
        scopes.iter().map(|s| s.parse().unwrap()).collect()
    }

    #[test]
    fn grants_parse_and_print_back() {
        for text in ["read:*", "write:robots", "run:a.b-c_1", "admin:*"] {
            assert_eq!(text.parse::<Grant>().unwrap().to_string(), text);
        }
        for text in ["read", "read:", "fly:*", "read:Robots", ":*"] {
            assert!(text.parse::<Grant>().is_err(), "{text}");
        }
    }

    #[test]
    fn a_new_tokens_line_authenticates_it_with_its_grants() {
        let made = new_token(Some("ci"), &grants(&["read:*", "write:robots"])).unwrap();
        assert_eq!(made.token.len(), 2 * TOKEN_BYTES);
        let tokens = Tokens::parse(&made.line).unwrap();
        let principal = tokens.authenticate(&made.token).unwrap();
        assert_eq!(principal.name(), "ci");
        assert!(principal.may(Scope::Read, Some("anything")));
        assert!(principal.may(Scope::Write, Some("robots")));
        assert!(!principal.may(Scope::Write, Some("other")));
        assert!(!principal.may(Scope::Write, None));
        assert!(principal.may_somewhere(Scope::Write));
        assert!(!principal.may_somewhere(Scope::Run));
        assert!(matches!(
            tokens.authenticate("not-it"),
            Err(AuthError::UnknownToken)
        ));
    }

    #[test]
    fn admin_allows_every_scope() {
        let local = Principal::local();
        for scope in [Scope::Read, Scope::Write, Scope::Run, Scope::Admin] {
            assert!(local.may(scope, None));
        }
    }

    #[test]
    fn a_file_of_another_shape_is_refused_with_the_line_it_should_have() {
        let text = "[[token]]\nname = \"ci\"\nsha256 = \"00\"\nscopes = [\"read:*\"]\n";
        let message = Tokens::parse(text).unwrap_err();
        assert!(message.contains("at line 1"), "{message}");
        assert!(message.contains("NAME = { sha256 = "), "{message}");
    }

    #[test]
    fn bad_token_names_and_files_are_refused() {
        assert!(matches!(
            new_token(Some("has space"), &[]),
            Err(NewTokenError::Name(_))
        ));
        for text in [
            "a = { sha256 = \"abc\", scopes = [] }",
            "a = { sha256 = \"{}\", scopes = [\"read\"] }",
            "a = { sha = \"x\" }",
        ] {
            let text = text.replace("{}", &"0".repeat(64));
            assert!(Tokens::parse(&text).is_err(), "{text}");
        }
    }
}
