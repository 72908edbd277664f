//! `hilbench plot`: the paper's figures from a recording, and the latency histogram from a
//! `hilbench jitter --json` report.
//!
//! - **Fig. 2**, commanded against executed tool velocity, one panel per stepped axis with the
//!   fitted dead time and time constant: from `/cmd/twist` and `/arm/tool_twist` of a recording
//!   whose command holds steps (one axis from zero to a constant value and back, the others
//!   zero), such as `hilbench run step`'s.
//! - **Fig. 3**, force, torque, misalignment and gate against time with the contact and
//!   alignment times marked: from `/ft/measured`, `/truth/contact` (or `/estimate/contact`),
//!   `/policy/terms` and `/events` of a recording in which the tool touched something, such as
//!   `hilbench run bottle`'s.
//! - **The latency histogram** of a jitter report (the picture `hilbench jitter --plot` draws).
//!
//! A recording is read once, as a stream (the `mcap` crate's incremental reader): memory
//! holds the command's changes, the executed twist (100 Hz) and at most [`MAX_POINTS`]
//! points of each Fig. 3 series (longer series are thinned evenly), never the file. A figure
//! whose topics are missing is skipped with the reason; only a file from which no figure can
//! be drawn is an error.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hilbench::control::identify::{FitBounds, StepFit, find_steps, fit_steps};
use hilbench::control::open_loop::Axis;
use hilbench::plot::Format;
use serde_json::Value;

use crate::output::{errln, escape_controls};

mod figures;

/// Most points kept of one Fig. 3 series: more than a picture's width can show.
pub const MAX_POINTS: usize = 16_384;

#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A recording (`.mcap`, from `run` or `control`) or a `hilbench jitter --json` report.
    file: PathBuf,
    /// Folder for the pictures (default: the file's folder); created when missing.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Picture format.
    #[arg(long, default_value = "png", value_name = "png|svg")]
    format: Format,
}

