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
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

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
    ("shearfarm-worker", "", "--coordinator-file"),
    ("shearfarm-worker", "", "--deadline"),
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

// ---------------------------------------------------------------------------------------------
// YAML helpers

/// The documents of a (multi-document) YAML file.
fn yaml_docs(p: &Path) -> Vec<Value> {
    let text = read(p);
    let mut docs = Vec::new();
    let mut cur = String::new();
    let mut flush = |cur: &mut String| {
        if cur.lines().any(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#')) {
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
    let (h, p) = hp.rsplit_once(':').unwrap_or_else(|| panic!("no port in {url}"));
    (h.to_owned(), p.parse().unwrap())
}

fn check_campaign(text: &str, what: &str) {
    let c = shearfarm_coordinator::campaign::Campaign::from_toml(text)
        .unwrap_or_else(|e| panic!("{what}: campaign does not parse: {e:#}"));
    c.validate()
        .unwrap_or_else(|e| panic!("{what}: campaign does not validate: {e:#}"));
}

// ---------------------------------------------------------------------------------------------
// Kubernetes

struct K8s {
    /// (kind, name) -> object, with the file it came from.
    objects: BTreeMap<(String, String), (Value, String)>,
}

impl K8s {
    fn load() -> (K8s, Value) {
        let dir = repo().join("deploy/k8s");
        let kust: Value = serde_yaml::from_str(&read(&dir.join("kustomization.yaml"))).unwrap();
        let mut objects = BTreeMap::new();
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if !name.ends_with(".yaml") || name == "kustomization.yaml" {
                continue;
            }
            for d in yaml_docs(&p) {
                let kind = s(&d, &["kind"]).to_owned();
                let n = s(&d, &["metadata", "name"]).to_owned();
                assert!(
                    objects
                        .insert((kind.clone(), n.clone()), (d, name.clone()))
                        .is_none(),
                    "{kind}/{n} defined twice"
                );
            }
        }
        (K8s { objects }, kust)
    }

    fn get(&self, kind: &str, name: &str) -> &Value {
        &self
            .objects
            .get(&(kind.to_owned(), name.to_owned()))
            .unwrap_or_else(|| panic!("no {kind} named {name:?} in deploy/k8s"))
            .0
    }

    fn of_kind(&self, kind: &str) -> Vec<&Value> {
        self.objects
            .iter()
            .filter(|((k, _), _)| k == kind)
            .map(|(_, (v, _))| v)
            .collect()
    }

    /// Pod templates of the workloads: (kind/name, template).
    fn pod_templates(&self) -> Vec<(String, &Value)> {
        let mut out = Vec::new();
        for kind in ["StatefulSet", "Deployment", "Job"] {
            for w in self.of_kind(kind) {
                let t = at(w, &["spec", "template"]).expect("workload without template");
                out.push((format!("{kind}/{}", s(w, &["metadata", "name"])), t));
            }
        }
        out
    }
}

/// The containers of a pod template with their argument lists.
fn containers(t: &Value) -> Vec<&Value> {
    seq(t, &["spec", "containers"]).iter().collect()
}

fn container_args(c: &Value) -> Vec<String> {
    let mut a = strings(seq(c, &["command"]));
    a.extend(strings(seq(c, &["args"])));
    a
}

/// The mount path under which `path` lies, and the volume name mounted there.
fn mount_for<'a>(c: &'a Value, path: &str) -> Option<(&'a str, &'a str)> {
    seq(c, &["volumeMounts"])
        .iter()
        .map(|m| (s(m, &["mountPath"]), s(m, &["name"])))
        .filter(|(mp, _)| path.starts_with(&format!("{}/", mp.trim_end_matches('/'))))
        .max_by_key(|(mp, _)| mp.len())
}

