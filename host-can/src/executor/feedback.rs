//! Feedback as the loop sees it: joints assembled from 0x2A5-0x2A7, status 0x2A1, gripper 0x2A8.

use std::time::Duration;

use crate::protocol::{ArmStatus, GripperFeedback, JointPair, JointPairIndex, Message};

/// A consistent joint state: J1..J6 from one 0x2A5, 0x2A6, 0x2A7 triple.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointState {
    /// Measured joint angles J1..J6, degrees.
    pub degrees: [f64; 6],
    /// The executor's clock (since its epoch) at the tick that received the last frame of the
    /// triple; the resolution is one tick.
    pub at: Duration,
}

/// Everything the last ticks received, with receive times (the executor's clock).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Feedback {
    /// The latest complete joint state.
    pub joints: Option<JointState>,
    /// The latest 0x2A1 and when it arrived.
    pub status: Option<(ArmStatus, Duration)>,
    /// The latest 0x2A8 and when it arrived.
    pub gripper: Option<(GripperFeedback, Duration)>,
    /// Joint pairs received since the last complete state (bit `i` = pair `i`).
    partial_mask: u8,
    partial: [f64; 6],
    /// Complete joint states assembled so far.
    pub joint_states: u64,
    /// Partial triples discarded because a pair repeated before the triple was complete (a frame of
    /// the triple was lost).
    pub discarded_partials: u64,
}

impl Feedback {
    /// Takes in one decoded feedback message received at `at`; commands (a peer's own echo) and
    /// other feedback are ignored. Returns `true` when a joint state completed.
    ///
    /// Assembly: the arm sends 0x2A5, 0x2A6, 0x2A7 in that order each cycle. A pair that arrives
    /// while it is already held restarts the triple with it (the missing frame was lost), so the
    /// three values of a state always come from consecutive frames of one cycle when frames are
    /// only lost, never reordered.
    pub fn take(&mut self, message: &Message, at: Duration) -> bool {
        match *message {
            Message::Joints(pair) => self.take_pair(pair, at),
            Message::Status(s) => {
                self.status = Some((s, at));
                false
            }
            Message::Gripper(g) => {
                self.gripper = Some((g, at));
                false
            }
            _ => false,
        }
    }

    fn take_pair(&mut self, pair: JointPair, at: Duration) -> bool {
        let bit = match pair.pair {
            JointPairIndex::J12 => 1,
            JointPairIndex::J34 => 2,
            JointPairIndex::J56 => 4,
        };
        if self.partial_mask & bit != 0 {
            self.discarded_partials += 1;
            self.partial_mask = 0;
        }
        let (a, b) = pair.pair.joints();
        self.partial[a.index()] = pair.first.degrees();
        self.partial[b.index()] = pair.second.degrees();
        self.partial_mask |= bit;
        if self.partial_mask == 7 {
            self.partial_mask = 0;
            self.joints = Some(JointState { degrees: self.partial, at });
            self.joint_states += 1;
            return true;
        }
        false
    }

    /// Time since the latest complete joint state, `None` before the first.
    #[must_use]
    pub fn joint_age(&self, now: Duration) -> Option<Duration> {
        self.joints.map(|j| now.saturating_sub(j.at))
    }

    /// Time since the latest status frame, `None` before the first.
    #[must_use]
    pub fn status_age(&self, now: Duration) -> Option<Duration> {
        self.status.map(|(_, at)| now.saturating_sub(at))
    }
}
