//! The full Latent-space Vision Monitor end to end: a corrector loaded from disk predicts, the
//! monitor detects a disturbance, and the guided replan steers the first action of the new chunk.

use std::path::Path;

use vla_corrector_core::corrector::{ChunkShape, Corrector, CorrectorPredictor, LoadedCorrector, OggSchedule, euler};
use vla_corrector_core::{DetectorConfig, Event, LagDims, Monitor};

/// A deterministic generator in [-1, 1).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

#[test]
fn disturbance_interrupts_and_the_guided_replan_moves_only_the_first_action() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/corrector/w_change");
    let loaded = LoadedCorrector::from_dir(&dir).expect("golden corrector loads");
    let corrector = Corrector::new(loaded.weights().expect("weights"));
    let (d, a_dim) = (corrector.config().token_dim(), corrector.config().action_dim());
    let tokens = 3;
    let mut workspace = vec![0.0f32; corrector.workspace_len(tokens).unwrap()];
    let mut world_ws = vec![0.0f32; corrector.workspace_len(tokens).unwrap()];

    let dims = LagDims::new(1, tokens, d, a_dim).unwrap();
    let mut storage = vec![0.0f32; dims.monitor_storage_len()];
    let predictor = CorrectorPredictor::new(corrector, &mut workspace);
    let mut monitor = Monitor::<_, _, 15>::new(dims, DetectorConfig::paper(), predictor, &mut storage).unwrap();

    // The world moves as the corrector predicts (plus noise) until step 40, then against it.
    let mut rng = Rng(11);
    let mut z: Vec<f32> = (0..tokens * d).map(|_| rng.next()).collect();
    let mut dz = vec![0.0f32; z.len()];
    let mut interrupt_at = None;
    for t in 0..60 {
        let a: Vec<f32> = (0..a_dim).map(|i| (0.2 * t as f32 + i as f32).sin()).collect();
        let report = monitor.step(&z, &a).unwrap();
        if report.event == Event::Interrupt {
            interrupt_at = Some(t);
            break;
        }
        corrector.forward(&z, &a, &mut dz, &mut world_ws).unwrap();
        let sign = if t < 40 { 1.0 } else { -1.0 };
        for (zi, d) in z.iter_mut().zip(&dz) {
            *zi += sign * d + 0.01 * rng.next();
        }
    }
    let t = interrupt_at.expect("the disturbance fires an Interrupt");
    assert!(t > 40, "no false alarm before the disturbance (interrupt at {t})");

    // The guided replan, straight from the monitor's payload and predictor.
    let chunk = ChunkShape { len: 6, dim: a_dim + 2 };
    let x1: Vec<f32> = (0..chunk.numel()).map(|_| rng.next()).collect();
    let c: Vec<f32> = (0..chunk.numel()).map(|_| 0.5 * rng.next()).collect();
    let field = |x: &[f32], _tau: f32, v: &mut [f32]| {
        for ((v, x), c) in v.iter_mut().zip(x).zip(&c) {
            *v = x - c;
        }
        Ok::<(), ()>(())
    };
    let mut plain = vec![0.0f32; chunk.numel()];
    let mut v = vec![0.0f32; chunk.numel()];
    euler(&x1, &mut plain, &mut v, 10, field).unwrap();

    let (guidance, predictor) = monitor.guided().expect("guidance after the Interrupt");
    let target = guidance.target.to_vec();
    let latent = guidance.latent.to_vec();
    let mut session = predictor.session(guidance.latent, guidance.target).unwrap();
    let mut guided = vec![0.0f32; chunk.numel()];
    session.guided_euler(&x1, &mut guided, &mut v, chunk, 10, OggSchedule { eta: 1.0, apply_every: 1 }, field).unwrap();

    for (i, (g, p)) in guided.iter().zip(&plain).enumerate() {
        let steered = i < a_dim; // row 0, the corrector's action columns
        assert_eq!(steered, g != p, "element {i}: guided {g}, plain {p}");
    }
    // Guidance lowers the OGG loss of the first action.
    let mut grad = vec![0.0f32; a_dim];
    let mut loss =
        |a: &[f32], grad: &mut [f32]| corrector.loss_and_grad(&latent, a, &target, grad, &mut world_ws).unwrap();
    let (guided_loss, plain_loss) = (loss(&guided[..a_dim], &mut grad), loss(&plain[..a_dim], &mut grad));
    assert!(guided_loss < plain_loss, "guided loss {guided_loss} >= plain {plain_loss}");
}

