//! Issue 45: the learner on one host and its workers on another, joined by two bus bridges
//! over zenoh on loopback. Two bus domains on one machine stand for the two hosts: the
//! learner and one bridge in one, the other bridge and two sim workers in the other. A bridge
//! killed mid-run and started again loses nothing: the workers re-send what it dropped. With
//! the lab's key, a host without it can neither read the run's config nor inject transitions.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use bus::DOMAIN_VAR as DOMAIN;
use tests::{Proc, number_before, sent};

/// The run's config in `dir`, its hosts meeting on `port` of loopback, with the lab key in
/// `lab_key` if any.
fn write_config(dir: &Path, run: &str, steps: u32, port: u16, lab_key: Option<&Path>) -> String {
    let mut sets = tests::two_worker_sets(run, steps, 10);
    sets.push("bridge.learner_host=\"127.0.0.1\"".into());
    sets.push(format!("bridge.port={port}"));
    if let Some(k) = lab_key {
        sets.push(format!("bridge.lab_key={:?}", k.display().to_string()));
    }
    tests::write_config(dir, &sets)
}

fn on(domain: &str) -> [(&'static str, &str); 1] {
    [(DOMAIN, domain)]
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The processes of one run on two hosts.
struct TwoHosts {
    learner: Proc,
    learner_bridge: Proc,
    worker_bridge: Proc,
    workers: [Proc; 2],
    config: String,
    domains: (String, String),
    _dir: tempfile::TempDir,
}

impl TwoHosts {
    fn start(test: &str, steps: u32, lab_key: Option<&Path>) -> TwoHosts {
        let dir = tempfile::tempdir().unwrap();
        let run = tests::unique_run(test);
        let config = write_config(dir.path(), &run, steps, free_port(), lab_key);
        let run_dir = dir.path().display().to_string();
        let pid = std::process::id();
        let domains = (format!("{test}-l{pid}"), format!("{test}-w{pid}"));
        let learner_args = [
            "--config",
            &config,
            "--run-dir",
            &run_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ];
        let learner = Proc::spawn_env("learner", &learner_args, &on(&domains.0));
        let workers = ["0", "1"].map(|id| {
            Proc::spawn_env(
                "sim-worker",
                &[
                    "--config",
                    &config,
                    "--worker",
                    id,
                    "--learner-timeout-s",
                    "120",
                ],
                &on(&domains.1),
            )
        });
        let mut hosts = TwoHosts {
            learner_bridge: bridge(&config, "learner", &domains.0),
            worker_bridge: bridge(&config, "workers", &domains.1),
            learner,
            workers,
            config,
            domains,
            _dir: dir,
        };
        hosts
            .learner
            .expect("learner for run", Duration::from_secs(60));
        hosts
    }

    /// Waits for the end of the run; asserts every transition sent was stored once.
    fn finish(mut self, steps: u64) -> String {
        let done = self.learner.line("learner done", 300);
        let produced: u64 = self.workers.iter_mut().map(sent).sum();
        assert_eq!(number_before(&done, "SGD steps"), steps, "{done}");
        assert_eq!(
            number_before(&done, "transitions stored"),
            produced,
            "stored == sent across the bridges: {done}"
        );
        done
    }
}

fn bridge(config: &str, side: &str, domain: &str) -> Proc {
    let host = if side == "learner" {
        "learner-host"
    } else {
        "worker-host"
    };
    let args = ["run", "--config", config, "--side", side, "--host", host];
    Proc::spawn_env("bus-bridge", &args, &on(domain))
}

#[test]
fn a_learner_and_two_workers_on_another_host_complete_a_run_through_two_bridges() {
    // `finish` asserts stored == sent: nothing lost, nothing stored twice. Re-sent duplicates
    // may be dropped on the way: transitions sent before the two bridges have found each
    // other are lost, and their workers re-send them.
    TwoHosts::start("bridge", 40, None).finish(40);
}

#[test]
fn a_bridge_killed_mid_run_and_restarted_loses_nothing() {
    let mut hosts = TwoHosts::start("bridge-kill", 80, None);
    for side in ["workers", "learner"] {
        hosts.learner.line("checkpoint written", 240);
        let (proc, domain) = if side == "workers" {
            (&mut hosts.worker_bridge, hosts.domains.1.clone())
        } else {
            (&mut hosts.learner_bridge, hosts.domains.0.clone())
        };
        proc.signal(libc::SIGKILL);
        proc.wait_exit(Duration::from_secs(10)).unwrap();
        std::thread::sleep(Duration::from_millis(500));
        *proc = bridge(&hosts.config, side, &domain);
    }
    hosts.finish(80);
}

#[test]
fn a_second_host_with_the_same_worker_id_is_ignored_and_named() {
    let mut hosts = TwoHosts::start("bridge-twice", 60, None);
    // Both workers of the first host are in: it owns ids 0 and 1.
    hosts.learner.line("checkpoint written", 240);
    let domain = format!("bridge-twice-x{}", std::process::id());
    let args = [
        "run",
        "--config",
        &hosts.config,
        "--side",
        "workers",
        "--host",
        "host-two",
    ];
    let _bridge = Proc::spawn_env("bus-bridge", &args, &on(&domain));
    let worker_args = [
        "--config",
        &hosts.config,
        "--worker",
        "0",
        "--learner-timeout-s",
        "120",
    ];
    let mut twin = Proc::spawn_env("sim-worker", &worker_args, &on(&domain));
    let refused = hosts
        .learner_bridge
        .wait_for_containing("runs on two hosts", Duration::from_secs(60))
        .unwrap_or_else(|| {
            let _ = twin.wait_for("never", Duration::from_secs(1));
            panic!("no refusal; the twin: {:?}\n{}", twin.seen, twin.stderr())
        });
    assert!(refused.contains("worker-host and host-two"), "{refused}");
    // `finish` asserts stored == sent of the first host's two workers: nothing of the twin's
    // was taken for worker 0's, though it hears worker 0's acknowledgements and would go on
    // from its sequence numbers.
    hosts.finish(60);
}

/// A lab key in `dir/name` whose certificate names loopback.
fn lab_key(dir: &Path, name: &str) -> std::path::PathBuf {
    let out = dir.join(name);
    let out_s = out.display().to_string();
    let mut p = Proc::spawn(
        "bus-bridge",
        &["lab-key", "--out", &out_s, "--name", "127.0.0.1"],
    );
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.is_some_and(|s| s.success()), "{}", p.stderr());
    out
}

/// `bus-bridge fetch-config` against the learner host on `port` of loopback, with `key`;
/// the exit status and stderr.
fn fetch_config(port: u16, key: Option<&Path>, out: &Path) -> (bool, String) {
    let (port, out) = (port.to_string(), out.display().to_string());
    let key = key.map(|k| k.display().to_string());
    let mut args = vec![
        "fetch-config",
        "--learner-host",
        "127.0.0.1",
        "--port",
        &port,
    ];
    args.extend(["--wait-s", "3", "--out", &out]);
    if let Some(k) = &key {
        args.extend(["--lab-key", k]);
    }
    let mut p = Proc::spawn("bus-bridge", &args);
    let status = p.wait_exit(Duration::from_secs(30)).unwrap();
    (status.success(), p.stderr())
}

/// The learner hosts that a zenoh session of a worker host with `cfg` is linked to after
/// `wait`: a host that has no link can neither inject nor read anything.
fn linked_peers(cfg: &schemas::BridgeConfig, wait: Duration) -> usize {
    use zenoh::Wait;
    let zc = bridge::session::config(cfg, bridge::Side::Workers).unwrap();
    let session = zenoh::open(zc).wait().unwrap();
    let deadline = std::time::Instant::now() + wait;
    loop {
        let peers = session.info().peers_zid().wait().count();
        if peers > 0 || std::time::Instant::now() >= deadline {
            return peers;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_host_without_the_lab_key_can_neither_join_nor_read_the_run() {
    let keys = tempfile::tempdir().unwrap();
    let (ours, theirs) = (lab_key(keys.path(), "ours"), lab_key(keys.path(), "theirs"));
    let hosts = TwoHosts::start("bridge-tls", 40, Some(&ours));
    let config = schemas::RunConfig::from_file(Path::new(&hosts.config)).unwrap();
    let port = config.bridge.port;
    let fetched = keys.path().join("fetched.toml");
    // Our CA's certificate is no secret: a host that trusts it but holds another lab's
    // certificate and private key must be refused by the listener itself.
    let mixed = keys.path().join("mixed");
    std::fs::create_dir(&mixed).unwrap();
    std::fs::copy(ours.join("ca.pem"), mixed.join("ca.pem")).unwrap();
    for f in ["host.pem", "host.key"] {
        std::fs::copy(theirs.join(f), mixed.join(f)).unwrap();
    }
    // That host, another lab's, and one without a key (plain TCP to the TLS port): no link,
    // no config.
    for key in [Some(mixed.as_path()), Some(theirs.as_path()), None] {
        let mut cfg = config.bridge.clone();
        cfg.lab_key = key.map(|k| k.display().to_string()).unwrap_or_default();
        assert_eq!(
            linked_peers(&cfg, Duration::from_secs(4)),
            0,
            "{key:?} got a link"
        );
        let (ok, stderr) = fetch_config(port, key, &fetched);
        assert!(
            !ok && stderr.contains("could not reach the learner host"),
            "{key:?}: {stderr}"
        );
        assert!(!fetched.exists(), "{key:?} read the run's config");
    }
    // Our key: a link, the run's config with this host's [bridge] section, and the run
    // completes over TLS with stored == sent.
    assert!(
        linked_peers(&config.bridge, Duration::from_secs(10)) >= 1,
        "no link with our key"
    );
    let (ok, stderr) = fetch_config(port, Some(&ours), &fetched);
    assert!(ok, "{stderr}");
    let got = schemas::RunConfig::from_file(&fetched).unwrap();
    assert_eq!((&got.run, &got.sac), (&config.run, &config.sac));
    assert_eq!(got.bridge.lab_key, ours.display().to_string());
    hosts.finish(40);
}