/// What [`plot_file`] did: the pictures written, and the figures skipped with the reason.
#[derive(Debug, Default)]
pub struct Plotted {
    pub written: Vec<PathBuf>,
    pub skipped: Vec<(&'static str, String)>,
}

pub fn plot(args: &PlotArgs) -> anyhow::Result<u8> {
    let dir = args.out.clone().unwrap_or_else(|| folder_of(&args.file));
    let done = plot_file(&args.file, &dir, args.format)?;
    say(&done, false);
    Ok(0)
}

/// Prints the pictures written (standard output, or standard error when it carries JSON) and
/// the figures skipped (standard error).
pub fn say(done: &Plotted, json: bool) {
    for (figure, why) in &done.skipped {
        errln!("hilbench plot: {figure} skipped: {why}");
    }
    for p in &done.written {
        crate::output::human(
            json,
            format_args!("wrote {}\n", escape_controls(&p.display().to_string())),
        );
    }
}

/// The folder a file is in (`.` for a bare name).
pub fn folder_of(file: &Path) -> PathBuf {
    match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Draws every figure `file` allows into `dir` as `<stem>-fig2`, `<stem>-fig3` or
/// `<stem>-latency` with `format`'s extension. An error when the file cannot be read, is
/// neither a recording nor a jitter report, or allows no figure at all.
pub fn plot_file(file: &Path, dir: &Path, format: Format) -> anyhow::Result<Plotted> {
    let shown = escape_controls(&file.display().to_string());
    let mut f = File::open(file).with_context(|| format!("{shown}: cannot open"))?;
    let mut head = [0u8; 8];
    let n = read_head(&mut f, &mut head).with_context(|| format!("{shown}: cannot read"))?;
    drop(f);
    let stem = file
        .file_stem()
        .map_or("plot".into(), |s| s.to_string_lossy().into_owned());
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    let path = |what: &str| dir.join(format!("{stem}-{what}.{}", format.extension()));
    let mut done = Plotted::default();
    if head[..n] == *mcap::MAGIC {
        let rec = Recording::read(file)
            .with_context(|| format!("{shown}: not a readable MCAP recording"))?;
        if let Some(e) = &rec.read_error {
            errln!(
                "hilbench plot: {shown}: read up to {:.3} s, then: {e} (plotting what was read)",
                rec.end_s
            );
        }
        let name = file
            .file_name()
            .map_or(String::new(), |s| s.to_string_lossy().into_owned());
        match rec.fig2(&name) {
            Ok(fig) => {
                figures::write(&fig, &path("fig2"), figures::FIG2_SIZE)?;
                done.written.push(path("fig2"));
            }
            Err(why) => done.skipped.push(("Fig. 2", why)),
        }
        match rec.fig3(&name) {
            Ok(fig) => {
                figures::write(&fig, &path("fig3"), figures::FIG3_SIZE)?;
                done.written.push(path("fig3"));
            }
            Err(why) => done.skipped.push(("Fig. 3", why)),
        }
    } else if head[..n].iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
        let reader =
            BufReader::new(File::open(file).with_context(|| format!("{shown}: cannot open"))?);
        let report: hilbench::jitter::Report = serde_json::from_reader(reader)
            .with_context(|| format!("{shown}: not a `hilbench jitter --json` report"))?;
        hilbench::jitter::plot::write_plot(&report, &path("latency"))?;
        done.written.push(path("latency"));
    } else {
        bail!(
            "{shown}: neither an MCAP recording (it does not start with the MCAP magic) nor a \
             `hilbench jitter --json` report (it does not start with '{{'); give a .mcap file \
             from `hilbench run` or `control`, or a jitter report"
        );
    }
    if done.written.is_empty() {
        let why: Vec<String> = done
            .skipped
            .iter()
            .map(|(f, w)| format!("{f}: {w}"))
            .collect();
        bail!(
            "{shown}: no figure can be drawn from it ({})",
            why.join("; ")
        );
    }
    Ok(done)
}

/// Reads up to `buf.len()` bytes from the start (fewer only at the end of the file).
fn read_head(f: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match f.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// A series that keeps at most [`MAX_POINTS`] points, evenly spaced in sample count: when it
/// fills, every other point goes and from then on only every second (fourth, ...) sample is
/// kept.
#[derive(Debug, Clone)]
pub struct Thinned<const N: usize> {
    pub points: Vec<(f64, [f64; N])>,
    stride: u64,
    seen: u64,
}

impl<const N: usize> Default for Thinned<N> {
    fn default() -> Self {
        Thinned {
            points: Vec::new(),
            stride: 1,
            seen: 0,
        }
    }
}

impl<const N: usize> Thinned<N> {
    fn push(&mut self, t: f64, v: [f64; N]) {
        if self.seen % self.stride == 0 {
            self.points.push((t, v));
            if self.points.len() >= MAX_POINTS {
                let mut k = 0;
                self.points.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
                self.stride *= 2;
            }
        }
        self.seen += 1;
    }
}

/// Most events kept (contact, alignment and their ends): a run that flickers longer than this
/// keeps its first ones.
const MAX_EVENTS: usize = 100_000;

/// What a recording holds for the figures, read in one pass.
#[derive(Debug, Default)]
pub struct Recording {
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// The command's changes, `(t, [vx vy vz wx wy wz])`.
    pub command: Vec<(f64, [f64; 6])>,
    /// The `frame_id` of the twists.
    pub frame: Option<String>,
    /// Every executed twist.
    pub executed: Vec<(f64, [f64; 6])>,
    /// `/ft/measured`: force x y z (N), torque x y z (N m).
    pub wrench: Thinned<6>,
    /// Misalignment (rad) from `/truth/contact`.
    pub truth: Thinned<1>,
    /// Misalignment (rad) from `/estimate/contact`.
    pub estimate: Thinned<1>,
    /// Whether the contact topic ever said `in_contact`.
    pub touched: bool,
    /// `/policy/terms` gate.
    pub gate: Thinned<1>,
    /// Contact and alignment events, `(t, kind)`.
    pub events: Vec<(f64, String)>,
    /// Latest log time read (s).
    pub end_s: f64,
    /// Why reading stopped before the end, when it did.
    pub read_error: Option<String>,
}

fn vec3(v: &Value) -> Option<[f64; 3]> {
    Some([v["x"].as_f64()?, v["y"].as_f64()?, v["z"].as_f64()?])
}

fn twist(v: &Value) -> Option<[f64; 6]> {
    let [a, b, c] = vec3(&v["linear"])?;
    let [d, e, f] = vec3(&v["angular"])?;
    Some([a, b, c, d, e, f])
}

impl Recording {
    /// Streams `file`'s messages. An error before any message is returned; one after is kept
    /// in [`Recording::read_error`] with what was read up to it (a recording cut short by a
    /// crash plots up to its last complete chunk).
    pub fn read(file: &Path) -> anyhow::Result<Recording> {
        let reader = BufReader::with_capacity(1 << 16, File::open(file)?);
        let mut rec = Recording::default();
        let mut read_any = false;
        for m in mcap::io::MessageReader::new(reader) {
            let m = match m {
                Ok(m) => m,
                Err(e) if read_any => {
                    rec.read_error = Some(e.to_string());
                    break;
                }
                Err(e) => return Err(e.into()),
            };
            read_any = true;
            rec.take(&m.channel.topic, m.log_time, &m.data);
        }
        Ok(rec)
    }

    /// One message.
    fn take(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) {
        *self.topics.entry(topic.to_string()).or_default() += 1;
        let t = log_time_ns as f64 / 1e9;
        self.end_s = self.end_s.max(t);
        let wanted = matches!(
            topic,
            "/cmd/twist"
                | "/arm/tool_twist"
                | "/ft/measured"
                | "/truth/contact"
                | "/estimate/contact"
                | "/policy/terms"
                | "/events"
        );
        if !wanted {
            return;
        }
        let Ok(v) = serde_json::from_slice::<Value>(data) else {
            return;
        };
        match topic {
            "/cmd/twist" => {
                if let Some(x) = twist(&v) {
                    if self.frame.is_none() {
                        self.frame = v["frame_id"].as_str().map(str::to_string);
                    }
                    if self.command.last().is_none_or(|(_, last)| *last != x) {
                        self.command.push((t, x));
                    }
                }
            }
            "/arm/tool_twist" => {
                if let Some(x) = twist(&v) {
                    self.executed.push((t, x));
                }
            }
            "/ft/measured" => {
                if let (Some([a, b, c]), Some([d, e, f])) = (vec3(&v["force"]), vec3(&v["torque"]))
                {
                    self.wrench.push(t, [a, b, c, d, e, f]);
                }
            }
            "/truth/contact" | "/estimate/contact" => {
                self.touched |= v["in_contact"].as_bool() == Some(true);
                if let Some(m) = v["misalignment_rad"].as_f64() {
                    let s = if topic == "/truth/contact" {
                        &mut self.truth
                    } else {
                        &mut self.estimate
                    };
                    s.push(t, [m]);
                }
            }
            "/policy/terms" => {
                if let Some(g) = v["gate"].as_f64() {
                    self.gate.push(t, [g]);
                }
            }
            _ => {
                let kind = v["kind"].as_str().unwrap_or("");
                let kept = ["contact", "contact_lost", "aligned", "misaligned"];
                if kept.contains(&kind) && self.events.len() < MAX_EVENTS {
                    self.events.push((t, kind.to_string()));
                }
            }
        }
    }

    fn has(&self, topic: &str) -> bool {
        self.topics.get(topic).is_some_and(|&n| n > 0)
    }

    /// Fig. 2, or why not.
    pub fn fig2(&self, name: &str) -> Result<figures::Fig2, String> {
        for (topic, what) in [
            ("/cmd/twist", "the commanded twist"),
            (
                "/arm/tool_twist",
                "the executed twist, recorded since this version",
            ),
        ] {
            if !self.has(topic) {
                return Err(format!("the recording has no {topic} ({what})"));
            }
        }
        if find_steps(&self.command).is_empty() {
            return Err(
                "/cmd/twist holds no step (one axis from zero to a constant value and \
                        back, the others zero); record an open-loop run such as `hilbench \
                        run step`"
                    .to_string(),
            );
        }
        let fits = fit_steps(&self.command, &self.executed, &FitBounds::default());
        // The first step of each axis, in axis order.
        let mut panels: Vec<figures::StepPanel> = Vec::new();
        for axis in Axis::ALL {
            if let Some(f) = fits.iter().find(|f| f.step.axis == axis) {
                panels.push(self.panel(f));
            }
        }
        if panels.is_empty() {
            return Err("no step has enough /arm/tool_twist samples to fit".to_string());
        }
        Ok(figures::Fig2 {
            name: name.to_string(),
            frame: self.frame.clone().unwrap_or_else(|| "tool".into()),
            panels,
        })
    }

    fn panel(&self, f: &StepFit) -> figures::StepPanel {
        let s = f.step;
        let lo = s.start_s - 0.1;
        let hi = s.end_s + (s.end_s - s.start_s);
        let executed = self
            .executed
            .iter()
            .filter(|(t, _)| (lo..hi).contains(t))
            .map(|(t, v)| (t - s.start_s, v[s.axis.index()]))
            .collect();
        figures::StepPanel {
            fit: *f,
            window: (lo - s.start_s, hi - s.start_s),
            executed,
        }
    }

    /// Fig. 3, or why not.
    pub fn fig3(&self, name: &str) -> Result<figures::Fig3, String> {
        if !self.has("/ft/measured") {
            return Err("the recording has no /ft/measured (the measured wrench)".to_string());
        }
        let (misalignment, source) = if self.has("/truth/contact") {
            (&self.truth, "/truth/contact")
        } else if self.has("/estimate/contact") {
            (&self.estimate, "/estimate/contact")
        } else {
            return Err(
                "the recording has neither /truth/contact nor /estimate/contact (the \
                 misalignment)"
                    .to_string(),
            );
        };
        if !self.touched {
            return Err(format!(
                "{source} never says in_contact: the tool touched nothing, so there is no \
                 grasp to show"
            ));
        }
        let contact_s = self
            .events
            .iter()
            .find(|(_, k)| k == "contact")
            .map(|(t, _)| *t);
        // Aligned for good: the last `aligned` with no `misaligned` after it.
        let aligned_s = match self
            .events
            .iter()
            .rev()
            .find(|(_, k)| k.ends_with("aligned"))
        {
            Some((t, k)) if k == "aligned" => Some(*t),
            _ => None,
        };
        Ok(figures::Fig3 {
            name: name.to_string(),
            end_s: self.end_s,
            wrench: self.wrench.points.clone(),
            misalignment: misalignment.points.clone(),
            misalignment_source: source,
            gate: self.gate.points.clone(),
            contact_s,
            aligned_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thinned_series_keeps_at_most_its_limit_evenly() {
        let mut s = Thinned::<1>::default();
        let n = 5 * MAX_POINTS as u64;
        for k in 0..n {
            s.push(k as f64, [k as f64]);
        }
        assert!(s.points.len() < MAX_POINTS && s.points.len() > MAX_POINTS / 4);
        let gaps: Vec<f64> = s.points.windows(2).map(|w| w[1].0 - w[0].0).collect();
        assert!(gaps.iter().all(|&g| g == gaps[0]), "evenly spaced");
        assert_eq!(s.points[0].0, 0.0);
    }

    #[test]
    fn events_give_contact_and_the_final_alignment() {
        let mut rec = Recording::default();
        let ev = |kind: &str| format!(r#"{{"kind":"{kind}","code":0,"value":0,"detail":""}}"#);
        for (ms, kind) in [
            (1200, "contact"),
            (2000, "aligned"),
            (2100, "misaligned"),
            (2900, "aligned"),
        ] {
            rec.take("/events", ms * 1_000_000, ev(kind).as_bytes());
        }
        let c = r#"{"in_contact":true,"depth_m":0.001,"misalignment_rad":0.01}"#;
        rec.take("/truth/contact", 3_000_000_000, c.as_bytes());
        let w = r#"{"force":{"x":0,"y":0,"z":-5},"torque":{"x":0,"y":0,"z":0}}"#;
        rec.take("/ft/measured", 3_000_000_000, w.as_bytes());
        let fig = rec.fig3("x.mcap").unwrap();
        assert_eq!((fig.contact_s, fig.aligned_s), (Some(1.2), Some(2.9)));
        assert!(rec.fig2("x.mcap").unwrap_err().contains("/cmd/twist"));
    }
}
