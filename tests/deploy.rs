//! The deployment files under deploy/ parse, say what operations relies on,
//! and pass `action-priors serve` only flags and variables it accepts.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use action_priors::cli::Cli;
use action_priors::service::auth::Tokens;
use action_priors::service::store::postgres::connect_options;
use clap::CommandFactory;
use serde::Deserialize;
use serde_yaml_ng::Value;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

const DATA_DIR: &str = "/var/lib/action-priors";
const GRPC_PORT: u64 = 50051;
const DATABASE_URL_VARIABLE: &str = "ACTION_PRIORS_DATABASE_URL";
const DATABASE_SECRET_EXAMPLE: &str = "config/database-secret.example.yaml";

fn deploy(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("deploy")
        .join(path)
}

fn read(path: &str) -> String {
    std::fs::read_to_string(deploy(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The two Kubernetes setups, each one `kubectl apply -f` directory: the
/// embedded (sled) StatefulSet and the replicas over PostgreSQL.
const SLED: &str = "kubernetes";
const POSTGRES: &str = "kubernetes/postgres";

/// Every YAML document of deploy/`dir`/*.yaml, with its file name.
fn manifests(dir: &str) -> Vec<(String, Value)> {
    let mut files: Vec<_> = std::fs::read_dir(deploy(dir))
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "yaml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no manifests in {dir}");
    files
        .iter()
        .flat_map(|file| {
            let name = file.strip_prefix(deploy("")).unwrap().display().to_string();
            yaml_documents(&name)
        })
        .collect()
}

/// The YAML documents of deploy/`path`, each with the path.
fn yaml_documents(path: &str) -> Vec<(String, Value)> {
    let text = read(path);
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|document| {
            let value = Value::deserialize(document).unwrap_or_else(|e| panic!("{path}: {e}"));
            (path.to_owned(), value)
        })
        .collect()
}

fn str_at<'a>(value: &'a Value, path: &[&str]) -> Option<&'a str> {
    at(value, path)?.as_str()
}

fn at<'a>(value: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter().try_fold(value, |v, key| v.get(*key))
}

/// The one document of `kind` in deploy/`dir`.
fn only(dir: &str, kind: &str) -> Value {
    let mut found = manifests(dir)
        .into_iter()
        .filter(|(_, doc)| str_at(doc, &["kind"]) == Some(kind));
    let (_, doc) = found.next().unwrap_or_else(|| panic!("no {kind} in {dir}"));
    assert!(found.next().is_none(), "more than one {kind} in {dir}");
    doc
}

fn statefulset() -> Value {
    only(SLED, "StatefulSet")
}

fn deployment() -> Value {
    only(POSTGRES, "Deployment")
}

fn first_container(workload: &Value) -> &Value {
    let containers = sequence(workload, &["spec", "template", "spec", "containers"]);
    containers.first().expect("a container")
}

fn sequence<'a>(value: &'a Value, path: &[&str]) -> &'a [Value] {
    at(value, path)
        .and_then(Value::as_sequence)
        .map_or(&[], Vec::as_slice)
}

#[test]
fn every_manifest_document_has_api_version_kind_and_name() {
    let mut documents = manifests(SLED);
    documents.extend(manifests(POSTGRES));
    documents.extend(yaml_documents(DATABASE_SECRET_EXAMPLE));
    for (file, doc) in documents {
        for path in [&["apiVersion"][..], &["kind"], &["metadata", "name"]] {
            let field = str_at(&doc, path);
            assert!(field.is_some_and(|f| !f.is_empty()), "{file}: no {path:?}");
        }
    }
}

#[test]
fn the_statefulset_probes_limits_runs_as_non_root_and_mounts_its_store_and_tokens() {
    let set = statefulset();
    let container = assert_serves_probed_non_root_with_limits_and_tokens(&set);
    let claims = sequence(&set, &["spec", "volumeClaimTemplates"]);
    let store = claims
        .iter()
        .filter_map(|claim| str_at(claim, &["metadata", "name"]))
        .find(|name| mount_path(container, name) == Some(DATA_DIR));
    assert!(store.is_some(), "no claim mounted at {DATA_DIR}");
    assert!(serve_args(container).contains(&format!("--data-dir={DATA_DIR}")));
}