/// What a long-lived host object (a Python class, a ROS node) holds: one plain, `'static` value that
/// owns its weights, workspace and storage, with no lifetimes, leaks or self-references.
type OwnedMonitor = Monitor<CorrectorPredictor<LoadedCorrector, Vec<f32>>, Vec<f32>, 15>;

#[test]
fn an_owned_monitor_matches_the_borrowed_one_step_for_step() {
    fn hold<T: 'static>(value: T) -> T {
        value
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/corrector/w_change");
    let loaded = LoadedCorrector::from_dir(&dir).expect("golden corrector loads");
    let borrowed_corrector = Corrector::new(loaded.weights().expect("weights"));
    let (d, a_dim) = (borrowed_corrector.config().token_dim(), borrowed_corrector.config().action_dim());
    let tokens = 2;
    let dims = LagDims::new(1, tokens, d, a_dim).unwrap();
    let ws_len = borrowed_corrector.workspace_len(tokens).unwrap();

    let mut workspace = vec![0.0f32; ws_len];
    let mut storage = vec![0.0f32; dims.monitor_storage_len()];
    let predictor = CorrectorPredictor::new(borrowed_corrector, &mut workspace[..]);
    let mut borrowed = Monitor::<_, _, 15>::new(dims, DetectorConfig::paper(), predictor, &mut storage[..]).unwrap();

    let owned_loaded = LoadedCorrector::from_dir(&dir).expect("golden corrector loads");
    let predictor = CorrectorPredictor::new(Corrector::new(owned_loaded), vec![0.0f32; ws_len]);
    let mut owned: OwnedMonitor =
        hold(Monitor::new(dims, DetectorConfig::paper(), predictor, vec![0.0f32; dims.monitor_storage_len()]).unwrap());

    let world = Corrector::new(loaded.weights().expect("weights"));
    let mut world_ws = vec![0.0f32; ws_len];
    let mut rng = Rng(5);
    let mut z: Vec<f32> = (0..tokens * d).map(|_| rng.next()).collect();
    let mut dz = vec![0.0f32; z.len()];
    let mut interrupts = 0;
    for t in 0..50 {
        let a: Vec<f32> = (0..a_dim).map(|i| (0.2 * t as f32 + i as f32).sin()).collect();
        let report = borrowed.step(&z, &a).unwrap();
        assert_eq!(owned.step(&z, &a).unwrap(), report, "step {t}");
        if report.event == Event::Interrupt {
            interrupts += 1;
            let (g, p) = owned.guided().unwrap();
            let target = g.target.to_vec();
            assert_eq!(target, borrowed.guidance().unwrap().target);
            let mut grad = vec![0.0f32; a_dim];
            let owned_loss = p.session(g.latent, g.target).unwrap().loss_and_grad(&a, &mut grad).unwrap();
            let (g, p) = borrowed.guided().unwrap();
            let borrowed_loss = p.session(g.latent, g.target).unwrap().loss_and_grad(&a, &mut grad).unwrap();
            assert_eq!(owned_loss.to_bits(), borrowed_loss.to_bits());
        }
        // The world moves as the corrector predicts (plus noise) until step 30, then against it.
        world.forward(&z, &a, &mut dz, &mut world_ws).unwrap();
        let sign = if t < 30 { 1.0 } else { -1.0 };
        z.iter_mut().zip(&dz).for_each(|(v, d)| *v += sign * d + 0.01 * rng.next());
    }
    assert!(interrupts > 0, "the episode should interrupt at least once");
}
