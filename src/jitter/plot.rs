//! A picture of a [`Report`]: log-log histograms of the wake-up latency and of the
//! per-tick execution time, with the wake-up percentiles marked. Drawn with the bench's one
//! plot set-up ([`crate::plot`]).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::jitter::Error;
use crate::jitter::HistogramBucket;
use crate::jitter::Report;
use crate::plot::{FONT, Figure, LABEL_PX, PALETTE, title_band, write_figure};

/// Picture size in pixels.
const SIZE: (u32, u32) = (1100, 650);

/// Draw `report` to `path`: SVG when the name ends in `.svg`, PNG when it ends in `.png`.
///
/// X is the latency or execution time in microseconds and Y the number of ticks per bucket,
/// both logarithmic (the buckets are 20 per decade, so bars have equal widths). Vertical lines
/// mark the wake-up latency's p50, p99, p99.9 and maximum. Text needs the system's fonts
/// (fontconfig and a TrueType font such as DejaVu).
pub fn write_plot(report: &Report, path: &Path) -> Result<(), Error> {
    write_figure(&Histograms(report), path, SIZE).map_err(|reason| Error::Output {
        path: path.display().to_string(),
        reason,
    })
}

/// The picture of a report.
struct Histograms<'a>(&'a Report);

impl Figure for Histograms<'_> {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        draw(root, self.0)
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// The axes' ranges: microseconds on x, ticks per bucket on y, both logarithmic.
#[derive(Debug, Clone, Copy)]
struct Ranges {
    x_lo: f64,
    x_hi: f64,
    y_lo: f64,
    y_hi: f64,
}

impl Ranges {
    /// Ranges that hold every non-empty bucket of both histograms and the maximum latency.
    fn of(report: &Report) -> Self {
        let all: Vec<&HistogramBucket> = report
            .histogram
            .iter()
            .chain(&report.exec_histogram)
            .filter(|b| b.count > 0)
            .collect();
        let x_lo = all
            .iter()
            .map(|b| us(b.lower_ns.max(10)))
            .fold(f64::INFINITY, f64::min)
            .min(1.0);
        let x_hi = all
            .iter()
            .map(|b| us(b.upper_ns.min(1_000_000_000)))
            .fold(1.0f64, f64::max)
            .max(us(report.wake_latency.max_ns) * 1.5);
        let y_hi = all.iter().map(|b| b.count).max().unwrap_or(1) as f64 * 3.0;
        Ranges {
            x_lo,
            x_hi,
            y_lo: 0.5,
            y_hi,
        }
    }
}

/// The title (period, ticks, wait mode, load, tasks) and the subtitle (the set-up granted).
fn titles(report: &Report) -> (String, String) {
    let o = &report.options;
    let s = &report.setup;
    let title = format!(
        "hilbench jitter: {} period, {} ticks, {} wait, load {}, tasks {}",
        crate::jitter::format_duration(o.period),
        report.ticks,
        o.mode,
        o.load,
        o.tasks,
    );
    let subtitle = format!(
        "{} {} on CPU {}, mlockall {}, cpu_dma_latency {}{}",
        s.policy,
        s.priority,
        s.cpu.map_or("any".into(), |c| c.to_string()),
        if s.mlocked { "yes" } else { "no" },
        if s.dma_latency_held {
            "held"
        } else {
            "not held"
        },
        if report.degraded {
            "  [DEGRADED SET-UP]"
        } else {
            ""
        },
    );
    (title, subtitle)
}

/// A chart on microseconds against ticks per bucket, both logarithmic.
type LogChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<LogCoord<f64>, LogCoord<f64>>>;

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, report: &Report) -> Result<(), String> {
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    let r = Ranges::of(report);
    let (title, subtitle) = titles(report);
    let body = title_band(&root, &title, &subtitle)?;

    let mut chart = ChartBuilder::on(&body)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((r.x_lo..r.x_hi).log_scale(), (r.y_lo..r.y_hi).log_scale())
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("microseconds")
        .y_desc("ticks per bucket")
        .x_label_formatter(&|v| format!("{v}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(e)?;
    draw_histograms(&mut chart, report, r).map_err(e)?;
    draw_marks(&mut chart, report, r).map_err(e)?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, LABEL_PX))
        .draw()
        .map_err(e)?;
    Ok(())
}