/// The workload's pods run as non-root, read the tokens file from its
/// Secret, and their container (returned) is probed and bounded.
fn assert_serves_probed_non_root_with_limits_and_tokens(workload: &Value) -> &Value {
    let pod = at(workload, &["spec", "template", "spec"]).unwrap();
    assert_eq!(
        at(pod, &["securityContext", "runAsNonRoot"]).and_then(Value::as_bool),
        Some(true)
    );
    assert_reads_the_tokens_file_from_its_secret(workload);
    let container = first_container(workload);
    assert_probes_health_on_the_grpc_port_and_sets_resources(container);
    assert_bounds_session_memory_well_inside_the_memory_limit(container);
    container
}

/// The sessions' memory budget is given and is at most a quarter of the
/// container's memory limit, whose rest holds the evidence and the buffers:
/// the default budget (4 GiB) would let sessions take the pod past it.
fn assert_bounds_session_memory_well_inside_the_memory_limit(container: &Value) {
    let limit = str_at(container, &["resources", "limits", "memory"]).expect("a memory limit");
    let limit_mib = match limit.split_at(limit.len() - 2) {
        (gib, "Gi") => gib.parse::<u64>().unwrap() * 1024,
        (mib, "Mi") => mib.parse::<u64>().unwrap(),
        _ => panic!("a memory limit in Mi or Gi, not {limit}"),
    };
    let budget: u64 = serve_args(container)
        .iter()
        .find_map(|arg| arg.strip_prefix("--max-session-memory-mib="))
        .expect("a --max-session-memory-mib")
        .parse()
        .unwrap();
    assert!(
        budget * 4 <= limit_mib,
        "{budget} MiB of sessions in a {limit} limit"
    );
}

/// Startup, liveness and readiness call grpc.health.v1 on the port the
/// container serves gRPC on, and the container has requests and limits.
fn assert_probes_health_on_the_grpc_port_and_sets_resources(container: &Value) {
    let grpc_port = sequence(container, &["ports"])
        .iter()
        .find(|port| str_at(port, &["name"]) == Some("grpc"))
        .and_then(|port| at(port, &["containerPort"]))
        .and_then(Value::as_u64);
    assert_eq!(grpc_port, Some(GRPC_PORT), "the grpc container port");
    let listen = format!("--listen=0.0.0.0:{GRPC_PORT}");
    assert!(serve_args(container).contains(&listen), "no {listen}");
    for probe in ["startupProbe", "livenessProbe", "readinessProbe"] {
        let port = at(container, &[probe, "grpc", "port"]).and_then(Value::as_u64);
        assert_eq!(port, Some(GRPC_PORT), "{probe}");
    }
    for bound in ["requests", "limits"] {
        for resource in ["cpu", "memory"] {
            let value = at(container, &["resources", bound, resource]);
            assert!(value.is_some(), "no resources.{bound}.{resource}");
        }
    }
}

fn mount_path<'a>(container: &'a Value, volume: &str) -> Option<&'a str> {
    sequence(container, &["volumeMounts"])
        .iter()
        .find(|m| str_at(m, &["name"]) == Some(volume))
        .and_then(|m| str_at(m, &["mountPath"]))
}

/// `--tokens-file` lies in the directory where the Secret volume is mounted.
fn assert_reads_the_tokens_file_from_its_secret(workload: &Value) {
    let pod = at(workload, &["spec", "template", "spec"]).unwrap();
    let container = first_container(workload);
    let secret = sequence(pod, &["volumes"])
        .iter()
        .find(|v| str_at(v, &["secret", "secretName"]).is_some())
        .and_then(|v| str_at(v, &["name"]))
        .expect("a Secret volume");
    let tokens_dir = mount_path(container, secret).expect("the Secret is mounted");
    let tokens_file = serve_args(container)
        .into_iter()
        .find_map(|arg| arg.strip_prefix("--tokens-file=").map(str::to_owned))
        .expect("--tokens-file");
    assert!(
        tokens_file.starts_with(tokens_dir),
        "{tokens_file} outside {tokens_dir}"
    );
}

/// The labels a workload gives its pods.
fn pod_labels(workload: &Value) -> BTreeMap<String, String> {
    labels(at(workload, &["spec", "template", "metadata", "labels"]))
}

