//! Storage as a type parameter: a monitor owns a `Vec`, a `Box<[f32]>` or an array as well as it
//! borrows a slice, and storage whose `AsRef`/`AsMut` shrinks after construction (a misbehaving host
//! type) is an error value, never a panic or an out-of-bounds access.

use std::cell::Cell;
use std::rc::Rc;

use vla_corrector_core::{DetectorConfig, Event, LagDims, LatentLag, Monitor, Predictor, StepError};

/// `dZ_hat = a[0]` everywhere.
struct Constant;

impl Predictor for Constant {
    type Error = core::convert::Infallible;

    fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        out.fill(a[0]);
        Ok(())
    }
}

fn dims() -> LagDims {
    LagDims::new(1, 2, 4, 1).unwrap()
}

/// A drifting latent that turns against the prediction after step 30.
fn latent(t: usize) -> [f32; 8] {
    core::array::from_fn(|i| if t < 30 { t as f32 } else { 60.0 - t as f32 } + 0.01 * ((i * 7 + t * 3) % 5) as f32)
}

/// Every report, and the guidance target at each Interrupt, of one episode.
fn episode<S: AsRef<[f32]> + AsMut<[f32]>>(storage: S) -> Vec<(vla_corrector_core::Report, Option<Vec<f32>>)> {
    let mut monitor = Monitor::<_, _, 15>::new(dims(), DetectorConfig::reference_eval(), Constant, storage).unwrap();
    (0..60)
        .map(|t| {
            let report = monitor.step(&latent(t), &[1.0]).unwrap();
            let target = (report.event == Event::Interrupt).then(|| monitor.guidance().unwrap().target.to_vec());
            (report, target)
        })
        .collect()
}

#[test]
fn owned_and_borrowed_storage_give_the_same_episode() {
    let n = dims().monitor_storage_len();
    let mut slice = vec![0.0f32; n];
    let borrowed = episode(&mut slice[..]);
    assert!(borrowed.iter().any(|(r, _)| r.event == Event::Interrupt), "the episode should interrupt");
    assert_eq!(episode(vec![0.0f32; n]), borrowed);
    assert_eq!(episode(vec![0.0f32; n].into_boxed_slice()), borrowed);
    assert_eq!(episode([0.0f32; 56]), borrowed, "dims changed: update the array length to {n}");
}

#[test]
fn into_parts_gives_the_storage_back() {
    let dims = dims();
    let monitor = Monitor::<_, _, 15>::new(dims, DetectorConfig::paper(), Constant, vec![0.5; 100]).unwrap();
    let (_, storage) = monitor.into_parts();
    assert_eq!(storage.len(), 100);
    let lag = LatentLag::new(dims, storage).unwrap();
    assert_eq!(lag.into_storage().len(), 100);
}

/// Storage whose visible length the test can cut after construction, through a shared handle.
struct Shrinking {
    data: Vec<f32>,
    visible: Rc<Cell<usize>>,
}

impl AsRef<[f32]> for Shrinking {
    fn as_ref(&self) -> &[f32] {
        &self.data[..self.visible.get()]
    }
}

impl AsMut<[f32]> for Shrinking {
    fn as_mut(&mut self) -> &mut [f32] {
        &mut self.data[..self.visible.get()]
    }
}

#[test]
fn storage_that_shrinks_is_an_error_not_a_panic() {
    let n = dims().monitor_storage_len();
    for visible in [n - 1, dims().lag_storage_len(), dims().lag_storage_len() - 1, 3, 0] {
        let handle = Rc::new(Cell::new(n));
        let storage = Shrinking { data: vec![0.0; n], visible: Rc::clone(&handle) };
        let mut monitor =
            Monitor::<_, _, 15>::new(dims(), DetectorConfig::reference_eval(), Constant, storage).unwrap();
        let mut t = 0;
        while monitor.guidance().is_none() {
            monitor.step(&latent(t), &[1.0]).unwrap();
            t += 1;
        }
        handle.set(visible);
        let steps = monitor.steps();
        // Reads see no guidance rather than stale or out-of-range data; a step that cannot stage its
        // data is an error and changes nothing.
        assert!(monitor.guidance().is_none(), "visible {visible}");
        if visible < dims().lag_storage_len() {
            assert_eq!(monitor.step(&latent(t), &[1.0]), Err(StepError::Storage), "visible {visible}");
            assert_eq!(monitor.steps(), steps);
        }
        handle.set(n);
        monitor.step(&latent(t), &[1.0]).unwrap();
        assert_eq!(monitor.steps(), steps + 1);
    }
}
