//! The README's headline output is what `cargo run --release -- run` prints today: the test runs
//! the binary as the README's first command does and compares its output with the README's
//! text block line by line. Only the wall-clock part of the first line (`in X s wall (Nx real
//! time)`) may differ: the physics of seed 1 is exact on every machine. The same for the sweep
//! table under "Batches", which has no wall-clock part at all.

use std::process::{Command, Stdio};

/// The text block under "## What you see" in the README.
fn readme_headline() -> String {
    let readme = include_str!("../../README.md");
    let section = readme
        .split("## What you see")
        .nth(1)
        .expect("the README has a 'What you see' section");
    let block = section
        .split("```text\n")
        .nth(1)
        .and_then(|b| b.split("\n```").next())
        .expect("a ```text block in 'What you see'");
    block.to_string()
}

/// The first line without its wall time and speed-up.
fn without_wall_time(line: &str) -> String {
    match (line.find(" in "), line.find(" real time)")) {
        (Some(a), Some(b)) if a < b => {
            format!("{}{}", &line[..a], &line[b + " real time)".len()..])
        }
        _ => line.to_string(),
    }
}

#[test]
fn the_readme_headline_is_what_a_fresh_run_prints() {
    let dir = std::env::temp_dir().join(format!("hilbench-readme-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .arg("run")
        .current_dir(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let fresh = String::from_utf8_lossy(&out.stdout).into_owned();
    let readme = readme_headline();
    let fresh: Vec<_> = fresh.lines().collect();
    let readme: Vec<_> = readme.lines().collect();
    assert_eq!(
        fresh.len(),
        readme.len(),
        "the README shows {} lines, a fresh run prints {}:\n{}",
        readme.len(),
        fresh.len(),
        fresh.join("\n")
    );
    for (k, (f, r)) in fresh.iter().zip(&readme).enumerate() {
        let (f, r) = if k == 0 {
            (without_wall_time(f), without_wall_time(r))
        } else {
            (f.to_string(), r.to_string())
        };
        assert_eq!(
            f,
            r,
            "line {} differs; a fresh run prints:\n{}",
            k + 1,
            fresh.join("\n")
        );
    }
    assert_eq!(out.status.code(), Some(0), "the README's run passes");
}

/// The first command of the README's "Batches" section and the text block after it.
fn readme_sweep() -> (Vec<String>, String) {
    let readme = include_str!("../../README.md");
    let section = readme
        .split("## Batches")
        .nth(1)
        .expect("the README has a 'Batches' section");
    let command = section
        .split("```sh\n")
        .nth(1)
        .and_then(|b| b.lines().next())
        .expect("a ```sh block in 'Batches'");
    let args: Vec<String> = command
        .split('#')
        .next()
        .unwrap()
        .split_whitespace()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(args[0], "sweep", "{command}");
    let block = section
        .split("```text\n")
        .nth(1)
        .and_then(|b| b.split("\n```").next())
        .expect("a ```text block in 'Batches'");
    (args, format!("{block}\n"))
}

#[test]
fn the_readme_sweep_table_is_what_a_fresh_sweep_prints() {
    let (args, table) = readme_sweep();
    let dir = std::env::temp_dir().join(format!("hilbench-readme-sweep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(&args)
        .current_dir(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let fresh = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(fresh, table, "hilbench {}", args.join(" "));
    assert_eq!(
        out.status.code(),
        Some(1),
        "the README's sweep has failing cells"
    );
}