fn labels(map: Option<&Value>) -> BTreeMap<String, String> {
    let map = map.and_then(Value::as_mapping).expect("a label map");
    map.iter()
        .map(|(k, v)| {
            (
                k.as_str().unwrap().to_owned(),
                v.as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// Whether every label of `selector` is on `pods`, and there is one.
fn selects(selector: &BTreeMap<String, String>, pods: &BTreeMap<String, String>) -> bool {
    !selector.is_empty() && selector.iter().all(|(k, v)| pods.get(k) == Some(v))
}

#[test]
fn the_deployment_runs_three_probed_non_root_replicas_over_the_database_and_no_data_dir() {
    let set = deployment();
    assert_eq!(
        at(&set, &["spec", "replicas"]).and_then(Value::as_u64),
        Some(3)
    );
    let selector = labels(at(&set, &["spec", "selector", "matchLabels"]));
    assert!(
        selects(&selector, &pod_labels(&set)),
        "the selector misses its pods"
    );
    let container = assert_serves_probed_non_root_with_limits_and_tokens(&set);
    let args = serve_args(container);
    assert!(
        !flags(&args).iter().any(|flag| flag == "--data-dir"),
        "a replica over PostgreSQL has no --data-dir: {args:?}"
    );
    assert!(
        !args.iter().any(|arg| arg.contains("postgres://")),
        "the database URL (with its password) is in the args"
    );
}

#[test]
fn the_database_url_comes_from_the_secret_whose_example_ships_with_a_placeholder() {
    let set = deployment();
    let container = first_container(&set);
    let variable = sequence(container, &["env"])
        .iter()
        .find(|var| str_at(var, &["name"]) == Some(DATABASE_URL_VARIABLE))
        .unwrap_or_else(|| panic!("no {DATABASE_URL_VARIABLE}"));
    assert!(
        at(variable, &["value"]).is_none(),
        "{DATABASE_URL_VARIABLE} is written in the manifest"
    );
    let reference = at(variable, &["valueFrom", "secretKeyRef"]).expect("a secretKeyRef");
    let (name, key) = (
        str_at(reference, &["name"]).unwrap(),
        str_at(reference, &["key"]).unwrap(),
    );

    let examples = yaml_documents(DATABASE_SECRET_EXAMPLE);
    let [(_, secret)] = examples.as_slice() else {
        panic!("{DATABASE_SECRET_EXAMPLE}: one document");
    };
    assert_eq!(str_at(secret, &["kind"]), Some("Secret"));
    assert_eq!(str_at(secret, &["metadata", "name"]), Some(name));
    let url = str_at(secret, &["stringData", key]).expect("the key the Deployment reads");
    assert!(url.starts_with("postgres://"), "{url}");
    assert!(
        url.contains("REPLACE-ME"),
        "the example URL is not marked: {url}"
    );
    assert!(
        read(DATABASE_SECRET_EXAMPLE).contains("EXAMPLE ONLY"),
        "the example is not marked"
    );
    // Outside the applied directory, so `kubectl apply -f` never installs it.
    assert!(
        manifests(POSTGRES)
            .iter()
            .all(|(_, doc)| str_at(doc, &["kind"]) != Some("Secret"))
    );
}

#[test]
fn the_disruption_budget_and_services_select_the_deployments_pods() {
    let set = deployment();
    let pods = pod_labels(&set);
    let replicas = at(&set, &["spec", "replicas"])
        .and_then(Value::as_u64)
        .unwrap();
    let budget = only(POSTGRES, "PodDisruptionBudget");
    let selector = labels(at(&budget, &["spec", "selector", "matchLabels"]));
    assert!(selects(&selector, &pods), "the budget selects {selector:?}");
    let unavailable = at(&budget, &["spec", "maxUnavailable"]).and_then(Value::as_u64);
    assert!(
        unavailable.is_some_and(|n| n >= 1 && n < replicas),
        "maxUnavailable {unavailable:?} of {replicas}"
    );

    let services: Vec<_> = manifests(POSTGRES)
        .into_iter()
        .filter(|(_, doc)| str_at(doc, &["kind"]) == Some("Service"))
        .collect();
    assert!(!services.is_empty(), "no Service");
    let container_ports: BTreeSet<_> = sequence(first_container(&set), &["ports"])
        .iter()
        .filter_map(|port| str_at(port, &["name"]))
        .collect();
    for (file, service) in &services {
        let selector = labels(at(service, &["spec", "selector"]));
        assert!(selects(&selector, &pods), "{file}: selects {selector:?}");
        for port in sequence(service, &["spec", "ports"]) {
            let target = str_at(port, &["targetPort"]).expect("a named targetPort");
            assert!(container_ports.contains(target), "{file}: no port {target}");
        }
    }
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
    // A store chosen in the image's environment would clash with the
    // other one chosen on a command line (serve takes exactly one).
    for variable in ["ACTION_PRIORS_DATA_DIR", DATABASE_URL_VARIABLE] {
        assert!(!dockerfile.contains(variable), "the image sets {variable}");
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

// --- Example configuration, loaded by the server's own parsers ----------

const TOKENS_EXAMPLE: &str = "config/tokens.example.toml";

/// The tokens file at `path` as `serve --tokens-file` loads it.
fn load_tokens(path: &Path) -> Tokens {
    let tokens = Tokens::load(path).unwrap_or_else(|e| panic!("{e}"));
    assert!(tokens.names().count() > 0, "{}: no token", path.display());
    tokens
}

#[test]
fn every_example_under_deploy_config_loads_with_the_servers_own_parser() {
    let mut files: Vec<_> = std::fs::read_dir(deploy("config"))
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty());
    for file in files {
        let name = file.strip_prefix(deploy("")).unwrap().display().to_string();
        if name == TOKENS_EXAMPLE {
            load_tokens(&file);
        } else if name == DATABASE_SECRET_EXAMPLE {
            // What the Deployment hands the server as --database-url.
            let [(_, secret)] = yaml_documents(&name).try_into().unwrap();
            let url = str_at(&secret, &["stringData", "url"]).expect("a url");
            let options = connect_options(url).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(options.get_database(), Some("action_priors"), "{name}");
        } else {
            panic!("{name}: an example no test loads; load it with the server's parser here");
        }
    }
}

/// Each ```toml block of `markdown` not marked `notest`, with its line.
fn toml_blocks(markdown: &str) -> Vec<(usize, String)> {
    let mut blocks = Vec::new();
    // Inside a block: Some(the toml block being read), or Some(None) for a
    // block of another kind.
    let mut inside: Option<Option<(usize, String)>> = None;
    for (number, line) in (1..).zip(markdown.lines()) {
        let fence = line.trim_start().strip_prefix("```");
        match (&mut inside, fence) {
            (None, Some(info)) => {
                let words: Vec<_> = info.split_whitespace().collect();
                let tested = words.first() == Some(&"toml") && !words.contains(&"notest");
                inside = Some(tested.then(|| (number, String::new())));
            }
            (Some(block), Some(_)) => {
                blocks.extend(block.take());
                inside = None;
            }
            (Some(Some((_, text))), None) => {
                text.push_str(line);
                text.push('\n');
            }
            (_, None) => {}
        }
    }
    blocks
}

#[test]
fn every_toml_block_of_the_operations_and_deploy_docs_is_a_tokens_file_the_server_loads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut loaded = 0;
    for doc in ["docs/operations.md", "deploy/README.md"] {
        let Ok(text) = std::fs::read_to_string(root.join(doc)) else {
            continue;
        };
        for (line, block) in toml_blocks(&text) {
            let file = tempfile::NamedTempFile::new().unwrap();
            std::fs::write(file.path(), &block).unwrap();
            Tokens::load(file.path()).unwrap_or_else(|e| {
                panic!("{doc}:{line}: {e} (a block that is no tokens file is ```toml notest)")
            });
            loaded += 1;
        }
    }
    eprintln!("{loaded} toml blocks loaded");
}

#[test]
fn a_server_started_on_the_example_tokens_file_serves_health() {
    let data = tempfile::tempdir().unwrap();
    let tokens = deploy(TOKENS_EXAMPLE);
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_action-priors"));
    command
        .args(["serve", "--listen=127.0.0.1:0", "--tokens-file"])
        .arg(&tokens)
        .arg("--data-dir")
        .arg(data.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    clear_action_priors_variables(&mut command);
    let mut server = ServerProcess(command.spawn().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.0.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let Some(addr) = line.trim().strip_prefix("listening on ") else {
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut server.0.stderr.take().unwrap(), &mut stderr).unwrap();
        panic!("serve --tokens-file {TOKENS_EXAMPLE} did not start: {stderr}");
    };
    let status = tokio::runtime::Runtime::new().unwrap().block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        HealthClient::new(channel)
            .check(HealthCheckRequest::default())
            .await
            .unwrap()
            .into_inner()
            .status()
    });
    assert_eq!(status, ServingStatus::Serving);
}

/// The flag names (`--x` of `--x=v` or `--x v`) among arguments.
fn flags(args: &[String]) -> Vec<String> {
    args.iter()
        .filter(|arg| arg.starts_with("--"))
        .map(|arg| arg.split('=').next().unwrap().to_owned())
        .collect()
}

/// The flags (`--x`) and environment variables `serve` reads (its own and
/// the global ones), from the command line's own definition.
fn serve_definition() -> (BTreeSet<String>, BTreeSet<String>) {
    let cli = Cli::command();
    let serve = cli.find_subcommand("serve").expect("a serve subcommand");
    let global = cli.get_arguments().filter(|arg| arg.is_global_set());
    let arguments: Vec<_> = serve.get_arguments().chain(global).collect();
    let flags = arguments
        .iter()
        .filter_map(|arg| arg.get_long())
        .map(|long| format!("--{long}"))
        .collect();
    let variables = arguments
        .iter()
        .filter_map(|arg| arg.get_env())
        .map(|env| env.to_string_lossy().into_owned())
        .collect();
    (flags, variables)
}

#[test]
fn every_flag_and_variable_the_deployments_pass_to_serve_is_accepted() {
    let (accepted_flags, accepted_variables) = serve_definition();
    let mut passed = flags(&systemd_serve_args());
    let mut variables = Vec::new();
    for workload in [statefulset(), deployment()] {
        let container = first_container(&workload);
        passed.extend(flags(&serve_args(container)));
        variables.extend(
            sequence(container, &["env"])
                .iter()
                .map(|var| str_at(var, &["name"]).expect("a variable name").to_owned()),
        );
    }
    for flag in passed {
        assert!(
            accepted_flags.contains(&flag),
            "serve does not accept {flag}"
        );
    }
    for variable in variables {
        assert!(
            accepted_variables.contains(&variable),
            "serve does not read {variable}"
        );
    }
}

// --- The Grafana dashboard and the Prometheus alerts ----------------------

const DASHBOARD: &str = "grafana/action-priors.json";
const ALERTS: &str = "prometheus/alerts.yaml";

/// A piece of a PromQL or LogQL expression. Strings, label matchers
/// (`{...}`), ranges (`[...]`), numbers, durations and Grafana variables
/// (`$x`, `${x}`) carry no metric or field name and are dropped.
#[derive(Debug, PartialEq)]
enum Lexeme {
    Word(String),
    Symbol(char),
}

fn lexemes(expr: &str) -> Vec<Lexeme> {
    let chars: Vec<char> = expr.chars().collect();
    let word_char = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == ':';
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        i = match c {
            '"' | '\'' | '`' => past_string(&chars, i),
            '{' => past(&chars, i, '}'),
            '[' => past(&chars, i, ']'),
            '$' if chars.get(i + 1) == Some(&'{') => past(&chars, i + 1, '}'),
            '$' => i + 1 + chars[i + 1..].iter().take_while(|&&c| word_char(c)).count(),
            c if c.is_ascii_digit() || c == '.' => {
                i + chars[i..]
                    .iter()
                    .take_while(|&&c| word_char(c) || c == '.')
                    .count()
            }
            c if word_char(c) => {
                let end = i + chars[i..].iter().take_while(|&&c| word_char(c)).count();
                tokens.push(Lexeme::Word(chars[i..end].iter().collect()));
                end
            }
            c if c.is_whitespace() => i + 1,
            c => {
                tokens.push(Lexeme::Symbol(c));
                i + 1
            }
        };
    }
    tokens
}

/// The index after the string opening at `start`.
fn past_string(chars: &[char], start: usize) -> usize {
    let quote = chars[start];
    let mut i = start + 1;
    while i < chars.len() && chars[i] != quote {
        i += if chars[i] == '\\' && quote != '`' {
            2
        } else {
            1
        };
    }
    i + 1
}

/// The index after the `close` that ends what opens at `start`, strings
/// inside skipped.
fn past(chars: &[char], start: usize, close: char) -> usize {
    let mut i = start + 1;
    while i < chars.len() && chars[i] != close {
        i = match chars[i] {
            '"' | '\'' | '`' => past_string(chars, i),
            _ => i + 1,
        };
    }
    i + 1
}

/// The metric names a PromQL expression selects: the words that are not a
/// function or aggregation (followed by `(`), a keyword, or a label of a
/// grouping list (`by (...)`, `on (...)`, ...). Aggregations are followed
/// by `(` or by their grouping.
fn metric_names(expr: &str) -> Vec<String> {
    const KEYWORDS: &[&str] = &["and", "or", "unless", "bool", "offset", "inf", "nan"];
    const GROUPING: &[&str] = &[
        "by",
        "without",
        "on",
        "ignoring",
        "group_left",
        "group_right",
    ];
    let tokens = lexemes(expr);
    let mut names = Vec::new();
    let mut i = 0;
    while i < tokens.len() {
        let next_opens = tokens.get(i + 1) == Some(&Lexeme::Symbol('('))
            // An aggregation with its grouping first: `sum by (x) (...)`.
            || matches!(tokens.get(i + 1), Some(Lexeme::Word(w)) if w == "by" || w == "without");
        match &tokens[i] {
            Lexeme::Word(word) if GROUPING.contains(&word.as_str()) && next_opens => {
                let close = tokens[i..].iter().position(|t| *t == Lexeme::Symbol(')'));
                i += close.expect("a closed label list");
            }
            Lexeme::Word(word)
                if !next_opens && !KEYWORDS.contains(&word.to_lowercase().as_str()) =>
            {
                names.push(word.clone());
            }
            _ => {}
        }
        i += 1;
    }
    names
}

/// The log fields a LogQL expression filters on or unwraps (`field="v"`,
/// `field=~"v"`, `field > 1`, `unwrap field`).
fn log_fields(expr: &str) -> Vec<String> {
    let tokens = lexemes(expr);
    tokens
        .windows(2)
        .filter_map(|pair| match pair {
            [Lexeme::Word(word), Lexeme::Symbol('=' | '!' | '<' | '>')] => Some(word.clone()),
            [Lexeme::Word(unwrap), Lexeme::Word(field)] if unwrap == "unwrap" => {
                Some(field.clone())
            }
            _ => None,
        })
        .collect()
}

/// The sample names of a Prometheus text exposition (histograms appear as
/// their `_bucket`, `_sum` and `_count`).
fn exported(exposition: &str) -> BTreeSet<String> {
    exposition
        .lines()
        .filter(|line| !line.starts_with('#') && !line.trim().is_empty())
        .map(|line| line.split(['{', ' ']).next().unwrap().to_owned())
        .collect()
}

/// The metrics some expression queries that the exposition lacks.
fn unexported(exposition: &str, exprs: &[String]) -> BTreeSet<String> {
    let exported = exported(exposition);
    exprs
        .iter()
        .flat_map(|expr| metric_names(expr))
        .filter(|name| !exported.contains(name))
        .collect()
}

fn dashboard() -> serde_json::Value {
    serde_json::from_str(&read(DASHBOARD)).unwrap_or_else(|e| panic!("{DASHBOARD}: {e}"))
}

/// Every panel, those inside collapsed rows included.
fn panels(dashboard: &serde_json::Value) -> Vec<&serde_json::Value> {
    let top = dashboard["panels"].as_array().expect("panels");
    top.iter()
        .flat_map(|panel| {
            let nested = panel["panels"].as_array().into_iter().flatten();
            std::iter::once(panel).chain(nested)
        })
        .collect()
}

/// The expressions of the dashboard's targets on the datasource `kind`
/// (`prometheus` or `loki`).
fn dashboard_exprs(kind: &str) -> Vec<String> {
    let dashboard = dashboard();
    panels(&dashboard)
        .into_iter()
        .flat_map(|panel| panel["targets"].as_array().into_iter().flatten())
        .filter(|target| target["datasource"]["type"] == kind)
        .map(|target| target["expr"].as_str().expect("a target expr").to_owned())
        .collect()
}

/// The metrics the dashboard's variables list labels of
/// (`label_values(METRIC, label)`).
fn variable_exprs() -> Vec<String> {
    let dashboard = dashboard();
    let variables = dashboard["templating"]["list"]
        .as_array()
        .expect("variables");
    variables
        .iter()
        .filter(|variable| variable["type"] == "query")
        .map(|variable| {
            let query = variable["definition"].as_str().expect("a definition");
            let inner = query
                .strip_prefix("label_values(")
                .expect("a label_values query");
            inner.split(',').next().unwrap().to_owned()
        })
        .collect()
}

fn alert_rules() -> Vec<Value> {
    let file: Value = serde_yaml_ng::from_str(&read(ALERTS)).unwrap();
    sequence(&file, &["groups"])
        .iter()
        .flat_map(|group| sequence(group, &["rules"]).to_vec())
        .collect()
}

fn alert_exprs() -> Vec<String> {
    alert_rules()
        .iter()
        .map(|rule| str_at(rule, &["expr"]).expect("an expr").to_owned())
        .collect()
}

#[test]
fn metric_names_are_the_selected_series_not_functions_labels_keywords_or_variables() {
    let expr = r#"histogram_quantile(0.99, sum by (method, le) (rate(
        action_priors_call_duration_seconds_bucket{job=~"$job", method!="a{b}"}[$__rate_interval]
    ))) > bool 0.25 and on (instance) max without (code) (x:recorded offset 5m) or ${var} * 1e3"#;
    assert_eq!(
        metric_names(expr),
        ["action_priors_call_duration_seconds_bucket", "x:recorded"]
    );
}

