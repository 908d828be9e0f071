//! The experiment spec, a TOML file: methods (each a set of config overrides), tasks, seeds
//! and the budget. Unknown keys are errors, so a misspelt setting cannot be silently ignored.
//!
//! ```
//! let spec: experiment::spec::Spec = toml::from_str(r#"
//!     name = "demo"
//!     tasks = ["block_picking"]
//!     seeds = [1, 2]
//!     [[method]]
//!     name = "Equivariant SAC"
//!     [[method]]
//!     name = "CNN SAC"
//!     set = { "network.model" = "cnn" }
//! "#).unwrap();
//! spec.validate().unwrap();
//! assert_eq!(spec.methods[1].overrides(), vec!["network.model=cnn".to_owned()]);
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use schemas::Task;
use serde::Deserialize;

/// Why a spec cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("{}: {source}", path.display())]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Parse {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("spec '{name}': {problem}")]
    Invalid { name: String, problem: String },
}

/// One experiment: every method on every task with every seed.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Names the output folder and the figure.
    pub name: String,
    /// The figure's title (default: the name).
    #[serde(default)]
    pub title: Option<String>,
    /// The preset every run starts from (`run-sim.sh --preset`).
    #[serde(default = "default_preset")]
    pub preset: String,
    pub tasks: Vec<Task>,
    pub seeds: Vec<u64>,
    /// Env steps per task (`run-sim.sh --env-steps`); a task not named gets run-sim.sh's
    /// default for the preset (for `quick`, the task's budget).
    #[serde(default)]
    pub env_steps: BTreeMap<Task, u64>,
    /// Greedy evaluation episodes after the budget.
    #[serde(default = "default_eval")]
    pub eval: u32,
    /// Episodes per actor snapshot for the learning curve (0: no curve).
    #[serde(default = "default_curve")]
    pub curve: u32,
    /// Sim workers per run.
    #[serde(default = "default_workers")]
    pub workers: u32,
    #[serde(rename = "method")]
    pub methods: Vec<Method>,
}

/// One line of the comparison: a name and the config overrides that make it.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Method {
    pub name: String,
    /// `section.key` → value, as `run-sim.sh --set section.key=value` takes them.
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
}

fn default_preset() -> String {
    "quick".to_owned()
}
fn default_eval() -> u32 {
    50
}
fn default_curve() -> u32 {
    10
}
fn default_workers() -> u32 {
    1
}

impl Method {
    /// The overrides as `section.key=value` arguments (strings bare, other values as TOML).
    pub fn overrides(&self) -> Vec<String> {
        self.set
            .iter()
            .map(|(k, v)| match v {
                toml::Value::String(s) => format!("{k}={s}"),
                other => format!("{k}={other}"),
            })
            .collect()
    }

    /// The method's folder name: its name in lower case, runs of other characters as '-'.
    pub fn slug(&self) -> String {
        let mut slug = String::new();
        for c in self.name.chars() {
            if c.is_ascii_alphanumeric() {
                slug.push(c.to_ascii_lowercase());
            } else if !slug.ends_with('-') {
                slug.push('-');
            }
        }
        slug.trim_matches('-').to_owned()
    }
}

impl Spec {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Spec, SpecError> {
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: path.to_owned(),
            source,
        })?;
        let spec: Spec = toml::from_str(&text).map_err(|e| SpecError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        spec.validate()?;
        Ok(spec)
    }

    /// Non-empty lists, distinct method folders, a budget only for the spec's tasks, and an
    /// evaluation to report.
    pub fn validate(&self) -> Result<(), SpecError> {
        let invalid = |problem: String| SpecError::Invalid {
            name: self.name.clone(),
            problem,
        };
        for (what, empty) in [
            ("tasks", self.tasks.is_empty()),
            ("seeds", self.seeds.is_empty()),
            ("[[method]]", self.methods.is_empty()),
        ] {
            if empty {
                return Err(invalid(format!("{what} is empty: name at least one")));
            }
        }
        if self.eval == 0 {
            return Err(invalid(
                "eval = 0: the results are the greedy evaluation, give its episodes".into(),
            ));
        }
        let mut slugs = BTreeMap::new();
        for m in &self.methods {
            let slug = m.slug();
            if slug.is_empty() {
                return Err(invalid(format!(
                    "method '{}' needs a letter or digit in its name",
                    m.name
                )));
            }
            if let Some(other) = slugs.insert(slug.clone(), &m.name) {
                return Err(invalid(format!(
                    "methods '{other}' and '{}' share the folder '{slug}': rename one",
                    m.name
                )));
            }
        }
        if let Some(t) = self.env_steps.keys().find(|t| !self.tasks.contains(t)) {
            return Err(invalid(format!(
                "env_steps names {} which is not in tasks",
                t.name()
            )));
        }
        Ok(())
    }

    pub fn title(&self) -> &str {
        self.title.as_deref().unwrap_or(&self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Spec, String> {
        let spec: Spec = toml::from_str(text).map_err(|e| e.to_string())?;
        spec.validate().map_err(|e| e.to_string())?;
        Ok(spec)
    }

    const BASE: &str = "name = \"t\"\ntasks = [\"block_picking\"]\nseeds = [1]\n";

    #[test]
    fn a_misspelt_key_an_unknown_task_and_empty_lists_are_named() {
        let e = parse(&format!("{BASE}sed = [2]\n[[method]]\nname = \"a\"")).unwrap_err();
        assert!(e.contains("sed"), "{e}");
        let e = parse(
            "name = \"t\"\ntasks = [\"block_stacking\"]\nseeds = [1]\n[[method]]\nname = \"a\"",
        )
        .unwrap_err();
        assert!(e.contains("block_stacking"), "{e}");
        let e = parse(&format!(
            "{}[[method]]\nname = \"a\"",
            BASE.replace("[1]", "[]")
        ))
        .unwrap_err();
        assert!(e.contains("seeds is empty"), "{e}");
        let e = parse(&format!("{BASE}[[method]]\nname = \"a\"\nsets = {{}}")).unwrap_err();
        assert!(e.contains("sets"), "{e}");
    }

    #[test]
    fn two_methods_in_one_folder_and_a_budget_for_a_missing_task_are_refused() {
        let e = parse(&format!(
            "{BASE}[[method]]\nname = \"CNN SAC\"\n[[method]]\nname = \"cnn-sac\""
        ))
        .unwrap_err();
        assert!(e.contains("cnn-sac"), "{e}");
        let e = parse(&format!(
            "{BASE}[env_steps]\nblock_pushing = 10\n[[method]]\nname = \"a\""
        ))
        .unwrap_err();
        assert!(e.contains("block_pushing"), "{e}");
    }

    #[test]
    fn overrides_keep_strings_bare_and_numbers_as_toml() {
        let s = parse(&format!(
            "{BASE}[[method]]\nname = \"x\"\nset = {{ \"sac.algorithm\" = \"sac\", \"sac.update_to_data\" = 1.0, \"network.dtheta_sign\" = false }}"
        ))
        .unwrap();
        assert_eq!(
            s.methods[0].overrides(),
            vec![
                "network.dtheta_sign=false",
                "sac.algorithm=sac",
                "sac.update_to_data=1.0"
            ]
        );
        assert_eq!(s.eval, 50);
        assert_eq!(s.preset, "quick");
    }
}
