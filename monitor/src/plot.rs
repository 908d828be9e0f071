//! PNG figures: learning curves against env steps (mean ± standard error over runs) and a
//! height-map observation. Text is drawn with the bundled DejaVu Sans, so no system font is
//! needed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;

use crate::metrics::{self, Record};

static FONT: Once = Once::new();

pub(crate) fn ensure_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_err() {
            tracing::warn!("bundled font rejected: plots will have no text");
        }
    });
}

/// A figure could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Writing the PNG failed: check the output folder.
    #[error("plot {}: {message}", path.display())]
    Draw { path: PathBuf, message: String },
    /// Nothing to draw: the metric has no values yet.
    #[error("plot {}: no '{metric}' values to draw", path.display())]
    Empty { path: PathBuf, metric: String },
}

pub(crate) fn draw_err(path: &Path) -> impl Fn(String) -> PlotError + '_ {
    move |message| PlotError::Draw {
        path: path.to_owned(),
        message,
    }
}

/// A binned learning curve: at each bin centre, the mean over runs of each run's mean in
/// that bin, and the standard error over runs where at least two runs have the bin.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    pub x: Vec<f64>,
    pub mean: Vec<f64>,
    pub se: Vec<Option<f64>>,
    pub runs: usize,
    /// The raw points behind a smoothed curve, drawn faint (empty: none drawn).
    pub raw: Vec<(f64, f64)>,
}

/// Episodes the training curves' moving average is taken over: a point of one episode's
/// success is 0 or 1, and a bin holds only a few of them.
pub const SMOOTH_EPISODES: usize = 20;

/// The trailing mean over the last `window` values at each point of one run (in the order
/// recorded, which is the order the episodes ended).
pub fn moving_average(run: &[(u64, f64)], window: usize) -> Vec<(u64, f64)> {
    let window = window.max(1);
    let mut sum = 0.0;
    run.iter()
        .enumerate()
        .map(|(i, &(x, v))| {
            sum += v;
            if i >= window {
                sum -= run[i - window].1;
            }
            (x, sum / (i + 1).min(window) as f64)
        })
        .collect()
}

/// Bins `runs` (each a list of (env step, value)) into `bins` equal env-step intervals.
pub fn curve(runs: &[Vec<(u64, f64)>], bins: usize) -> Curve {
    let x_max = runs
        .iter()
        .flatten()
        .map(|(x, _)| *x)
        .max()
        .unwrap_or(0)
        .max(1);
    let bins = bins.max(1);
    let width = (x_max as f64 / bins as f64).max(1.0);
    let bin_of = |x: u64| {
        (((x as f64) / width).ceil() as usize)
            .saturating_sub(1)
            .min(bins - 1)
    };
    // per_run[r][b] = (sum, count)
    let per_run: Vec<Vec<(f64, usize)>> = runs
        .iter()
        .map(|run| {
            let mut acc = vec![(0.0, 0usize); bins];
            for (x, v) in run {
                let b = &mut acc[bin_of(*x)];
                b.0 += v;
                b.1 += 1;
            }
            acc
        })
        .collect();
    let mut c = Curve {
        x: Vec::new(),
        mean: Vec::new(),
        se: Vec::new(),
        runs: runs.len(),
        raw: Vec::new(),
    };
    for b in 0..bins {
        let means: Vec<f64> = per_run
            .iter()
            .filter(|r| r[b].1 > 0)
            .map(|r| r[b].0 / r[b].1 as f64)
            .collect();
        if means.is_empty() {
            continue;
        }
        let (mean, se) = mean_and_se(&means);
        c.x.push((b as f64 + 0.5) * width);
        c.mean.push(mean);
        c.se.push(se);
    }
    c
}

/// The mean of `values` (one per run, at least one) and its standard error, which needs
/// two runs.
fn mean_and_se(values: &[f64]) -> (f64, Option<f64>) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let se = (values.len() >= 2).then(|| {
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    });
    (mean, se)
}

