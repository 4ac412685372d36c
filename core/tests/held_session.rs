//! [`HeldSession`]: a guided call that owns its corrector and storage gives, bit for bit, what the
//! borrowed [`GuidedSession`] gives, for as many updates as the caller makes; and its bad inputs are
//! errors that hand nothing half-built back.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use vla_corrector_core::corrector::{ChunkShape, Corrector, CorrectorError, HeldSession, LoadedCorrector, OggSchedule};

fn golden(case: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/corrector").join(case)
}

/// Deterministic inputs of the right shapes: `(z, target, x_tau, v)` for `l` tokens and a chunk.
fn inputs(loaded: &LoadedCorrector, l: usize, chunk: ChunkShape) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = loaded.config().token_dim();
    let wave = |n: usize, f: f32| (0..n).map(|i| ((i as f32) * f).sin()).collect::<Vec<f32>>();
    (wave(l * d, 0.37), wave(l * d, 0.91), wave(chunk.numel(), 0.53), wave(chunk.numel(), 0.29))
}

#[test]
fn a_held_session_matches_the_borrowed_one_bit_for_bit() {
    for case in ["tiny", "a7", "l1", "w_change"] {
        let loaded = LoadedCorrector::from_dir(golden(case)).unwrap();
        let (l, na) = (3, loaded.config().action_dim());
        let chunk = ChunkShape { len: 4, dim: na + 2 };
        let (z, target, x_tau, v0) = inputs(&loaded, l, chunk);

        let borrowed = Corrector::new(&loaded);
        let mut ws = vec![0.0f32; borrowed.workspace_len(l).unwrap()];
        let mut s = borrowed.session(&z, &target, &mut ws).unwrap();
        let (mut v_ref, mut x0_ref) = (v0.clone(), x_tau.clone());
        let mut losses_ref = Vec::new();
        for tau in [1.0, 0.8, 0.6] {
            losses_ref.push(s.guide_velocity(&mut v_ref, &x_tau, tau, 1.0, chunk).unwrap().loss.to_bits());
            losses_ref.push(s.guide_x0(&mut x0_ref, 0.5, chunk).unwrap().loss.to_bits());
        }

        let owned = Corrector::new(LoadedCorrector::from_dir(golden(case)).unwrap());
        let len = owned.held_session_len(l).unwrap();
        let mut held = HeldSession::new(owned, &z, &target, vec![0.0f32; len]).unwrap();
        assert_eq!(held.tokens(), l);
        let (mut v, mut x0) = (v0.clone(), x_tau.clone());
        let mut losses = Vec::new();
        // A fresh `session()` per update, as a host object makes one per call.
        for tau in [1.0, 0.8, 0.6] {
            losses
                .push(held.session().unwrap().guide_velocity(&mut v, &x_tau, tau, 1.0, chunk).unwrap().loss.to_bits());
            losses.push(held.session().unwrap().guide_x0(&mut x0, 0.5, chunk).unwrap().loss.to_bits());
        }
        assert_eq!(losses, losses_ref, "{case}: losses");
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&v), bits(&v_ref), "{case}: guided velocity");
        assert_eq!(bits(&x0), bits(&x0_ref), "{case}: guided x0");
        assert!(bits(&v) != bits(&v0), "{case}: guidance should move the velocity");
    }
}

#[test]
fn a_held_session_on_a_borrowed_slice_needs_no_allocation_of_its_own() {
    let loaded = LoadedCorrector::from_dir(golden("tiny")).unwrap();
    let chunk = ChunkShape { len: 2, dim: loaded.config().action_dim() };
    let (z, target, x1, _) = inputs(&loaded, 2, chunk);
    let corrector = Corrector::new(&loaded);
    let mut storage = vec![0.0f32; corrector.held_session_len(2).unwrap()];
    let mut held = HeldSession::new(corrector, &z, &target, &mut storage[..]).unwrap();
    let (mut out, mut v) = (vec![0.0; x1.len()], vec![0.0; x1.len()]);
    let field = |x: &[f32], tau: f32, v: &mut [f32]| -> Result<(), ()> {
        v.iter_mut().zip(x).for_each(|(v, x)| *v = x * tau);
        Ok(())
    };
    held.session().unwrap().guided_euler(&x1, &mut out, &mut v, chunk, 5, OggSchedule::default(), field).unwrap();
    assert!(out.iter().all(|v| v.is_finite()));
    let (_, back) = held.into_parts();
    assert_eq!(back.len(), storage_len_of(&loaded, 2));
}

fn storage_len_of(loaded: &LoadedCorrector, l: usize) -> usize {
    Corrector::new(loaded).held_session_len(l).unwrap()
}

#[test]
fn bad_inputs_are_errors() {
    let loaded = LoadedCorrector::from_dir(golden("tiny")).unwrap();
    let d = loaded.config().token_dim();
    let len = storage_len_of(&loaded, 2);
    let new = |z: &[f32], t: &[f32], n: usize| HeldSession::new(Corrector::new(&loaded), z, t, vec![0.0f32; n]).err();
    let (z, t) = (vec![0.5f32; 2 * d], vec![0.25f32; 2 * d]);
    assert!(matches!(new(&z[..2 * d - 1], &t, len), Some(CorrectorError::Tokens { .. })));
    assert!(matches!(new(&z, &t[..d], len), Some(CorrectorError::Shape(_))));
    let mut bad = t.clone();
    bad[3] = f32::NAN;
    assert!(matches!(new(&z, &bad, len), Some(CorrectorError::NonFinite { what: "target", index: 3 })));
    assert!(matches!(new(&z, &t, len - 1), Some(CorrectorError::Workspace { .. })));
    assert!(new(&z, &t, len).is_none());
}

/// Storage whose `AsMut` shrinks after construction (a misbehaving host type): `new` and `session()`
/// are errors, never a panic.
#[test]
fn storage_that_shrinks_is_an_error() {
    struct Shrinking {
        data: Vec<f32>,
        shrunk: Rc<Cell<bool>>,
    }
    impl AsRef<[f32]> for Shrinking {
        fn as_ref(&self) -> &[f32] {
            &self.data
        }
    }
    impl AsMut<[f32]> for Shrinking {
        fn as_mut(&mut self) -> &mut [f32] {
            let n = if self.shrunk.get() { 3 } else { self.data.len() };
            &mut self.data[..n]
        }
    }
    let loaded = LoadedCorrector::from_dir(golden("tiny")).unwrap();
    let d = loaded.config().token_dim();
    let (z, t) = (vec![0.1; d], vec![0.2; d]);
    let shrunk = Rc::new(Cell::new(true));
    let storage = || Shrinking { data: vec![0.0; storage_len_of(&loaded, 1)], shrunk: Rc::clone(&shrunk) };
    let early = HeldSession::new(Corrector::new(&loaded), &z, &t, storage());
    assert!(matches!(early.err(), Some(CorrectorError::Workspace { .. })));
    shrunk.set(false);
    let mut held = HeldSession::new(Corrector::new(&loaded), &z, &t, storage()).unwrap();
    assert!(held.session().is_ok());
    shrunk.set(true);
    assert!(matches!(held.session().err(), Some(CorrectorError::Shape(_))));
}
