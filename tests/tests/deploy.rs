//! The deployment files under `deploy/` against each other and against the programs: every
//! Kubernetes manifest parses and its references resolve (names, ports, labels and selectors,
//! volume mounts, ConfigMap and Secret names, kustomization resources), the compose file and
//! the Dockerfile are consistent, the campaign files they ship validate, every CLI flag the
//! deploy files pass to `shearfarm-coordinator` / `shearfarm-worker` exists in that program's
//! `--help`, and `bash -n` accepts every script.
//!
//! The flags added by the ops work of issue 6 (`health`, `--address-file`, `--metrics-listen`,
//! `--coordinator-file`, ...) are checked by their own test,
//! `ops_cli_used_by_deploy_files_exists`, which fails until that work is merged.

use serde_yaml::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "deploy/cli.rs"]
mod cli;
#[path = "deploy/k8s.rs"]
mod k8s;

const COORDINATOR_BIN: &str = env!("CARGO_BIN_EXE_e2e-coordinator");
const WORKER_BIN: &str = env!("CARGO_BIN_EXE_e2e-worker");

/// CLI the deploy files use that comes from the ops branch of issue 6 (program, subcommand,
/// flag; an empty flag means the subcommand itself).
const OPS_CLI: &[(&str, &str, &str)] = &[
    ("shearfarm-coordinator", "health", ""),
    ("shearfarm-coordinator", "health", "--addr"),
    ("shearfarm-coordinator", "health", "--wait"),
    ("shearfarm-coordinator", "serve", "--address-file"),
    ("shearfarm-coordinator", "serve", "--metrics-listen"),
    ("shearfarm-coordinator", "serve", "--advertise"),
    ("shearfarm-worker", "", "--coordinator-file"),
    ("shearfarm-worker", "", "--deadline"),
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Every file under deploy/ (recursively).
fn deploy_files() -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![repo().join("deploy")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// YAML helpers

/// The documents of a (multi-document) YAML file.
fn yaml_docs(p: &Path) -> Vec<Value> {
    let text = read(p);
    let mut docs = Vec::new();
    let mut cur = String::new();
    let mut flush = |cur: &mut String| {
        if cur
            .lines()
            .any(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        {
            let v: Value = serde_yaml::from_str(cur)
                .unwrap_or_else(|e| panic!("{}: YAML error: {e}", p.display()));
            docs.push(v);
        }
        cur.clear();
    };
    for line in text.lines() {
        if line.trim_end() == "---" {
            flush(&mut cur);
        } else {
            cur.push_str(line);
            cur.push('\n');
        }
    }
    flush(&mut cur);
    docs
}

/// `v[a][b]...` (None if any step is missing).
fn at<'a>(v: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter().try_fold(v, |v, k| v.get(*k))
}

fn s<'a>(v: &'a Value, path: &[&str]) -> &'a str {
    at(v, path)
        .and_then(Value::as_str)
        .unwrap_or_else(|| panic!("missing string at {path:?} in {v:?}"))
}

fn seq<'a>(v: &'a Value, path: &[&str]) -> &'a [Value] {
    at(v, path)
        .and_then(Value::as_sequence)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

