//! `vlac-episode`: one simulated episode through the VLA-Corrector monitor, printed step by step.
//!
//! ```text
//! cargo run --release -p vla-corrector-demo [-- --preset paper] [--disturb 30:45] [--seed 3] [--steps 200]
//! ```
//!
//! Exit status: 0 after the episode or `--help` (also when the reader closes the pipe early), 2 for a
//! command line it cannot run, 1 if the output cannot be written.
#![warn(clippy::pedantic, clippy::missing_docs_in_private_items)]

mod args;
mod episode;
mod render;

use std::fmt::Display;
use std::io::{self, BufWriter, StdoutLock, Write};
use std::process::ExitCode;

use args::Command;

/// The exit status of a command line that cannot run.
const USAGE_ERROR: u8 = 2;

/// Parses the command line, then prints the help or runs and prints the episode.
fn main() -> ExitCode {
    match args::parse(std::env::args_os().skip(1)) {
        Ok(Command::Help) => print(|out| out.write_all(args::usage().as_bytes())),
        Ok(Command::Run(setup)) => match episode::simulate(&setup) {
            Ok(episode) => print(|out| render::write_episode(out, &episode)),
            Err(e) => complain(e, ExitCode::FAILURE),
        },
        Err(e) => complain(format_args!("{e}\nTry 'vlac-episode --help'."), ExitCode::from(USAGE_ERROR)),
    }
}

/// Runs `write` on a buffered, locked stdout. A reader that leaves early (a closed pipe, as with
/// `| head`) ends the program quietly and successfully; any other write error is reported.
fn print(write: impl FnOnce(&mut BufWriter<StdoutLock<'static>>) -> io::Result<()>) -> ExitCode {
    let mut out = BufWriter::new(io::stdout().lock());
    match write(&mut out).and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => complain(format_args!("cannot write the output: {e}"), ExitCode::FAILURE),
    }
}

/// Writes `message` to stderr (ignoring a failure: there is nowhere left to report it) and returns
/// `status`.
fn complain(message: impl Display, status: ExitCode) -> ExitCode {
    let _ = writeln!(io::stderr().lock(), "vlac-episode: {message}");
    status
}