#[test]
fn a_query_of_a_metric_the_server_does_not_export_is_reported() {
    let exposition = "# TYPE action_priors_calls_total counter\n\
        action_priors_calls_total{code=\"Ok\"} 0\n\
        # TYPE action_priors_call_duration_seconds histogram\n\
        action_priors_call_duration_seconds_bucket{le=\"0.5\"} 0\n\
        action_priors_call_duration_seconds_sum 0\n\
        action_priors_call_duration_seconds_count 0\n";
    let exprs = [
        "sum(rate(action_priors_calls_total[5m]))",
        "rate(action_priors_call_duration_seconds_sum[5m])",
        // A misspelled counter, and a histogram queried without a suffix.
        "sum by (code) (rate(action_priors_call_total[5m]))",
        "rate(action_priors_call_duration_seconds[5m])",
    ]
    .map(String::from);
    assert_eq!(
        unexported(exposition, &exprs),
        BTreeSet::from([
            "action_priors_call_duration_seconds".to_owned(),
            "action_priors_call_total".to_owned(),
        ])
    );
}

#[test]
fn log_fields_are_the_filtered_and_unwrapped_words() {
    let expr = r#"sum(sum_over_time($log_stream |= "x" | json | message="call" | code=~"A|B" and latency_ms > 5 | unwrap entries [$__interval]))"#;
    assert_eq!(
        log_fields(expr),
        ["message", "code", "latency_ms", "entries"]
    );
}

