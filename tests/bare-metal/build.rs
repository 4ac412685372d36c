//! Build script of the firmware:
//! 1. puts `memory.x` where cortex-m-rt's `link.x` looks for it and links the binary with `link.x`;
//! 2. runs the firmware's workload (`src/workload.rs`, the same file) through vla-corrector-core on
//!    the host and writes the results to `$OUT_DIR/expected.rs`: what the firmware must reproduce.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

use vla_corrector_core::DetectorConfig;

#[allow(dead_code)] // Only part of the workload is run on the host.
#[path = "src/workload.rs"]
mod workload;

use workload::Tally;

/// `tally` as a Rust constant named `name`.
fn constant(name: &str, doc: &str, tally: &Tally) -> String {
    let Tally { steps, undefined, interrupts, recoveries, digest } = tally;
    format!(
        "/// {doc}\npub const {name}: Tally = Tally {{ steps: {steps}, undefined: {undefined}, \
         interrupts: {interrupts}, recoveries: {recoveries}, digest: {digest:#018x} }};\n"
    )
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::write(out.join("memory.x"), include_bytes!("memory.x")).expect("write memory.x");
    println!("cargo::rustc-link-search={}", out.display());
    println!("cargo::rustc-link-arg-bins=-Tlink.x");
    println!("cargo::rerun-if-changed=memory.x");
    println!("cargo::rerun-if-changed=src/workload.rs");

    let paper = workload::detector_run(DetectorConfig::paper(), &mut ()).expect("paper preset on the host");
    let reference =
        workload::detector_run(DetectorConfig::reference_eval(), &mut ()).expect("reference_eval on the host");
    let mut storage = [0.0f32; workload::MONITOR_STORAGE];
    let monitor = workload::monitor_run(&mut storage, &mut ()).expect("monitor on the host");
    let score = workload::standalone_score().expect("standalone score on the host");
    // Both presets and the monitor must see Interrupts and Recoveries, or the check proves little.
    for (name, tally) in [("paper", &paper), ("reference_eval", &reference), ("monitor", &monitor)] {
        assert!(tally.interrupts > 0 && tally.recoveries > 0, "{name}: the workload fires no events: {tally:?}");
    }

    let mut text = String::from("// Written by build.rs: the workload run through vla-corrector-core on the host.\n");
    text += &constant("PAPER", "`Detector::<15>`, preset `paper`, over `SCORES`.", &paper);
    text += &constant("REFERENCE_EVAL", "`Detector::<15>`, preset `reference_eval`, over `SCORES`.", &reference);
    text += &constant("MONITOR", "The monitor run (`workload::monitor_run`).", &monitor);
    writeln!(text, "/// The bits of the standalone score.\npub const SCORE_BITS: u64 = {:#018x};", score.to_bits())
        .expect("write to a String");
    fs::write(out.join("expected.rs"), text).expect("write expected.rs");
}
