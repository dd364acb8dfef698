//! The architecture's invariants, checked on the sources (as rust-analyzer's
//! tidy test does): the core names no runtime, transport, store or outer
//! layer; only the gRPC layer, the client and the command line name the
//! generated types; the modules import one another without a cycle; only
//! the error mapping makes an internal status; nothing prints to stdout
//! with a macro that panics on a closed pipe; no source file grows past
//! `MAX_LINES`.
//!
//! Plain file reading and a small scanner over `crate::`, `super::` and
//! `self::` paths: comments are skipped, `use` trees are expanded.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

const MAX_LINES: usize = 600;

/// What the core (`src/engine`) must not name: the runtime, the transport,
/// the stores' engines, or the layers above it.
const FORBIDDEN_IN_CORE: &[&str] = &["tokio", "tonic", "prost", "sled", "sqlx", "postgres"];
const OUTER_LAYERS: &[&str] = &["service", "client", "cli"];

/// Where the generated types may be named.
const PROTO_ALLOWED: &[&str] = &["src/service/grpc/", "src/client/", "src/cli/"];

/// The macros that write to stdout and panic when it is a closed pipe.
const STDOUT_MACROS: &[&str] = &["print", "println"];

/// The one mapping of errors to gRPC statuses.
const STATUS_MAPPING: &str = "src/service/grpc/status.rs";

