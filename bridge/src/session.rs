//! The zenoh session of a bridge: peer mode, only the endpoints the run's `[bridge]` section
//! names (no multicast scouting, no gossip), and, when the lab has made its key, TLS in which
//! both ends prove that they hold it.
//!
//! The learner host listens on `bridge.port`; each worker host connects to
//! `bridge.learner_host` on that port. With a lab key ([`crate::lab_key`]) the listener
//! accepts only hosts whose certificate the lab's CA signed, and a worker host accepts the
//! learner host only if its certificate names the host it dialled.

use std::path::{Path, PathBuf};

use schemas::BridgeConfig;
use zenoh::{Config, Session, Wait};

use crate::{BridgeError, Side, lab_key};

/// The endpoint of the learner host's bridge as `side` uses it: where it listens, or where a
/// worker host connects.
pub fn endpoint(cfg: &BridgeConfig, side: Side) -> Result<String, BridgeError> {
    let proto = if cfg.lab_key.is_empty() { "tcp" } else { "tls" };
    let host = match side {
        Side::Learner => "0.0.0.0".to_owned(),
        Side::Workers if cfg.learner_host.is_empty() => return Err(BridgeError::NoLearnerHost),
        // An IPv6 address goes in brackets before the port.
        Side::Workers if cfg.learner_host.contains(':') => format!("[{}]", cfg.learner_host),
        Side::Workers => cfg.learner_host.clone(),
    };
    Ok(format!("{proto}/{host}:{}", cfg.port))
}

/// The zenoh config of a bridge on `side`.
pub fn config(cfg: &BridgeConfig, side: Side) -> Result<Config, BridgeError> {
    let mut c = Config::default();
    let endpoint = format!("[{:?}]", endpoint(cfg, side)?);
    let (listen, connect) = match side {
        Side::Learner => (endpoint, "[]".to_owned()),
        Side::Workers => ("[]".to_owned(), endpoint),
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "listen/endpoints", &listen)?;
    set(&mut c, "connect/endpoints", &connect)?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    if !cfg.lab_key.is_empty() {
        let files = lab_key::Files::in_dir(Path::new(&cfg.lab_key))?;
        let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
        let tls = "transport/link/tls";
        set(
            &mut c,
            &format!("{tls}/root_ca_certificate"),
            &path(&files.ca),
        )?;
        for end in ["listen", "connect"] {
            set(
                &mut c,
                &format!("{tls}/{end}_private_key"),
                &path(&files.key),
            )?;
            set(
                &mut c,
                &format!("{tls}/{end}_certificate"),
                &path(&files.cert),
            )?;
        }
        set(&mut c, &format!("{tls}/enable_mtls"), "true")?;
        set(&mut c, &format!("{tls}/verify_name_on_connect"), "true")?;
    }
    Ok(c)
}

/// Sets `key` of `c` to the JSON5 `value`.
pub(crate) fn set(c: &mut Config, key: &str, value: &str) -> Result<(), BridgeError> {
    c.insert_json5(key, value).map_err(|e| BridgeError::Zenoh {
        what: "config",
        detail: format!("{key} = {value}: {e}"),
    })
}

/// Opens the session of a bridge on `side`.
pub fn open(cfg: &BridgeConfig, side: Side) -> Result<Session, BridgeError> {
    zenoh::open(config(cfg, side)?)
        .wait()
        .map_err(BridgeError::zenoh("opening the session"))
}
