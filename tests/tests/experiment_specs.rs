//! Every spec under deploy/experiments/ loads, and each of its runs' configs (the preset, the
//! task and the method's overrides, as run-sim.sh builds them) is a valid config whose
//! networks this build makes: a spec cannot fail hours into its grid on a typo.
#![allow(clippy::unwrap_used)]

use std::path::Path;

#[test]
fn every_experiment_spec_gives_valid_configs_for_all_its_runs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut specs = 0;
    for entry in std::fs::read_dir(root.join("deploy/experiments")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        specs += 1;
        let spec = experiment::spec::Spec::load(&path).unwrap();
        let preset = root.join(format!("deploy/presets/{}.toml", spec.preset));
        for method in &spec.methods {
            for task in &spec.tasks {
                let mut sets = method.overrides();
                sets.push(format!("env.task={}", task.name()));
                let cfg = schemas::RunConfig::with_overrides(Some(&preset), &sets)
                    .unwrap_or_else(|e| panic!("{}: {}: {e}", path.display(), method.name));
                let net = equi::models::net_config(&cfg);
                let vs = tch::nn::VarStore::new(tch::Device::Cpu);
                equi::models::actor(&(vs.root() / "actor"), &net)
                    .and_then(|_| equi::models::critic(&(vs.root() / "critic"), &net))
                    .unwrap_or_else(|e| panic!("{}: {}: {e}", path.display(), method.name));
            }
        }
    }
    assert!(specs >= 5, "found {specs} specs");
}