fn operations_doc() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/operations.md");
    std::fs::read_to_string(path).unwrap()
}

/// The backquoted names in docs/operations.md's "Log events" section.
fn documented_log_fields() -> BTreeSet<String> {
    let docs = operations_doc();
    let (_, section) = docs
        .split_once("## Log events")
        .expect("a Log events section");
    let section = section.split("\n## ").next().unwrap();
    section
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|name| name.chars().all(|c| c.is_ascii_lowercase() || c == '_'))
        .map(String::from)
        .collect()
}

#[test]
fn the_log_panels_filter_only_on_documented_log_fields() {
    let documented = documented_log_fields();
    let exprs = dashboard_exprs("loki");
    assert!(!exprs.is_empty(), "no log panel");
    for expr in exprs {
        for field in log_fields(&expr) {
            assert!(
                documented.contains(&field),
                "{field} is not a documented log field: {expr}"
            );
        }
    }
}

#[test]
fn every_dashboard_panel_has_a_unique_id_a_place_and_queries_a_known_datasource() {
    let dashboard = dashboard();
    let mut ids = BTreeSet::new();
    for panel in panels(&dashboard) {
        let title = panel["title"].as_str().expect("a title");
        assert!(
            ids.insert(panel["id"].as_u64().expect("an id")),
            "{title}: id repeats"
        );
        assert!(
            panel["gridPos"]["w"].as_u64().is_some(),
            "{title}: no gridPos"
        );
        if panel["type"] == "row" {
            continue;
        }
        let targets = panel["targets"].as_array().expect("targets");
        assert!(!targets.is_empty(), "{title}: no target");
        for target in targets {
            let kind = &target["datasource"]["type"];
            assert!(
                kind == "prometheus" || kind == "loki",
                "{title}: datasource {kind}"
            );
            assert!(target["refId"].as_str().is_some(), "{title}: no refId");
        }
    }
}