#[test]
fn k8s_manifests_reference_each_other_consistently() {
    let (k, kust) = K8s::load();
    let dir = repo().join("deploy/k8s");
    let ns_name = s(k.get("Namespace", "shearfarm"), &["metadata", "name"]).to_owned();

    // kustomization: every resource exists, every manifest is listed (or named in a comment).
    let kust_text = read(&dir.join("kustomization.yaml"));
    let listed: BTreeSet<String> = strings(seq(&kust, &["resources"])).into_iter().collect();
    for r in &listed {
        assert!(dir.join(r).is_file(), "kustomization lists missing {r}");
    }
    for (_, file) in k.objects.values() {
        assert!(
            listed.contains(file) || kust_text.contains(file.as_str()),
            "{file} is neither a kustomization resource nor mentioned there"
        );
    }
    assert_eq!(s(&kust, &["namespace"]), ns_name);
    for img in seq(&kust, &["images"]) {
        let name = s(img, &["name"]);
        assert!(
            k.pod_templates()
                .iter()
                .flat_map(|(_, t)| containers(t))
                .any(|c| s(c, &["image"]) == name),
            "kustomization image {name} is used by no container"
        );
    }

    // Every namespaced object lives in the namespace.
    for ((kind, name), (v, _)) in &k.objects {
        if kind != "Namespace" {
            assert_eq!(
                s(v, &["metadata", "namespace"]),
                ns_name,
                "{kind}/{name} namespace"
            );
        }
    }

    // Workloads: selectors match their templates; mounts have volumes; volumes name existing
    // ConfigMaps and Secrets (and their keys); the ConfigMap's campaign validates.
    for (what, t) in k.pod_templates() {
        let labels = str_map(at(t, &["metadata", "labels"]));
        let w = k
            .objects
            .values()
            .find(|(v, _)| {
                format!("{}/{}", s(v, &["kind"]), s(v, &["metadata", "name"])) == what
            })
            .unwrap()
            .0
            .clone();
        if s(&w, &["kind"]) != "Job" {
            let sel = str_map(at(&w, &["spec", "selector", "matchLabels"]));
            assert!(
                selects(&sel, &labels),
                "{what}: selector {sel:?} vs labels {labels:?}"
            );
        }
        let mut volumes: HashMap<String, &Value> = seq(t, &["spec", "volumes"])
            .iter()
            .map(|v| (s(v, &["name"]).to_owned(), v))
            .collect();
        for c in seq(&w, &["spec", "volumeClaimTemplates"]) {
            volumes.insert(s(c, &["metadata", "name"]).to_owned(), c);
        }
        for (name, v) in &volumes {
            if let Some(cm) = at(v, &["configMap", "name"]).and_then(Value::as_str) {
                k.get("ConfigMap", cm);
            } else if let Some(sec) = at(v, &["secret", "secretName"]).and_then(Value::as_str) {
                k.get("Secret", sec);
            } else {
                assert!(
                    at(v, &["spec", "accessModes"]).is_some(),
                    "{what}: volume {name} is neither ConfigMap, Secret nor claim"
                );
            }
        }
        for c in containers(t) {
            for m in seq(c, &["volumeMounts"]) {
                let n = s(m, &["name"]);
                assert!(volumes.contains_key(n), "{what}: mount {n} has no volume");
            }
            let args = container_args(c);
            // Files passed to the programs are inside mounts of the right kind.
            for (flag, want) in [
                ("--token-file", "secret"),
                ("--campaign", "configMap"),
                ("--state", "claim"),
                ("--out", "claim"),
            ] {
                let Some(path) = flag_value(&args, flag) else {
                    continue;
                };
                let (mp, vol) =
                    mount_for(c, path).unwrap_or_else(|| panic!("{what}: {flag} {path} not on a mount"));
                let v = volumes[vol];
                let key = path[mp.trim_end_matches('/').len() + 1..].to_owned();
                match want {
                    "secret" => {
                        let sec = k.get("Secret", s(v, &["secret", "secretName"]));
                        assert!(
                            str_map(at(sec, &["stringData"])).contains_key(&key)
                                || str_map(at(sec, &["data"])).contains_key(&key),
                            "{what}: secret has no key {key}"
                        );
                    }
                    "configMap" => {
                        let cm = k.get("ConfigMap", s(v, &["configMap", "name"]));
                        let data = str_map(at(cm, &["data"]));
                        let text = data
                            .get(&key)
                            .unwrap_or_else(|| panic!("{what}: ConfigMap has no key {key}"));
                        check_campaign(text, "ConfigMap shearfarm-campaign");
                    }
                    _ => assert!(
                        at(v, &["spec", "accessModes"]).is_some(),
                        "{what}: {flag} must be on the persistent volume"
                    ),
                }
            }
        }
    }

    // Coordinator StatefulSet: one replica, governed by a headless Service, gRPC probes on the
    // listen port, listen/metrics ports declared.
    let sts = k.get("StatefulSet", "shearfarm-coordinator");
    assert_eq!(at(sts, &["spec", "replicas"]).and_then(Value::as_u64), Some(1));
    let gov = k.get("Service", s(sts, &["spec", "serviceName"]));
    assert_eq!(s(gov, &["spec", "clusterIP"]), "None", "governing Service is headless");
    let tmpl = at(sts, &["spec", "template"]).unwrap();
    let coord = containers(tmpl)[0];
    let args = container_args(coord);
    assert_eq!(args[..2], ["shearfarm-coordinator", "serve"]);
    let ports: HashMap<String, u64> = seq(coord, &["ports"])
        .iter()
        .map(|p| {
            (
                s(p, &["name"]).to_owned(),
                at(p, &["containerPort"]).and_then(Value::as_u64).unwrap(),
            )
        })
        .collect();
    assert_eq!(
        u64::from(port_of(flag_value(&args, "--listen").unwrap())),
        ports["grpc"]
    );
    assert_eq!(
        u64::from(port_of(flag_value(&args, "--metrics-listen").unwrap())),
        ports["metrics"]
    );
    for probe in ["readinessProbe", "livenessProbe", "startupProbe"] {
        let p = at(coord, &[probe, "grpc", "port"])
            .and_then(Value::as_u64)
            .unwrap_or_else(|| panic!("{probe} is not a grpc probe"));
        assert_eq!(p, ports["grpc"], "{probe} port");
    }
    let coord_labels = str_map(at(tmpl, &["metadata", "labels"]));

    // Services select the coordinator pods and target its named ports.
    let mut services = HashMap::new();
    for svc in k.of_kind("Service") {
        let name = s(svc, &["metadata", "name"]).to_owned();
        assert!(
            selects(&str_map(at(svc, &["spec", "selector"])), &coord_labels),
            "Service {name} does not select the coordinator"
        );
        let mut sp = Vec::new();
        for p in seq(svc, &["spec", "ports"]) {
            let target = at(p, &["targetPort"]).unwrap();
            match target.as_str() {
                Some(n) => assert!(ports.contains_key(n), "Service {name}: no port {n}"),
                None => assert!(ports.values().any(|v| Some(*v) == target.as_u64())),
            }
            sp.push(at(p, &["port"]).and_then(Value::as_u64).unwrap() as u16);
        }
        services.insert(name, sp);
    }
    assert!(services.len() >= 2, "headless and ClusterIP Services");

    // PodDisruptionBudget protects the coordinator.
    let pdbs = k.of_kind("PodDisruptionBudget");
    assert!(!pdbs.is_empty());
    for p in pdbs {
        assert!(selects(
            &str_map(at(p, &["spec", "selector", "matchLabels"])),
            &coord_labels
        ));
    }

    // Workers: point at a Service port; Job is a work queue with the disruption policy.
    for (what, t) in k.pod_templates() {
        for c in containers(t) {
            let args = container_args(c);
            if args.first().map(String::as_str) != Some("shearfarm-worker") {
                continue;
            }
            let (host, port) = url_host_port(flag_value(&args, "--coordinator").unwrap());
            let sp = services
                .get(&host)
                .unwrap_or_else(|| panic!("{what}: no Service {host}"));
            assert!(sp.contains(&port), "{what}: Service {host} has no port {port}");
            assert!(
                !selects(&coord_labels, &str_map(at(t, &["metadata", "labels"]))),
                "{what}: worker pods must not carry the coordinator labels"
            );
        }
    }
    let job = k.get("Job", "shearfarm-workers");
    assert!(at(job, &["spec", "parallelism"]).and_then(Value::as_u64).unwrap() >= 1);
    assert!(at(job, &["spec", "completions"]).is_none(), "work queue: no completions");
    let jt = at(job, &["spec", "template"]).unwrap();
    assert_eq!(s(jt, &["spec", "restartPolicy"]), "Never");
    assert!(container_args(containers(jt)[0]).contains(&"--exit-when-idle".to_owned()));
    let rules = seq(job, &["spec", "podFailurePolicy", "rules"]);
    assert!(rules.iter().any(|r| s(r, &["action"]) == "Ignore"
        && seq(r, &["onPodConditions"])
            .iter()
            .any(|c| s(c, &["type"]) == "DisruptionTarget")));
    let names: Vec<&str> = containers(jt).iter().map(|c| s(c, &["name"])).collect();
    for r in rules {
        if let Some(cn) = at(r, &["onExitCodes", "containerName"]).and_then(Value::as_str) {
            assert!(names.contains(&cn), "podFailurePolicy names container {cn}");
        }
    }
    let dep = k.get("Deployment", "shearfarm-worker");
    let dargs = container_args(containers(at(dep, &["spec", "template"]).unwrap())[0]);
    assert!(
        !dargs.contains(&"--exit-when-idle".to_owned()),
        "a Deployment restarts exited pods: its workers must idle, not exit"
    );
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
    assert!(froms[0].contains(" AS builder"), "first stage is the builder");
    assert!(froms.last().unwrap().contains("debian:") && froms.last().unwrap().contains("slim"));
    assert!(df.contains("--locked"), "cargo build --locked");
    assert!(df.contains("COPY --from=builder"));
    let user = lines
        .iter()
        .rev()
        .find_map(|l| l.strip_prefix("USER "))
        .expect("USER");
    assert!(!user.starts_with("root") && !user.starts_with("0"), "non-root user");
    assert!(lines.contains(&"STOPSIGNAL SIGTERM"));
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("ENTRYPOINT") && l.contains("tini")),
        "an init as PID 1"
    );
    assert!(df.contains("HEALTHCHECK") && df.contains("\"shearfarm-coordinator\", \"health\""));
    for b in ["shearfarm-coordinator", "shearfarm-worker"] {
        assert!(df.contains(&format!("target/release/{b}")), "image installs {b}");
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
            assert!(ctx.join(s(b, &["dockerfile"])).is_file(), "{name}: dockerfile");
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
                assert!(volumes.contains_key(src) || at(&c, &["volumes", src]).is_some(),
                    "{name}: named volume {src} not declared");
            }
        }
        for sec in strings(seq(svc, &["secrets"])) {
            assert!(secrets.contains_key(sec.as_str()), "{name}: secret {sec} not declared");
        }
        let cmd = strings(seq(svc, &["command"]));
        if let Some(tf) = flag_value(&cmd, "--token-file") {
            let sec = tf.strip_prefix("/run/secrets/").expect("token from a compose secret");
            assert!(strings(seq(svc, &["secrets"])).contains(&sec.to_owned()));
        }
        if cmd.first().map(String::as_str) == Some("shearfarm-coordinator") {
            coordinator_port = Some((name.to_owned(), port_of(flag_value(&cmd, "--listen").unwrap())));
        }
    }
    let (cname, cport) = coordinator_port.expect("a coordinator service");
    let wcmd = strings(seq(&c, &["services", "worker", "command"]));
    assert_eq!(url_host_port(flag_value(&wcmd, "--coordinator").unwrap()), (cname, cport));
}

