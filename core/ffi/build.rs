//! Sets `cfg(vlac_core_std)` when the core of this build links `std` (see the core's build script), so
//! that the crate's own `no_std` panic handler is left out and std's is used.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(vlac_core_std)");
    println!("cargo::rerun-if-env-changed=DEP_VLA_CORRECTOR_CORE_STD");
    if std::env::var_os("DEP_VLA_CORRECTOR_CORE_STD").is_some() {
        println!("cargo::rustc-cfg=vlac_core_std");
    }
}