#[test]
fn every_alert_rule_has_a_severity_a_summary_and_a_duration_it_holds_for() {
    let rules = alert_rules();
    assert!(!rules.is_empty());
    let mut names = BTreeSet::new();
    for rule in &rules {
        let name = str_at(rule, &["alert"]).expect("an alert name");
        assert!(names.insert(name), "{name} repeats");
        let severity = str_at(rule, &["labels", "severity"]);
        assert!(
            matches!(severity, Some("warning" | "critical")),
            "{name}: severity {severity:?}"
        );
        assert!(
            str_at(rule, &["annotations", "summary"]).is_some(),
            "{name}: no summary"
        );
        if let Some(hold) = at(rule, &["for"]) {
            let hold = hold.as_str().expect("a duration string");
            let (number, unit) = hold.split_at(hold.len() - 1);
            let valid = number.parse::<u32>().is_ok() && matches!(unit, "s" | "m" | "h" | "d");
            assert!(valid, "{name}: for {hold}");
        }
    }
}

/// The test's own environment must not choose anything for the server.
fn clear_action_priors_variables(command: &mut std::process::Command) {
    for (name, _) in std::env::vars_os() {
        if name.to_string_lossy().starts_with("ACTION_PRIORS_") {
            command.env_remove(name);
        }
    }
}

