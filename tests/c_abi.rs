//! The C ABI end to end: the committed header is what cbindgen generates, the release static library
//! references no allocator symbol, and a C program compiled with the system compiler links it and
//! replays every golden trace.
//!
//! Set `VLAC_BLESS=1` to rewrite the header instead of comparing it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

fn ffi_dir() -> PathBuf {
    repo_root().join("core/ffi")
}

/// Builds `libvla_corrector.a` in release mode with `features` (the way a C user would), in a target
/// directory of its own (`name`) so that it does not wait on the lock of the outer `cargo test`.
fn build_static_library(name: &str, features: &[&str]) -> PathBuf {
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "--release", "--quiet", "-p", "vla-corrector-ffi", "--target-dir"]).arg(&target);
    if !features.is_empty() {
        cmd.arg("--features").arg(features.join(","));
    }
    let status = cmd.current_dir(repo_root()).status().expect("run cargo");
    assert!(status.success(), "building the static library ({name}) failed");
    target.join("release/libvla_corrector.a")
}

/// The shipped static library, built once per test run.
fn static_library() -> &'static Path {
    static LIB: OnceLock<PathBuf> = OnceLock::new();
    LIB.get_or_init(|| build_static_library("ffi", &[]))
}

/// `nm --format=posix` of `lib`: `(name, type)` per symbol.
fn symbols(lib: &Path) -> Vec<(String, String)> {
    let out = Command::new("nm").arg("--format=posix").arg(lib).output().expect("run nm (binutils)");
    assert!(out.status.success(), "nm failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).expect("nm prints text");
    text.lines()
        .filter_map(|l| {
            let mut fields = l.split_whitespace();
            Some((fields.next()?.to_owned(), fields.next()?.to_owned()))
        })
        .collect()
}

/// Links an empty C program against `lib`, keeping the exported functions `roots` alive
/// (`--undefined`), with or without `--gc-sections`; the linker's complaint on failure.
fn link_keeping(lib: &Path, roots: &[&str], gc_sections: bool) -> Result<(), String> {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let main = dir.join("empty_main.c");
    std::fs::write(&main, "int main(void) { return 0; }\n").expect("write empty_main.c");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let mut cmd = Command::new(cc);
    cmd.arg(&main).arg("-o").arg(dir.join("empty_main"));
    if gc_sections {
        cmd.arg("-Wl,--gc-sections");
    }
    cmd.args(roots.iter().map(|r| format!("-Wl,--undefined={r}"))).arg(lib).arg("-lm");
    let out = cmd.output().expect("run the C compiler");
    if out.status.success() { Ok(()) } else { Err(String::from_utf8_lossy(&out.stderr).into_owned()) }
}

#[test]
fn committed_header_is_what_cbindgen_generates() {
    let config = cbindgen::Config::from_file(ffi_dir().join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_crate(ffi_dir())
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header");
    let mut generated = Vec::new();
    bindings.write(&mut generated);
    let path = ffi_dir().join("include/vla_corrector.h");
    if std::env::var_os("VLAC_BLESS").is_some() {
        std::fs::write(&path, &generated).expect("write header");
    }
    let committed = std::fs::read(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "{} is stale: regenerate it with `VLAC_BLESS=1 cargo test -p vla-corrector-tests --test c_abi`",
        path.display()
    );
}

#[test]
fn static_library_references_no_allocator() {
    let symbols = symbols(static_library());
    let forbidden = [
        "__rust_alloc",
        "__rust_dealloc",
        "__rust_realloc",
        "__rust_alloc_zeroed",
        "malloc",
        "calloc",
        "realloc",
        "free",
    ];
    let found: Vec<&str> =
        symbols.iter().map(|(name, _)| name.as_str()).filter(|name| forbidden.contains(name)).collect();
    assert!(found.is_empty(), "the static library references allocator symbols: {found:?}");
    assert!(symbols.iter().any(|(name, _)| name == "vlac_monitor_step"), "nm saw no exported symbol: wrong file?");
}

/// The exported `vlac_*` functions of `lib`.
fn exported_functions(lib: &Path) -> Vec<String> {
    symbols(lib).into_iter().filter(|(name, kind)| name.starts_with("vlac_") && kind == "T").map(|(n, _)| n).collect()
}

/// The link check of the feature `panic-never`: `Ok` when no exported function reaches a panic, or the
/// exported functions that do (each linked alone) with the linker's message.
///
/// With `panic-never` the library's panic handler calls `vlac_error_a_panic_path_is_reachable`, which
/// exists nowhere. Linked with `--gc-sections` and every exported function kept alive (`--undefined`),
/// the handler's code survives, and the link fails, exactly when some exported function can reach a
/// panic (fat LTO removes the handler from the library altogether when nothing reaches it).
fn panic_reachability(lib: &Path) -> Result<(), (Vec<String>, String)> {
    let exported = exported_functions(lib);
    let roots: Vec<&str> = exported.iter().map(String::as_str).collect();
    link_keeping(lib, &roots, true).map_err(|message| {
        let reaching = roots.iter().filter(|f| link_keeping(lib, &[f], true).is_err()).map(|f| (*f).to_owned());
        (reaching.collect(), message)
    })
}

const PANIC_MARKER: &str = "vlac_error_a_panic_path_is_reachable";

/// Panic freedom of the whole C API as a link-time fact.
#[test]
fn no_panic_path_is_reachable_from_any_exported_function() {
    let lib = build_static_library("ffi-panic-never", &["panic-never"]);
    let exported = exported_functions(&lib);
    assert!(exported.len() >= 15, "expected the whole C API to be exported, found {exported:?}");
    if let Err((reaching, message)) = panic_reachability(&lib) {
        panic!("a panic path is reachable from {reaching:?} (find it with `objdump -dr` of the library):\n{message}");
    }
}

/// The control: a build that exports one function with a reachable panic (feature `panic-probe`) fails
/// the same check, naming that function and only it.
#[test]
fn the_panic_check_catches_a_reachable_panic() {
    let lib = build_static_library("ffi-panic-probe", &["panic-never", "panic-probe"]);
    let (reaching, message) = panic_reachability(&lib).expect_err("vlac_panic_probe can panic: the link must fail");
    assert_eq!(reaching, ["vlac_panic_probe"], "linker said:\n{message}");
    assert!(message.contains(PANIC_MARKER), "the link failed for another reason:\n{message}");
}

#[test]
fn c_program_replays_every_golden_trace() {
    let lib = static_library();
    let exe = Path::new(env!("CARGO_TARGET_TMPDIR")).join("replay");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let compiled = Command::new(cc)
        .args(["-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-D_POSIX_C_SOURCE=200809L", "-I"])
        .arg(ffi_dir().join("include"))
        .arg(repo_root().join("tests/c/replay.c"))
        .arg(lib)
        .args(["-lm", "-o"])
        .arg(&exe)
        .status()
        .expect("run the C compiler");
    assert!(compiled.success(), "compiling tests/c/replay.c failed");

    let traces_dir = repo_root().join("fixtures/golden/monitor");
    let mut traces: Vec<PathBuf> = std::fs::read_dir(&traces_dir)
        .expect("fixtures/golden/monitor")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "trace"))
        .collect();
    traces.sort();
    assert!(!traces.is_empty(), "no golden traces");
    let out = Command::new(&exe).args(&traces).output().expect("run the replay program");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "C replay failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let guided: u64 =
        stdout.lines().filter_map(|l| l.split(", ").nth(1)?.split_whitespace().next()?.parse::<u64>().ok()).sum();
    assert!(guided > 0, "the C program checked no guidance payload:\n{stdout}");
    let normed: u64 =
        stdout.lines().filter_map(|l| l.split(", ").nth(2)?.split_whitespace().next()?.parse::<u64>().ok()).sum();
    assert!(normed > 0, "the C program checked no motion norms:\n{stdout}");
    assert!(
        stdout.contains("motion_floor rules hold"),
        "the C program did not check the motion floor's rules:\n{stdout}"
    );
}

