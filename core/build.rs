//! Tells the crates that depend on this one whether this build links `std`: with the feature `std`,
//! they see `DEP_VLA_CORRECTOR_CORE_STD=1` (`links` metadata). The C ABI crate uses it to define its
//! `no_std` panic handler only when no `std` is there to provide one, however the feature was enabled
//! (directly, or unified in from another crate of the same build).
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_STD").is_some() {
        println!("cargo::metadata=std=1");
    }
}