/// A server process, killed when the test ends however it ends.
struct ServerProcess(std::process::Child);

impl Drop for ServerProcess {
    fn drop(&mut self) {
        // It may have exited already; then there is nothing to stop.
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The `/metrics` body of a server process that has served no call.
fn fresh_server_scrape() -> String {
    use std::io::{BufRead, BufReader, Read, Write};
    use std::process::{Command, Stdio};

    let data = tempfile::tempdir().unwrap();
    let mut command = Command::new(env!("CARGO_BIN_EXE_action-priors"));
    command
        .args([
            "serve",
            "--listen=127.0.0.1:0",
            "--metrics-listen=127.0.0.1:0",
        ])
        .args(["--log-format=json", "--data-dir"])
        .arg(data.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    clear_action_priors_variables(&mut command);
    let mut server = ServerProcess(command.spawn().unwrap());
    let stderr = BufReader::new(server.0.stderr.take().unwrap());
    let mut seen = Vec::new();
    let metrics_listen = stderr
        .lines()
        .map_while(Result::ok)
        .find_map(|line| {
            let event: serde_json::Value = serde_json::from_str(&line).ok()?;
            seen.push(line);
            let started = event["message"] == "server started";
            started.then(|| event["metrics_listen"].as_str().map(String::from))?
        })
        .unwrap_or_else(|| panic!("no server started event in\n{}", seen.join("\n")));

    let mut stream = std::net::TcpStream::connect(&metrics_listen).unwrap();
    stream
        .write_all(b"GET /metrics HTTP/1.1\r\nHost: metrics\r\nConnection: close\r\n\r\n")
        .unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let (head, body) = response.split_once("\r\n\r\n").expect("an HTTP response");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    body.to_owned()
}

#[test]
fn every_metric_the_dashboard_and_alerts_query_is_exported_by_a_server_from_its_start() {
    let mut exprs = dashboard_exprs("prometheus");
    exprs.extend(variable_exprs());
    exprs.extend(alert_exprs());
    let queried: BTreeSet<_> = exprs.iter().flat_map(|expr| metric_names(expr)).collect();
    assert!(queried.len() >= 10, "too few metrics queried: {queried:?}");

    let exposition = fresh_server_scrape();
    let missing = unexported(&exposition, &exprs);
    assert!(
        missing.is_empty(),
        "queried but not exported: {missing:?}\n{exposition}"
    );

    // And the operator's table documents every family the server exports.
    let docs = operations_doc();
    for line in exposition.lines() {
        if let Some(family) = line.strip_prefix("# TYPE ") {
            let name = family.split(' ').next().unwrap();
            let row = format!("| `{name}` |");
            assert!(docs.contains(&row), "{name} is not in the metrics table");
        }
    }
}

/// Every `rpc` of proto/actionpriors/v1 whose request is not a stream, as
/// (service, method).
fn unary_request_rpcs() -> BTreeSet<(String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("proto/actionpriors/v1");
    let mut rpcs = BTreeSet::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        let mut service = None;
        for line in text.lines().map(str::trim) {
            if let Some(rest) = line.strip_prefix("service ") {
                service = rest.split_whitespace().next().map(String::from);
            }
            let Some(rest) = line.strip_prefix("rpc ") else {
                continue;
            };
            let (method, request) = rest.split_once('(').unwrap();
            if !request.trim_start().starts_with("stream ") {
                let service = service.as_ref().expect("an rpc inside a service");
                rpcs.insert((
                    format!("actionpriors.v1.{service}"),
                    method.trim().to_owned(),
                ));
            }
        }
    }
    rpcs
}

#[test]
fn a_fresh_server_counts_every_rpc_that_logs_calls_from_zero_including_its_faults() {
    let exposition = fresh_server_scrape();
    let rpcs = unary_request_rpcs();
    assert!(rpcs.len() >= 10, "{rpcs:?}");
    for (service, method) in &rpcs {
        for code in ["Ok", "Internal", "DataLoss", "Unavailable"] {
            let series = format!(
                "action_priors_calls_total{{service=\"{service}\",method=\"{method}\",code=\"{code}\"}} 0\n"
            );
            assert!(exposition.contains(&series), "no {series}");
        }
        let count = format!(
            "action_priors_call_duration_seconds_count{{service=\"{service}\",method=\"{method}\"}} 0\n"
        );
        assert!(exposition.contains(&count), "no {count}");
    }
    // A Learn session is counted too, when it ends.
    let learn = "action_priors_calls_total{service=\"actionpriors.v1.Sessions\",method=\"Learn\",code=\"Ok\"} 0\n";
    assert!(exposition.contains(learn), "no {learn}");
}
