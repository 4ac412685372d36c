//! Build script of the firmware:
//! 1. puts the memory map of the target's board (`memory-an386.x`, `memory-an505.x`, with the feature
//!    `mps3-an547` `memory-an547.x`) where cortex-m-rt's `link.x` looks for it (as `memory.x`), links
//!    the binary with `link.x`, and gives the firmware the target's name (`VLA_BARE_METAL_TARGET`);
//! 2. runs the firmware's workload (`src/workload.rs`, the same file) through vla-corrector-core on
//!    the host and writes the results to `$OUT_DIR/expected.rs`: what the firmware must reproduce;
//! 3. reads the golden corrector cases of `fixtures/golden/corrector` (the torch reference's), runs
//!    them through `src/corrector.rs` on the host with the portable kernel, checks the results against
//!    the reference's tolerances, and writes the cases (weights and inputs as `static` arrays) and the
//!    digests of the host's results to `$OUT_DIR/corrector_cases.rs`.

use std::collections::BTreeMap;
use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use vla_corrector_core::kernels::KernelChoice;
use vla_corrector_core::{Arithmetic, Blocked, ChunkShape, DetectorConfig, TensorView};

#[allow(dead_code)] // Only part of the workload is run on the host.
#[path = "src/workload.rs"]
mod workload;

#[allow(dead_code)] // The host does not print the cases' names.
#[path = "src/corrector.rs"]
mod corrector;

use workload::Tally;

/// `tally` as a Rust constant named `name`.
fn constant(name: &str, doc: &str, tally: &Tally) -> String {
    let Tally { steps, undefined, interrupts, recoveries, digest } = tally;
    format!(
        "/// {doc}\npub const {name}: Tally = Tally {{ steps: {steps}, undefined: {undefined}, \
         interrupts: {interrupts}, recoveries: {recoveries}, digest: {digest:#018x} }};\n"
    )
}

/// The memory map of the QEMU board that runs `target`: `.cargo/config.toml`'s, or with the feature
/// `mps3-an547` (`an547`) the Cortex-M55 board.
fn memory_map(target: &str, an547: bool) -> &'static [u8] {
    match (target, an547) {
        ("thumbv7em-none-eabihf", false) => include_bytes!("memory-an386.x"),
        ("thumbv8m.main-none-eabihf", false) => include_bytes!("memory-an505.x"),
        ("thumbv8m.main-none-eabihf", true) => include_bytes!("memory-an547.x"),
        (other, _) => panic!("the firmware has no board for the target {other} (feature mps3-an547: {an547})"),
    }
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let target = env::var("TARGET").expect("cargo sets TARGET");
    let an547 = env::var_os("CARGO_FEATURE_MPS3_AN547").is_some();
    fs::write(out.join("memory.x"), memory_map(&target, an547)).expect("write memory.x");
    println!("cargo::rustc-link-search={}", out.display());
    println!("cargo::rustc-link-arg-bins=-Tlink.x");
    println!("cargo::rustc-env=VLA_BARE_METAL_TARGET={target}");
    println!("cargo::rerun-if-changed=memory-an386.x");
    println!("cargo::rerun-if-changed=memory-an505.x");
    println!("cargo::rerun-if-changed=memory-an547.x");
    println!("cargo::rerun-if-changed=src/workload.rs");
    println!("cargo::rerun-if-changed=src/corrector.rs");

    let paper = workload::detector_run(DetectorConfig::paper(), &mut ()).expect("paper preset on the host");
    let reference =
        workload::detector_run(DetectorConfig::reference_eval(), &mut ()).expect("reference_eval on the host");
    let mut storage = [0.0f32; workload::MONITOR_STORAGE];
    let monitor = workload::monitor_run(&mut storage, &mut ()).expect("monitor on the host");
    let scores: Vec<String> = workload::SCORE_RUNS
        .iter()
        .map(|(arithmetic, still, _)| {
            let bits = workload::standalone_score(*arithmetic, *still).expect("standalone score on the host");
            format!("{bits:#018x}")
        })
        .collect();
    // The firmware's feature score-f32 must reach the core of this build script too, or the monitor
    // digests of host and target would come from different arithmetics.
    let f32_score = env::var_os("CARGO_FEATURE_SCORE_F32").is_some();
    assert_eq!(Arithmetic::CONFIGURED == Arithmetic::CompensatedF32, f32_score, "score-f32 on the host's core");
    // Both presets and the monitor must see Interrupts and Recoveries, or the check proves little.
    for (name, tally) in [("paper", &paper), ("reference_eval", &reference), ("monitor", &monitor)] {
        assert!(tally.interrupts > 0 && tally.recoveries > 0, "{name}: the workload fires no events: {tally:?}");
    }

    let mut text = String::from("// Written by build.rs: the workload run through vla-corrector-core on the host.\n");
    text += &constant("PAPER", "`Detector::<15>`, preset `paper`, over `SCORES`.", &paper);
    text += &constant("REFERENCE_EVAL", "`Detector::<15>`, preset `reference_eval`, over `SCORES`.", &reference);
    text += &constant("MONITOR", "The monitor run (`workload::monitor_run`).", &monitor);
    writeln!(
        text,
        "/// The bits of the standalone scores, `workload::SCORE_RUNS` in order.\npub const SCORE_BITS: [u64; {}] = [{}];",
        scores.len(),
        scores.join(", ")
    )
    .expect("write to a String");
    fs::write(out.join("expected.rs"), text).expect("write expected.rs");
    corrector_cases(&out);
}

