//! Reading a run configuration: a TOML file or text, `--set section.key=value` overrides over
//! it, errors that name the file and the key; and writing it back as TOML.

use std::path::{Path, PathBuf};

use super::{ConfigError, RunConfig};

impl RunConfig {
    /// Reads and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = origin.as_ref().to_owned();
        let cfg: RunConfig = toml::from_str(text).map_err(|e| {
            let key = key_at(text, &e);
            ConfigError::Parse {
                path: path.clone(),
                key,
                message: e.message().to_owned(),
            }
        })?;
        cfg.validate()
            .map_err(|(key, message)| ConfigError::Invalid { path, key, message })?;
        Ok(cfg)
    }

    /// Reads `path` (or the defaults when `None`), then applies `sets`, each `section.key=value`
    /// with a TOML value (`env.task=block_pushing`, `run.workers=2`, `sac.actor_lr=3e-4`);
    /// a value that is not valid TOML is taken as a string. Errors name the key.
    pub fn with_overrides(path: Option<&Path>, sets: &[String]) -> Result<Self, ConfigError> {
        let origin = path.map_or_else(|| PathBuf::from("<defaults>"), Path::to_owned);
        let text = match path {
            Some(p) => std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                path: p.to_owned(),
                source,
            })?,
            None => String::new(),
        };
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    path: origin.clone(),
                    key: key_at(&text, &e),
                    message: e.message().to_owned(),
                })?;
        for set in sets {
            let bad = |message: &str| ConfigError::Parse {
                path: origin.clone(),
                key: set.clone(),
                message: message.to_owned(),
            };
            let (key, value) = set
                .split_once('=')
                .ok_or_else(|| bad("an override is written section.key=value"))?;
            let (section, field) = key
                .trim()
                .split_once('.')
                .ok_or_else(|| bad("an override names section.key, e.g. env.task"))?;
            let value = value.trim();
            let value: toml::Value = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_owned()));
            table
                .entry(section.to_owned())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .ok_or_else(|| bad("that section is not a table"))?
                .insert(field.to_owned(), value);
        }
        let merged = toml::to_string(&table).map_err(|e| ConfigError::Parse {
            path: origin.clone(),
            key: String::new(),
            message: e.to_string(),
        })?;
        let shown = if sets.is_empty() {
            origin
        } else {
            PathBuf::from(format!(
                "{} with --set {}",
                origin.display(),
                sets.join(" ")
            ))
        };
        Self::from_toml_str(&merged, shown)
    }

    /// The configuration as TOML, e.g. to write the effective config into the run folder.
    pub fn to_toml(&self) -> String {
        // INVARIANT: every field is a plain number, string, enum or array: always serialisable.
        toml::to_string(self).expect("RunConfig serialises to TOML")
    }
}

/// The dotted key (`section.key`) at the position of a TOML error, found from its span:
/// the key on that line, prefixed with the nearest `[section]` above it.
fn key_at(text: &str, err: &toml::de::Error) -> String {
    let Some(span) = err.span() else {
        return "<file>".to_owned();
    };
    let start = span.start.min(text.len());
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line = &text[line_start..line_end];
    let section = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && l.ends_with(']'))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_owned());
    let trimmed = line.trim();
    if trimmed.starts_with('[') {
        return trimmed
            .trim_matches(|c| c == '[' || c == ']')
            .trim()
            .to_owned();
    }
    let key = trimmed.split('=').next().unwrap_or("").trim();
    // An unknown field is reported at its key; an unknown section's key at the section.
    match (section, key.is_empty()) {
        (Some(s), false) => format!("{s}.{key}"),
        (Some(s), true) => s,
        (None, false) => key.to_owned(),
        (None, true) => "<file>".to_owned(),
    }
}