#[test]
fn the_sources_keep_the_architecture() {
    let mut sources = Vec::new();
    read_dir(Path::new(env!("CARGO_MANIFEST_DIR")), "src", &mut sources);
    assert!(sources.len() > 20, "found only {} sources", sources.len());
    let violations = check(&sources);
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

/// Every `.rs` file under `dir` (relative to `root`), as (path, text).
fn read_dir(root: &Path, dir: &str, sources: &mut Vec<(String, String)>) {
    let mut entries: Vec<_> = std::fs::read_dir(root.join(dir))
        .unwrap()
        .map(|entry| entry.unwrap().file_name().into_string().unwrap())
        .collect();
    entries.sort();
    for name in entries {
        let path = format!("{dir}/{name}");
        if root.join(&path).is_dir() {
            read_dir(root, &path, sources);
        } else if name.ends_with(".rs") {
            sources.push((
                path.clone(),
                std::fs::read_to_string(root.join(&path)).unwrap(),
            ));
        }
    }
}

/// Every violation in `sources` ((path under the crate, text) pairs), one line each.
fn check(sources: &[(String, String)]) -> Vec<String> {
    let mut violations = Vec::new();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (path, text) in sources {
        let lines = text.lines().count();
        if lines > MAX_LINES && !path.ends_with("/tests.rs") {
            violations.push(format!("{path}: {lines} lines, more than {MAX_LINES}"));
        }
        let code = strip_comments(text);
        let module = module_of(path);
        let paths = crate_paths(&code, &module);
        if path.starts_with("src/engine/") {
            for word in FORBIDDEN_IN_CORE {
                if has_word(&code, word) {
                    violations.push(format!("{path}: the core names {word}"));
                }
            }
            for layer in OUTER_LAYERS {
                if paths
                    .iter()
                    .any(|p| p.first().map(String::as_str) == Some(layer))
                {
                    violations.push(format!("{path}: the core names crate::{layer}"));
                }
            }
        }
        let names_proto = paths
            .iter()
            .any(|p| p.len() >= 3 && p[..3] == ["service", "grpc", "proto"]);
        if names_proto && !PROTO_ALLOWED.iter().any(|dir| path.starts_with(dir)) {
            violations.push(format!("{path}: names the generated types (grpc::proto)"));
        }
        if path != STATUS_MAPPING && code.contains("Status::internal") {
            violations.push(format!(
                "{path}: makes an internal Status outside {STATUS_MAPPING}"
            ));
        }
        for printer in STDOUT_MACROS {
            if has_word(&code, &format!("{printer}!")) {
                violations.push(format!(
                    "{path}: {printer}! panics on a closed pipe; use cli::print_stdout"
                ));
            }
        }
        if let Some(from) = node(&module) {
            let targets = graph.entry(from.clone()).or_default();
            targets.extend(
                paths
                    .iter()
                    .filter_map(|p| node(p))
                    .filter(|to| *to != from),
            );
        }
    }
    violations.extend(
        cycles(&graph)
            .into_iter()
            .map(|cycle| format!("import cycle: {}", cycle.join(" -> "))),
    );
    violations
}

/// The module a file defines, as path segments below the crate root.
fn module_of(path: &str) -> Vec<String> {
    let path = path.strip_prefix("src/").unwrap_or(path);
    let path = path.strip_suffix(".rs").unwrap_or(path);
    let mut segments: Vec<String> = path.split('/').map(String::from).collect();
    if matches!(
        segments.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        segments.pop();
    }
    segments
}

/// The unit of the dependency graph a module belongs to: a top-level module
/// of the core or the service, or the client, or the command line.
fn node(module: &[String]) -> Option<String> {
    match module {
        [layer, top, ..] if layer == "engine" || layer == "service" => {
            Some(format!("{layer}::{top}"))
        }
        [layer, ..] if layer == "client" || layer == "cli" => Some(layer.clone()),
        _ => None,
    }
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

fn has_word(code: &str, word: &str) -> bool {
    code.match_indices(word).any(|(at, _)| {
        let before = code[..at].chars().next_back();
        let after = code[at + word.len()..].chars().next();
        !before.is_some_and(is_ident) && !after.is_some_and(is_ident)
    })
}

/// The code without its comments (doc comments included); strings and
/// character literals are kept, and never start a comment.
fn strip_comments(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        match chars[i] {
            '/' if chars.get(i + 1) == Some(&'/') => {
                while i < chars.len() && chars[i] != '\n' {
                    i += 1;
                }
            }
            '/' if chars.get(i + 1) == Some(&'*') => {
                let mut depth = 0;
                while i < chars.len() {
                    if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                        depth += 1;
                        i += 2;
                    } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        i += 1;
                    }
                }
                out.push(' ');
            }
            '"' => {
                let start = i;
                i += 1;
                while i < chars.len() && chars[i] != '"' {
                    i += if chars[i] == '\\' { 2 } else { 1 };
                }
                i += 1;
                out.extend(&chars[start..i.min(chars.len())]);
            }
            // A character literal ('x', '\n', '"'); otherwise a lifetime.
            '\'' if chars.get(i + 2) == Some(&'\'') || chars.get(i + 1) == Some(&'\\') => {
                let start = i;
                i += 2;
                while i < chars.len() && chars[i] != '\'' {
                    i += 1;
                }
                i += 1;
                out.extend(&chars[start..i.min(chars.len())]);
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    out
}

/// Every path the code names from the crate root, `super` or `self`,
/// resolved against `module` and with `use` trees expanded, as segments
/// below the crate root.
fn crate_paths(code: &str, module: &[String]) -> Vec<Vec<String>> {
    let tokens = tokenize(code);
    let mut paths = Vec::new();
    let mut i = 0;
    while i < tokens.len() {
        let starts = matches!(tokens[i].as_str(), "crate" | "super" | "self")
            && tokens.get(i + 1).map(String::as_str) == Some("::")
            && (i == 0 || tokens[i - 1] != "::");
        if !starts {
            i += 1;
            continue;
        }
        let mut base = match tokens[i].as_str() {
            "crate" => Vec::new(),
            _ => module.to_vec(),
        };
        i = resolve_head(&tokens, i, &mut base);
        i = use_tree(&tokens, i, base, &mut paths);
    }
    paths
}

/// Consumes `crate`/`self`/`super` and the `super`s after it; returns the
/// index after the last `::` of the head.
fn resolve_head(tokens: &[String], mut i: usize, base: &mut Vec<String>) -> usize {
    if tokens[i] == "super" {
        base.pop();
    }
    i += 2;
    while tokens.get(i).map(String::as_str) == Some("super")
        && tokens.get(i + 1).map(String::as_str) == Some("::")
    {
        base.pop();
        i += 2;
    }
    i
}

/// Reads a path or `use` tree from `tokens[i]` below `prefix`; returns the
/// index after it.
fn use_tree(
    tokens: &[String],
    mut i: usize,
    mut prefix: Vec<String>,
    paths: &mut Vec<Vec<String>>,
) -> usize {
    loop {
        match tokens.get(i).map(String::as_str) {
            Some("{") => {
                i += 1;
                loop {
                    match tokens.get(i).map(String::as_str) {
                        None => return i,
                        Some("}") => return i + 1,
                        Some(",") => i += 1,
                        Some("self") => {
                            paths.push(prefix.clone());
                            i += 1;
                        }
                        Some(_) => i = use_tree(tokens, i, prefix.clone(), paths),
                    }
                }
            }
            Some(word) if word.chars().all(is_ident) && word != "self" => {
                prefix.push(word.to_owned());
                i += 1;
                if tokens.get(i).map(String::as_str) == Some("::") {
                    i += 1;
                } else {
                    paths.push(prefix);
                    return i;
                }
            }
            _ => {
                paths.push(prefix);
                return i;
            }
        }
    }
}

/// Identifiers, `::`, and every other character as a token of its own.
fn tokenize(code: &str) -> Vec<String> {
    let chars: Vec<char> = code.chars().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if is_ident(c) {
            let start = i;
            while i < chars.len() && is_ident(chars[i]) {
                i += 1;
            }
            tokens.push(chars[start..i].iter().collect());
        } else if c == ':' && chars.get(i + 1) == Some(&':') {
            tokens.push("::".into());
            i += 2;
        } else {
            if !c.is_whitespace() {
                tokens.push(c.to_string());
            }
            i += 1;
        }
    }
    tokens
}

/// Each strongly connected group of more than one node, as a cycle through
/// it (Tarjan's algorithm, then a walk inside the group).
fn cycles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct Tarjan<'a> {
        graph: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        groups: Vec<BTreeSet<&'a str>>,
    }
    impl<'a> Tarjan<'a> {
        fn visit(&mut self, node: &'a str) {
            let n = self.index.len();
            self.index.insert(node, n);
            self.low.insert(node, n);
            self.stack.push(node);
            let graph = self.graph;
            for next in graph.get(node).into_iter().flatten() {
                let next = next.as_str();
                if !self.index.contains_key(next) {
                    self.visit(next);
                    let low = self.low[node].min(self.low[next]);
                    self.low.insert(node, low);
                } else if self.stack.contains(&next) {
                    let low = self.low[node].min(self.index[next]);
                    self.low.insert(node, low);
                }
            }
            if self.low[node] == self.index[node] {
                let mut group = BTreeSet::new();
                while let Some(member) = self.stack.pop() {
                    group.insert(member);
                    if member == node {
                        break;
                    }
                }
                self.groups.push(group);
            }
        }
    }
    let mut tarjan = Tarjan {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        groups: Vec::new(),
    };
    for node in graph.keys() {
        if !tarjan.index.contains_key(node.as_str()) {
            tarjan.visit(node);
        }
    }
    tarjan
        .groups
        .into_iter()
        .filter(|group| group.len() > 1)
        .map(|group| {
            // Walk inside the group from its first node until it repeats.
            let start = *group.first().unwrap();
            let mut cycle = vec![start.to_owned()];
            let mut at = start;
            loop {
                at = graph[at]
                    .iter()
                    .map(String::as_str)
                    .find(|next| group.contains(next))
                    .unwrap();
                cycle.push(at.to_owned());
                if let Some(first) = cycle[..cycle.len() - 1].iter().position(|n| n == at) {
                    return cycle[first..].to_vec();
                }
            }
        })
        .collect()
}

