//! Runs the grid's unfinished runs with `run-sim.sh`, `jobs` at a time, each in its own
//! process group with its output in `<runs-dir>/run-sim.log`, and shows progress with an ETA.
//! On SIGINT or SIGTERM it passes SIGINT to the running runs (run-sim.sh stops its processes
//! cleanly, the learner with a checkpoint) and waits for them; a later start runs only what is
//! still unfinished, continuing each stopped run from its checkpoint (`run-sim.sh --resume`).

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::grid::{self, Run};
use crate::spec::Spec;

/// How a grid run ended.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Where the runs' binaries and scripts are.
#[derive(Clone, Debug)]
pub struct Tools {
    /// `deploy/run-sim.sh` (or a stand-in with its arguments, for tests).
    pub run_sim: PathBuf,
    /// Its `--bin-dir`.
    pub bin_dir: PathBuf,
    /// Learner threads per run.
    pub threads: usize,
}

/// What the runner did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcome {
    /// Complete before this start.
    pub skipped: usize,
    pub completed: usize,
    /// Ended with an error: (run folder, its log).
    pub failed: Vec<(PathBuf, PathBuf)>,
    /// Stopped by a signal before the grid was done.
    pub stopped: bool,
}

/// The `run-sim.sh` arguments of `run`.
pub fn arguments(spec: &Spec, run: &Run, tools: &Tools) -> Vec<String> {
    let mut args = vec![
        spec.workers.to_string(),
        "--preset".into(),
        spec.preset.clone(),
        "--task".into(),
        run.task.name().into(),
        "--seed".into(),
        run.seed.to_string(),
        "--runs-dir".into(),
        run.dir.display().to_string(),
    ];
    args.extend(every_start(spec, run, tools));
    args
}

/// The `run-sim.sh` arguments that continue `run` from its run folder `folder`: the method's
/// overrides and the budget again, so that a spec changed since is refused by the checkpoint
/// instead of ignored.
pub fn resume_arguments(spec: &Spec, run: &Run, folder: &Path, tools: &Tools) -> Vec<String> {
    let mut args = vec!["--resume".into(), folder.display().to_string()];
    args.extend(every_start(spec, run, tools));
    args
}

/// What a run is started and resumed with alike: the evaluations, the threads and binaries,
/// the budget and the method's overrides.
fn every_start(spec: &Spec, run: &Run, tools: &Tools) -> Vec<String> {
    let mut args = vec![
        "--eval".into(),
        spec.eval.to_string(),
        "--curve".into(),
        spec.curve.to_string(),
        "--threads".into(),
        tools.threads.to_string(),
        "--bin-dir".into(),
        tools.bin_dir.display().to_string(),
    ];
    if let Some(steps) = spec.env_steps.get(&run.task) {
        args.extend(["--env-steps".into(), steps.to_string()]);
    }
    for o in spec.methods[run.method].overrides() {
        args.extend(["--set".into(), o]);
    }
    args
}

/// Runs every unfinished run of `spec` under `out`.
pub fn run(
    spec: &Spec,
    out: &Path,
    tools: &Tools,
    jobs: usize,
    stop: &AtomicBool,
) -> Result<Outcome, RunnerError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RunnerError::Io { path, source }
    };
    let mut outcome = Outcome::default();
    let mut pending = Vec::new();
    for r in grid::runs(spec, out) {
        if grid::complete(&r).map_err(io(&r.dir))?.is_some() {
            outcome.skipped += 1;
        } else {
            pending.push(r);
        }
    }
    pending.reverse(); // popped from the back: in grid order
    let total = pending.len();
    let mut progress = Progress::new(&spec.name, outcome.skipped, total, jobs);
    let mut running: Vec<(Run, Child, Instant)> = Vec::new();
    while !pending.is_empty() || !running.is_empty() {
        if stop.load(Ordering::Relaxed) {
            outcome.stopped = true;
            interrupt(&mut running);
            break;
        }
        while running.len() < jobs.max(1) && !stop.load(Ordering::Relaxed) {
            let Some(r) = pending.pop() else { break };
            let child = start(spec, &r, out, tools)?;
            tracing::info!(dir = %r.dir.display(), "started");
            running.push((r, child, Instant::now()));
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut i = 0;
        while i < running.len() {
            let status = running[i].1.try_wait().map_err(io(&running[i].0.dir))?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let (r, _, began) = running.swap_remove(i);
            if status.success() && grid::complete(&r).map_err(io(&r.dir))?.is_some() {
                outcome.completed += 1;
                progress.finished(began.elapsed());
            } else if !stop.load(Ordering::Relaxed) {
                tracing::error!(dir = %r.dir.display(), %status, "run failed: see its run-sim.log");
                outcome
                    .failed
                    .push((r.dir.clone(), r.dir.join("run-sim.log")));
                progress.failed();
            }
        }
        progress.show(running.len(), false);
    }
    progress.show(0, true);
    Ok(outcome)
}