/// The C block of README.md after `<!-- readme-c-example -->`, as a user would paste it.
fn readme_c_example() -> String {
    let readme = std::fs::read_to_string(repo_root().join("README.md")).expect("README.md");
    let after = readme.split_once("<!-- readme-c-example -->").expect("README.md has the C example marker").1;
    let body = after.split_once("```c\n").expect("a ```c block follows the marker").1;
    body.split_once("\n```").expect("the C block ends").0.to_owned()
}

/// README's C example compiles warning-free as shown, links the shipped library and does what the
/// README says: interrupts only while the world does not follow the model (steps 80..89, plus the
/// `k = 2` steps its lagged score needs and the few steps the smoothed score takes to decay).
#[test]
fn readme_c_example_compiles_and_runs() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let (src, exe) = (dir.join("readme_example.c"), dir.join("readme_example"));
    std::fs::write(&src, readme_c_example()).expect("write the example");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let compiled = Command::new(cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(ffi_dir().join("include"))
        .arg(&src)
        .arg(static_library())
        .args(["-lm", "-o"])
        .arg(&exe)
        .output()
        .expect("run the C compiler");
    assert!(
        compiled.status.success(),
        "README's C example does not compile:\n{}",
        String::from_utf8_lossy(&compiled.stderr)
    );
    let out = Command::new(&exe).output().expect("run the example");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "the example failed:\n{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let steps: Vec<u32> =
        stdout.lines().filter_map(|l| l.strip_prefix("step ")?.split_once(": interrupt")?.0.parse().ok()).collect();
    assert!(!steps.is_empty(), "the example printed no interrupt:\n{stdout}");
    assert!(steps.iter().all(|&t| (80..96).contains(&t)), "interrupts outside steps 80..95:\n{stdout}");
}
