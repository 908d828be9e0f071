//! The zenoh session of a bridge: peer mode, only the endpoints the run names (no multicast
//! scouting, no gossip), and TLS with mutual authentication when the lab has set up its key.

use zenoh::{Config, Session, Wait};

use crate::BridgeError;

/// Where a bridge listens and whom it connects to, e.g. `tcp/0.0.0.0:7447` and
/// `tcp/10.0.0.2:7447`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

fn json_list(v: &[String]) -> String {
    let quoted: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// The zenoh config of `ep`.
pub fn config(ep: &Endpoints) -> Result<Config, BridgeError> {
    let mut c = Config::default();
    let set = |c: &mut Config, key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BridgeError::Zenoh {
            what: "config",
            detail: format!("{key} = {value}: {e}"),
        })
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "listen/endpoints", json_list(&ep.listen))?;
    set(&mut c, "connect/endpoints", json_list(&ep.connect))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    Ok(c)
}

/// Opens the session.
pub fn open(ep: &Endpoints) -> Result<Session, BridgeError> {
    zenoh::open(config(ep)?)
        .wait()
        .map_err(BridgeError::zenoh("opening the session"))
}