// ---------------------------------------------------------------------------------------------
// CLI flags used by the deploy files

/// A program invocation found in a deploy file: (file, program, subcommand, flags).
type Use = (String, String, String, Vec<String>);

const COORDINATOR_SUBCOMMANDS: &[&str] =
    &["serve", "campaign", "status", "summary", "jobs", "run", "health"];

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
    (t.starts_with("--") && t.len() > 2 && t[2..].chars().all(|c| c.is_ascii_lowercase() || c == '-'))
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
            let mut flags = Vec::new();
            while j < toks.len() {
                let t = toks[j].as_str();
                if matches!(t, "|" | "||" | "&&" | ";" | "&" | ")" | "2>" | ">" | ">>" | "2>>")
                    || t.starts_with('>')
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
    let root = repo().join("deploy");
    let mut out = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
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
                        .split(|c: char| c == '"' || c == ',' || c == '[' || c == ']' || c.is_whitespace())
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
fn help(cache: &mut HashMap<(String, String), Option<String>>, prog: &str, sub: &str) -> Option<String> {
    cache
        .entry((prog.to_owned(), sub.to_owned()))
        .or_insert_with(|| {
            let bin = if prog == "shearfarm-worker" { WORKER_BIN } else { COORDINATOR_BIN };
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
        OPS_CLI.iter().any(|(a, b, c)| *a == p && *b == s && *c == f)
            || (s == "health" && p == "shearfarm-coordinator")
    };
    let mut seen_any = false;
    for (file, prog, sub, flags) in &uses {
        seen_any = true;
        let h = help(&mut cache, prog, sub);
        let items: Vec<String> = if h.is_none() { vec![String::new()] } else { flags.clone() };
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
            let what = if f.is_empty() { "subcommand missing".to_owned() } else { f.clone() };
            format!("  {p} {s} {what}  (used in {})", files.iter().cloned().collect::<Vec<_>>().join(", "))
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
        for file in ["deploy/slurm/lib.sh", "deploy/k8s/coordinator-statefulset.yaml", "deploy/docker/compose.yaml"] {
            if prog == "shearfarm-worker" && file.ends_with("statefulset.yaml") {
                continue;
            }
            assert!(
                uses.iter().any(|(f, p, s, fl)| f == file && p == prog && s == sub && fl.iter().any(|x| x == flag)),
                "no `{prog} {sub} {flag}` found in {file}: {uses:?}"
            );
        }
    }
    let missing = missing_cli(false);
    assert!(missing.is_empty(), "flags the deploy files pass that the programs lack:\n{}", report(&missing));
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

// ---------------------------------------------------------------------------------------------
// Scripts

#[test]
fn every_deploy_script_passes_bash_n() {
    let mut n = 0;
    let mut stack = vec![repo().join("deploy")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let text = read(&p);
            let name = p.file_name().unwrap().to_string_lossy();
            let shell = name.ends_with(".sh")
                || name.ends_with(".sbatch")
                || text.starts_with("#!/bin/bash")
                || text.starts_with("#!/usr/bin/env bash");
            if !shell {
                continue;
            }
            let o = Command::new("bash").arg("-n").arg(&p).output().expect("bash");
            assert!(
                o.status.success(),
                "bash -n {}: {}",
                p.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            n += 1;
        }
    }
    assert!(n >= 7, "found only {n} scripts under deploy/");
}
