//! # experiment
//!
//! Owns the `experiment` binary: the paper's comparisons as one command each. A spec
//! ([`spec`]) names methods (sets of config overrides), tasks, seeds and the budget; the
//! runner ([`runner`]) runs the grid ([`grid`]) with `deploy/run-sim.sh`, one run after
//! another or several at a time, skipping runs that are complete so that a killed experiment
//! resumes where it stopped; the report ([`report`]) writes `results.md` (method × task, mean
//! ± s.e. of the greedy success at the budget) and the figure in the paper's style.
//!
//! Must not know: how a run trains. It reads only what `run-sim.sh` leaves in run folders.

pub mod grid;
pub mod report;
pub mod runner;
pub mod spec;
