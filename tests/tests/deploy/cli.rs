//! Every CLI flag the deploy files pass to the programs exists in their `--help`.

use super::*;
use std::collections::HashMap;

// ---------------------------------------------------------------------------------------------
// CLI flags used by the deploy files

/// A program invocation found in a deploy file: (file, program, subcommand, flags).
type Use = (String, String, String, Vec<String>);

const COORDINATOR_SUBCOMMANDS: &[&str] = &[
    "serve", "campaign", "status", "summary", "jobs", "run", "health", "plan", "finalize",
];

/// Subcommands of the worker (its default, without one, is to work for a coordinator).
const WORKER_SUBCOMMANDS: &[&str] = &["run-job", "measure-meds"];

fn program_of(token: &str) -> Option<&'static str> {
    let t = token.trim_matches(|c| c == '"' || c == '\'');
    let t = t.trim_start_matches("exec ");
    if t.ends_with("shearfarm-coordinator")
        || matches!(t, "$COORD" | "${COORD}" | "$SF_COORD" | "${SF_COORD}")
    {
        Some("shearfarm-coordinator")
    } else if t.ends_with("shearfarm-worker")
        || matches!(t, "$WORKER" | "${WORKER}" | "$SF_WORKER" | "${SF_WORKER}")
    {
        Some("shearfarm-worker")
    } else {
        None
    }
}

fn flag_name(tok: &str) -> Option<String> {
    let t = tok.trim_matches(|c| c == '"' || c == '\'' || c == '(' || c == ')' || c == ',');
    let t = t.split('=').next().unwrap();
    (t.starts_with("--")
        && t.len() > 2
        && t[2..].chars().all(|c| c.is_ascii_lowercase() || c == '-'))
    .then(|| t.to_owned())
}

/// Invocations in a list of tokens (one command or one shell logical line).
fn uses_in_tokens(file: &str, toks: &[String], out: &mut Vec<Use>) {
    let mut i = 0;
    while i < toks.len() {
        if let Some(prog) = program_of(&toks[i]) {
            let mut j = i + 1;
            let mut sub = String::new();
            if prog == "shearfarm-coordinator" {
                match toks.get(j).map(|t| t.trim_matches('"')) {
                    Some(t) if COORDINATOR_SUBCOMMANDS.contains(&t) => {
                        sub = t.to_owned();
                        j += 1;
                    }
                    Some(t) if t == "--help" || t == "-h" => {}
                    _ => {
                        i += 1;
                        continue; // not an invocation (e.g. `command -v shearfarm-coordinator`)
                    }
                }
            }
            if prog == "shearfarm-worker"
                && let Some(t) = toks.get(j).map(|t| t.trim_matches('"'))
                && WORKER_SUBCOMMANDS.contains(&t)
            {
                sub = t.to_owned();
                j += 1;
            }
            let mut flags = Vec::new();
            while j < toks.len() {
                let t = toks[j].as_str();
                if matches!(
                    t,
                    "|" | "||" | "&&" | ";" | "&" | ")" | "2>" | ">" | ">>" | "2>>"
                ) || t.starts_with('>')
                    || t.starts_with("2>")
                    || t.ends_with(';')
                {
                    break;
                }
                if let Some(f) = flag_name(t) {
                    flags.push(f);
                }
                j += 1;
            }
            out.push((file.to_owned(), prog.to_owned(), sub, flags));
            i = j;
        } else {
            i += 1;
        }
    }
}

