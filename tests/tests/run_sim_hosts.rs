//! `deploy/run-sim.sh N --learner-only` on one host and `deploy/run-sim.sh K --learner-host
//! HOST` or `deploy/run-robot.sh --learner-host HOST` on another (two bus domains on this
//! machine, zenoh on loopback, TLS with the lab's key): the worker host fetches the run's
//! config, its workers complete the run, and every transition sent is stored once.
#![allow(clippy::unwrap_used)]

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use tests::{number_before, summary_line};

/// `script args` in bus domain `domain`, its output in `log`.
fn start(script: &str, args: &[String], domain: &str, log: &Path) -> Child {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let out = std::fs::File::create(log).unwrap();
    Command::new(root.join(script))
        .current_dir(root)
        .args(args)
        .env(bus::DOMAIN_VAR, domain)
        .process_group(0)
        .stdout(Stdio::from(out.try_clone().unwrap()))
        .stderr(Stdio::from(out))
        .spawn()
        .unwrap()
}

/// Waits for `child` to succeed within `deadline`, or kills its group and panics with `log`.
fn succeeds(child: &mut Child, deadline: Instant, log: &Path) {
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let text = std::fs::read_to_string(log).unwrap_or_default();
            assert!(status.success(), "{}: {status}\n{text}", log.display());
            return;
        }
        if Instant::now() > deadline {
            // SAFETY: kill(2) with a negative pid signals the group the script leads.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let _ = child.wait();
            let text = std::fs::read_to_string(log).unwrap_or_default();
            panic!("{} did not finish in time:\n{text}", log.display());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn words(s: &str) -> Vec<String> {
    s.split_whitespace().map(String::from).collect()
}

/// Two hosts of one lab: a lab key, a port, run folders for each host, and a bus domain each.
struct Lab {
    tmp: tempfile::TempDir,
    key: String,
    port: u16,
}

impl Lab {
    fn new() -> Lab {
        let tmp = tempfile::tempdir().unwrap();
        let key = tmp.path().join("lab").display().to_string();
        let args = ["lab-key", "--out", &key, "--name", "127.0.0.1"];
        let mut p = tests::Proc::spawn("bus-bridge", &args);
        assert!(
            p.wait_exit(Duration::from_secs(30))
                .is_some_and(|s| s.success())
        );
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        Lab { tmp, key, port }
    }

    /// Where host `host` ("l" or "w") keeps its runs.
    fn runs(&self, host: &str) -> std::path::PathBuf {
        self.tmp.path().join(host)
    }

    /// The arguments every script of `host` takes here.
    fn args(&self, host: &str) -> Vec<String> {
        let (port, key, bin) = (self.port, &self.key, tests::bin_dir());
        let mut a = words(&format!("--port {port} --lab-key {key} --bin-dir {bin}"));
        a.extend(["--runs-dir".into(), self.runs(host).display().to_string()]);
        a
    }

    /// Runs `learner` (run-sim.sh arguments) on the learner host and `script worker` on the
    /// worker host, each to success; returns the two run folders.
    fn run(&self, learner: &str, script: &str, worker: &str) -> (PathBuf, PathBuf) {
        let mut learner_args = words(learner);
        learner_args.extend(tests::short_run_sets(2));
        learner_args.extend(self.args("l"));
        let mut worker_args = words(worker);
        worker_args.extend(self.args("w"));
        let pid = std::process::id();
        let (llog, wlog) = (self.tmp.path().join("l.log"), self.tmp.path().join("w.log"));
        let mut l = start(
            "deploy/run-sim.sh",
            &learner_args,
            &format!("hosts-l{pid}"),
            &llog,
        );
        let mut w = start(script, &worker_args, &format!("hosts-w{pid}"), &wlog);
        let deadline = Instant::now() + Duration::from_secs(420);
        succeeds(&mut w, deadline, &wlog);
        succeeds(&mut l, deadline, &llog);
        let ldir = tests::the_run_dir(&self.runs("l"), "block_picking", &["bridge.log"]);
        let wdir = self.runs("w").join(ldir.file_name().unwrap());
        let fetched = schemas::RunConfig::from_file(&wdir.join("config.toml")).unwrap();
        let ours = schemas::RunConfig::from_file(&ldir.join("config.toml")).unwrap();
        assert_eq!((&fetched.run, &fetched.sac), (&ours.run, &ours.sac));
        assert_eq!(fetched.bridge.learner_host, "127.0.0.1");
        (ldir, wdir)
    }
}

/// The learner's summary line in `ldir`, checked for `steps` SGD steps and `sent` stored.
fn stored_all(ldir: &Path, steps: u64, sent: u64) {
    let done = summary_line(&ldir.join("learner.log"), "learner done");
    assert_eq!(number_before(&done, "SGD steps"), steps, "{done}");
    assert_eq!(number_before(&done, "transitions stored"), sent, "{done}");
}

#[test]
fn run_sim_runs_the_learner_on_one_host_and_its_workers_on_another() {
    let lab = Lab::new();
    let (ldir, wdir) = lab.run(
        "2 --learner-only --preset quick --steps 30 --eval 2 --curve 0",
        "deploy/run-sim.sh",
        "2 --learner-host 127.0.0.1",
    );
    assert!(ldir.join("eval.json").exists());
    let sent: u64 = (0..2)
        .map(|i| {
            let line = summary_line(&wdir.join(format!("worker-{i}.log")), "sim-worker");
            number_before(&line, "transitions sent")
        })
        .sum();
    stored_all(&ldir, 30, sent);
}

#[test]
fn run_robot_acts_on_one_host_for_a_learner_on_another() {
    let lab = Lab::new();
    // The lab's fastest tool speed, so the arm's moves take less wall-clock time.
    let robot = lab.tmp.path().join("robot.toml");
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml"))
            .unwrap()
            .replace("tool_speed_m_s = 0.1 ", "tool_speed_m_s = 0.25 ");
    std::fs::write(&robot, text).unwrap();
    let (ldir, wdir) = lab.run(
        "1 --learner-only --task block_picking --set env.max_episode_steps=50 --preset quick \
         --steps 20 --eval 0 --curve 0",
        "deploy/run-robot.sh",
        &format!(
            "--fake --learner-host 127.0.0.1 --config {}",
            robot.display()
        ),
    );
    let done = summary_line(&wdir.join("worker-0.log"), "robot-worker done");
    stored_all(&ldir, 20, number_before(&done, "transitions sent"));
    let (v, swaps) = tests::weights_of(&done);
    assert!(
        v > 1 && swaps >= 1,
        "the policy was never updated across hosts: {done}"
    );
}
