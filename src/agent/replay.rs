//! The experience replay buffer: a fixed-capacity ring of transitions in plain arrays, sampled
//! uniformly into one flat minibatch (tensors are built once per batch, never per transition).

use rand::Rng;

use crate::env::OBS_DIM;

/// One transition as pushed by the training loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub obs: [f32; OBS_DIM],
    pub action: u32,
    pub reward: f32,
    pub next_obs: [f32; OBS_DIM],
    /// 1 when `next_obs` is terminal (no bootstrap); truncation is not terminal.
    pub terminal: bool,
}

/// A sampled minibatch, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the transition is terminal.
    pub terminals: Vec<f32>,
}

impl Batch {
    /// Rows in the batch.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// A ring buffer of transitions.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` (≥ 1) transitions.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * OBS_DIM],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * OBS_DIM],
            terminals: vec![0.0; capacity],
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores `t`, overwriting the oldest transition once full.
    pub fn push(&mut self, t: &Transition) {
        let i = self.next;
        self.obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(&t.obs);
        self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(&t.next_obs);
        self.actions[i] = t.action;
        self.rewards[i] = t.reward;
        self.terminals[i] = if t.terminal { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Samples `n` transitions uniformly with replacement into `out` (reusing its allocations).
    /// Does nothing when the buffer is empty.
    pub fn sample_into(&self, n: usize, rng: &mut impl Rng, out: &mut Batch) {
        out.obs.clear();
        out.actions.clear();
        out.rewards.clear();
        out.next_obs.clear();
        out.terminals.clear();
        if self.len == 0 {
            return;
        }
        for _ in 0..n {
            let i = rng.random_range(0..self.len);
            out.obs
                .extend_from_slice(&self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            out.actions.push(self.actions[i]);
            out.rewards.push(self.rewards[i]);
            out.terminals.push(self.terminals[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    fn tr(k: u32) -> Transition {
        let f = k as f32;
        Transition {
            obs: [f, f + 0.1, f + 0.2, f + 0.3],
            action: k % 2,
            reward: f,
            next_obs: [-f; 4],
            terminal: k.is_multiple_of(3),
        }
    }

    proptest! {
        #[test]
        fn samples_are_stored_transitions_kept_whole(cap in 1usize..20, pushes in 1u32..60) {
            let mut buf = ReplayBuffer::new(cap);
            for k in 0..pushes { buf.push(&tr(k)); }
            prop_assert_eq!(buf.len(), (pushes as usize).min(cap));
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let mut b = Batch::default();
            buf.sample_into(32, &mut rng, &mut b);
            prop_assert_eq!(b.len(), 32);
            let oldest_kept = pushes.saturating_sub(cap as u32);
            for r in 0..32 {
                let k = b.rewards[r] as u32;
                prop_assert!(k >= oldest_kept && k < pushes, "k = {} evicted or never pushed", k);
                let want = tr(k);
                prop_assert_eq!(&b.obs[r * 4..r * 4 + 4], &want.obs[..]);
                prop_assert_eq!(&b.next_obs[r * 4..r * 4 + 4], &want.next_obs[..]);
                prop_assert_eq!(b.actions[r], want.action);
                prop_assert_eq!(b.terminals[r], if want.terminal { 1.0 } else { 0.0 });
            }
        }
    }

    #[test]
    fn sampling_an_empty_buffer_gives_an_empty_batch() {
        let buf = ReplayBuffer::new(4);
        let mut b = Batch::default();
        buf.sample_into(8, &mut rand_chacha::ChaCha8Rng::seed_from_u64(0), &mut b);
        assert!(b.is_empty());
    }
}