fn start(spec: &Spec, r: &Run, out: &Path, tools: &Tools) -> Result<Child, RunnerError> {
    let io = |source| RunnerError::Io {
        path: r.dir.clone(),
        source,
    };
    let resume = grid::resumable(r).map_err(io)?;
    for moved in grid::set_aside(r, out, resume.as_deref()).map_err(io)? {
        tracing::warn!(to = %moved.display(), "an unfinished attempt set aside");
    }
    std::fs::create_dir_all(&r.dir).map_err(io)?;
    let args = match &resume {
        Some(folder) => {
            tracing::info!(folder = %folder.display(), "resuming from its checkpoint");
            resume_arguments(spec, r, folder, tools)
        }
        None => arguments(spec, r, tools),
    };
    // A resumed run's log goes on.
    let mut open = std::fs::OpenOptions::new();
    match resume {
        Some(_) => open.append(true),
        None => open.write(true).truncate(true),
    };
    let log = open
        .create(true)
        .open(r.dir.join("run-sim.log"))
        .map_err(io)?;
    let err = log.try_clone().map_err(io)?;
    Command::new(&tools.run_sim)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        // Its own process group: a Ctrl-C reaches the runs only through the runner, once.
        .process_group(0)
        .spawn()
        .map_err(|source| RunnerError::Io {
            path: tools.run_sim.clone(),
            source,
        })
}

/// SIGINT to every running run, then waits for them (SIGKILL after 2 minutes).
fn interrupt(running: &mut Vec<(Run, Child, Instant)>) {
    for (_, child, _) in running.iter() {
        if let Ok(pid) = libc::pid_t::try_from(child.id()) {
            // SAFETY: kill only sends a signal to the child's process group.
            unsafe {
                libc::kill(-pid, libc::SIGINT);
            }
        }
    }
    let deadline = Instant::now() + Duration::from_secs(120);
    for (r, mut child, _) in running.drain(..) {
        while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(100));
        }
        if matches!(child.try_wait(), Ok(None)) {
            tracing::warn!(dir = %r.dir.display(), "still running after 2 min: killed");
            let _ = child.kill();
        }
        let _ = child.wait();
    }
}

/// The progress line: runs done of the total, running, failed, elapsed and an ETA from the
/// mean time of the runs finished so far.
struct Progress {
    name: String,
    skipped: usize,
    total: usize,
    jobs: usize,
    done: usize,
    failed: usize,
    spent: Duration,
    began: Instant,
    last: Option<(Instant, usize, usize)>,
}

impl Progress {
    fn new(name: &str, skipped: usize, total: usize, jobs: usize) -> Self {
        if skipped > 0 {
            println!("experiment {name}: {skipped} runs complete already, skipped");
        }
        Progress {
            name: name.to_owned(),
            skipped,
            total,
            jobs: jobs.max(1),
            done: 0,
            failed: 0,
            spent: Duration::ZERO,
            began: Instant::now(),
            last: None,
        }
    }

    fn finished(&mut self, took: Duration) {
        self.done += 1;
        self.spent += took;
    }

    fn failed(&mut self) {
        self.failed += 1;
    }

    /// Prints when a count changed and every minute otherwise; at the end, unless the last
    /// line already said it.
    fn show(&mut self, running: usize, end: bool) {
        let now = Instant::now();
        let counts = self.done + self.failed;
        let due = self.last.is_none_or(|(t, d, r)| {
            d != counts || r != running || (!end && now - t >= Duration::from_secs(60))
        });
        if !due {
            return;
        }
        self.last = Some((now, counts, running));
        let left = self.total - self.done - self.failed;
        let eta = match self.done {
            0 => "ETA after the first run".to_owned(),
            n => {
                let per_run = self.spent.as_secs_f64() / n as f64;
                format!("ETA {}", minutes(per_run * left as f64 / self.jobs as f64))
            }
        };
        println!(
            "experiment {}: {} of {} runs done ({} skipped), {running} running, {} failed | {} | {eta}",
            self.name,
            self.done + self.skipped,
            self.total + self.skipped,
            self.skipped,
            self.failed,
            minutes(self.began.elapsed().as_secs_f64()),
        );
    }
}

fn minutes(s: f64) -> String {
    format!("{:.0} min", (s / 60.0).ceil())
}
