//! PNG plots at the end of a run (plotters, bitmap backend):
//! - `estimates.png`: R̂ over motor time with the injected and the diagnosed
//!   class (the paper's Fig. 9);
//! - `classes.png`: R̂ against K̂_E per true class, and the model's densities
//!   on R (Fig. 8);
//! - `latency.png`: the latency percentile distribution per stage.
//!
//! Text needs a TrueType font; DejaVu Sans is looked for where Debian puts
//! it (or `FDI_PLOT_FONT`). Without one, no plot is drawn and the caller is told.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::latency::{E2E, Latency, STAGES};
use crate::report::Record;

/// Table 4 of the paper on R: mean (Ω) and variance (Ω²) per class.
const TABLE_4: [(f64, f64); 5] = [
    (2.1819, 8.6493e-4),
    (2.3264, 6.4188e-4),
    (2.4658, 1.3e-3),
    (2.5920, 6.0077e-4),
    (3.1124, 2.6e-3),
];

const CLASS_COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(120, 120, 120),
];

fn font_file() -> Option<PathBuf> {
    let mut c: Vec<PathBuf> =
        std::env::var_os("FDI_PLOT_FONT").map(PathBuf::from).into_iter().collect();
    c.push("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    c.push("/usr/share/fonts/TTF/DejaVuSans.ttf".into());
    c.into_iter().find(|p| p.exists())
}

/// Registers the font once; false if none is found.
fn setup_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        let Some(path) = font_file() else { return false };
        let Ok(bytes) = std::fs::read(path) else { return false };
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
    })
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// Draws the three plots into `dir`; returns the files written.
pub fn draw_all(dir: &Path, records: &[Record], latency: &Latency) -> Result<Vec<PathBuf>, String> {
    if !setup_font() {
        return Err(
            "no TrueType font found (install fonts-dejavu-core or set FDI_PLOT_FONT); no plots"
                .into(),
        );
    }
    let mut out = Vec::new();
    for name in ["estimates.png", "classes.png", "latency.png"] {
        let path = dir.join(name);
        match name {
            "estimates.png" => estimates(&path, records),
            "classes.png" => classes(&path, records),
            _ => percentiles(&path, latency),
        }
        .map_err(|e| format!("{name}: {e}"))?;
        out.push(path);
    }
    Ok(out)
}

fn class_y(c: i32) -> f64 {
    if c < 0 { -0.5 } else { f64::from(c) }
}