/// The golden corrector cases of the torch reference (fixtures/CORRECTOR_GOLDEN.md).
const CASES: [&str; 4] = ["w_change", "l1", "a7", "tiny"];
/// The reference's tolerances (max-abs error relative to max |reference|; losses absolute), as the
/// core's golden tests use them.
const TOL_FORWARD: f64 = 1e-5;
const TOL_GRAD: f64 = 1e-4;
const TOL_LOSS: f64 = 1e-5;

/// A safetensors file's f32 tensors (shape, values) and its metadata.
struct Tensors {
    map: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    meta: BTreeMap<String, String>,
}

impl Tensors {
    fn read(path: &Path) -> Self {
        println!("cargo::rerun-if-changed={}", path.display());
        let bytes = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).expect("safetensors header");
        let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors file");
        let map = st
            .iter()
            .map(|(name, v)| {
                assert_eq!(v.dtype(), safetensors::Dtype::F32, "{}: {name}", path.display());
                let data = v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
                (name.to_string(), (v.shape().to_vec(), data))
            })
            .collect();
        Self { map, meta: meta.metadata().clone().unwrap_or_default().into_iter().collect() }
    }

    fn get(&self, name: &str) -> &[f32] {
        &self.map.get(name).unwrap_or_else(|| panic!("no tensor {name}")).1
    }

    fn meta(&self, key: &str) -> usize {
        self.meta[key].parse().expect("an integer")
    }
}

/// `max |x - r| / max |r|`.
fn rel_err(x: &[f32], r: &[f32]) -> f64 {
    assert_eq!(x.len(), r.len());
    let den = r.iter().map(|v| f64::from(v.abs())).fold(0.0, f64::max).max(f64::MIN_POSITIVE);
    x.iter().zip(r).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).fold(0.0, f64::max) / den
}

/// Floats of the buffer `corrector::run` cuts its workspace and outputs from, on `kernel`.
fn buffer_len(case: &corrector::GoldenCase<'_>, kernel: Blocked) -> usize {
    let corrector = case.corrector(kernel).expect("the case's corrector");
    let tokens = case.z.len() / case.dims[0];
    corrector.workspace_len(tokens).expect("a workspace length")
        + 2 * case.z.len()
        + case.dims[1]
        + 5 * case.chunk.numel()
}

/// `values` as a Rust slice expression (`{:?}` of an f32 reads back as the same f32).
fn floats(values: &[f32]) -> String {
    let items: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    format!("&[{}]", items.join(", "))
}

