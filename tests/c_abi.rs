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

/// Builds `libvla_corrector.a` in release mode (the way a C user would), once per test run, in a
/// target directory of its own so that it does not wait on the lock of the outer `cargo test`.
fn static_library() -> &'static Path {
    static LIB: OnceLock<PathBuf> = OnceLock::new();
    LIB.get_or_init(|| {
        let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ffi");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args(["build", "--release", "--quiet", "-p", "vla-corrector-ffi", "--target-dir"])
            .arg(&target)
            .current_dir(repo_root())
            .status()
            .expect("run cargo");
        assert!(status.success(), "building the static library failed");
        target.join("release/libvla_corrector.a")
    })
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
    let lib = static_library();
    let out = Command::new("nm").arg("--format=posix").arg(lib).output().expect("run nm (binutils)");
    assert!(out.status.success(), "nm failed: {}", String::from_utf8_lossy(&out.stderr));
    let symbols = String::from_utf8(out.stdout).expect("nm prints text");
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
    let mut names = symbols.lines().filter_map(|l| l.split_whitespace().next());
    let found: Vec<&str> = names.by_ref().filter(|name| forbidden.contains(name)).collect();
    assert!(found.is_empty(), "the static library references allocator symbols: {found:?}");
    assert!(symbols.contains("vlac_monitor_step"), "nm saw no exported symbol: wrong file?");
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
}