#[cfg(test)]
mod checker {
    use super::*;

    fn sources(files: &[(&str, &str)]) -> Vec<(String, String)> {
        files
            .iter()
            .map(|(path, text)| (path.to_string(), text.to_string()))
            .collect()
    }

    fn violations(files: &[(&str, &str)]) -> Vec<String> {
        check(&sources(files))
    }

    #[test]
    fn a_core_module_naming_the_runtime_or_the_service_fails() {
        let found = violations(&[
            ("src/engine/run/mod.rs", "use tokio::sync::watch;\n"),
            (
                "src/engine/mdp.rs",
                "fn f() { crate::service::metrics::runs_queued(1); }\n",
            ),
            (
                "src/engine/solver.rs",
                "use crate::{engine::mdp, cli::Cli};\n",
            ),
        ]);
        assert_eq!(found.len(), 3, "{found:?}");
        assert!(found[0].contains("names tokio"));
        assert!(found[1].contains("crate::service"));
        assert!(found[2].contains("crate::cli"));
    }

    #[test]
    fn printing_to_stdout_with_a_macro_fails_and_to_stderr_does_not() {
        let found = violations(&[
            ("src/cli/runs.rs", "fn f() { println!(\"{}\", 1); }\n"),
            ("src/main.rs", "fn f() { print!(\"x\"); }\n"),
            (
                "src/cli/mod.rs",
                "fn f(e: clap::Error) { eprintln!(\"x\"); eprint!(\"y\"); e.print(); }\n",
            ),
        ]);
        assert_eq!(found.len(), 2, "{found:?}");
        assert!(found[0].starts_with("src/cli/runs.rs: println!"));
        assert!(found[1].starts_with("src/main.rs: print!"));
    }

    #[test]
    fn comments_strings_and_longer_names_are_not_violations() {
        let found = violations(&[(
            "src/engine/prior/mod.rs",
            "//! Served over tonic by crate::service.\nconst S: &str = \"a // b\";\nfn sled_store() {}\n/* tokio */\n",
        )]);
        assert!(found.is_empty(), "{found:?}");
    }

