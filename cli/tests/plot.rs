//! `hilbench plot` and `hilbench run --plot` as a user runs them: a fresh bottle recording
//! gives Fig. 3 as a valid PNG and a valid SVG, a step recording gives Fig. 2, a jitter
//! report gives its latency histogram, and a file that is none of these is a one-line error
//! with exit status 2.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// A fresh, empty scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-plot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `hilbench ARGS` in `dir`; returns (exit code, stdout, stderr).
fn hilbench(dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The width and height of a PNG file, after checking its signature and that the first
/// chunk is the header.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}", path.display());
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

/// Parses an SVG file as XML to its end; returns its root element's name and all its text.
fn svg_root_and_text(path: &Path) -> (String, String) {
    use quick_xml::events::Event;
    let text = std::fs::read_to_string(path).unwrap();
    let mut reader = quick_xml::Reader::from_str(&text);
    let (mut root, mut all) = (None, String::new());
    loop {
        match reader.read_event() {
            Ok(Event::Start(e)) => {
                root.get_or_insert_with(|| String::from_utf8_lossy(e.name().as_ref()).into_owned());
            }
            Ok(Event::Text(t)) => all.push_str(&String::from_utf8_lossy(&t)),
            Ok(Event::Eof) => break,
            Ok(_) => {}
            Err(e) => panic!(
                "{}: not XML at {}: {e}",
                path.display(),
                reader.buffer_position()
            ),
        }
    }
    (root.unwrap_or_default(), all)
}

#[test]
fn plot_of_a_fresh_bottle_recording_writes_fig3_as_png_and_svg() {
    let dir = scratch("bottle");
    let (code, _, stderr) = hilbench(&dir, &["run", "bottle", "--out", "bottle.mcap"]);
    assert_eq!(code, Some(0), "{stderr}");

    let (code, stdout, stderr) = hilbench(&dir, &["plot", "bottle.mcap", "--out", "png"]);
    assert_eq!(code, Some(0), "{stderr}");
    let png = dir.join("png/bottle-fig3.png");
    assert_eq!(stdout, "wrote png/bottle-fig3.png\n");
    assert_eq!(png_size(&png), (1100, 1150));
    assert!(
        stderr.contains("Fig. 2 skipped") && stderr.contains("no step"),
        "the bottle's command holds no step: {stderr}"
    );

    // The same through `run --plot`, as SVG, into another folder.
    let (code, stdout, stderr) = hilbench(
        &dir,
        &[
            "run",
            "bottle",
            "--out",
            "again.mcap",
            "--plot",
            "--plot-dir",
            "svg",
            "--plot-format",
            "svg",
        ],
    );
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stdout.ends_with("PASS\nwrote svg/again-fig3.svg\n"),
        "{stdout}"
    );
    let (root, text) = svg_root_and_text(&dir.join("svg/again-fig3.svg"));
    assert_eq!(root, "svg");
    for label in [
        "Fig. 3",
        "measured force",
        "tau_y",
        "misalignment",
        "gate",
        "contact 1.217 s",
    ] {
        assert!(text.contains(label), "{label:?} is not in the SVG's text");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_step_run_prints_its_fits_and_plots_fig2() {
    let dir = scratch("step");
    let (code, stdout, stderr) = hilbench(
        &dir,
        &["run", "step", "--json", "--plot", "--plot-dir", "figs"],
    );
    assert_eq!(code, Some(0), "{stderr}");
    // Standard output is the JSON summary alone; the human text and the files go to stderr.
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    let steps = v["step_response"].as_array().expect("step_response");
    let axes: Vec<&str> = steps.iter().map(|s| s["axis"].as_str().unwrap()).collect();
    assert_eq!(axes, ["vx", "vy", "vz", "wx", "wy", "wz"]);
    for s in steps {
        let tau = s["time_constant_s"].as_f64().unwrap();
        let l = s["dead_time_s"].as_f64().unwrap();
        assert!(
            (tau - 0.05).abs() < 0.0025 && (l - 0.01).abs() < 0.001,
            "{s}"
        );
    }
    assert!(stderr.contains("dead time 10.0"), "{stderr}");
    assert!(stderr.contains("wrote figs/step-fig2.png"), "{stderr}");
    assert!(
        stderr.contains("Fig. 3 skipped") && stderr.contains("touched nothing"),
        "{stderr}"
    );
    assert_eq!(png_size(&dir.join("figs/step-fig2.png")), (1500, 900));

    let (code, stdout, stderr) = hilbench(&dir, &["plot", "step.mcap", "--format", "svg"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(stdout, "wrote ./step-fig2.svg\n");
    let (root, text) = svg_root_and_text(&dir.join("step-fig2.svg"));
    assert_eq!(root, "svg");
    for axis in ["vx", "vy", "vz", "wx", "wy", "wz"] {
        assert!(
            text.contains(&format!("{axis}: dead time 10.0 ms, time constant")),
            "{axis}: {text}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_jitter_report_gives_its_latency_histogram() {
    let dir = scratch("jitter");
    // A short measurement that needs no privileges.
    let (code, _, stderr) = hilbench(
        &dir,
        &[
            "jitter",
            "--duration",
            "50ms",
            "--priority",
            "0",
            "--cpu",
            "any",
            "--no-mlock",
            "--no-dma-latency",
            "--quiet",
            "--json",
            "j.json",
        ],
    );
    assert_eq!(code, Some(0), "{stderr}");
    let (code, stdout, stderr) = hilbench(&dir, &["plot", "j.json", "--format", "svg"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(stdout, "wrote ./j-latency.svg\n");
    let (root, text) = svg_root_and_text(&dir.join("j-latency.svg"));
    assert_eq!(root, "svg");
    assert!(
        text.contains("wake-up latency") && text.contains("50 ticks"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_file_that_is_no_recording_or_report_is_a_one_line_error_exiting_2() {
    let dir = scratch("bad");
    std::fs::write(dir.join("notes.txt"), "hello\n").unwrap();
    std::fs::write(dir.join("other.json"), "{\"a\": 1}\n").unwrap();
    // The MCAP magic and then nothing a reader can use.
    let mut cut = b"\x89MCAP0\r\n".to_vec();
    cut.extend_from_slice(&[0x01, 0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0, 7]);
    std::fs::write(dir.join("cut.mcap"), &cut).unwrap();
    let cases = [
        ("notes.txt", "neither an MCAP recording"),
        ("other.json", "not a `hilbench jitter --json` report"),
        ("cut.mcap", "not a readable MCAP recording"),
        ("missing.mcap", "cannot open"),
    ];
    for (file, says) in cases {
        let (code, stdout, stderr) = hilbench(&dir, &["plot", file]);
        assert_eq!(code, Some(2), "{file}: {stdout} {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{file}: {stderr}");
        assert!(
            lines[0].starts_with(&format!("hilbench plot: {file}: ")) && lines[0].contains(says),
            "{file}: {stderr}"
        );
        assert!(stdout.is_empty() && !stderr.contains("panicked"), "{file}");
    }
    let (code, _, stderr) = hilbench(&dir, &["plot", "notes.txt", "--format", "gif"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("png or svg"), "{stderr}");
    let (code, _, stderr) = hilbench(&dir, &["run", "bottle", "--no-record", "--plot"]);
    assert_eq!(code, Some(2), "--plot needs the recording: {stderr}");
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 3, "nothing written: {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
