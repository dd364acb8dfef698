//! The deployment files under deploy/ parse, say what operations relies on,
//! and pass `action-priors serve` only flags it accepts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Deserialize;
use serde_yaml_ng::Value;

const DATA_DIR: &str = "/var/lib/action-priors";
const GRPC_PORT: u64 = 50051;

fn deploy(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("deploy")
        .join(path)
}

fn read(path: &str) -> String {
    std::fs::read_to_string(deploy(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Every YAML document of deploy/kubernetes/*.yaml, with its file name.
fn manifests() -> Vec<(String, Value)> {
    let mut files: Vec<_> = std::fs::read_dir(deploy("kubernetes"))
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "yaml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no manifests");
    let mut documents = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        for document in serde_yaml_ng::Deserializer::from_str(&text) {
            let value = Value::deserialize(document).unwrap_or_else(|e| panic!("{name}: {e}"));
            documents.push((name.clone(), value));
        }
    }
    documents
}

fn str_at<'a>(value: &'a Value, path: &[&str]) -> Option<&'a str> {
    at(value, path)?.as_str()
}

fn at<'a>(value: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter().try_fold(value, |v, key| v.get(*key))
}

fn statefulset() -> Value {
    let mut sets = manifests()
        .into_iter()
        .filter(|(_, doc)| str_at(doc, &["kind"]) == Some("StatefulSet"));
    let (_, set) = sets.next().expect("a StatefulSet");
    assert!(sets.next().is_none(), "one StatefulSet");
    set
}

fn sequence<'a>(value: &'a Value, path: &[&str]) -> &'a [Value] {
    at(value, path)
        .and_then(Value::as_sequence)
        .map_or(&[], Vec::as_slice)
}

#[test]
fn every_manifest_document_has_api_version_kind_and_name() {
    for (file, doc) in manifests() {
        for path in [&["apiVersion"][..], &["kind"], &["metadata", "name"]] {
            let field = str_at(&doc, path);
            assert!(field.is_some_and(|f| !f.is_empty()), "{file}: no {path:?}");
        }
    }
}

#[test]
fn the_statefulset_probes_limits_runs_as_non_root_and_mounts_its_store_and_tokens() {
    let set = statefulset();
    let pod = at(&set, &["spec", "template", "spec"]).unwrap();
    assert_eq!(
        at(pod, &["securityContext", "runAsNonRoot"]).and_then(Value::as_bool),
        Some(true)
    );
    let container = &sequence(pod, &["containers"])[0];
    for probe in ["livenessProbe", "readinessProbe"] {
        let port = at(container, &[probe, "grpc", "port"]).and_then(Value::as_u64);
        assert_eq!(port, Some(GRPC_PORT), "{probe}");
    }
    for bound in ["requests", "limits"] {
        for resource in ["cpu", "memory"] {
            let value = at(container, &["resources", bound, resource]);
            assert!(value.is_some(), "no resources.{bound}.{resource}");
        }
    }

    let mounts = sequence(container, &["volumeMounts"]);
    let mounted = |name: &str| {
        mounts
            .iter()
            .find(|m| str_at(m, &["name"]) == Some(name))
            .and_then(|m| str_at(m, &["mountPath"]))
    };
    let claims = sequence(&set, &["spec", "volumeClaimTemplates"]);
    let store = claims
        .iter()
        .filter_map(|claim| str_at(claim, &["metadata", "name"]))
        .find(|name| mounted(name) == Some(DATA_DIR));
    assert!(store.is_some(), "no claim mounted at {DATA_DIR}");

    let secret = sequence(pod, &["volumes"])
        .iter()
        .find(|v| str_at(v, &["secret", "secretName"]).is_some())
        .and_then(|v| str_at(v, &["name"]))
        .expect("a Secret volume");
    let tokens_dir = mounted(secret).expect("the Secret is mounted");
    let args = serve_args(container);
    let tokens_file = args
        .iter()
        .find_map(|arg| arg.strip_prefix("--tokens-file="))
        .expect("--tokens-file");
    assert!(
        tokens_file.starts_with(tokens_dir),
        "{tokens_file} outside {tokens_dir}"
    );
    assert!(args.contains(&format!("--data-dir={DATA_DIR}")));
}

/// The arguments after `serve` in a container's args.
fn serve_args(container: &Value) -> Vec<String> {
    let args: Vec<String> = sequence(container, &["args"])
        .iter()
        .map(|arg| arg.as_str().expect("string args").to_owned())
        .collect();
    assert_eq!(args.first().map(String::as_str), Some("serve"));
    args[1..].to_vec()
}

#[test]
fn the_dockerfile_builds_in_one_stage_and_runs_as_a_fixed_non_root_user_in_another() {
    let dockerfile = read("Dockerfile");
    let instructions: Vec<_> = dockerfile
        .lines()
        .map(str::trim)
        .filter(|line| !line.starts_with('#'))
        .collect();
    let stages = instructions
        .iter()
        .filter(|l| l.starts_with("FROM "))
        .count();
    assert!(stages >= 2, "{stages} FROM stages");
    assert!(dockerfile.contains("cargo build --release --locked"));
    let user = instructions
        .iter()
        .rev()
        .find_map(|line| line.strip_prefix("USER "))
        .expect("a USER");
    let uid = user.split(':').next().unwrap();
    assert!(uid.parse::<u32>().is_ok_and(|uid| uid != 0), "USER {user}");
    for line in ["VOLUME /var/lib/action-priors", "EXPOSE 50051 9090"] {
        assert!(instructions.contains(&line), "no {line}");
    }
}

/// A systemd unit's sections and their settings (a key may repeat).
fn parse_unit(text: &str) -> BTreeMap<String, Vec<(String, String)>> {
    let mut sections: BTreeMap<String, Vec<(String, String)>> = BTreeMap::new();
    let mut current = None;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = Some(name.to_owned());
            sections.entry(name.to_owned()).or_default();
            continue;
        }
        let (key, value) = line
            .split_once('=')
            .unwrap_or_else(|| panic!("line {}: not key=value: {line}", n + 1));
        let section = current.as_ref().expect("a setting before any section");
        let settings = sections.get_mut(section).unwrap();
        settings.push((key.trim().to_owned(), value.trim().to_owned()));
    }
    sections
}

fn systemd_serve_args() -> Vec<String> {
    let unit = parse_unit(&read("systemd/action-priors.service"));
    let exec_start = unit["Service"]
        .iter()
        .find(|(key, _)| key == "ExecStart")
        .map(|(_, value)| {
            value
                .split_whitespace()
                .map(String::from)
                .collect::<Vec<_>>()
        })
        .expect("ExecStart");
    assert!(exec_start[0].ends_with("/action-priors"), "{exec_start:?}");
    assert_eq!(exec_start[1], "serve");
    exec_start[2..].to_vec()
}

#[test]
fn the_systemd_unit_serves_hardened_and_restarts_on_failure() {
    let unit = parse_unit(&read("systemd/action-priors.service"));
    for section in ["Unit", "Service", "Install"] {
        assert!(unit.contains_key(section), "no [{section}]");
    }
    let service: BTreeMap<_, _> = unit["Service"].iter().cloned().collect();
    for (key, value) in [
        ("ProtectSystem", "strict"),
        ("NoNewPrivileges", "yes"),
        ("Restart", "on-failure"),
        ("StateDirectory", "action-priors"),
        ("DynamicUser", "yes"),
    ] {
        assert_eq!(service.get(key).map(String::as_str), Some(value), "{key}");
    }
    assert!(systemd_serve_args().iter().any(|a| a == "--data-dir"));
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TokensFile {
    token: Vec<Token>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Token {
    name: String,
    sha256: String,
    scopes: Vec<String>,
}

#[test]
fn the_example_tokens_file_parses_with_the_documented_fields() {
    let file: TokensFile = toml::from_str(&read("config/tokens.example.toml")).unwrap();
    assert!(!file.token.is_empty());
    for token in &file.token {
        assert!(!token.name.is_empty());
        let hex = token.sha256.len() == 64 && token.sha256.bytes().all(|b| b.is_ascii_hexdigit());
        assert!(hex, "{}: sha256 is not 64 hex digits", token.name);
        assert!(!token.scopes.is_empty(), "{}: no scopes", token.name);
    }
}

/// The flag names (`--x` of `--x=v` or `--x v`) among arguments.
fn flags(args: &[String]) -> Vec<String> {
    args.iter()
        .filter(|arg| arg.starts_with("--"))
        .map(|arg| arg.split('=').next().unwrap().to_owned())
        .collect()
}

#[test]
fn every_flag_the_deployments_pass_to_serve_is_accepted() {
    let help = Command::new(env!("CARGO_BIN_EXE_action-priors"))
        .args(["serve", "--help"])
        .output()
        .unwrap();
    assert!(help.status.success());
    let help = String::from_utf8(help.stdout).unwrap();
    let accepted = |flag: &str| {
        help.split(|c: char| c.is_whitespace() || c == ',')
            .any(|word| word == flag)
    };
    let set = statefulset();
    let container = &sequence(&set, &["spec", "template", "spec", "containers"])[0];
    let mut passed = flags(&serve_args(container));
    passed.extend(flags(&systemd_serve_args()));
    for flag in passed {
        assert!(accepted(&flag), "serve does not accept {flag}");
    }
}