fn estimates(path: &Path, records: &[Record]) -> PlotResult {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(520);
    let t_max = records.iter().map(|r| r.motor_time_s).fold(1.0, f64::max);
    let (lo, hi) = records
        .iter()
        .filter(|r| r.motor_time_s > 5.0 && r.r_ohm.is_finite())
        .fold((2.0f64, 3.3f64), |(a, b), r| (a.min(r.r_ohm), b.max(r.r_ohm)));
    let mut c = ChartBuilder::on(&top)
        .caption("Estimated resistance R̂ (RLS, λ = 0.9999)", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, (lo - 0.05)..(hi + 0.05))?;
    c.configure_mesh().x_desc("motor time [s]").y_desc("R̂ [Ω]").draw()?;
    for (k, (m, _)) in TABLE_4.iter().enumerate() {
        c.draw_series(LineSeries::new([(0.0, *m), (t_max, *m)], CLASS_COLORS[k].mix(0.4)))?
            .label(format!("Table 4 mean, class {k}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], CLASS_COLORS[k]));
    }
    let step = (records.len() / 4000).max(1);
    c.draw_series(LineSeries::new(
        records
            .iter()
            .step_by(step)
            .filter(|r| r.motor_time_s > 1.0)
            .map(|r| (r.motor_time_s, r.r_ohm)),
        BLACK.stroke_width(2),
    ))?
    .label("R̂")
    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;

    let mut c = ChartBuilder::on(&bottom)
        .caption("Injected (grey) and diagnosed (red) fault class", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, -1.0..4.5)?;
    c.configure_mesh().x_desc("motor time [s]").y_desc("class (−0.5: none/unknown)").draw()?;
    c.draw_series(LineSeries::new(
        records.iter().step_by(step).map(|r| (r.motor_time_s, class_y(r.true_class))),
        RGBColor(150, 150, 150).stroke_width(6),
    ))?;
    c.draw_series(LineSeries::new(
        records.iter().step_by(step).map(|r| (r.motor_time_s, class_y(r.reported))),
        RED.stroke_width(2),
    ))?;
    root.present()?;
    Ok(())
}

fn gaussian(x: f64, m: f64, v: f64) -> f64 {
    (-(x - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
}

fn classes(path: &Path, records: &[Record]) -> PlotResult {
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(600);
    // Estimates after the start-up, and settled: 250 s after a class change.
    let mut settled = Vec::new();
    let mut since = 0.0;
    let mut last = i32::MIN;
    for r in records {
        if r.true_class != last {
            last = r.true_class;
            since = r.motor_time_s;
        }
        let need = if since == 0.0 { 60.0 } else { 250.0 };
        if r.true_class >= 0 && r.motor_time_s - since >= need {
            settled.push(r);
        }
    }
    let (rlo, rhi) =
        settled.iter().fold((2.0f64, 3.3f64), |(a, b), r| (a.min(r.r_ohm), b.max(r.r_ohm)));
    let (klo, khi) = settled
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(r.ke_v_per_rpm), b.max(r.ke_v_per_rpm)));
    let (klo, khi) = if klo < khi { (klo, khi) } else { (0.028, 0.031) };
    let mut c = ChartBuilder::on(&left)
        .caption("Settled estimates per true class", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(80)
        .build_cartesian_2d(rlo - 0.02..rhi + 0.02, klo - 1e-4..khi + 1e-4)?;
    c.configure_mesh().x_desc("R̂ [Ω]").y_desc("K̂_E [V/rpm]").draw()?;
    let step = (settled.len() / 5000).max(1);
    c.draw_series(settled.iter().step_by(step).map(|r| {
        Circle::new(
            (r.r_ohm, r.ke_v_per_rpm),
            2,
            CLASS_COLORS[(r.true_class as usize).min(5)].filled(),
        )
    }))?;
    let mut c = ChartBuilder::on(&right)
        .caption("Model densities p(R | class), Table 4", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(2.0..3.35, 0.0..25.0)?;
    c.configure_mesh().x_desc("R [Ω]").y_desc("density").draw()?;
    for (k, (m, v)) in TABLE_4.iter().enumerate() {
        c.draw_series(LineSeries::new(
            (0..=540).map(|i| 2.0 + f64::from(i) * 0.0025).map(|x| (x, gaussian(x, *m, *v))),
            CLASS_COLORS[k].stroke_width(2),
        ))?
        .label(format!("class {k}"))
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], CLASS_COLORS[k]));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

fn percentiles(path: &Path, latency: &Latency) -> PlotResult {
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    // x: the "nines" of the percentile, log10(1 / (1 − p)), as HdrHistogram plots it.
    let qs: Vec<f64> = (0..=400).map(|i| 1.0 - 10f64.powf(-f64::from(i) / 100.0)).collect();
    let y_max = latency.total[E2E].max().max(1) as f64 / 1e6 * 1.1;
    let mut c = ChartBuilder::on(&root)
        .caption("Latency by percentile", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..4.0, 0.0..y_max.max(25.0))?;
    c.configure_mesh()
        .x_desc("percentile (0 = p0, 1 = p90, 2 = p99, 3 = p99.9, 4 = p99.99)")
        .y_desc("latency [ms]")
        .draw()?;
    c.draw_series(LineSeries::new([(0.0, 20.0), (4.0, 20.0)], RED.mix(0.6)))?
        .label("budget: 20 ms")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
    c.draw_series(LineSeries::new([(0.0, 5.729), (4.0, 5.729)], BLUE.mix(0.4)))?
        .label("wire floor: 5.729 ms")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
    for (k, (name, h)) in STAGES.iter().zip(&latency.total).enumerate() {
        if h.is_empty() || !(k == 0 || k == E2E || k == 2 || k == 4) {
            continue;
        }
        let color = if k == E2E { BLACK } else { CLASS_COLORS[k % 6] };
        c.draw_series(LineSeries::new(
            qs.iter().map(|&q| (-(1.0 - q).log10(), h.value_at_quantile(q) as f64 / 1e6)),
            color.stroke_width(2),
        ))?
        .label(*name)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