/// Mean ± standard error over runs at each x any run has, without binning: snapshot
/// evaluations of runs with the same settings share their steps.
pub fn at_points(runs: &[Vec<(u64, f64)>]) -> Curve {
    let mut xs: Vec<u64> = runs.iter().flatten().map(|(x, _)| *x).collect();
    xs.sort_unstable();
    xs.dedup();
    let mut c = Curve {
        x: Vec::new(),
        mean: Vec::new(),
        se: Vec::new(),
        runs: runs.len(),
        raw: Vec::new(),
    };
    for x in xs {
        let values: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.iter().find(|(rx, _)| *rx == x).map(|(_, v)| *v))
            .collect();
        let (mean, se) = mean_and_se(&values);
        c.x.push(x as f64);
        c.mean.push(mean);
        c.se.push(se);
    }
    c
}

/// One evaluated actor snapshot (see [`crate::evals`]): its SGD step, its greedy success
/// rate and, when known, the env steps its run had taken by then, demonstrations excluded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    pub sgd_step: u64,
    pub success: f64,
    pub env_step: Option<u64>,
}

/// Whether a snapshot curve is drawn against env steps: when every snapshot has them.
fn against_env_steps(runs: &[Vec<Snapshot>]) -> bool {
    runs.iter().flatten().all(|s| s.env_step.is_some())
}

/// The greedy-success curve of one or more runs' evaluated snapshots into the PNG `path`,
/// against env steps when every snapshot has them, else against SGD steps (see
/// [`snapshot_curve`]).
pub fn eval_curve(runs: &[Vec<Snapshot>], path: &Path) -> Result<(), PlotError> {
    let x_label = if against_env_steps(runs) {
        "env steps (demonstrations not counted)"
    } else {
        "SGD steps"
    };
    plot_curve(
        path,
        "Greedy success of the actor snapshots",
        "success rate",
        x_label,
        (0.0, 1.05),
        &snapshot_curve(runs),
    )
}

/// Mean ± s.e. over the runs' snapshots at each SGD step, placed at that step or, when
/// every snapshot has its env steps, at the runs' mean env steps there: so that curves at
/// different update-to-data ratios compare.
pub fn snapshot_curve(runs: &[Vec<Snapshot>]) -> Curve {
    let points: Vec<Vec<(u64, f64)>> = runs
        .iter()
        .map(|r| r.iter().map(|s| (s.sgd_step, s.success)).collect())
        .collect();
    let mut c = at_points(&points);
    if !against_env_steps(runs) {
        return c;
    }
    // Keyed like `at_points`: every SGD step any run has, in ascending order.
    let mut env_at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for s in runs.iter().flatten() {
        if let Some(e) = s.env_step {
            env_at.entry(s.sgd_step).or_default().push(e as f64);
        }
    }
    c.x = env_at
        .values()
        .map(|e| e.iter().sum::<f64>() / e.len() as f64)
        .collect();
    c
}

/// The (env step, value) pairs of `metric` in one run's records: with `agent`, the agent's
/// episodes at the env steps after the demonstrations (the paper's axis); without, the
/// demonstrations' at theirs.
pub fn series(records: &[Record], metric: &str, agent: bool) -> Vec<(u64, f64)> {
    let demonstrations = if agent {
        metrics::demonstration_steps(records)
    } else {
        0
    };
    records
        .iter()
        .filter(|r| r.name == metric && r.expert != agent)
        .map(|r| (r.env_step.saturating_sub(demonstrations), r.value))
        .collect()
}

/// The outline of `c`'s ±1 standard-error band (mean + s.e. left to right, mean − s.e. back),
/// where at least two points have an s.e.
pub(crate) fn se_band(c: &Curve) -> Option<Vec<(f64, f64)>> {
    let band: Vec<(f64, f64, f64)> =
        c.x.iter()
            .zip(&c.mean)
            .zip(&c.se)
            .filter_map(|((x, m), se)| se.map(|s| (*x, m - s, m + s)))
            .collect();
    if band.len() < 2 {
        return None;
    }
    let mut poly: Vec<(f64, f64)> = band.iter().map(|(x, _, hi)| (*x, *hi)).collect();
    poly.extend(band.iter().rev().map(|(x, lo, _)| (*x, *lo)));
    Some(poly)
}

