//! The stamp every message carries: schema version, run id and send time.

/// Identifies a run on the wire: the 64-bit FNV-1a hash of the run name, so that fixed-size
/// messages can carry it without a string. Two runs with different names collide with
/// probability 2⁻⁶⁴; the bus namespaces services by name as well, so a collision never mixes
/// runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(transparent)]
pub struct RunId(pub u64);

impl RunId {
    /// The id of the run called `name`.
    pub fn of(name: &str) -> Self {
        RunId(fnv1a64(name.as_bytes()))
    }
}

/// True when `name` can name a run: 1–64 characters from ASCII letters, digits, `-`, `_`
/// and `.`, so that it can be part of a service name and a folder name.
pub fn is_valid_run_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// 64-bit FNV-1a over bytes.
pub(crate) fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The first field of every wire message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(C)]
pub struct Stamp {
    /// [`crate::SCHEMA_VERSION`] of the code that wrote the message.
    pub schema_version: u32,
    /// Reserved, always 0 (keeps `run_id` 8-byte aligned without implicit padding).
    pub reserved: u32,
    /// The run the message belongs to.
    pub run_id: RunId,
    /// Wall-clock send time, nanoseconds since the UNIX epoch (`CLOCK_REALTIME`); 0 = unknown.
    pub sent_unix_ns: u64,
}

impl Stamp {
    /// A stamp of the current schema version for `run_id`, sent now.
    pub fn now(run_id: RunId) -> Self {
        Stamp {
            schema_version: crate::SCHEMA_VERSION,
            reserved: 0,
            run_id,
            sent_unix_ns: unix_ns_now(),
        }
    }

    /// Why a received message must not be read as one of this run, if it must not.
    pub fn check(&self, run_id: RunId) -> Result<(), StampError> {
        if self.schema_version != crate::SCHEMA_VERSION {
            return Err(StampError::SchemaVersion {
                theirs: self.schema_version,
                ours: crate::SCHEMA_VERSION,
            });
        }
        if self.run_id != run_id {
            return Err(StampError::OtherRun {
                theirs: self.run_id,
                ours: run_id,
            });
        }
        Ok(())
    }
}

/// Nanoseconds since the UNIX epoch now (0 if the clock is before 1970).
pub fn unix_ns_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// A message whose stamp does not belong to this process's run and schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StampError {
    /// Written by code of another schema version: rebuild the older side.
    #[error(
        "message has schema version {theirs}, this process reads version {ours}: {}",
        if theirs > ours { "this process is out of date, rebuild it" } else { "the sender is out of date, rebuild it" }
    )]
    SchemaVersion { theirs: u32, ours: u32 },
    /// Belongs to another run: the sender was started with another run name.
    #[error("message belongs to run id {theirs:?}, this process is on run id {ours:?}")]
    OtherRun { theirs: RunId, ours: RunId },
}