/// Runs, checks and writes every case (module documentation, item 3).
fn corrector_cases(out: &Path) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/golden/corrector");
    let kernel = Blocked::with_choice(KernelChoice::Portable).expect("the portable kernel exists everywhere");
    let mut text = String::from(
        "// Written by build.rs from fixtures/golden/corrector (the torch reference's cases).\n\
         use vla_corrector_core::{ChunkShape, TensorView};\nuse crate::corrector::GoldenCase;\n\n",
    );
    let mut digests = Vec::new();
    let mut buffer = 0;
    writeln!(
        text,
        "/// The golden cases, weights and inputs.\npub static CASES: [GoldenCase<'static>; {}] = [",
        CASES.len()
    )
    .expect("write to a String");
    for name in CASES {
        let dir = root.join(name);
        println!("cargo::rerun-if-changed={}", dir.join("config.json").display());
        let config: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(dir.join("config.json")).expect("config.json")).expect("json");
        let dim = |k: &str| usize::try_from(config[k].as_u64().expect("an integer")).expect("usize");
        let widths: Vec<usize> = config["widths"]
            .as_array()
            .expect("widths")
            .iter()
            .map(|w| usize::try_from(w.as_u64().expect("an integer")).expect("usize"))
            .collect();
        let eps = config["layer_norm_eps"].as_f64().expect("eps") as f32;
        let model = Tensors::read(&dir.join("model.safetensors"));
        let io = Tensors::read(&dir.join("io.safetensors"));
        let tensors: Vec<(&str, TensorView<'_>)> =
            model.map.iter().map(|(n, (s, d))| (n.as_str(), TensorView { shape: s, data: d })).collect();
        let scalar = |n: &str| io.get(n)[0];
        let case = corrector::GoldenCase {
            name,
            dims: [dim("token_dim"), dim("action_dim"), dim("action_embed_dim")],
            widths: &widths,
            eps,
            tensors: &tensors,
            z: io.get("z"),
            a: io.get("a"),
            target: io.get("target"),
            v: io.get("v"),
            x_tau: io.get("x_tau"),
            x0: io.get("x0"),
            euler_x1: io.get("euler_x1"),
            vf_c: io.get("vf_c"),
            vf_b: io.get("vf_b"),
            tau: scalar("tau"),
            eta: scalar("eta"),
            chunk: ChunkShape { len: io.meta("chunk_len"), dim: io.meta("action_space_dim") },
            steps: io.meta("euler_steps"),
            apply_every: io.meta("apply_every"),
        };
        let len = buffer_len(&case, kernel);
        buffer = buffer.max(len);
        let mut buf = vec![0.0f32; len];
        let outputs = corrector::run(&case, kernel, &mut buf, &mut (), &mut ()).expect("the case runs on the host");
        for (what, got, want, tol) in [
            ("forward_out", &*outputs.forward, "forward_out", TOL_FORWARD),
            ("the session's prediction", &*outputs.predicted, "forward_out", TOL_FORWARD),
            ("grad_a", &*outputs.grad, "grad_a", TOL_GRAD),
            ("v_guided", &*outputs.v_guided, "v_guided", TOL_GRAD),
            ("x0_guided", &*outputs.x0_guided, "x0_guided", TOL_GRAD),
            ("euler_out_plain", &*outputs.euler_plain, "euler_out_plain", TOL_FORWARD),
            ("euler_out_guided", &*outputs.euler_guided, "euler_out_guided", TOL_GRAD),
        ] {
            let err = rel_err(got, io.get(want));
            assert!(err <= tol, "{name}: {what} is {err:e} from the torch reference (tolerance {tol:e})");
        }
        for (loss, want) in outputs.losses.iter().zip(["loss", "loss_hat", "x0_loss"]) {
            let err = (f64::from(*loss) - f64::from(scalar(want))).abs();
            assert!(err <= TOL_LOSS, "{name}: {want} is {err:e} from the torch reference");
        }
        digests.push(corrector::digest(&outputs));

        writeln!(
            text,
            "    GoldenCase {{\n        name: {name:?},\n        dims: {:?},\n        widths: &{widths:?},\n        \
             eps: {eps:?},\n        tensors: &[",
            case.dims
        )
        .expect("write to a String");
        for (n, (shape, data)) in &model.map {
            writeln!(text, "            ({n:?}, TensorView {{ shape: &{shape:?}, data: {} }}),", floats(data))
                .expect("write to a String");
        }
        text += "        ],\n";
        for field in ["z", "a", "target", "v", "x_tau", "x0", "euler_x1", "vf_c", "vf_b"] {
            writeln!(text, "        {field}: {},", floats(io.get(field))).expect("write to a String");
        }
        writeln!(
            text,
            "        tau: {:?},\n        eta: {:?},\n        chunk: ChunkShape {{ len: {}, dim: {} }},\n        \
             steps: {},\n        apply_every: {},\n    }},",
            case.tau, case.eta, case.chunk.len, case.chunk.dim, case.steps, case.apply_every
        )
        .expect("write to a String");
    }
    text += "];\n";
    writeln!(text, "/// The digests of the host's results (`corrector::digest`), case by case.\npub const DIGESTS: [u64; {}] = [{}];", digests.len(), digests.iter().map(|d| format!("{d:#018x}")).collect::<Vec<_>>().join(", ")).expect("write to a String");
    writeln!(text, "/// Floats of the buffer the largest case needs.\npub const BUFFER: usize = {buffer};")
        .expect("write to a String");
    fs::write(out.join("corrector_cases.rs"), text).expect("write corrector_cases.rs");
}
