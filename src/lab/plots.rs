//! PNG plots at the end of a run (plotters, bitmap backend), drawn from a
//! [`PlotData`] gathered in bounded memory while the run went:
//! - `estimates.png`: R̂ over motor time with the injected and the diagnosed
//!   class (the paper's Fig. 9), downsampled: the mean R̂ of each point of
//!   the series, and the band of its min and max once points merge records;
//! - `classes.png`: R̂ against K̂_E per true class (a sample of the settled
//!   estimates of each), and the model's densities on R (Fig. 8);
//! - `latency.png`: the latency percentile distribution per stage.
//!
//! Text needs a TrueType font; DejaVu Sans is looked for where Debian puts
//! it (or `FDI_PLOT_FONT`). Without one, no plot is drawn and the caller is told.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::stream::{Bucket, PlotData};
use super::timeline::Record;
use crate::latency::{E2E, Latency, STAGES};

/// Table 4 of the paper on R: mean (Ω) and variance (Ω²) per class.
use shared::paper::TABLE4_R as TABLE_4;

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

/// Draws the three plots of `data` and `latency` into `dir`; returns the
/// files written. The memory it takes is that of `data`, whatever the run's length.
pub fn draw_all_stream(
    dir: &Path,
    data: &PlotData,
    latency: &Latency,
) -> Result<Vec<PathBuf>, String> {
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
            "estimates.png" => estimates(&path, data),
            "classes.png" => classes(&path, data),
            _ => percentiles(&path, latency),
        }
        .map_err(|e| format!("{name}: {e}"))?;
        out.push(path);
    }
    Ok(out)
}

/// [`draw_all_stream`] of the [`PlotData`] of `records`.
pub fn draw_all(dir: &Path, records: &[Record], latency: &Latency) -> Result<Vec<PathBuf>, String> {
    draw_all_stream(dir, &PlotData::from_records(records), latency)
}

fn class_y(c: i32) -> f64 {
    if c < 0 { -0.5 } else { f64::from(c) }
}