/// Draws `c` as a line with a ±1 standard-error band into a PNG.
pub fn plot_curve(
    path: &Path,
    title: &str,
    y_label: &str,
    x_label: &str,
    y_range: (f64, f64),
    c: &Curve,
) -> Result<(), PlotError> {
    ensure_font();
    if c.x.is_empty() {
        return Err(PlotError::Empty {
            path: path.to_owned(),
            metric: title.to_owned(),
        });
    }
    let err = draw_err(path);
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let x_max = c.x.last().copied().unwrap_or(1.0) * 1.02;
    let caption = if c.runs > 1 {
        format!("{title} (mean ± s.e. over {} runs)", c.runs)
    } else {
        title.to_owned()
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, y_range.0..y_range.1)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc(y_label)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let colour = RGBColor(31, 119, 180);
    chart
        .draw_series(
            c.raw
                .iter()
                .map(|&(x, y)| Circle::new((x, y), 2, colour.mix(0.35).filled())),
        )
        .map_err(|e| err(e.to_string()))?;
    if let Some(poly) = se_band(c) {
        chart
            .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.25))))
            .map_err(|e| err(e.to_string()))?;
    }
    chart
        .draw_series(LineSeries::new(
            c.x.iter().copied().zip(c.mean.iter().copied()),
            colour.stroke_width(2),
        ))
        .map_err(|e| err(e.to_string()))?;
    chart
        .draw_series(
            c.x.iter()
                .zip(&c.mean)
                .map(|(x, m)| Circle::new((*x, *m), 3, colour.filled())),
        )
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}

/// Renders the discounted-reward and success-rate curves of one or more runs into `out`
/// (a metric no run recorded is skipped). Returns the files written; `Empty` when neither
/// metric has values.
pub fn learning_curves(
    runs: &[Vec<Record>],
    out: &Path,
    bins: usize,
) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(out).map_err(|e| PlotError::Draw {
        path: out.to_owned(),
        message: e.to_string(),
    })?;
    let mut written = Vec::new();
    let title = |what: &str| format!("{what}, moving average over {SMOOTH_EPISODES} episodes");
    for (metric, file, title, y_label) in [
        (
            metrics::DISCOUNTED_RETURN,
            "discounted_reward.png",
            title("Discounted reward"),
            "Σ γ^t r (γ = 0.99)",
        ),
        (
            metrics::SUCCESS,
            "success_rate.png",
            title("Success rate"),
            "success rate",
        ),
    ] {
        // The agent's episodes once any run has them, until then the demonstrations'.
        let agent = runs.iter().flatten().any(|r| r.name == metric && !r.expert);
        let per_run: Vec<Vec<(u64, f64)>> = runs.iter().map(|r| series(r, metric, agent)).collect();
        // A metric no run recorded (e.g. an evaluation-only file) has no curve to draw.
        if per_run.iter().all(Vec::is_empty) {
            continue;
        }
        let x_label = if agent {
            "env steps (demonstrations not counted)"
        } else {
            "env steps of the demonstrations"
        };
        let path = out.join(file);
        let smooth: Vec<Vec<(u64, f64)>> = per_run
            .iter()
            .map(|r| moving_average(r, SMOOTH_EPISODES))
            .collect();
        let mut c = curve(&smooth, bins);
        c.raw = per_run
            .iter()
            .flatten()
            .map(|&(x, v)| (x as f64, v))
            .collect();
        plot_curve(&path, &title, y_label, x_label, (0.0, 1.05), &c)?;
        written.push(path);
    }
    if written.is_empty() {
        return Err(PlotError::Empty {
            path: out.to_owned(),
            metric: format!("{} or {}", metrics::DISCOUNTED_RETURN, metrics::SUCCESS),
        });
    }
    Ok(written)
}