/// Shell: logical lines (continuations joined, comments dropped), plus the command arrays
/// `SF_SERVE_CMD` / `SF_WORKER_CMD` of lib.sh (built with `=(` and `+=(`).
fn uses_in_shell(file: &str, text: &str, out: &mut Vec<Use>) {
    let mut logical = Vec::new();
    let mut cur = String::new();
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with('#') {
            continue;
        }
        let l = l.split(" # ").next().unwrap();
        if let Some(x) = l.strip_suffix('\\') {
            cur.push_str(x);
            cur.push(' ');
        } else {
            cur.push_str(l);
            logical.push(std::mem::take(&mut cur));
        }
    }
    let mut array: Option<(&str, &str)> = None;
    let mut arrays: HashMap<(&str, &str), Vec<String>> = HashMap::new();
    for l in &logical {
        let toks: Vec<String> = l.split_whitespace().map(str::to_owned).collect();
        for (name, prog, sub) in [
            ("SF_SERVE_CMD", "shearfarm-coordinator", "serve"),
            ("SF_WORKER_CMD", "shearfarm-worker", ""),
        ] {
            if l.contains(&format!("{name}=(")) || l.contains(&format!("{name}+=(")) {
                array = Some((prog, sub));
            }
        }
        if let Some(key) = array {
            // From the `=(` / `+=(` on; the array ends at the first `)`.
            let body = l.split_once("=(").map_or(l.as_str(), |(_, b)| b);
            let body_end = body.split(')').next().unwrap();
            arrays
                .entry(key)
                .or_default()
                .extend(body_end.split_whitespace().filter_map(flag_name));
            if body.contains(')') {
                array = None;
            }
            continue;
        }
        uses_in_tokens(file, &toks, out);
    }
    for ((prog, sub), flags) in arrays {
        out.push((file.to_owned(), prog.to_owned(), sub.to_owned(), flags));
    }
}

/// Every program invocation in deploy/ (scripts, manifests, compose, Dockerfile, README).
fn deploy_uses() -> Vec<Use> {
    let mut out = Vec::new();
    for p in deploy_files() {
        let rel = p.strip_prefix(repo()).unwrap().display().to_string();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let text = read(&p);
        if name.ends_with(".sh") || name.ends_with(".sbatch") {
            uses_in_shell(&rel, &text, &mut out);
        } else if name.ends_with(".yaml") {
            for d in yaml_docs(&p) {
                yaml_commands(&rel, &d, &mut out);
            }
        } else if name == "Dockerfile" {
            for l in text.lines().filter(|l| l.contains("CMD")) {
                let toks: Vec<String> = l
                    .split(|c: char| {
                        c == '"' || c == ',' || c == '[' || c == ']' || c.is_whitespace()
                    })
                    .filter(|t| !t.is_empty())
                    .map(str::to_owned)
                    .collect();
                uses_in_tokens(&rel, &toks, &mut out);
            }
        } else if name.ends_with(".md") {
            let mut in_code = false;
            let mut code = String::new();
            for l in text.lines() {
                if l.trim_start().starts_with("```") {
                    in_code = !in_code;
                    continue;
                }
                if in_code {
                    code.push_str(l);
                    code.push('\n');
                }
            }
            uses_in_shell(&rel, &code, &mut out);
        }
    }
    out
}

/// `command`/`args`/healthcheck `test` lists anywhere in a YAML document.
fn yaml_commands(file: &str, v: &Value, out: &mut Vec<Use>) {
    match v {
        Value::Mapping(m) => {
            let mut toks = Vec::new();
            for key in ["command", "args", "test"] {
                if let Some(Value::Sequence(s)) = m.get(key) {
                    toks.extend(strings(s));
                }
            }
            if !toks.is_empty() {
                uses_in_tokens(file, &toks, out);
            }
            for (_, x) in m {
                yaml_commands(file, x, out);
            }
        }
        Value::Sequence(s) => s.iter().for_each(|x| yaml_commands(file, x, out)),
        _ => {}
    }
}

