//! `hilbench sweep` and `hilbench merge` as a CI job runs them: the JUnit read back with an
//! XML parser, a failing cell named with its criterion and a command that fails the same
//! way, shards that merge into the unsharded run, `--jobs` that changes nothing but the
//! timing, and bad options refused before any cell runs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use quick_xml::events::{BytesStart, Event};

/// What a command did: exit code, stdout, stderr.
#[derive(Debug)]
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// A fresh scratch folder for one test, removed when the test passes (kept to look at when
/// it fails).
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("hilbench-batch-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

/// Runs `hilbench ARGS` in `dir`.
fn hilbench(dir: &Path, args: &[&str]) -> Ran {
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let ran = Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    assert!(!ran.stderr.contains("panicked"), "{args:?}: {ran:?}");
    ran
}

/// Runs a command line as a shell does, with this build's `hilbench` first on the PATH.
fn shell(dir: &Path, command: &str) -> Ran {
    let bin = Path::new(env!("CARGO_BIN_EXE_hilbench")).parent().unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = Command::new("sh")
        .arg("-c")
        .arg(command)
        .env("PATH", path)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// One `<testcase>` of a JUnit file.
#[derive(Debug, Clone, PartialEq)]
struct Case {
    name: String,
    classname: String,
    time: f64,
    /// `message`, `type` and text of its `<failure>`.
    failure: Option<(String, String, String)>,
}

/// A JUnit file: the `<testsuite>`'s name and counts, and its test cases.
#[derive(Debug, Clone, PartialEq)]
struct Suite {
    name: String,
    tests: usize,
    failures: usize,
    cases: Vec<Case>,
}

/// The attribute `name` of `e`, unescaped.
fn attr(e: &BytesStart<'_>, name: &str) -> String {
    e.attributes()
        .map(|a| a.unwrap())
        .find(|a| a.key.as_ref() == name.as_bytes())
        .unwrap_or_else(|| panic!("no attribute {name}"))
        .unescape_value()
        .unwrap()
        .into_owned()
}

/// Parses a JUnit file with quick-xml, checking that it is well-formed XML with one
/// `<testsuite>` in `<testsuites>`.
fn junit(path: &Path) -> Suite {
    let text = std::fs::read_to_string(path).unwrap();
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut suite: Option<Suite> = None;
    let mut open: Vec<String> = Vec::new();
    let mut failure_text: Option<String> = None;
    loop {
        let event = reader.read_event().unwrap();
        match &event {
            Event::Start(e) | Event::Empty(e) => {
                let tag = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                match tag.as_str() {
                    "testsuites" => assert!(open.is_empty()),
                    "testsuite" => {
                        assert_eq!(open, ["testsuites"]);
                        assert!(suite.is_none(), "one testsuite");
                        suite = Some(Suite {
                            name: attr(e, "name"),
                            tests: attr(e, "tests").parse().unwrap(),
                            failures: attr(e, "failures").parse().unwrap(),
                            cases: Vec::new(),
                        });
                    }
                    "testcase" => {
                        assert_eq!(open, ["testsuites", "testsuite"]);
                        suite.as_mut().unwrap().cases.push(Case {
                            name: attr(e, "name"),
                            classname: attr(e, "classname"),
                            time: attr(e, "time").parse().unwrap(),
                            failure: None,
                        });
                    }
                    "failure" => {
                        assert_eq!(open, ["testsuites", "testsuite", "testcase"]);
                        let case = suite.as_mut().unwrap().cases.last_mut().unwrap();
                        case.failure = Some((attr(e, "message"), attr(e, "type"), String::new()));
                        failure_text = Some(String::new());
                    }
                    other => panic!("unexpected element {other}"),
                }
                if matches!(event, Event::Start(_)) {
                    open.push(tag);
                }
            }
            Event::End(e) => {
                let tag = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                assert_eq!(open.pop().as_deref(), Some(tag.as_str()));
                if tag == "failure" {
                    let case = suite.as_mut().unwrap().cases.last_mut().unwrap();
                    case.failure.as_mut().unwrap().2 = failure_text.take().unwrap();
                }
            }
            Event::Text(t) => {
                if let Some(f) = failure_text.as_mut() {
                    f.push_str(&t.decode().unwrap());
                }
            }
            Event::GeneralRef(r) => {
                let f = failure_text
                    .as_mut()
                    .expect("references only in failure text");
                match r.resolve_char_ref().unwrap() {
                    Some(c) => f.push(c),
                    None => f.push_str(
                        quick_xml::escape::resolve_predefined_entity(&r.decode().unwrap())
                            .expect("a predefined entity"),
                    ),
                }
            }
            Event::Decl(_) => {}
            Event::Eof => break,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(open.is_empty(), "every element closed");
    suite.expect("a testsuite")
}

/// `text` with the values of its `time="..."` attributes emptied.
fn without_xml_times(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(at) = rest.find("time=\"") {
        out.push_str(&rest[..at + 6]);
        let after = &rest[at + 6..];
        rest = &after[after.find('"').unwrap()..];
    }
    out.push_str(rest);
    out
}

/// The CSV without its last column (`seconds`), after checking that it is there and that
/// every line ends with CRLF.
fn without_csv_times(text: &str) -> String {
    assert!(text.ends_with("\r\n"));
    let mut out = String::new();
    for (k, line) in text.split_terminator("\r\n").enumerate() {
        let (rest, last) = line.rsplit_once(',').unwrap();
        if k == 0 {
            assert_eq!(last, "seconds");
        } else {
            last.parse::<f64>().unwrap();
        }
        out.push_str(rest);
        out.push('\n');
    }
    out
}

/// Two cells of bottle that pass and two that fail on contact_within_s (first contact is at
/// 1.217 s for seed 1, and 1.217 s for seed 2).
const MIXED: [&str; 5] = [
    "sweep",
    "bottle",
    "--param",
    "acceptance.contact_within_s=1:1.5:2",
    "--param=seed=1:2:2",
];

/// `MIXED` plus `extra`, writing junit.xml, cells.csv and results.json in `dir`.
fn mixed(dir: &Path, extra: &[&str]) -> Ran {
    let mut args: Vec<&str> = MIXED.to_vec();
    args.extend([
        "--junit",
        "junit.xml",
        "--csv",
        "cells.csv",
        "--json",
        "results.json",
    ]);
    args.extend(extra);
    hilbench(dir, &args)
}

#[test]
fn a_small_sweep_passes_and_its_junit_reads_back() {
    let dir = scratch("pass");
    let ran = hilbench(
        &dir,
        &[
            "sweep",
            "bottle",
            "--param",
            "policy.f_dz_n=4.5:5.5:2",
            "--param",
            "seed=1:2:2",
            "--junit",
            "junit.xml",
            "--csv",
            "cells.csv",
        ],
    );
    assert_eq!(ran.code, Some(0), "{ran:?}");
    assert!(
        ran.stdout.ends_with("PASS: 4 of 4 cells passed\n"),
        "{ran:?}"
    );
    let suite = junit(&dir.join("junit.xml"));
    assert_eq!(suite.name, "sweep bottle");
    assert_eq!((suite.tests, suite.failures), (4, 0));
    let names: Vec<&str> = suite.cases.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "policy.f_dz_n=4.5,seed=1",
            "policy.f_dz_n=4.5,seed=2",
            "policy.f_dz_n=5.5,seed=1",
            "policy.f_dz_n=5.5,seed=2",
        ]
    );
    for c in &suite.cases {
        assert_eq!(c.classname, "hilbench.sweep.bottle");
        assert!(c.failure.is_none(), "{c:?}");
        assert!(c.time > 0.0, "{c:?}");
    }
    let csv = std::fs::read_to_string(dir.join("cells.csv")).unwrap();
    let lines: Vec<&str> = csv.split_terminator("\r\n").collect();
    assert_eq!(lines.len(), 5, "{csv}");
    assert!(
        lines[0].starts_with("cell,id,verdict,failed,failure,policy.f_dz_n,seed,contact_s,"),
        "{csv}"
    );
    assert!(
        lines[1].starts_with("0,\"policy.f_dz_n=4.5,seed=1\",PASS,,,4.5,1,"),
        "{csv}"
    );
    // A smaller normal force comes on slower: the figures are each cell's own.
    let contact = |line: &str| -> f64 {
        let after_id = line.split("\",").nth(1).unwrap();
        after_id.split(',').nth(5).unwrap().parse().unwrap()
    };
    assert!(contact(lines[1]) > contact(lines[3]), "{csv}");
}

#[test]
fn a_failing_cell_names_its_criterion_and_a_command_that_fails_the_same_way() {
    let dir = scratch("fail");
    let ran = mixed(&dir, &["--jobs", "2", "--out", "failed"]);
    assert_eq!(ran.code, Some(1), "{ran:?}");
    // --out kept a recording of each failed cell, and of no other.
    let mut kept: Vec<String> = std::fs::read_dir(dir.join("failed"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    kept.sort();
    assert_eq!(
        kept,
        [
            "cell-0000-acceptance.contact_within_s=1_seed=1.mcap",
            "cell-0001-acceptance.contact_within_s=1_seed=2.mcap"
        ]
    );
    for name in &kept {
        let bytes = std::fs::read(dir.join("failed").join(name)).unwrap();
        assert!(
            bytes.starts_with(b"\x89MCAP0\r\n"),
            "{name} is an MCAP file"
        );
        assert!(bytes.len() > 100_000, "{name}: {} bytes", bytes.len());
    }
    assert!(ran.stdout.contains("failed/cell-0000-"), "{ran:?}");
    assert!(
        ran.stdout
            .contains("FAIL: 2 of 4 cells failed; each reruns alone with:"),
        "{ran:?}"
    );
    let suite = junit(&dir.join("junit.xml"));
    assert_eq!((suite.tests, suite.failures), (4, 2));
    let first = &suite.cases[0];
    assert_eq!(first.name, "acceptance.contact_within_s=1,seed=1");
    let (message, kind, text) = first.failure.clone().expect("cell 0 fails");
    assert_eq!(message, "contact_within_s 1.217 <= 1");
    assert_eq!(kind, "contact_within_s");
    let command = text
        .lines()
        .find_map(|l| l.strip_prefix("reproduce: "))
        .expect("the failure says how to rerun the cell");
    assert_eq!(
        command,
        "hilbench run bottle --no-record --set acceptance.contact_within_s=1 --set seed=1"
    );
    assert!(suite.cases[2].failure.is_none() && suite.cases[3].failure.is_none());
    // The command fails the same way, alone.
    let again = shell(&dir, command);
    assert_eq!(again.code, Some(1), "{again:?}");
    let failing: Vec<&str> = again
        .stdout
        .lines()
        .filter(|l| l.trim_start().starts_with("FAIL "))
        .collect();
    assert_eq!(failing.len(), 1, "{}", again.stdout);
    let words: Vec<&str> = failing[0].split_whitespace().collect();
    assert_eq!(
        &words[..5],
        ["FAIL", "contact_within_s", "1.217", "<=", "1"]
    );
    assert!(
        again
            .stdout
            .starts_with("hilbench run bottle (builtin:bottle with acceptance.contact_within_s=1 seed=1), seed 1:"),
        "{}",
        again.stdout
    );
}

#[test]
fn jobs_change_nothing_but_the_timing() {
    let (one, two) = (scratch("jobs1"), scratch("jobs2"));
    let a = mixed(&one, &["--jobs", "1"]);
    let b = mixed(&two, &["--jobs", "2"]);
    assert_eq!((a.code, b.code), (Some(1), Some(1)));
    assert!(a.stderr.contains(" 1 job)"), "{a:?}");
    assert!(b.stderr.contains(" 2 jobs)"), "{b:?}");
    assert_eq!(a.stdout, b.stdout, "the table has no timing");
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_eq!(
        without_xml_times(&read(&one, "junit.xml")),
        without_xml_times(&read(&two, "junit.xml"))
    );
    assert_ne!(
        read(&one, "junit.xml"),
        without_xml_times(&read(&one, "junit.xml"))
    );
    assert_eq!(
        without_csv_times(&read(&one, "cells.csv")),
        without_csv_times(&read(&two, "cells.csv"))
    );
}

#[test]
fn shards_merge_into_the_unsharded_run_and_a_missing_shard_is_named() {
    let (whole, s1, s2) = (scratch("whole"), scratch("shard1"), scratch("shard2"));
    let w = mixed(&whole, &[]);
    assert_eq!(w.code, Some(1), "{w:?}");
    let a = mixed(&s1, &["--shard", "1/2"]);
    let b = mixed(&s2, &["--shard", "2/2"]);
    // Shard 1 holds cells 0 and 2 (one failure), shard 2 cells 1 and 3 (one failure).
    assert_eq!((a.code, b.code), (Some(1), Some(1)), "{a:?} {b:?}");
    assert!(
        a.stdout
            .contains("FAIL: 1 of 2 cells failed (shard 1/2 of a batch of 4 cells)"),
        "{a:?}"
    );
    let cells = |r: &Ran| -> Vec<String> {
        r.stdout
            .lines()
            .skip(1)
            .take_while(|l| !l.starts_with("FAIL") && !l.starts_with("PASS"))
            .map(|l| l.split_whitespace().next().unwrap().to_string())
            .collect()
    };
    assert_eq!(cells(&a), ["0", "2"]);
    assert_eq!(cells(&b), ["1", "3"]);

    let merged = scratch("merged");
    let r1 = s1.join("results.json");
    let r2 = s2.join("results.json");
    let (r1, r2) = (r1.to_str().unwrap(), r2.to_str().unwrap());
    let m = hilbench(
        &merged,
        &[
            "merge",
            r2,
            r1,
            "--junit",
            "junit.xml",
            "--csv",
            "cells.csv",
        ],
    );
    assert_eq!(m.code, Some(1), "{m:?}");
    assert_eq!(
        m.stdout, w.stdout,
        "the merged table is the unsharded run's"
    );
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_eq!(
        without_xml_times(&read(&merged, "junit.xml")),
        without_xml_times(&read(&whole, "junit.xml"))
    );
    assert_eq!(
        without_csv_times(&read(&merged, "cells.csv")),
        without_csv_times(&read(&whole, "cells.csv"))
    );
    assert_eq!(junit(&merged.join("junit.xml")).cases.len(), 4);

    // Shard 2 missing: merge fails, naming its cells, and writes nothing.
    let lost = scratch("lost");
    let m = hilbench(&lost, &["merge", r1, "--junit", "junit.xml"]);
    assert_eq!(m.code, Some(2), "{m:?}");
    assert!(
        m.stderr.contains(
            "2 of the batch's 4 cells are in no result file (shard 2/2 not given): cell 1 \
             `acceptance.contact_within_s=1,seed=2`, cell 3 `acceptance.contact_within_s=1.5,seed=2`"
        ),
        "{m:?}"
    );
    assert!(!lost.join("junit.xml").exists());
    // The same shard twice.
    let m = hilbench(&lost, &["merge", r1, r1]);
    assert_eq!(m.code, Some(2), "{m:?}");
    assert!(m.stderr.contains("the shards overlap"), "{m:?}");
    // Not a result file.
    let not_results = whole.join("junit.xml");
    let m = hilbench(&lost, &["merge", r1, not_results.to_str().unwrap()]);
    assert_eq!(m.code, Some(2), "{m:?}");
    assert!(m.stderr.contains("not a batch result file"), "{m:?}");
    // A shard of another batch.
    let other = scratch("other");
    let o = hilbench(
        &other,
        &[
            "sweep",
            "bottle",
            "--param",
            "acceptance.contact_within_s=1:1.5:2",
            "--duration",
            "0.5",
            "--shard",
            "2/2",
            "--json",
            "results.json",
        ],
    );
    assert_eq!(o.code, Some(1), "{o:?}");
    let r3 = other.join("results.json");
    let m = hilbench(&lost, &["merge", r1, r3.to_str().unwrap()]);
    assert_eq!(m.code, Some(2), "{m:?}");
    assert!(m.stderr.contains("not the shards of one batch"), "{m:?}");
}

#[test]
fn random_points_are_drawn_reproducibly_from_the_seed() {
    let dir = scratch("random");
    let ids = |seed: &str| -> Vec<String> {
        let ran = hilbench(
            &dir,
            &[
                "sweep",
                "bottle",
                "--random",
                "3",
                "--seed",
                seed,
                "--param",
                "policy.f_dz_n=4:6",
                "--param",
                "seed=1:1000",
                "--duration",
                "0.2",
                "--csv",
                "cells.csv",
            ],
        );
        assert_eq!(ran.code, Some(1), "0.2 s is too short to pass: {ran:?}");
        let csv = std::fs::read_to_string(dir.join("cells.csv")).unwrap();
        csv.split_terminator("\r\n")
            .skip(1)
            .map(|l| l.split("\",").next().unwrap().to_string())
            .collect()
    };
    let a = ids("7");
    assert_eq!(a.len(), 3);
    assert_eq!(a, ids("7"));
    assert_ne!(a, ids("8"));
    for (k, id) in a.iter().enumerate() {
        let prefix = format!("{k},\"draw={k},policy.f_dz_n=");
        assert!(id.starts_with(&prefix), "{id}");
        let f: f64 = id[prefix.len()..]
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((4.0..6.0).contains(&f), "{id}");
        let seed: u64 = id.rsplit("seed=").next().unwrap().parse().unwrap();
        assert!((1..=1000).contains(&seed), "{id}");
    }
}

#[test]
fn bad_params_and_shards_are_refused_before_any_cell_runs() {
    let dir = scratch("bad");
    let cases: &[(&[&str], &str)] = &[
        (
            &["--param", "policy.no_such_gain=1:2:2"],
            "policy.no_such_gain: unknown field `no_such_gain`, expected one of",
        ),
        (
            &["--param", "nothing=1:2:2"],
            "nothing: unknown field `nothing`",
        ),
        (
            &["--param", "policy.f_dz_n=4:x:2"],
            "`x` is not a finite number",
        ),
        (&["--param", "policy.f_dz_n=4:6:0"], "N = 0 values"),
        (&["--param", "policy.f_dz_n=4:6"], "give KEY=A:B:N"),
        (&["--param", "policy.f_dz_n"], "expected KEY=A:B:N"),
        (
            &["--param", "policy.f_dz_n=40:60:3"],
            "cell 2 (policy.f_dz_n=60): builtin:bottle with policy.f_dz_n=60: policy.f_dz_n:",
        ),
        (&["--param", "seed=1:2:3"], "seed takes whole numbers"),
        (
            &["--param", "contact.model=1:2:2"],
            "contact.model is a string",
        ),
        (&["--param", "start.tilt_deg=1:2:2"], "sweep one element"),
        (
            &["--param", "seed=1:2:2", "--param", "seed=3:4:2"],
            "--param seed is given twice",
        ),
        (
            &["--param", "seed=1:2:2", "--shard", "3/2"],
            "shard 3 of 2 does not exist",
        ),
        (
            &["--param", "seed=1:2:2", "--shard", "0/2"],
            "shard 0 of 2 does not exist",
        ),
        (&["--param", "seed=1:2:2", "--shard", "2"], "expected K/N"),
        (&["--param", "seed=1:2:2", "--jobs", "0"], "--jobs"),
        (
            &["--param", "seed=1:2:2", "--set", "policy.f_dz_n=-1"],
            "builtin:bottle with policy.f_dz_n=-1: policy.f_dz_n:",
        ),
        (
            &["--param", "duration_s=2:4:2", "--duration", "3"],
            "--duration and the key duration_s both set the duration",
        ),
        (
            &["--param", "seed=1:2:2", "--duration", "0"],
            "--duration 0: expected seconds in (0, 3600]",
        ),
    ];
    for (extra, says) in cases {
        let mut args = vec!["sweep", "bottle"];
        args.extend(*extra);
        args.extend(["--junit", "junit.xml"]);
        let ran = hilbench(&dir, &args);
        assert_eq!(ran.code, Some(2), "{args:?}: {ran:?}");
        assert!(ran.stderr.contains(says), "{args:?}: {}", ran.stderr);
        assert!(!ran.stderr.contains("[1/"), "no cell ran: {}", ran.stderr);
        assert!(ran.stdout.is_empty(), "{args:?}: {ran:?}");
        assert!(!dir.join("junit.xml").exists());
    }
    // `run --set` takes the same keys and says the same.
    let ran = hilbench(
        &dir,
        &["run", "--no-record", "--set", "policy.no_such_gain=1"],
    );
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert_eq!(ran.stderr.lines().count(), 1, "{ran:?}");
    assert!(
        ran.stderr.starts_with(
            "hilbench: builtin:bottle with policy.no_such_gain=1: policy.no_such_gain: unknown \
             field"
        ),
        "{ran:?}"
    );
}

#[test]
fn explore_holds_on_clean_seeds_writes_what_it_ran_and_shards() {
    let dir = scratch("explore");
    let ran = hilbench(
        &dir,
        &[
            "explore",
            "--seeds",
            "1..=12",
            "--junit",
            "explore.xml",
            "--keep-all",
            "--out",
            "cases",
        ],
    );
    assert_eq!(ran.code, Some(0), "{ran:?}");
    assert!(
        ran.stdout.ends_with("PASS: 12 of 12 seeds passed\n"),
        "{ran:?}"
    );
    assert!(ran.stderr.contains("12 seeds in "), "{ran:?}");
    assert!(ran.stderr.contains(" seeds/s, "), "{ran:?}");
    let suite = junit(&dir.join("explore.xml"));
    assert_eq!(suite.name, "explore bottle");
    assert_eq!((suite.tests, suite.failures), (12, 0));
    let names: Vec<String> = suite.cases.iter().map(|c| c.name.clone()).collect();
    let want: Vec<String> = (1..=12).map(|s| format!("seed={s}")).collect();
    assert_eq!(names, want);
    // Every seed's case was written, and `hilbench run FILE --invariants` reruns it with
    // the invariants judged as a criterion.
    for s in 1..=12 {
        assert!(
            dir.join(format!("cases/seed-{s}-drawn.toml")).is_file(),
            "{s}"
        );
    }
    let rerun = hilbench(
        &dir,
        &[
            "run",
            "cases/seed-3-drawn.toml",
            "--invariants",
            "--no-record",
        ],
    );
    assert!(
        rerun.stdout.contains("twist halves checked: all held"),
        "{rerun:?}"
    );
    assert!(rerun.stdout.contains("PASS safety_invariants"), "{rerun:?}");
    // Without --invariants the criterion is not there.
    let plain = hilbench(&dir, &["run", "cases/seed-3-drawn.toml", "--no-record"]);
    assert!(!plain.stdout.contains("safety_invariants"), "{plain:?}");

    // Two shards hold the twelve seeds between them, each once.
    let mut seen: Vec<String> = Vec::new();
    for k in ["1/2", "2/2"] {
        let xml = format!("shard-{}.xml", &k[..1]);
        let ran = hilbench(
            &dir,
            &["explore", "--seeds", "1..13", "--shard", k, "--junit", &xml],
        );
        assert_eq!(ran.code, Some(0), "{ran:?}");
        let suite = junit(&dir.join(&xml));
        assert_eq!(suite.tests, 6, "{k}");
        seen.extend(suite.cases.into_iter().map(|c| c.name));
    }
    seen.sort();
    let mut want = want;
    want.sort();
    assert_eq!(seen, want);

    for bad in ["5..5", "9..3", "x"] {
        let ran = hilbench(&dir, &["explore", "--seeds", bad]);
        assert_eq!(ran.code, Some(2), "{bad}: {ran:?}");
        assert!(ran.stderr.contains("--seeds"), "{bad}: {ran:?}");
    }
}