fn estimates(path: &Path, data: &PlotData) -> PlotResult {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(520);
    let t_max = data.t_max();
    let (lo, hi) = data.r_range().map_or((2.0, 3.3), |(a, b)| (a.min(2.0), b.max(3.3)));
    let mut c = ChartBuilder::on(&top)
        .caption("Estimated resistance R̂ (RLS, λ = 0.9999)", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, (lo - 0.05)..(hi + 0.05))?;
    c.configure_mesh().x_desc("motor time [s]").y_desc("R̂ [Ω]").draw()?;
    // The spread of R̂ within each point of the series, as a light band.
    let with_r: Vec<_> = data.series().filter(|b| b.r_count > 0).collect();
    if data.bucket_width() > 1 && !with_r.is_empty() {
        let band: Vec<(f64, f64)> = with_r
            .iter()
            .map(|b| (b.t_mid_s(), b.r_max))
            .chain(with_r.iter().rev().map(|b| (b.t_mid_s(), b.r_min)))
            .collect();
        c.draw_series(std::iter::once(Polygon::new(band, BLACK.mix(0.15).filled())))?
            .label("R̂ min – max")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], BLACK.mix(0.15).filled())
            });
    }
    for (k, (m, _)) in TABLE_4.iter().enumerate() {
        c.draw_series(LineSeries::new([(0.0, *m), (t_max, *m)], CLASS_COLORS[k].mix(0.4)))?
            .label(format!("Table 4 mean, class {k}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], CLASS_COLORS[k]));
    }
    c.draw_series(LineSeries::new(
        with_r.iter().filter_map(|b| b.r_mean().map(|r| (b.t_mid_s(), r))),
        BLACK.stroke_width(2),
    ))?
    .label(if data.bucket_width() > 1 { "R̂ (mean)" } else { "R̂" })
    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;

    let mut c = ChartBuilder::on(&bottom)
        .caption("Injected (grey) and diagnosed (red) fault class", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, -1.0..4.5)?;
    c.configure_mesh().x_desc("motor time [s]").y_desc("class (−0.5: none/unknown)").draw()?;
    // Each point of the series spans its time with the class of its last record.
    let steps = |class: fn(&Bucket) -> i32| {
        data.series().flat_map(move |b| {
            let y = class_y(class(b));
            [(b.t_first_s, y), (b.t_last_s, y)]
        })
    };
    c.draw_series(LineSeries::new(
        steps(|b| b.true_class),
        RGBColor(150, 150, 150).stroke_width(6),
    ))?;
    c.draw_series(LineSeries::new(steps(|b| b.reported), RED.stroke_width(2)))?;
    root.present()?;
    Ok(())
}

fn gaussian(x: f64, m: f64, v: f64) -> f64 {
    (-(x - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
}

fn classes(path: &Path, data: &PlotData) -> PlotResult {
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(600);
    // Estimates after the start-up, and settled: 250 s after a class change
    // (a sample of them per class; the ranges are of all of them).
    let (rlo, rhi) = data.settled_r_range().map_or((2.0, 3.3), |(a, b)| (a.min(2.0), b.max(3.3)));
    let (klo, khi) = match data.settled_ke_range() {
        Some((a, b)) if a < b => (a, b),
        _ => (0.028, 0.031),
    };
    let mut c = ChartBuilder::on(&left)
        .caption("Settled estimates per true class", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(80)
        .build_cartesian_2d(rlo - 0.02..rhi + 0.02, klo - 1e-4..khi + 1e-4)?;
    c.configure_mesh().x_desc("R̂ [Ω]").y_desc("K̂_E [V/rpm]").draw()?;
    c.draw_series(data.all_settled().map(|s| {
        Circle::new(
            (s.r_ohm, s.ke_v_per_rpm),
            2,
            CLASS_COLORS[(s.true_class as usize).min(5)].filled(),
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
    let floor_ms = shared::protocol::FRAME_WIRE_NS as f64 / 1e6;
    c.draw_series(LineSeries::new([(0.0, floor_ms), (4.0, floor_ms)], BLUE.mix(0.4)))?
        .label(format!("wire floor: {floor_ms:.3} ms"))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(k: u64) -> Record {
        let t = k as f64 * 0.02;
        let truth = [0, 1, 2, 3, 4][((t / 400.0) as usize) % 5];
        let wobble = (k as f64 * 0.37).sin();
        Record {
            seq: k,
            motor_time_s: t,
            true_class: truth,
            reported: if t % 400.0 < 30.0 { shared::CLASS_NONE } else { truth },
            instant: truth,
            r_ohm: TABLE_4[truth as usize].0 + 0.02 * wobble,
            ke_v_per_rpm: 0.0295 + 2e-4 * wobble,
            e2e_ns: 6_000_000,
        }
    }

    fn check_pngs(files: &[PathBuf]) {
        assert_eq!(files.len(), 3);
        for f in files {
            let bytes = std::fs::read(f).expect("plot written");
            assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", f.display());
        }
    }

    #[test]
    fn draws_the_three_plots_from_a_stream_and_from_records() {
        if font_file().is_none() {
            eprintln!(
                "no TrueType font (fonts-dejavu-core, or FDI_PLOT_FONT): drawing not checked"
            );
            assert!(
                draw_all_stream(&std::env::temp_dir(), &PlotData::new(), &Latency::new(1)).is_err()
            );
            return;
        }
        let dir = std::env::temp_dir().join(format!("fdi-plots-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut latency = Latency::new(20_000_000);
        let mut data = PlotData::new();
        let mut records = Vec::new();
        for k in 0..120_000 {
            let r = rec(k);
            data.push(&r);
            if k < 10_000 {
                records.push(r);
            }
            latency.record(&[
                shared::protocol::FRAME_WIRE_NS,
                70_000,
                50_000,
                40_000,
                50_000,
                30_000,
                6_000_000 + k,
                20_000,
            ]);
        }
        assert!(data.bucket_width() > 1);
        let files = draw_all_stream(&dir, &data, &latency).expect("drawn");
        check_pngs(&files);
        // The old entry point, from the records (bucket width 1: no band).
        let old = dir.join("records");
        std::fs::create_dir_all(&old).unwrap();
        check_pngs(&draw_all(&old, &records, &latency).expect("drawn"));
        // An empty run is drawn too.
        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        check_pngs(&draw_all_stream(&empty, &PlotData::new(), &Latency::new(1)).expect("drawn"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