/// `--help` of a program's subcommand, cached; None if the subcommand does not exist.
fn help(
    cache: &mut HashMap<(String, String), Option<String>>,
    prog: &str,
    sub: &str,
) -> Option<String> {
    cache
        .entry((prog.to_owned(), sub.to_owned()))
        .or_insert_with(|| {
            let bin = if prog == "shearfarm-worker" {
                WORKER_BIN
            } else {
                COORDINATOR_BIN
            };
            let mut cmd = Command::new(bin);
            if !sub.is_empty() {
                cmd.arg(sub);
            }
            let o = cmd.arg("--help").output().expect("run --help");
            o.status
                .success()
                .then(|| String::from_utf8_lossy(&o.stdout).into_owned())
        })
        .clone()
}

fn has_flag(help: &str, flag: &str) -> bool {
    help.match_indices(flag).any(|(i, _)| {
        let next = help[i + flag.len()..].chars().next();
        !matches!(next, Some(c) if c.is_ascii_lowercase() || c == '-')
    })
}

/// Flags the deploy files use that the programs lack: ((program, subcommand, flag), files).
fn missing_cli(ops: bool) -> BTreeMap<(String, String, String), BTreeSet<String>> {
    let uses = deploy_uses();
    let mut cache = HashMap::new();
    let mut missing: BTreeMap<(String, String, String), BTreeSet<String>> = BTreeMap::new();
    let is_ops = |p: &str, s: &str, f: &str| {
        OPS_CLI
            .iter()
            .any(|(a, b, c)| *a == p && *b == s && *c == f)
            || (s == "health" && p == "shearfarm-coordinator")
    };
    let mut seen_any = false;
    for (file, prog, sub, flags) in &uses {
        seen_any = true;
        let h = help(&mut cache, prog, sub);
        let items: Vec<String> = if h.is_none() {
            vec![String::new()]
        } else {
            flags.clone()
        };
        for f in items {
            if is_ops(prog, sub, &f) != ops {
                continue;
            }
            let ok = match &h {
                Some(h) => has_flag(h, &f),
                None => false,
            };
            if !ok {
                missing
                    .entry((prog.clone(), sub.clone(), f))
                    .or_default()
                    .insert(file.clone());
            }
        }
    }
    assert!(seen_any, "no program invocations found under deploy/");
    missing
}

fn report(missing: &BTreeMap<(String, String, String), BTreeSet<String>>) -> String {
    missing
        .iter()
        .map(|((p, s, f), files)| {
            let what = if f.is_empty() {
                "subcommand missing".to_owned()
            } else {
                f.clone()
            };
            format!(
                "  {p} {s} {what}  (used in {})",
                files.iter().cloned().collect::<Vec<_>>().join(", ")
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn cli_flags_used_by_deploy_files_exist() {
    let uses = deploy_uses();
    // The extraction must see the main invocations, else this test checks nothing.
    for (prog, sub, flag) in [
        ("shearfarm-coordinator", "serve", "--state"),
        ("shearfarm-worker", "", "--token-file"),
    ] {
        for file in [
            "deploy/slurm/lib.sh",
            "deploy/k8s/coordinator-statefulset.yaml",
            "deploy/docker/compose.yaml",
        ] {
            if prog == "shearfarm-worker" && file.ends_with("statefulset.yaml") {
                continue;
            }
            assert!(
                uses.iter().any(|(f, p, s, fl)| f == file
                    && p == prog
                    && s == sub
                    && fl.iter().any(|x| x == flag)),
                "no `{prog} {sub} {flag}` found in {file}: {uses:?}"
            );
        }
    }
    let missing = missing_cli(false);
    assert!(
        missing.is_empty(),
        "flags the deploy files pass that the programs lack:\n{}",
        report(&missing)
    );
}

/// Fails until the ops branch of issue 6 (health probe, address file, metrics, worker
/// `--coordinator-file`/`--deadline`) is merged: the deploy files already use that CLI.
#[test]
fn ops_cli_used_by_deploy_files_exists() {
    let missing = missing_cli(true);
    assert!(
        missing.is_empty(),
        "CLI from the ops branch of issue 6 that the deploy files use but the programs lack \
         (expected to fail until that branch is merged):\n{}",
        report(&missing)
    );
}
