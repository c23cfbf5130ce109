//! Kubernetes manifests: every reference between them resolves.

use super::*;
use std::collections::HashMap;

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
            .find(|(v, _)| format!("{}/{}", s(v, &["kind"]), s(v, &["metadata", "name"])) == what)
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
                let (mp, vol) = mount_for(c, path)
                    .unwrap_or_else(|| panic!("{what}: {flag} {path} not on a mount"));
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
    assert_eq!(
        at(sts, &["spec", "replicas"]).and_then(Value::as_u64),
        Some(1)
    );
    let gov = k.get("Service", s(sts, &["spec", "serviceName"]));
    assert_eq!(
        s(gov, &["spec", "clusterIP"]),
        "None",
        "governing Service is headless"
    );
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
            assert!(
                sp.contains(&port),
                "{what}: Service {host} has no port {port}"
            );
            assert!(
                !selects(&coord_labels, &str_map(at(t, &["metadata", "labels"]))),
                "{what}: worker pods must not carry the coordinator labels"
            );
        }
    }
    let job = k.get("Job", "shearfarm-workers");
    assert!(
        at(job, &["spec", "parallelism"])
            .and_then(Value::as_u64)
            .unwrap()
            >= 1
    );
    assert!(
        at(job, &["spec", "completions"]).is_none(),
        "work queue: no completions"
    );
    let jt = at(job, &["spec", "template"]).unwrap();
    assert_eq!(s(jt, &["spec", "restartPolicy"]), "Never");
    assert!(container_args(containers(jt)[0]).contains(&"--exit-when-idle".to_owned()));
    let rules = seq(job, &["spec", "podFailurePolicy", "rules"]);
    assert!(rules.iter().any(|r| {
        s(r, &["action"]) == "Ignore"
            && seq(r, &["onPodConditions"])
                .iter()
                .any(|c| s(c, &["type"]) == "DisruptionTarget")
    }));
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
