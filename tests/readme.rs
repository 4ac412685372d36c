//! README.md's Rust examples, compiled (and, but for `no_run` ones, run) as doctests:
//! `cargo test -p vla-corrector-tests --doc`. Nothing else lives here.
#![doc = include_str!("../README.md")]

/// The Rust examples of `docs/core.md`, doctests like README's.
#[doc = include_str!("../docs/core.md")]
pub mod core_doc {}
