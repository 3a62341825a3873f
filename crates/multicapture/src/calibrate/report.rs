//! The calibration's HTML page: the numbers with their standard errors, the
//! notes, and the photon-transfer plot (EMVA 1288's variance against mean
//! signal) as inline SVG drawn with plotters' SVG backend (its text is SVG
//! `<text>`, rendered by the browser: no font is needed to draw it).

use std::fmt::Write;

use plotters::prelude::*;

use super::Calibration;
use super::ptc::Statistic;
use crate::report::escape;

/// The colour of each statistic's points and line.
fn color(st: Statistic) -> RGBColor {
    match st {
        Statistic::Adjacent => RGBColor(31, 119, 180),
        Statistic::Lag2 => RGBColor(214, 39, 40),
        Statistic::Frames => RGBColor(44, 160, 44),
    }
}

fn label(st: Statistic) -> &'static str {
    match st {
        Statistic::Adjacent => "(d[k+1] - d[k])^2: 2 mu/K + 6 r",
        Statistic::Lag2 => "(d[k+2] - d[k])^2: 2 mu/K + 4 r",
        Statistic::Frames => "(F[k+1] - F[k])^2: 2 mu/K + 2 r",
    }
}

/// The photon-transfer plot: each statistic's binned means with their
/// standard errors (bars of 2 se) and the fitted line.
pub fn ptc_svg(cal: &Calibration) -> String {
    let mut svg = String::new();
    // A plotting error leaves a plot out, never the page.
    if draw(cal, &mut svg).is_err() {
        svg.clear();
    }
    svg
}

fn draw<'a>(cal: &Calibration, svg: &'a mut String) -> Result<(), Box<dyn std::error::Error + 'a>> {
    let fit = &cal.fit;
    let unit = match fit.units {
        crate::Units::Dv => "DV",
        crate::Units::Electrons => "e-",
    };
    let (mut x1, mut y1) = (0.0f64, 0.0f64);
    for p in &fit.points {
        x1 = x1.max(p.mean_u);
        y1 = y1.max(p.value_u2 + 2.0 * p.se_u2);
    }
    let (x1, y1) = (x1.max(1e-9) * 1.05, y1.max(1e-9) * 1.1);
    let x0 = fit.points.iter().map(|p| p.mean_u).fold(0.0f64, f64::min);
    let root = SVGBackend::with_string(svg, (760, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Photon transfer", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(x0..x1, 0.0..y1)?;
    chart
        .configure_mesh()
        .x_desc(format!("mean charge per capture mu ({unit})"))
        .y_desc(format!("mean squared difference ({unit}^2)"))
        .draw()?;
    for st in [Statistic::Adjacent, Statistic::Lag2, Statistic::Frames] {
        let pts: Vec<_> = cal.points_of(st).collect();
        if pts.is_empty() {
            continue;
        }
        let c = color(st);
        chart
            .draw_series(
                pts.iter()
                    .map(|p| Circle::new((p.mean_u, p.value_u2), 3, c.filled())),
            )?
            .label(label(st))
            .legend(move |(x, y)| Circle::new((x, y), 3, c.filled()));
        chart.draw_series(pts.iter().map(|p| {
            PathElement::new(
                vec![
                    (p.mean_u, p.value_u2 - 2.0 * p.se_u2),
                    (p.mean_u, p.value_u2 + 2.0 * p.se_u2),
                ],
                c,
            )
        }))?;
        let line = |x: f64| 2.0 * fit.inverse_gain * x + st.read_coef() * fit.read_var_u2;
        chart.draw_series(LineSeries::new(vec![(x0, line(x0)), (x1, line(x1))], c))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// One value with its standard error for the table (`-` when `None`).
fn cell(v: Option<f64>, se: Option<f64>) -> String {
    match (v, se) {
        (Some(v), Some(se)) => format!("{v:.4} &plusmn; {se:.2e}"),
        (Some(v), None) => format!("{v:.4}"),
        _ => "&ndash; (cannot tell)".to_string(),
    }
}

/// The HTML page of a calibration of `stacks` (names for the page).
pub fn html(cal: &Calibration, stacks: &[String]) -> String {
    let s = &cal.summary;
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>multicapture calibration</title>\
         <style>body{{font-family:sans-serif;max-width:900px;margin:2em auto}}\
         td,th{{padding:2px 10px;text-align:right}}th{{text-align:left}}</style></head><body>\n\
         <h1>Sensor calibration</h1>\n<p>Stacks: {}</p>\n<table>\n\
         <tr><th>gain_e_per_dv</th><td>{}</td></tr>\n\
         <tr><th>read_noise_e</th><td>{}</td></tr>\n\
         <tr><th>dark_current_e_per_s</th><td>{}</td></tr>\n\
         <tr><th>full_well_e</th><td>{}</td></tr>\n</table>\n",
        escape(&stacks.join(", ")),
        cell(s.gain_e_per_dv, s.gain_e_per_dv_se),
        cell(s.read_noise_e, s.read_noise_e_se),
        cell(s.dark_current_e_per_s, s.dark_current_e_per_s_se),
        cell(s.full_well_e, s.full_well_e_se),
    );
    let _ = write!(h, "<p>Method: {}.</p>\n<ul>\n", escape(&s.method));
    for n in &cal.notes {
        let _ = writeln!(h, "<li>{}</li>", escape(n));
    }
    let fit = &cal.fit;
    let _ = write!(
        h,
        "</ul>\n<p>Fit: 1/K = {:.5e} &plusmn; {:.1e}, r = {:.5} &plusmn; {:.1e} (stored units; \
         quantizer step {}), chi-square {:.1} on {} degrees of freedom, {} pixels.</p>\n{}\n",
        fit.inverse_gain,
        fit.cov[0][0].sqrt(),
        fit.read_var_u2,
        fit.cov[1][1].sqrt(),
        fit.step_u,
        fit.chi2,
        fit.dof,
        fit.pixels,
        ptc_svg(cal)
    );
    h.push_str(
        "<table>\n<tr><th>statistic</th><th>mean mu</th><th>value</th><th>se</th><th>terms</th><th>trimmed</th></tr>\n",
    );
    for p in &fit.points {
        let _ = writeln!(
            h,
            "<tr><th>{:?}</th><td>{:.3}</td><td>{:.4}</td><td>{:.2e}</td><td>{}</td><td>{}</td></tr>",
            p.statistic, p.mean_u, p.value_u2, p.se_u2, p.terms, p.trimmed
        );
    }
    h.push_str("</table>\n</body></html>\n");
    h
}