    #[test]
    fn generated_types_outside_the_grpc_layer_fail() {
        let found = violations(&[
            (
                "src/service/runner/mod.rs",
                "use crate::service::grpc::{self, proto::Run};\n",
            ),
            ("src/service/grpc/runs.rs", "use super::proto::Run;\n"),
            ("src/client/mod.rs", "use crate::service::grpc::proto;\n"),
        ]);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].starts_with("src/service/runner/mod.rs"));
    }

    #[test]
    fn an_import_cycle_fails_whatever_the_path_form() {
        let found = violations(&[
            (
                "src/engine/run/mod.rs",
                "use crate::engine::experiment::Point;\n",
            ),
            (
                "src/engine/experiment/figures.rs",
                "use super::super::run::execute;\n",
            ),
            ("src/service/runner/queue.rs", "use super::live::LiveRun;\n"),
            (
                "src/service/runner/live.rs",
                "use crate::service::model::RunRecord;\n",
            ),
        ]);
        assert_eq!(
            found,
            ["import cycle: engine::experiment -> engine::run -> engine::experiment"]
        );
    }

    #[test]
    fn an_internal_status_outside_the_error_mapping_fails() {
        let internal = "fn f() -> Status { Status::internal(\"bug\") }\n";
        let found = violations(&[
            ("src/service/grpc/priors.rs", internal),
            (STATUS_MAPPING, internal),
        ]);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].starts_with("src/service/grpc/priors.rs"));
    }

    #[test]
    fn a_long_file_fails_unless_it_holds_tests() {
        let long = "fn f() {}\n".repeat(MAX_LINES + 1);
        let found = violations(&[
            ("src/service/server.rs", &long),
            ("src/engine/prior/tests.rs", &long),
        ]);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].starts_with("src/service/server.rs"));
    }

    #[test]
    fn use_trees_and_super_paths_resolve_to_full_paths() {
        let module = module_of("src/service/grpc/convert/runs.rs");
        let paths = crate_paths(
            "use super::{learning, proto};\nuse crate::engine::{prior::Key, run::{self, Point}};",
            &module,
        );
        let paths: Vec<String> = paths.iter().map(|p| p.join("::")).collect();
        assert_eq!(
            paths,
            [
                "service::grpc::convert::learning",
                "service::grpc::convert::proto",
                "engine::prior::Key",
                "engine::run",
                "engine::run::Point",
            ]
        );
    }
}

/// docs/operations.md's table of accepted values gives each constant's value
/// ("`NAME` = value" in a row of the table).
#[test]
fn the_operations_guide_states_every_limit_as_the_constants_have_it() {
    use action_priors::engine::prior::{
        DEFAULT_TIE_TOLERANCE, MAX_EVIDENCE, MAX_KEY_LEN, PSEUDOCOUNT_RANGE,
    };
    use action_priors::service::model::{
        MAX_ACTIONS, MAX_DESCRIPTION_LEN, MAX_DOMAIN_NAME_LEN, MAX_ID_LEN, MAX_LABEL_LEN,
        MAX_NAME_LEN, MIN_ACTIONS,
    };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/operations.md");
    let guide = std::fs::read_to_string(path).unwrap();
    let constants = [
        ("MAX_DOMAIN_NAME_LEN", MAX_DOMAIN_NAME_LEN.to_string()),
        ("MIN_ACTIONS", MIN_ACTIONS.to_string()),
        ("MAX_ACTIONS", MAX_ACTIONS.to_string()),
        ("MAX_NAME_LEN", MAX_NAME_LEN.to_string()),
        ("MAX_KEY_LEN", MAX_KEY_LEN.to_string()),
        ("MAX_DESCRIPTION_LEN", MAX_DESCRIPTION_LEN.to_string()),
        ("MAX_ID_LEN", MAX_ID_LEN.to_string()),
        ("MAX_LABEL_LEN", MAX_LABEL_LEN.to_string()),
        (
            "PSEUDOCOUNT_RANGE",
            format!(
                "{:e}..={:e}",
                PSEUDOCOUNT_RANGE.start(),
                PSEUDOCOUNT_RANGE.end()
            ),
        ),
        ("MAX_EVIDENCE", format!("{MAX_EVIDENCE:e}")),
        (
            "DEFAULT_TIE_TOLERANCE",
            format!("{DEFAULT_TIE_TOLERANCE:e}"),
        ),
    ];
    for (name, value) in constants {
        let stated = format!("`{name}` = ");
        let rows: Vec<_> = guide
            .lines()
            .filter(|line| line.starts_with('|') && line.contains(&stated))
            .collect();
        assert!(!rows.is_empty(), "docs/operations.md states no {stated}");
        let expected = format!("{stated}{value}");
        for row in rows {
            assert!(row.contains(&expected), "{row:?} does not say {expected}");
        }
    }
}
