//! Issue 45: the learner on one host and its workers on another, joined by two bus bridges
//! over zenoh on loopback. Two bus domains on one machine stand for the two hosts: the
//! learner and one bridge in one, the other bridge and two sim workers in the other. A bridge
//! killed mid-run and started again loses nothing: the workers re-send what it dropped.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use bus::DOMAIN_VAR as DOMAIN;
use tests::{Proc, number_before, sent};

fn write_config(dir: &Path, run: &str, steps: u32) -> String {
    tests::two_worker_config(dir, run, steps, 10)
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
    run: String,
    endpoint: String,
    domains: (String, String),
    _dir: tempfile::TempDir,
}

impl TwoHosts {
    fn start(test: &str, steps: u32) -> TwoHosts {
        let dir = tempfile::tempdir().unwrap();
        let run = tests::unique_run(test);
        let config = write_config(dir.path(), &run, steps);
        let run_dir = dir.path().display().to_string();
        let pid = std::process::id();
        let domains = (format!("{test}-l{pid}"), format!("{test}-w{pid}"));
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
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
            learner_bridge: bridge(&run, "learner", &endpoint, &domains.0),
            worker_bridge: bridge(&run, "workers", &endpoint, &domains.1),
            learner,
            workers,
            run,
            endpoint,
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

fn bridge(run: &str, side: &str, endpoint: &str, domain: &str) -> Proc {
    let (how, host) = if side == "learner" {
        ("--listen", "learner-host")
    } else {
        ("--connect", "worker-host")
    };
    Proc::spawn_env(
        "bus-bridge",
        &["--run", run, "--side", side, "--host", host, how, endpoint],
        &on(domain),
    )
}

#[test]
fn a_learner_and_two_workers_on_another_host_complete_a_run_through_two_bridges() {
    // `finish` asserts stored == sent: nothing lost, nothing stored twice. Re-sent duplicates
    // may be dropped on the way: transitions sent before the two bridges have found each
    // other are lost, and their workers re-send them.
    TwoHosts::start("bridge", 40).finish(40);
}

#[test]
fn a_bridge_killed_mid_run_and_restarted_loses_nothing() {
    let mut hosts = TwoHosts::start("bridge-kill", 80);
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
        *proc = bridge(&hosts.run, side, &hosts.endpoint, &domain);
    }
    hosts.finish(80);
}
