//! The comparison figure of the paper: greedy success against env steps, one panel per task,
//! one line per method, each the mean over its seeds with a ±1 standard-error band, and a
//! legend.

use std::path::Path;

use plotters::prelude::*;

use crate::plot::{Curve, PlotError, draw_err, ensure_font, se_band};

/// One task's panel: its title and one (method, curve) per line.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub lines: Vec<(String, Curve)>,
}

/// Line colours, in method order (matplotlib's first eight).
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Draws `panels` side by side into the PNG `path`, under `title`.
pub fn figure(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    ensure_font();
    if panels
        .iter()
        .all(|p| p.lines.iter().all(|(_, c)| c.x.is_empty()))
    {
        return Err(PlotError::Empty {
            path: path.to_owned(),
            metric: "greedy success".to_owned(),
        });
    }
    let err = draw_err(path);
    // Wide enough for the panels and for the title (about 15 px a character at 28 px).
    let title_width = 15 * title.chars().count() as u32 + 60;
    let width = (120 + 520 * panels.len().max(1) as u32).max(title_width);
    let root = BitMapBackend::new(path, (width, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let root = root
        .titled(title, ("sans-serif", 28))
        .map_err(|e| err(e.to_string()))?;
    for (area, panel) in root
        .split_evenly((1, panels.len().max(1)))
        .iter()
        .zip(panels)
    {
        draw_panel(area, panel).map_err(&err)?;
    }
    root.present().map_err(|e| err(e.to_string()))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), String> {
    let x_max = panel
        .lines
        .iter()
        .filter_map(|(_, c)| c.x.last().copied())
        .fold(1.0f64, f64::max)
        * 1.02;
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x_max, 0.0..1.05)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("greedy success")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(|e| e.to_string())?;
    for (k, (method, c)) in panel.lines.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        if let Some(poly) = se_band(c) {
            chart
                .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.2))))
                .map_err(|e| e.to_string())?;
        }
        let seeds = if c.runs == 1 { "seed" } else { "seeds" };
        let label = format!("{method} ({} {seeds})", c.runs);
        chart
            .draw_series(LineSeries::new(
                c.x.iter().copied().zip(c.mean.iter().copied()),
                colour.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::at_points;

    #[test]
    fn a_two_task_two_method_figure_is_written_and_an_empty_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let curve = |v: f64| at_points(&[vec![(0, 0.0), (500, v)], vec![(0, 0.1), (500, v)]]);
        let panel = |t: &str| Panel {
            title: t.to_owned(),
            lines: vec![("A".to_owned(), curve(0.9)), ("B".to_owned(), curve(0.4))],
        };
        let path = dir.path().join("fig.png");
        figure(&path, "comparison", &[panel("one"), panel("two")]).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 10_000);
        let empty = Panel {
            title: "none".to_owned(),
            lines: vec![("A".to_owned(), at_points(&[]))],
        };
        let e = figure(&dir.path().join("e.png"), "x", &[empty]).unwrap_err();
        assert!(matches!(e, PlotError::Empty { .. }), "{e}");
    }
}
