//! The replay buffer at the paper's size: 100,000 entries (20,000 transitions with 4 rotated
//! copies each) of 128 × 128 height maps, filled with 50-step episodes whose frames follow on
//! from each other as a worker's do. Prints one table: bytes per env step, and the buffer's
//! part of two checkpoints into `--dir` as the learner writes them (the changed frame
//! segments, `learner::segments`, then the rkyv archive, each atomic with its CRC): the first
//! writes every segment, the next one, `--then` transitions later, only those that changed.
//!
//! `cargo run --release -p learner --example buffer_bench -- --dir /tmp`

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use learner::buffer::{ReplayBuffer, TransitionIn};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Parser)]
struct Args {
    /// Entries, the reference's count (originals and copies).
    #[arg(long, default_value_t = 100_000)]
    entries: usize,
    /// Steps per episode.
    #[arg(long, default_value_t = 50)]
    episode: usize,
    /// Transitions pushed between the two checkpoints measured (a few minutes of a robot).
    #[arg(long, default_value_t = 500)]
    then: usize,
    /// Folder for the written files (deleted after).
    #[arg(long, default_value = "/tmp")]
    dir: std::path::PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let side = 128;
    let copies = 4;
    let mut buf = ReplayBuffer::new(args.entries, copies, side);
    let transitions = args.entries / (copies + 1);
    let mut episodes = Episodes {
        rng: ChaCha8Rng::seed_from_u64(0),
        frame: vec![0.0f32; side * side],
        next: vec![0.0f32; side * side],
        step: 0,
        length: args.episode,
    };
    let t0 = Instant::now();
    // Past full: the ring has wrapped, as at any checkpoint of a long run.
    episodes.push(&mut buf, transitions + args.then)?;
    let fill_s = t0.elapsed().as_secs_f64();
    let path = args
        .dir
        .join(format!("buffer_bench_{}.eqlk", std::process::id()));
    let (full, full_s) = checkpoint(&buf, &path, &[], 1)?;
    buf.frames_mut().saved();
    episodes.push(&mut buf, args.then)?;
    let (next, next_s) = checkpoint(&buf, &path, &full.table, 2)?;
    learner::segments::prune(&path, &next.table)?;
    std::fs::remove_dir_all(learner::segments::folder(&path)).ok();
    std::fs::remove_file(&path).ok();
    let per_step = (full.bytes + buf.frames().bytes()) / buf.len();
    println!(
        "| entries | transitions | episode | bytes per env step | full checkpoint MB | s | after {} more transitions: MB | s | fill s |",
        args.then
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {} | {} | {per_step} | {:.0} | {full_s:.2} | {:.0} | {next_s:.2} | {fill_s:.1} |",
        args.entries,
        buf.len(),
        args.episode,
        full.written as f64 / 1e6,
        next.written as f64 / 1e6,
    );
    Ok(())
}

/// 50-step episodes of random frames that follow on from each other, as a worker's do.
struct Episodes {
    rng: ChaCha8Rng,
    frame: Vec<f32>,
    next: Vec<f32>,
    step: usize,
    length: usize,
}

impl Episodes {
    fn push(&mut self, buf: &mut ReplayBuffer, n: usize) -> Result<()> {
        for _ in 0..n {
            if self.step.is_multiple_of(self.length) {
                let rng = &mut self.rng;
                self.frame
                    .iter_mut()
                    .for_each(|v| *v = rng.random_range(0.0..0.3));
            }
            let rng = &mut self.rng;
            self.next
                .iter_mut()
                .for_each(|v| *v = rng.random_range(0.0..0.3));
            self.step += 1;
            let t = TransitionIn {
                obs: &self.frame,
                holding: false,
                action: [0.0; 5],
                reward: 0.0,
                done: self.step.is_multiple_of(self.length),
                next_obs: &self.next,
                next_holding: false,
                is_expert: false,
            };
            buf.push(&t, &mut self.rng)?;
            std::mem::swap(&mut self.frame, &mut self.next);
        }
        Ok(())
    }
}

/// What one checkpoint of the buffer wrote.
struct Written {
    table: Vec<u64>,
    /// The archive's bytes (the buffer without its pixels).
    bytes: usize,
    /// The archive's and the changed segments' bytes.
    written: usize,
}

/// A checkpoint's buffer part as the learner writes it: the changed frame segments, then the
/// archive; with the seconds it took.
fn checkpoint(
    buf: &ReplayBuffer,
    path: &std::path::Path,
    table: &[u64],
    generation: u64,
) -> Result<(Written, f64)> {
    let t = Instant::now();
    let new = learner::segments::write_changed(path, buf.frames(), table, generation)?;
    let bytes = rkyv::to_bytes::<rkyv::rancor::Error>(buf).context("archiving the buffer")?;
    learner::checkpoint::write_atomic(path, &bytes)?;
    let secs = t.elapsed().as_secs_f64();
    let old = |s: usize| table.get(s).copied().unwrap_or(0);
    let segment_bytes: usize = (0..new.len())
        .filter(|&s| new[s] != old(s))
        .map(|s| buf.frames().segment(s).len() * 2)
        .sum();
    let written = bytes.len() + segment_bytes;
    Ok((
        Written {
            table: new,
            bytes: bytes.len(),
            written,
        },
        secs,
    ))
}
