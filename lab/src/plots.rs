//! Plots, as SVG and PNG side by side (plotters). Only drawing lives here: every number
//! drawn was computed elsewhere.

use std::path::Path;

use anyhow::{anyhow, Result};
use nodswarm_agent_core::analysis::Equilibrium;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

/// The most points one line of a plot is drawn with: a plot 960 pixels wide shows no
/// more, and a run of 10^8 ticks would otherwise write each one into the SVG.
pub const MAX_LINE_POINTS: usize = 2_000;

/// Every k-th of `points` and the last one, k the smallest step that keeps at most `max`
/// (all of them when they are fewer): a line drawn through these has the shape of the
/// whole at the plot's resolution.
pub fn thinned<T: Copy>(points: &[T], max: usize) -> Vec<T> {
    let max = max.max(2);
    if points.len() <= max {
        return points.to_vec();
    }
    // At most max - 1 picked by the step, and the last.
    let step = (points.len() - 1).div_ceil(max - 1);
    let mut out: Vec<T> = points.iter().step_by(step).copied().collect();
    if (points.len() - 1) % step != 0 {
        out.push(points[points.len() - 1]);
    }
    out
}

pub fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e:?}")
}

/// Draws the legend of `chart` in the one style of every nodswarm plot.
pub fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)
}

/// Runs the generic drawing expression `$draw` (a function of the drawing area) once
/// into `<dir>/<stem>.svg` and once into `<dir>/<stem>.png`.
macro_rules! save_both {
    ($dir:expr, $stem:expr, $size:expr, |$root:ident| $draw:expr) => {{
        let dir: &std::path::Path = $dir;
        std::fs::create_dir_all(dir)?;
        {
            let path = dir.join(format!("{}.svg", $stem));
            let $root = SVGBackend::new(&path, $size).into_drawing_area();
            $root.fill(&WHITE).map_err(plot_err)?;
            $draw?;
            $root.present().map_err(plot_err)?;
        }
        {
            let path = dir.join(format!("{}.png", $stem));
            let $root = BitMapBackend::new(&path, $size).into_drawing_area();
            $root.fill(&WHITE).map_err(plot_err)?;
            $draw?;
            $root.present().map_err(plot_err)?;
        }
        Ok::<(), anyhow::Error>(())
    }};
}
pub(crate) use save_both;

/// A bifurcation diagram: z of every equilibrium against the parameter; stable ones as a
/// dense black trace, unstable ones as a sparse red dotted trace; u* marked for u.
pub fn diagram(
    dir: &Path,
    param: &str,
    rows: &[(f64, Equilibrium)],
    u_star: f64,
    mark_u_star: bool,
) -> Result<()> {
    save_both!(dir, format!("diagram-{param}"), (900, 560), |root| {
        draw_diagram(&root, param, rows, mark_u_star.then_some(u_star))
    })
}

fn draw_diagram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    param: &str,
    rows: &[(f64, Equilibrium)],
    u_star: Option<f64>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (x0, x1) = rows
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (v, _)| {
            (a.min(*v), b.max(*v))
        });
    if rows.is_empty() || x0 >= x1 {
        return Err(anyhow!("no equilibria to plot"));
    }
    let zmax = rows.iter().fold(0.1f64, |m, (_, e)| m.max(e.z.abs())) * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("equilibria of z against {param}"),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, -zmax..zmax)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(param)
        .y_desc("z")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(
            rows.iter()
                .filter(|(_, e)| e.stable)
                .map(|(v, e)| Circle::new((*v, e.z), 1, BLACK.filled())),
        )
        .map_err(plot_err)?
        .label("stable")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(
            rows.iter()
                .filter(|(_, e)| !e.stable)
                .enumerate()
                .filter(|(i, _)| i % 3 == 0)
                .map(|(_, (v, e))| Circle::new((*v, e.z), 1, RED.filled())),
        )
        .map_err(plot_err)?
        .label("unstable")
        .legend(|(x, y)| Circle::new((x + 10, y), 2, RED.filled()));
    if let Some(u) = u_star.filter(|u| x0 <= *u && *u <= x1) {
        chart
            .draw_series(LineSeries::new(
                vec![(u, -zmax), (u, zmax)],
                BLUE.stroke_width(1),
            ))
            .map_err(plot_err)?
            .label("u* = d")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    }
    legend(&mut chart)?;
    Ok(())
}

/// One named curve of an x-y plot.
#[derive(Debug)]
pub struct Curve<'a> {
    pub label: &'a str,
    pub points: Vec<(f64, f64)>,
}

/// Curves against a common x axis, with labelled markers (for example fold points).
pub fn lines(
    dir: &Path,
    stem: &str,
    title: &str,
    axes: (&str, &str),
    curves: &[Curve<'_>],
    markers: &[(f64, f64)],
) -> Result<()> {
    save_both!(dir, stem, (900, 560), |root| draw_lines(
        &root, title, axes, curves, markers
    ))
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    axes: (&str, &str),
    curves: &[Curve<'_>],
    markers: &[(f64, f64)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let all = curves.iter().flat_map(|c| c.points.iter()).chain(markers);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 >= x1 {
        return Err(anyhow!("nothing to plot"));
    }
    let pad = 0.05 * (y1 - y0).max(1e-9);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .draw()
        .map_err(plot_err)?;
    let colors = [BLACK, BLUE, RED, GREEN];
    for (i, c) in curves.iter().enumerate() {
        let color = colors[i % colors.len()];
        chart
            .draw_series(LineSeries::new(
                c.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(c.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    if !markers.is_empty() {
        chart
            .draw_series(markers.iter().map(|&p| Circle::new(p, 5, RED.filled())))
            .map_err(plot_err)?
            .label("folds")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, RED.filled()));
    }
    legend(&mut chart)?;
    Ok(())
}

#[cfg(test)]
mod thinning_tests {
    use super::*;

    #[test]
    fn a_thinned_line_has_at_most_its_bound_keeps_both_ends_and_short_lines_whole() {
        let short: Vec<u32> = (0..10).collect();
        assert_eq!(thinned(&short, 10), short);
        for n in [11usize, 1_000, 2_001, 10_000, 1_000_003] {
            let all: Vec<usize> = (0..n).collect();
            for max in [2usize, 3, 100, MAX_LINE_POINTS] {
                let t = thinned(&all, max);
                assert!(t.len() <= max, "{n} by {max}: {}", t.len());
                assert_eq!((t[0], t[t.len() - 1]), (0, n - 1), "{n} by {max}");
                assert!(t.windows(2).all(|w| w[0] < w[1]));
            }
        }
    }
}