/// The two histograms as translucent bars, with their legend entries.
fn draw_histograms<DB: DrawingBackend>(
    chart: &mut LogChart<'_, DB>,
    report: &Report,
    r: Ranges,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let bars = |buckets: &[HistogramBucket], color: RGBColor| {
        buckets
            .iter()
            .filter(|b| b.count > 0)
            .map(|b| {
                let lo = us(b.lower_ns).max(r.x_lo);
                let hi = us(b.upper_ns.min(1_000_000_000)).max(lo);
                Rectangle::new(
                    [(lo, r.y_lo), (hi, b.count as f64)],
                    color.mix(0.55).filled(),
                )
            })
            .collect::<Vec<_>>()
    };
    let [wake_color, exec_color, ..] = PALETTE;
    chart
        .draw_series(bars(&report.histogram, wake_color))?
        .label("wake-up latency")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], wake_color.filled()));
    chart
        .draw_series(bars(&report.exec_histogram, exec_color))?
        .label("execution time per tick")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], exec_color.filled()));
    Ok(())
}

/// Vertical lines at the wake-up latency's p50, p99, p99.9 and maximum (none without ticks).
fn draw_marks<DB: DrawingBackend>(
    chart: &mut LogChart<'_, DB>,
    report: &Report,
    r: Ranges,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let w = &report.wake_latency;
    if w.count == 0 {
        return Ok(());
    }
    let marks = [
        ("p50", w.p50_ns, PALETTE[2]),
        ("p99", w.p99_ns, PALETTE[4]),
        ("p99.9", w.p999_ns, PALETTE[5]),
        ("max", w.max_ns, PALETTE[3]),
    ];
    for (name, ns, color) in marks {
        let x = us(ns).clamp(r.x_lo, r.x_hi);
        chart
            .draw_series(LineSeries::new(
                [(x, r.y_lo), (x, r.y_hi)],
                color.stroke_width(2),
            ))?
            .label(format!("{name} {:.1} us", us(ns)))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 14, y)], color.stroke_width(2)));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jitter::Options;
    use crate::runtime::clock::RtReport;
    use crate::runtime::clock::SchedPolicy;
    use crate::runtime::exec::Percentiles;

    fn report() -> Report {
        let b = |lower_ns, upper_ns, count| HistogramBucket {
            lower_ns,
            upper_ns,
            count,
        };
        let p = Percentiles {
            count: 1000,
            min_ns: 12_000,
            p50_ns: 20_000,
            p90_ns: 25_000,
            p99_ns: 50_000,
            p999_ns: 400_000,
            max_ns: 4_500_000,
        };
        Report {
            options: Options::default(),
            setup: RtReport {
                policy: SchedPolicy::Fifo,
                priority: 80,
                cpu: Some(1),
                mlocked: true,
                dma_latency_held: true,
                timer_slack_ns: 0,
                warnings: vec![],
            },
            degraded: false,
            warnings: vec![],
            hog: None,
            ticks: 1000,
            overruns: 1,
            max_consecutive_overruns: 1,
            stopped_early: false,
            wall_s: 1.0,
            wake_latency: p,
            wake_latency_mean_ns: 21_000.0,
            wake_latency_over_1ms: 1,
            catch_up_ticks: 0,
            wake_latency_no_catch_up: p,
            exec: p,
            exec_mean_ns: 100.0,
            tasks: vec![],
            histogram: vec![
                b(17_783, 19_953, 400),
                b(19_953, 22_387, 598),
                b(3_981_072, 4_466_836, 2),
            ],
            exec_histogram: vec![b(89, 100, 999), b(100, 112, 0), b(112, 126, 1)],
            worst_ticks: vec![],
        }
    }

    #[test]
    fn svg_and_png_plots_are_written_with_their_labels() {
        let dir = std::env::temp_dir().join(format!("hilbench-jitterplot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let svg = dir.join("j.svg");
        write_plot(&report(), &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg"), "{}", &text[..40.min(text.len())]);
        assert!(text.contains("p99.9 400.0 us") && text.contains("wake-up latency"));
        let png = dir.join("j.png");
        write_plot(&report(), &png).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");
        let err = write_plot(&report(), &dir.join("j.pdf")).unwrap_err();
        assert!(err.to_string().contains(".svg or .png"), "{err}");
        // A report read back from its JSON (`hilbench plot` does that) draws the same.
        let json = serde_json::to_string(&report()).unwrap();
        let back: Report = serde_json::from_str(&json).unwrap();
        assert_eq!(back.histogram, report().histogram);
        write_plot(&back, &svg).unwrap();
        assert_eq!(std::fs::read_to_string(&svg).unwrap(), text);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
