//! The built binary as a user runs it: exit statuses, stderr, and a reader that leaves early.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Output, Stdio};

/// The binary under test, built by Cargo for this test.
const EPISODE: &str = env!("CARGO_BIN_EXE_vlac-episode");

/// Runs the binary with `args` to completion.
fn run(args: &[&str]) -> Output {
    Command::new(EPISODE).args(args).output().expect("the binary starts")
}

/// `vlac-episode | head -1`: the reader closes the pipe after one line, and the program ends
/// quietly with status 0. The episode is long enough (about 1 MB) to overflow any pipe buffer, so
/// the program is still writing when the pipe closes.
#[test]
fn a_reader_that_leaves_early_ends_the_program_quietly() {
    let mut child = Command::new(EPISODE)
        .args(["--steps", "10000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let mut first = String::new();
    let stdout = child.stdout.take().expect("stdout is piped");
    BufReader::new(stdout).read_line(&mut first).expect("one line arrives");
    // The reader (and with it the pipe) is gone here.
    let mut stderr = String::new();
    child.stderr.take().expect("stderr is piped").read_to_string(&mut stderr).expect("stderr is readable");
    let status = child.wait().expect("the binary ends");
    assert!(first.starts_with("vlac-episode:"), "{first:?}");
    assert!(status.success(), "{status}, stderr {stderr:?}");
    assert_eq!(stderr, "");
}

/// The default episode prints its summary, with no false alarm, and exits 0.
#[test]
fn the_default_episode_succeeds() {
    let output = run(&[]);
    let stdout = String::from_utf8(output.stdout).expect("UTF-8 output");
    assert!(output.status.success());
    assert!(output.stderr.is_empty());
    assert!(stdout.contains(", 0 false alarm(s)"), "{stdout}");
}

/// A command line that cannot run: status 2, the problem on stderr, nothing on stdout.
#[test]
fn a_bad_command_line_exits_with_status_2() {
    for (args, problem) in [
        (&["--disturb", "90:10"][..], "START (90) must come before END (10)"),
        (&["--bogus"], "unknown argument \"--bogus\""),
        (&["--steps", "many"], "--steps \"many\": expected a non-negative integer"),
    ] {
        let output = run(args);
        let stderr = String::from_utf8(output.stderr).expect("UTF-8 output");
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        assert!(stderr.contains(problem) && stderr.contains("--help"), "{args:?}: {stderr}");
        assert!(output.stdout.is_empty(), "{args:?}");
    }
}

/// `--help` explains every flag on stdout and exits 0.
#[test]
fn help_explains_every_flag() {
    let output = run(&["--help"]);
    let stdout = String::from_utf8(output.stdout).expect("UTF-8 output");
    assert!(output.status.success());
    for flag in ["--preset", "--disturb", "--seed", "--steps", "--help"] {
        assert!(stdout.contains(flag), "{flag} missing from {stdout}");
    }
}