fn str_map(v: Option<&Value>) -> BTreeMap<String, String> {
    v.and_then(Value::as_mapping)
        .map(|m| {
            m.iter()
                .map(|(k, v)| {
                    (
                        k.as_str().unwrap_or_default().to_owned(),
                        v.as_str().unwrap_or_default().to_owned(),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

fn strings(v: &[Value]) -> Vec<String> {
    v.iter()
        .map(|x| match x {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            other => panic!("not a string: {other:?}"),
        })
        .collect()
}

/// `selector` ⊆ `labels` (and the selector is not empty).
fn selects(selector: &BTreeMap<String, String>, labels: &BTreeMap<String, String>) -> bool {
    !selector.is_empty() && selector.iter().all(|(k, v)| labels.get(k) == Some(v))
}

/// The value after `flag` in an argument list.
fn flag_value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn port_of(addr: &str) -> u16 {
    addr.rsplit(':')
        .next()
        .and_then(|p| p.trim_end_matches('/').parse().ok())
        .unwrap_or_else(|| panic!("no port in {addr:?}"))
}

/// (host, port) of an http:// URL.
fn url_host_port(url: &str) -> (String, u16) {
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"))
        .unwrap_or_else(|| panic!("not a URL: {url}"));
    let hp = rest.split('/').next().unwrap();
    let (h, p) = hp
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("no port in {url}"));
    (h.to_owned(), p.parse().unwrap())
}

fn check_campaign(text: &str, what: &str) {
    let c = shearfarm_coordinator::campaign::Campaign::from_toml(text)
        .unwrap_or_else(|e| panic!("{what}: campaign does not parse: {e:#}"));
    c.validate()
        .unwrap_or_else(|e| panic!("{what}: campaign does not validate: {e:#}"));
}

// ---------------------------------------------------------------------------------------------
// Docker

#[test]
fn dockerfile_and_compose_are_consistent() {
    let dir = repo().join("deploy/docker");
    let df = read(&dir.join("Dockerfile"));
    let lines: Vec<&str> = df.lines().map(str::trim).collect();
    let froms: Vec<&&str> = lines.iter().filter(|l| l.starts_with("FROM ")).collect();
    assert!(froms.len() >= 2, "multi-stage");
    assert!(
        froms[0].contains(" AS builder"),
        "first stage is the builder"
    );
    assert!(froms.last().unwrap().contains("debian:") && froms.last().unwrap().contains("slim"));
    assert!(df.contains("--locked"), "cargo build --locked");
    assert!(df.contains("COPY --from=builder"));
    let user = lines
        .iter()
        .rev()
        .find_map(|l| l.strip_prefix("USER "))
        .expect("USER");
    assert!(
        !user.starts_with("root") && !user.starts_with("0"),
        "non-root user"
    );
    assert!(lines.contains(&"STOPSIGNAL SIGTERM"));
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("ENTRYPOINT") && l.contains("tini")),
        "an init as PID 1"
    );
    assert!(df.contains("HEALTHCHECK") && df.contains("\"shearfarm-coordinator\", \"health\""));
    for b in ["shearfarm-coordinator", "shearfarm-worker"] {
        assert!(
            df.contains(&format!("target/release/{b}")),
            "image installs {b}"
        );
    }
    assert!(dir.join("Dockerfile.dockerignore").is_file());

    let c: Value = serde_yaml::from_str(&read(&dir.join("compose.yaml"))).unwrap();
    let services = at(&c, &["services"]).and_then(Value::as_mapping).unwrap();
    let names: BTreeSet<String> = services
        .keys()
        .map(|k| k.as_str().unwrap().to_owned())
        .collect();
    let volumes = str_map(at(&c, &["volumes"]));
    let secrets = at(&c, &["secrets"]).and_then(Value::as_mapping).unwrap();
    let mut coordinator_port = None;
    for (name, svc) in services {
        let name = name.as_str().unwrap();
        if let Some(b) = at(svc, &["build"]) {
            let ctx = dir.join(s(b, &["context"]));
            assert!(
                ctx.join(s(b, &["dockerfile"])).is_file(),
                "{name}: dockerfile"
            );
        }
        for (dep, cond) in at(svc, &["depends_on"])
            .and_then(Value::as_mapping)
            .into_iter()
            .flatten()
        {
            let dep = dep.as_str().unwrap();
            assert!(names.contains(dep), "{name} depends on unknown {dep}");
            assert_eq!(s(cond, &["condition"]), "service_healthy");
            let hc = at(&c, &["services", dep, "healthcheck", "test"]).expect("healthcheck");
            let test = strings(hc.as_sequence().unwrap());
            assert_eq!(test[..3], ["CMD", "shearfarm-coordinator", "health"]);
        }
        for v in strings(seq(svc, &["volumes"])) {
            let src = v.split(':').next().unwrap();
            if src.starts_with('.') || src.starts_with('/') {
                assert!(dir.join(src).exists(), "{name}: bind source {src} missing");
                if src.ends_with(".toml") {
                    check_campaign(&read(&dir.join(src)), "deploy/docker/campaign.toml");
                }
            } else {
                assert!(
                    volumes.contains_key(src) || at(&c, &["volumes", src]).is_some(),
                    "{name}: named volume {src} not declared"
                );
            }
        }
        for sec in strings(seq(svc, &["secrets"])) {
            assert!(
                secrets.contains_key(sec.as_str()),
                "{name}: secret {sec} not declared"
            );
        }
        let cmd = strings(seq(svc, &["command"]));
        if let Some(tf) = flag_value(&cmd, "--token-file") {
            let sec = tf
                .strip_prefix("/run/secrets/")
                .expect("token from a compose secret");
            assert!(strings(seq(svc, &["secrets"])).contains(&sec.to_owned()));
        }
        if cmd.first().map(String::as_str) == Some("shearfarm-coordinator") {
            coordinator_port = Some((
                name.to_owned(),
                port_of(flag_value(&cmd, "--listen").unwrap()),
            ));
        }
    }
    let (cname, cport) = coordinator_port.expect("a coordinator service");
    let wcmd = strings(seq(&c, &["services", "worker", "command"]));
    assert_eq!(
        url_host_port(flag_value(&wcmd, "--coordinator").unwrap()),
        (cname, cport)
    );
}

// ---------------------------------------------------------------------------------------------
// Scripts

#[test]
fn every_deploy_script_passes_bash_n() {
    let mut n = 0;
    for p in deploy_files() {
        let text = read(&p);
        let name = p.file_name().unwrap().to_string_lossy();
        let shell = name.ends_with(".sh")
            || name.ends_with(".sbatch")
            || text.starts_with("#!/bin/bash")
            || text.starts_with("#!/usr/bin/env bash");
        if !shell {
            continue;
        }
        let o = Command::new("bash")
            .arg("-n")
            .arg(&p)
            .output()
            .expect("bash");
        assert!(
            o.status.success(),
            "bash -n {}: {}",
            p.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        n += 1;
    }
    assert!(n >= 7, "found only {n} scripts under deploy/");
}
