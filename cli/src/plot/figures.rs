//! The pictures of `hilbench plot`, drawn with the bench's plot set-up
//! ([`hilbench::plot`]: file format by extension, fonts, colours, the title band).

use std::path::Path;

use hilbench::control::identify::StepFit;
use hilbench::plot::{FONT, Figure, LABEL_PX, PALETTE, title_band, write_figure};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// Fig. 2's size in pixels (three panels a row).
pub const FIG2_SIZE: (u32, u32) = (1500, 900);
/// Fig. 3's size in pixels (four panels above each other).
pub const FIG3_SIZE: (u32, u32) = (1100, 1150);
/// Caption size of a panel (px).
const CAPTION_PX: u32 = 17;

/// Draws `figure` to `path` (the format by its extension).
pub fn write(figure: &impl Figure, path: &Path, size: (u32, u32)) -> anyhow::Result<()> {
    write_figure(figure, path, size).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

/// One step of Fig. 2: the fit, the time window around the step and the executed samples on
/// its axis, times from the step's start.
#[derive(Debug, Clone)]
pub struct StepPanel {
    pub fit: StepFit,
    pub window: (f64, f64),
    pub executed: Vec<(f64, f64)>,
}

/// The paper's Fig. 2: commanded and executed velocity, one panel per stepped axis.
#[derive(Debug, Clone)]
pub struct Fig2 {
    pub name: String,
    pub frame: String,
    pub panels: Vec<StepPanel>,
}

/// The paper's Fig. 3: the wrench, the misalignment and the gate against time.
#[derive(Debug, Clone)]
pub struct Fig3 {
    pub name: String,
    pub end_s: f64,
    /// Force x y z (N), torque x y z (N m).
    pub wrench: Vec<(f64, [f64; 6])>,
    /// Misalignment (rad).
    pub misalignment: Vec<(f64, [f64; 1])>,
    pub misalignment_source: &'static str,
    pub gate: Vec<(f64, [f64; 1])>,
    pub contact_s: Option<f64>,
    pub aligned_s: Option<f64>,
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn text<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// A range holding `values` with 10 % to spare (and a unit around a constant).
fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = if hi > lo {
        0.1 * (hi - lo)
    } else {
        lo.abs().max(1.0) * 0.1
    };
    (lo - pad, hi + pad)
}

impl Figure for Fig2 {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let body = title_band(
            &root,
            &format!(
                "Fig. 2: commanded and executed tool velocity, {}",
                self.name
            ),
            &format!(
                "a step on each axis ({} frame); executed = J(q) qdot of the arm's status \
                 reports (100 Hz); dashed: the fitted first-order-plus-dead-time model",
                self.frame
            ),
        )?;
        let cols = self.panels.len().clamp(1, 3);
        let rows = self.panels.len().div_ceil(cols).max(1);
        for (panel, area) in self.panels.iter().zip(body.split_evenly((rows, cols))) {
            step_panel(&area, panel)?;
        }
        Ok(())
    }
}

/// One Fig. 2 panel: the held command, the executed samples and the fitted model.
fn step_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &StepPanel,
) -> Result<(), String> {
    let s = p.fit.step;
    let m = p.fit.fit.model;
    let (scale, unit) = if s.axis.is_linear() {
        (1e3, "mm/s")
    } else {
        (1.0, "rad/s")
    };
    let v = s.value * scale;
    let (lo, hi) = p.window;
    let dur = s.end_s - s.start_s;
    let (y0, y1) = range_of(
        [0.0, v]
            .into_iter()
            .chain(p.executed.iter().map(|e| e.1 * scale)),
    );
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .caption(
            format!(
                "{}: dead time {:.1} ms, time constant {:.1} ms, gain {:.3}",
                s.axis,
                m.dead_time_s * 1e3,
                m.time_constant_s * 1e3,
                m.gain
            ),
            (FONT, CAPTION_PX),
        )
        .x_label_area_size(38)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, y0..y1)
        .map_err(text)?;
    chart
        .configure_mesh()
        .x_desc("time since the step (s)")
        .y_desc(format!("{} ({unit})", s.axis))
        .label_style((FONT, 13))
        .draw()
        .map_err(text)?;
    let [cmd_color, exec_color, _, fit_color, ..] = PALETTE;
    let held = [
        (lo, 0.0),
        (0.0, 0.0),
        (0.0, v),
        (dur, v),
        (dur, 0.0),
        (hi, 0.0),
    ];
    chart
        .draw_series(LineSeries::new(held, cmd_color.stroke_width(2)))
        .map_err(text)?
        .label("commanded")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], cmd_color.stroke_width(2)));
    let input = [(lo, 0.0), (0.0, s.value), (dur, 0.0)];
    let n = ((hi - lo) / 1e-3).ceil() as usize;
    let model: Vec<(f64, f64)> = (0..=n)
        .map(|k| {
            let t = lo + k as f64 * 1e-3;
            (t, m.response(&input, t) * scale)
        })
        .collect();
    chart
        .draw_series(DashedLineSeries::new(
            model,
            6,
            4,
            fit_color.stroke_width(2),
        ))
        .map_err(text)?
        .label("fit")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], fit_color.stroke_width(2)));
    let executed: Vec<(f64, f64)> = p.executed.iter().map(|&(t, y)| (t, y * scale)).collect();
    chart
        .draw_series(LineSeries::new(
            executed.iter().copied(),
            exec_color.stroke_width(1),
        ))
        .map_err(text)?;
    chart
        .draw_series(
            executed
                .iter()
                .map(|&c| Circle::new(c, 3, exec_color.filled())),
        )
        .map_err(text)?
        .label("executed")
        .legend(move |(x, y)| Circle::new((x + 8, y), 3, exec_color.filled()));
    legend(&mut chart)
}