/// A perceptual blue→green→yellow ramp (viridis anchors), t in [0, 1].
fn ramp(t: f64) -> RGBColor {
    const ANCHORS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * (ANCHORS.len() - 1) as f64;
    let i = (t.floor() as usize).min(ANCHORS.len() - 2);
    let f = t - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Draws a height map (`side`², row-major, metres; row = world +x downwards, col = world +y
/// to the right) with its colour scale: near surfaces (small depth) bright.
pub fn observation(path: &Path, side: usize, depth: &[f32], title: &str) -> Result<(), PlotError> {
    ensure_font();
    let err = draw_err(path);
    if side == 0 || depth.len() != side * side {
        return Err(err(format!(
            "depth has {} values, side {side} needs {}",
            depth.len(),
            side * side
        )));
    }
    let scale = (512 / side).max(1);
    let img = (side * scale) as u32;
    let root = BitMapBackend::new(path, (img + 140, img + 70)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (lo, hi) = depth
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    let span = f64::from((hi - lo).max(1e-6));
    let colour = |v: f32| ramp(1.0 - f64::from(v - lo) / span);
    root.draw(&Text::new(title.to_owned(), (10, 12), ("sans-serif", 20)))
        .map_err(|e| err(e.to_string()))?;
    let (ox, oy) = (10i32, 50i32);
    for r in 0..side {
        for c in 0..side {
            let (x, y) = (ox + (c * scale) as i32, oy + (r * scale) as i32);
            let rect = Rectangle::new(
                [(x, y), (x + scale as i32, y + scale as i32)],
                colour(depth[r * side + c]).filled(),
            );
            root.draw(&rect).map_err(|e| err(e.to_string()))?;
        }
    }
    // Colour scale with its depth labels (metres).
    let bar_x = ox + img as i32 + 20;
    for k in 0..img as i32 {
        let t = f64::from(k) / f64::from(img);
        let rect = Rectangle::new(
            [(bar_x, oy + k), (bar_x + 20, oy + k + 1)],
            ramp(1.0 - t).filled(),
        );
        root.draw(&rect).map_err(|e| err(e.to_string()))?;
    }
    for (label, y) in [(lo, oy), (hi, oy + img as i32 - 14)] {
        root.draw(&Text::new(
            format!("{label:.3} m"),
            (bar_x + 26, y),
            ("sans-serif", 15),
        ))
        .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_moving_average_is_the_trailing_mean_over_the_window() {
        let run = [(1, 0.0), (2, 1.0), (3, 1.0), (4, 0.0), (5, 1.0)];
        assert_eq!(
            moving_average(&run, 3),
            vec![
                (1, 0.0),
                (2, 0.5),
                (3, 2.0 / 3.0),
                (4, 2.0 / 3.0),
                (5, 2.0 / 3.0)
            ]
        );
        assert_eq!(moving_average(&run, 1), run.to_vec());
    }

    #[test]
    fn the_curve_averages_runs_per_bin_with_a_standard_error() {
        let a = vec![(10, 0.0), (20, 1.0)];
        let b = vec![(10, 1.0), (20, 1.0)];
        let c = curve(&[a.clone(), b], 2);
        assert_eq!(c.x, vec![5.0, 15.0]);
        assert_eq!(c.mean, vec![0.5, 1.0]);
        assert!((c.se[0].unwrap() - 0.5).abs() < 1e-12 && c.se[1] == Some(0.0));
        let single = curve(&[a], 2);
        assert_eq!(single.se, vec![None, None]);
    }

    #[test]
    fn evaluation_points_average_runs_at_each_step_without_binning() {
        let a = vec![(100, 0.2), (200, 0.6)];
        let b = vec![(100, 0.4), (200, 1.0), (300, 1.0)];
        let c = at_points(&[a, b]);
        assert_eq!(c.x, vec![100.0, 200.0, 300.0]);
        assert!((c.mean[0] - 0.3).abs() < 1e-12 && (c.mean[1] - 0.8).abs() < 1e-12);
        assert!((c.se[0].unwrap() - 0.1).abs() < 1e-12);
        assert_eq!((c.mean[2], c.se[2]), (1.0, None), "one run only at 300");
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("eval_success.png");
        let snap = |sgd_step, success, env_step| Snapshot {
            sgd_step,
            success,
            env_step,
        };
        eval_curve(&[vec![snap(100, 0.5, None), snap(200, 0.75, None)]], &png).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
        // Against env steps: grouped by SGD step, placed at the runs' mean env steps.
        let mut runs = vec![
            vec![snap(0, 0.5, Some(0)), snap(50, 0.75, Some(100))],
            vec![
                snap(0, 0.5, Some(1)),
                snap(50, 1.0, Some(102)),
                snap(60, 1.0, Some(122)),
            ],
        ];
        let c = snapshot_curve(&runs);
        assert_eq!(c.x, vec![0.5, 101.0, 122.0]);
        assert!((c.mean[1] - 0.875).abs() < 1e-12);
        eval_curve(&runs, &png).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
        // One snapshot without its env steps: every point at its SGD step.
        runs[1][2].env_step = None;
        assert_eq!(snapshot_curve(&runs).x, vec![0.0, 50.0, 60.0]);
    }

    #[test]
    fn a_series_counts_the_agents_env_steps_after_the_demonstrations() {
        let rec = |name: &str, value, env_step, expert| Record {
            name: name.into(),
            value,
            env_step,
            sgd_step: 0,
            wall_s: 0.0,
            worker: Some(0),
            expert,
        };
        let demos = [
            rec(metrics::EPISODE_LENGTH, 6.0, 6, true),
            rec(metrics::SUCCESS, 1.0, 6, true),
            rec(metrics::EPISODE_LENGTH, 4.0, 10, true),
            rec(metrics::SUCCESS, 1.0, 10, true),
        ];
        assert_eq!(
            series(&demos, metrics::SUCCESS, false),
            vec![(6, 1.0), (10, 1.0)],
            "before the agent acts, the demonstrations' own steps"
        );
        assert_eq!(series(&demos, metrics::SUCCESS, true), vec![]);
        let mut run = demos.to_vec();
        run.push(rec(metrics::EPISODE_LENGTH, 50.0, 60, false));
        run.push(rec(metrics::SUCCESS, 0.0, 60, false));
        run.push(rec(metrics::SUCCESS, 1.0, 67, false));
        assert_eq!(
            series(&run, metrics::SUCCESS, true),
            vec![(50, 0.0), (57, 1.0)]
        );
    }

    #[test]
    fn plots_are_written_as_png_files() {
        let dir = tempfile::tempdir().unwrap();
        let rec = |env_step, value, name: &str| Record {
            name: name.into(),
            value,
            env_step,
            sgd_step: env_step,
            wall_s: 0.0,
            worker: Some(0),
            expert: false,
        };
        let runs: Vec<Vec<Record>> = (0..3)
            .map(|r| {
                (1..200u64)
                    .flat_map(|i| {
                        let v = ((i as f64 / 200.0) + 0.1 * r as f64).min(1.0);
                        [
                            rec(i * 10, v * 0.9, metrics::DISCOUNTED_RETURN),
                            rec(i * 10, (v > 0.5) as u8 as f64, metrics::SUCCESS),
                        ]
                    })
                    .collect()
            })
            .collect();
        let files = learning_curves(&runs, dir.path(), 40).unwrap();
        let depth: Vec<f32> = (0..128 * 128).map(|i| ((i % 128) as f32) * 0.002).collect();
        let obs = dir.path().join("obs.png");
        observation(&obs, 128, &depth, "worker 0").unwrap();
        for f in files.iter().chain([&obs]) {
            let bytes = std::fs::read(f).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{}", f.display());
        }
        assert!(matches!(
            learning_curves(&[vec![]], dir.path(), 10),
            Err(PlotError::Empty { .. })
        ));
    }
}
