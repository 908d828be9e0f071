//! A worker host asks the learner host for the run's configuration, so that the lab copies no
//! file by hand: the learner host's bridge answers `equiloop/<run>/config` with the run's
//! `config.toml`, and [`fetch`] takes it, this host's `[bridge]` section put in.

use std::time::{Duration, Instant};

use schemas::{BridgeConfig, RunConfig};
use zenoh::{Session, Wait};

use crate::{BridgeError, Side, session};

/// The zenoh key under which the learner host's bridge of `run` serves the run's config;
/// `*` stands for any run.
pub fn key(run: &str) -> String {
    format!("equiloop/{run}/config")
}

/// The config of the run (`run`, or the one run the learner host serves) whose learner host
/// `cfg` names, waiting up to `wait` for it, with `cfg` as its `[bridge]` section.
pub fn fetch(
    cfg: &BridgeConfig,
    run: Option<&str>,
    wait: Duration,
) -> Result<RunConfig, BridgeError> {
    let endpoint = session::endpoint(cfg, Side::Workers)?;
    let unreachable = |detail: String| BridgeError::Unreachable {
        endpoint: endpoint.clone(),
        detail,
    };
    let mut zc = session::config(cfg, Side::Workers)?;
    let ms = wait.as_millis().to_string();
    session::set(&mut zc, "connect/timeout_ms", &ms)?;
    session::set(&mut zc, "connect/exit_on_failure", "true")?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| unreachable(e.to_string()))?;
    // The link may come up before the learner host's bridge serves the config: ask again
    // until `wait` is over.
    let deadline = Instant::now() + wait;
    let mut found = ask(&session, run)?;
    while found.is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(300));
        found = ask(&session, run)?;
    }
    let (name, text) = match found.len() {
        1 => found.remove(0),
        0 => {
            return Err(unreachable(match run {
                Some(r) => format!("no learner host there serves run '{r}'"),
                None => "no learner host there serves a run".into(),
            }));
        }
        _ => {
            let names: Vec<&str> = found.iter().map(|f| f.0.as_str()).collect();
            return Err(BridgeError::SeveralRuns(names.join(", ")));
        }
    };
    let mut config = RunConfig::from_toml_str(&text, format!("the config of run '{name}'"))?;
    config.bridge = cfg.clone();
    Ok(config)
}

/// (run, config) of each run the learner host serves under [`key`]`(run)`, one per run.
fn ask(session: &Session, run: Option<&str>) -> Result<Vec<(String, String)>, BridgeError> {
    let replies = session
        .get(key(run.unwrap_or("*")))
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(BridgeError::zenoh("asking for the run's config"))?;
    let mut found: Vec<(String, String)> = Vec::new();
    while let Ok(reply) = replies.recv() {
        let Ok(sample) = reply.result() else { continue };
        let text = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
        let name = sample.key_expr().as_str().split('/').nth(1).unwrap_or("");
        found.push((name.to_owned(), text));
    }
    found.sort();
    found.dedup_by(|a, b| a.0 == b.0);
    Ok(found)
}