fn legend<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, LABEL_PX))
        .draw()
        .map_err(text)
}

/// One line of a Fig. 3 panel: a name, the points and a colour.
type Line<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);
/// A Fig. 3 panel's lines.
type Lines<'a> = [Line<'a>];

impl Fig3 {
    /// The times marked on every panel.
    fn marks(&self) -> Vec<(String, f64)> {
        let mut marks = Vec::new();
        if let Some(t) = self.contact_s {
            marks.push((format!("contact {t:.3} s"), t));
        }
        if let Some(t) = self.aligned_s {
            marks.push((format!("aligned {t:.3} s"), t));
        }
        marks
    }

    fn wrench_lines(&self, offset: usize, names: [&'static str; 3]) -> Vec<Line<'static>> {
        (0..3)
            .map(|i| {
                let points = self
                    .wrench
                    .iter()
                    .map(|(t, w)| (*t, w[offset + i]))
                    .collect();
                (names[i], points, PALETTE[i])
            })
            .collect()
    }
}

impl Figure for Fig3 {
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let when = |what: &str, t: Option<f64>| {
            t.map_or(format!("no {what} event"), |t| {
                format!("{what} at {t:.3} s")
            })
        };
        let body = title_band(
            &root,
            &format!(
                "Fig. 3: force and torque during contact and alignment, {}",
                self.name
            ),
            &format!(
                "measured wrench (sensor frame, environment on tool); misalignment from {}; {}, {} (from /events)",
                self.misalignment_source,
                when("contact", self.contact_s),
                when("aligned", self.aligned_s)
            ),
        )?;
        let areas = body.split_evenly((4, 1));
        let marks = self.marks();
        let forces = self.wrench_lines(0, ["F_x", "F_y", "F_z"]);
        let torques = self.wrench_lines(3, ["tau_x", "tau_y", "tau_z"]);
        let misalignment = [(
            "misalignment",
            self.misalignment
                .iter()
                .map(|(t, m)| (*t, m[0].to_degrees()))
                .collect(),
            PALETTE[4],
        )];
        let gate = [(
            "gate",
            self.gate
                .iter()
                .map(|(t, g)| (*t, g[0]))
                .collect::<Vec<_>>(),
            PALETTE[5],
        )];
        let gate_caption = if self.gate.is_empty() {
            "gate (no /policy/terms in the recording)"
        } else {
            "gate 1 - alpha tanh(|F_y| / F_s)"
        };
        let panels = [
            TimePanel {
                caption: "measured force",
                y_desc: "force (N)",
                lines: &forces,
                y_range: None,
            },
            TimePanel {
                caption: "measured torque",
                y_desc: "torque (N m)",
                lines: &torques,
                y_range: None,
            },
            TimePanel {
                caption: "misalignment of the tool axis from the surface normal",
                y_desc: "misalignment (deg)",
                lines: &misalignment,
                y_range: None,
            },
            TimePanel {
                caption: gate_caption,
                y_desc: "gate (-)",
                lines: &gate,
                // The gate lies in [0, 1].
                y_range: Some((-0.05, 1.05)),
            },
        ];
        let last = panels.len() - 1;
        for (k, (panel, area)) in panels.iter().zip(&areas).enumerate() {
            panel.draw(area, (0.0, self.end_s.max(1e-3)), &marks, k == last)?;
        }
        Ok(())
    }
}

/// One Fig. 3 panel: lines against time.
struct TimePanel<'a> {
    caption: &'a str,
    y_desc: &'a str,
    lines: &'a Lines<'a>,
    /// The y range, when not the lines' own.
    y_range: Option<(f64, f64)>,
}

impl TimePanel<'_> {
    /// Draws the lines over `(t0, t1)` with the `marks` as dashed verticals, the time axis
    /// named when `bottom`.
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        (t0, t1): (f64, f64),
        marks: &[(String, f64)],
        bottom: bool,
    ) -> Result<(), String> {
        let (y0, y1) = self.y_range.unwrap_or_else(|| {
            range_of(
                self.lines
                    .iter()
                    .flat_map(|(_, p, _)| p.iter().map(|q| q.1)),
            )
        });
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .caption(self.caption, (FONT, CAPTION_PX))
            .x_label_area_size(if bottom { 38 } else { 22 })
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(text)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(self.y_desc).label_style((FONT, 13));
        if bottom {
            mesh.x_desc("time (s)");
        }
        mesh.draw().map_err(text)?;
        for (name, points, color) in self.lines {
            let color = *color;
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(1),
                ))
                .map_err(text)?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2))
                });
        }
        for (k, (label, t)) in marks.iter().enumerate() {
            let color = if k == 0 { BLACK } else { PALETTE[7] };
            chart
                .draw_series(DashedLineSeries::new(
                    [(*t, y0), (*t, y1)],
                    5,
                    4,
                    color.stroke_width(1),
                ))
                .map_err(text)?
                .label(label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], color.stroke_width(1))
                });
        }
        legend(&mut chart)
    }
}
