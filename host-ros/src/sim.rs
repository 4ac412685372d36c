//! A simulated latent world for demos and tests: `Z_{t+1} = Z_t + gain * tile(a_t) + noise`, with the
//! response reversed on a disturbance window, which a [`crate::engine::Model::ActionTiled`] model
//! with the same gain cannot know about.

use std::ops::Range;

use crate::msg::{ExecutedAction, Header, LatentFrame, Time};

/// The simulated world.
#[derive(Clone, Debug)]
pub struct SimWorld {
    z: Vec<f32>,
    tokens: u32,
    dim: u32,
    action: usize,
    gain: f32,
    disturb: Range<u64>,
    rng: u64,
    t: u64,
    /// Stamp of step 0 (ns).
    pub start_ns: i64,
    /// Stamp period (ns).
    pub period_ns: i64,
}

impl SimWorld {
    /// A world of `tokens x dim` latents and `action` action values.
    #[must_use]
    pub fn new(tokens: u32, dim: u32, action: usize, gain: f32, disturb: Range<u64>, seed: u64) -> Self {
        let n = tokens as usize * dim as usize;
        Self {
            z: vec![0.0; n],
            tokens,
            dim,
            action: action.max(1),
            gain,
            disturb,
            rng: seed | 1,
            t: 0,
            start_ns: 1_700_000_000_000_000_000,
            period_ns: 50_000_000,
        }
    }

    fn noise(&mut self) -> f32 {
        // xorshift64*: deterministic, no dependency.
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        let x = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40;
        (x as f32 / (1u64 << 24) as f32) - 0.5
    }

    /// The stamp of step `t`.
    #[must_use]
    pub fn stamp(&self, t: u64) -> Time {
        let ns = self.start_ns.saturating_add(self.period_ns.saturating_mul(i64::try_from(t).unwrap_or(i64::MAX)));
        Time::from_nanos(ns).unwrap_or_default()
    }

    /// The next step's latent and executed action; then the world moves.
    pub fn step(&mut self) -> (LatentFrame, ExecutedAction) {
        let t = self.t;
        let header = Header { stamp: self.stamp(t), frame_id: "sim_camera".into() };
        let latent = LatentFrame { header: header.clone(), tokens: self.tokens, dim: self.dim, data: self.z.clone() };
        let phase = t as f32 * 0.1;
        let a: Vec<f32> = (0..self.action).map(|j| (phase + j as f32).sin()).collect();
        let sign = if self.disturb.contains(&t) { -1.0 } else { 1.0 };
        for i in 0..self.z.len() {
            let n = self.noise();
            self.z[i] += sign * self.gain * a[i % a.len()] + 0.05 * n;
        }
        self.t += 1;
        (latent, ExecutedAction { header, data: a })
    }
}
