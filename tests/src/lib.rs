//! # tests
//!
//! System tests of equiloop: they start the real binaries as processes over a real bus.
//! This library holds what the tests share: finding the workspace's binaries, and child
//! processes whose output is read with timeouts, so that no test can hang.

use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The path of a workspace binary built by the same `cargo test` run (they sit one folder
/// above the test executables, in `target/<profile>/`).
pub fn binary(name: &str) -> PathBuf {
    // INVARIANT: a test executable always has a path and lives in target/<profile>/deps/.
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test executable inside target/<profile>/deps");
    profile_dir.join(name)
}

/// The folder of the workspace's binaries, for the scripts' `--bin-dir`.
pub fn bin_dir() -> String {
    let learner = binary("learner");
    learner.parent().unwrap_or(&learner).display().to_string()
}

/// The number just before `marker` in a summary line ("…, 12 transitions stored (3 agent
/// steps), …": `number_before(line, "agent steps)")` is 3). Panics naming what is missing.
pub fn number_before(text: &str, marker: &str) -> u64 {
    let i = text
        .find(marker)
        .unwrap_or_else(|| panic!("'{marker}' not in {text}"));
    let word = text[..i].split_whitespace().last().unwrap_or_default();
    word.trim_start_matches('(')
        .parse()
        .unwrap_or_else(|e| panic!("'{word}' before '{marker}' is not a number ({e}): {text}"))
}

/// A run name no other test (or earlier run of this test) uses.
pub fn unique_run(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("t-{test}-{}-{nanos}", std::process::id())
}

/// Removes what the killed processes of `run` left in shared memory (call at the end of a
/// test, after its children are gone).
pub fn reap(run: &str) {
    if let Ok(bus) = bus::Bus::open(run, bus::Role::Tool("reaper")) {
        drop(bus);
    }
}

/// Pixel value the `bus-probe worker` writes (same formula as in `bus/src/bin/bus-probe.rs`).
pub fn expected_value(worker: u32, seq: u64, img: usize, i: usize) -> f32 {
    let k = (seq as usize * 7919 + i * 31 + img * 17 + worker as usize * 1_000_003) % 65_521;
    k as f32 * 1e-5
}

/// A child process whose stdout lines arrive on a channel and whose stderr is kept for
/// failure messages. Killed (SIGKILL) when dropped, after which the shared memory it left
/// on its run (`--run <name>` among its arguments) or on its bus domain is removed.
pub struct Proc {
    pub name: String,
    run: Option<String>,
    /// Its bus domain (`EQUILOOP_BUS_DOMAIN` in its environment), if it has one.
    domain: Option<String>,
    child: Child,
    lines: Receiver<String>,
    stderr: Arc<Mutex<String>>,
    /// Signals that the child's whole stderr has been read.
    stderr_done: Receiver<()>,
    /// Every stdout line seen so far.
    pub seen: Vec<String>,
}

impl Proc {
    /// Starts the workspace binary `bin` with `args`.
    pub fn spawn(bin: &str, args: &[&str]) -> Proc {
        Self::spawn_env(bin, args, &[])
    }

    /// Starts the workspace binary `bin` with `args` and the environment variables `env`
    /// (e.g. a bus domain, `EQUILOOP_BUS_DOMAIN`).
    pub fn spawn_env(bin: &str, args: &[&str], env: &[(&str, &str)]) -> Proc {
        let path = binary(bin);
        assert!(
            path.exists(),
            "{} is not built: run `cargo build --workspace --bins` first (deploy/test.sh does)",
            path.display()
        );
        let mut child = Command::new(&path)
            .args(args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", path.display()));
        let (tx, lines) = channel();
        let out = child.stdout.take().expect("piped stdout");
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(String::new()));
        let err = child.stderr.take().expect("piped stderr");
        let keep = stderr.clone();
        let (done, stderr_done) = channel();
        std::thread::spawn(move || {
            let mut buf = String::new();
            let _ = BufReader::new(err).read_to_string(&mut buf);
            if let Ok(mut s) = keep.lock() {
                s.push_str(&buf);
            }
            let _ = done.send(());
        });
        let run = args
            .iter()
            .position(|a| *a == "--run")
            .and_then(|i| args.get(i + 1))
            .map(|r| (*r).to_owned());
        let domain = env
            .iter()
            .find(|(k, _)| *k == bus::DOMAIN_VAR)
            .map(|(_, v)| (*v).to_owned());
        Proc {
            name: format!("{bin} {}", args.join(" ")),
            run,
            domain,
            child,
            lines,
            stderr,
            stderr_done,
            seen: Vec::new(),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits up to `timeout` for a stdout line starting with `prefix`; returns the rest.
    pub fn wait_for(&mut self, prefix: &str, timeout: Duration) -> Option<String> {
        self.wait_for_line(|l| l.starts_with(prefix), timeout)
            .map(|line| line[prefix.len()..].trim().to_owned())
    }

    /// Waits up to `timeout` for a stdout line containing `needle` (log lines start with a
    /// timestamp); returns the whole line.
    pub fn wait_for_containing(&mut self, needle: &str, timeout: Duration) -> Option<String> {
        self.wait_for_line(|l| l.contains(needle), timeout)
    }

    fn wait_for_line(&mut self, want: impl Fn(&str) -> bool, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if want(&line) {
                        return Some(line);
                    }
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return None,
            }
        }
    }

    /// The first stdout line containing `needle` within `secs`, or a panic with the child's
    /// output.
    pub fn line(&mut self, needle: &str, secs: u64) -> String {
        match self.wait_for_containing(needle, Duration::from_secs(secs)) {
            Some(line) => line,
            None => panic!(
                "{}: no '{needle}' within {secs} s: {:?}\n{}",
                self.name,
                self.seen,
                self.stderr()
            ),
        }
    }

    /// Like [`Proc::wait_for`] but panics with the child's output when nothing came.
    pub fn expect(&mut self, prefix: &str, timeout: Duration) -> String {
        match self.wait_for(prefix, timeout) {
            Some(v) => v,
            None => panic!(
                "{}: no '{prefix}' line within {timeout:?}\nstdout: {:?}\nstderr: {}",
                self.name,
                self.seen,
                self.stderr()
            ),
        }
    }

    /// The newest numeric value of `key` printed within `within` (reads all lines then).
    pub fn newest_number(&mut self, key: &str, within: Duration) -> Option<u64> {
        let deadline = Instant::now() + within;
        let mut newest = None;
        while let Some(v) = self.wait_for(key, deadline.saturating_duration_since(Instant::now())) {
            newest = v.parse().ok().or(newest);
        }
        newest
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Sends `signal` (e.g. `libc::SIGKILL`, `libc::SIGINT`).
    pub fn signal(&self, signal: i32) {
        let pid = i32::try_from(self.child.id()).expect("pid fits i32");
        // SAFETY: kill(2) on the pid of our own child, which we have not waited for yet.
        let rc = unsafe { libc::kill(pid, signal) };
        assert_eq!(rc, 0, "kill({pid}, {signal}) failed");
    }

    /// Waits up to `timeout` for the child to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                // The reader may still be copying the last of stderr: let it finish, so that
                // `stderr()` after an exit sees all of it.
                let _ = self.stderr_done.recv_timeout(Duration::from_secs(5));
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(run) = &self.run {
            reap(run);
        }
        if let Some(domain) = &self.domain {
            let _ = bus::reap_all_dead(Some(domain));
        }
    }
}

/// Writes the learner's effective config with `sets` (`section.key=value`) applied to
/// `dir/config.toml`; returns its path.
pub fn write_config(dir: &Path, sets: &[String]) -> String {
    let path = dir.join("config.toml");
    let mut args = vec!["--write-config".to_owned(), path.display().to_string()];
    for s in sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("learner", &args);
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(status.is_some_and(|s| s.success()), "{}", p.stderr());
    path.display().to_string()
}

/// A small, fast run of two workers and `steps` SGD steps, checkpointed every
/// `checkpoint_every` updates, written to `dir/config.toml`.
pub fn two_worker_config(dir: &Path, run: &str, steps: u32, checkpoint_every: u32) -> String {
    write_config(dir, &two_worker_sets(run, steps, checkpoint_every))
}

/// The settings of [`two_worker_config`].
pub fn two_worker_sets(run: &str, steps: u32, checkpoint_every: u32) -> Vec<String> {
    vec![
        format!("run.name=\"{run}\""),
        "run.workers=2".into(),
        format!("run.max_train_steps={steps}"),
        format!("run.checkpoint_every={checkpoint_every}"),
        "network.n_hidden=8".into(),
        "sac.batch_size=4".into(),
        "sac.training_offset=4".into(),
        "env.expert_episodes=2".into(),
        "buffer.capacity=1000".into(),
    ]
}

/// The learner of `config`, writing into `run_dir`, on one CPU thread.
pub fn learner(config: &str, run_dir: &str) -> Proc {
    Proc::spawn(
        "learner",
        &[
            "--config",
            config,
            "--run-dir",
            run_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
    )
}

/// Sim worker `id` of `config`, patient with a learner that restarts.
pub fn sim_worker(config: &str, id: &str) -> Proc {
    Proc::spawn(
        "sim-worker",
        &[
            "--config",
            config,
            "--worker",
            id,
            "--learner-timeout-s",
            "120",
        ],
    )
}

/// Waits for a sim worker's summary line and its clean exit; returns the transitions it
/// sent.
pub fn sent(w: &mut Proc) -> u64 {
    let summary = w.line("transitions sent", 300);
    let status = w.wait_exit(Duration::from_secs(30));
    assert!(status.is_some_and(|s| s.success()), "{}", w.stderr());
    number_before(&summary, "transitions sent")
}

/// Runs a `deploy/` script of the repository to its end with `args`, killing it after `secs`;
/// returns its status and its stdout + stderr. Panics if it does not finish in time.
pub fn run_script<S: AsRef<std::ffi::OsStr>>(
    script: &str,
    args: &[S],
    secs: u64,
) -> (ExitStatus, String) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository")
        .to_owned();
    // Its own process group, so a timeout kills the script's children too.
    let mut child = Command::new(root.join(script))
        .current_dir(&root)
        .args(args)
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {script}: {e}"));
    // Drain both pipes while waiting, so a chatty child cannot block on a full pipe.
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = Vec::new();
            let _ = r.read_to_end(&mut s);
            String::from_utf8_lossy(&s).into_owned()
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("piped stdout")));
    let err = drain(Box::new(child.stderr.take().expect("piped stderr")));
    let deadline = Instant::now() + Duration::from_secs(secs);
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for the script") {
            break status;
        }
        if Instant::now() > deadline {
            // SAFETY: kill(2) with a negative pid signals the group the script leads.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let _ = child.wait();
            panic!(
                "{script} did not finish within {secs} s; its output:\n{}\n{}",
                out.join().unwrap_or_default(),
                err.join().unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = format!(
        "{}\n{}",
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default()
    );
    (status, text)
}

/// Small-network settings that keep a system test's learning run short: `--set` pairs for
/// the scripts, plus `expert_episodes` demonstrations.
pub fn short_run_sets(expert_episodes: u32) -> Vec<String> {
    [
        "sac.batch_size=4".to_owned(),
        "network.n_hidden=8".to_owned(),
        "sac.training_offset=10".to_owned(),
        format!("env.expert_episodes={expert_episodes}"),
        "buffer.capacity=2000".to_owned(),
        // Pre-training (quick's 300 updates) runs, shortened like the rest.
        "sac.pretrain_steps=20".to_owned(),
    ]
    .into_iter()
    .flat_map(|set| ["--set".to_owned(), set])
    .collect()
}

/// The one run folder a script wrote under `runs`, checked to be named `<prefix>…` and to
/// hold `files`.
pub fn the_run_dir(runs: &std::path::Path, prefix: &str, files: &[&str]) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap_or_else(|e| panic!("{}: {e}", runs.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    assert_eq!(
        dirs.len(),
        1,
        "one run folder in {}: {dirs:?}",
        runs.display()
    );
    let dir = dirs[0].clone();
    let name = dir.file_name().unwrap_or_default().to_string_lossy();
    assert!(
        name.starts_with(prefix),
        "run folder {name}, expected {prefix}…"
    );
    for file in files {
        assert!(
            dir.join(file).exists(),
            "{file} missing from {}",
            dir.display()
        );
    }
    dir
}

/// The last line of `log` (a file) that starts with `prefix`: a binary's summary line.
pub fn summary_line(log: &std::path::Path, prefix: &str) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
    text.lines()
        .rev()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no '{prefix}' line in {}:\n{text}", log.display()))
        .to_owned()
}

/// The `weights vN (M swaps)` of a worker's summary line: (N, M).
pub fn weights_of(summary: &str) -> (u64, u64) {
    let v = summary
        .split("weights v")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("no 'weights vN' in {summary}"));
    (v, number_before(summary, "swaps)"))
}
