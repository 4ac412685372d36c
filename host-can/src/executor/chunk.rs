//! Action chunks in a fixed-capacity buffer: what a policy emits, joint space, in degrees.

use core::fmt;

/// One action of a chunk: six joint targets and an optional gripper stroke.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Action {
    /// Joint targets J1..J6 in degrees (the protocol's unit; [`Action::from_radians`] converts).
    pub joints_deg: [f64; 6],
    /// Gripper stroke in millimetres (0..=70), sent once per policy step as 0x159 when `Some`;
    /// `None` leaves the gripper alone.
    pub gripper_mm: Option<f64>,
}

impl Action {
    /// Joints in degrees, no gripper command.
    #[must_use]
    pub const fn joints(joints_deg: [f64; 6]) -> Self {
        Self { joints_deg, gripper_mm: None }
    }

    /// Joints in radians (converted to degrees), no gripper command.
    #[must_use]
    pub fn from_radians(joints_rad: [f64; 6]) -> Self {
        Self::joints(joints_rad.map(f64::to_degrees))
    }
}

/// The chunk is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkFull {
    /// The capacity `N`.
    pub capacity: usize,
}

impl fmt::Display for ChunkFull {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the chunk holds at most {} actions", self.capacity)
    }
}

impl std::error::Error for ChunkFull {}

/// Up to `N` actions at the policy rate, stored inline (no allocation): `a_0 .. a_{len-1}`.
///
/// How the executor maps a chunk to time: a chunk installed at tick time `t0` (seconds of the
/// executor's clock) with policy period `P = 1 / policy_hz` reaches action `i` at `t0 + (i + 1) P`;
/// between `t0 + i P` and `t0 + (i + 1) P` the target moves linearly from `a_{i-1}` to `a_i`, where
/// `a_{-1}` is the target commanded when the chunk was installed (so a chunk never starts with a
/// jump). Policy step `i` begins at `t0 + i P`: that is when the monitor sees `(Z, a_i)`. At
/// `t0 + len P` the chunk is done and the loop holds `a_{len-1}`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chunk<const N: usize> {
    actions: [Action; N],
    len: usize,
}

impl<const N: usize> Default for Chunk<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Chunk<N> {
    /// The capacity, `N` actions.
    pub const CAPACITY: usize = N;

    /// An empty chunk.
    #[must_use]
    pub const fn new() -> Self {
        Self { actions: [Action { joints_deg: [0.0; 6], gripper_mm: None }; N], len: 0 }
    }

    /// A chunk holding `actions`.
    ///
    /// # Errors
    /// [`ChunkFull`] when `actions` has more than `N` entries.
    pub fn from_slice(actions: &[Action]) -> Result<Self, ChunkFull> {
        let mut c = Self::new();
        for a in actions {
            c.push(*a)?;
        }
        Ok(c)
    }

    /// Appends `action`.
    ///
    /// # Errors
    /// [`ChunkFull`] when `N` actions are held already.
    pub fn push(&mut self, action: Action) -> Result<(), ChunkFull> {
        let slot = self.actions.get_mut(self.len).ok_or(ChunkFull { capacity: N })?;
        *slot = action;
        self.len += 1;
        Ok(())
    }

    /// Empties the chunk (the storage stays).
    pub const fn clear(&mut self) {
        self.len = 0;
    }

    /// The number of actions.
    #[must_use]
    pub const fn len(&self) -> usize {
        self.len
    }

    /// `true` without actions.
    #[must_use]
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The actions, `len()` of them.
    #[must_use]
    pub fn actions(&self) -> &[Action] {
        &self.actions[..self.len]
    }

    /// Action `i`, if held.
    #[must_use]
    pub fn get(&self, i: usize) -> Option<&Action> {
        self.actions().get(i)
    }

    /// Drops the actions from index `from` on (the stale rest after an Interrupt).
    pub fn truncate(&mut self, from: usize) {
        self.len = self.len.min(from);
    }
}
