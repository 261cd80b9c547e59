//! The order of a node core's inputs by (episode, step): new, a repeat (a re-send while the
//! simulator holds) or stale — shared by the noise injector, the policy and bag replay.

/// How a node's input relates to what it has acted on, by (episode, step) — never by the
/// header stamp, which another process's clock (or the `ros2 topic pub` CLI's zero stamp) sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Newer than everything acted on (or an episode's first step): act on it.
    New,
    /// The same (episode, step) again (a re-send while the simulator holds): answer it again.
    Repeat,
    /// Older than the newest acted on: drop it.
    Stale,
}

/// The ordering of a node's inputs. Step 0 always starts afresh, so a simulator restarted from
/// episode 0 is followed; and an older input that keeps coming ([`RESYNC_AFTER`] times in a
/// row: a lockstep simulator re-sending the state it waits on) is taken as the current one, so
/// one bogus "future" sample from a peer cannot stall the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InputOrder {
    newest: Option<(u32, u32)>,
    /// The last stale input and how many times in a row it came.
    insisting: Option<((u32, u32), u32)>,
    /// Inputs dropped as stale so far.
    pub stale: u64,
}

/// A stale input seen this many times in a row becomes the current one.
pub const RESYNC_AFTER: u32 = 3;

impl InputOrder {
    /// Classifies the input for (`episode`, `step`) and records it.
    pub fn classify(&mut self, episode: u32, step: u32) -> Order {
        let key = (episode, step);
        match self.newest {
            Some(n) if n == key => Order::Repeat,
            Some(n) if key < n && step != 0 => {
                let times = match self.insisting {
                    Some((k, t)) if k == key => t + 1,
                    _ => 1,
                };
                if times >= RESYNC_AFTER {
                    self.insisting = None;
                    self.newest = Some(key);
                    return Order::New;
                }
                self.insisting = Some((key, times));
                self.stale += 1;
                Order::Stale
            }
            _ => {
                self.insisting = None;
                self.newest = Some(key);
                Order::New
            }
        }
    }

    /// The newest (episode, step) acted on.
    pub fn newest(&self) -> Option<(u32, u32)> {
        self.newest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_ordered_by_episode_and_step_and_step_zero_starts_afresh() {
        let mut o = InputOrder::default();
        use Order::*;
        let got: Vec<Order> = [
            (0, 0),
            (0, 1),
            (0, 1),
            (0, 0),
            (0, 2),
            (1, 0),
            (0, 3),
            (0, 0),
        ]
        .iter()
        .map(|&(e, s)| o.classify(e, s))
        .collect();
        // (0, 0) after (0, 1): a restarted simulator, followed; (0, 3) after episode 1: stale
        assert_eq!(got, [New, New, Repeat, New, New, New, Stale, New]);
        assert_eq!((o.stale, o.newest()), (1, Some((0, 0))));
    }

    #[test]
    fn a_bogus_future_input_cannot_stall_the_real_sequence() {
        let mut o = InputOrder::default();
        use Order::*;
        assert_eq!(o.classify(4, 10), New);
        assert_eq!(o.classify(4, u32::MAX - 1), New); // a peer's bogus sample
                                                      // the simulator re-sends (4, 11) while it waits: dropped twice, then taken
        let got: Vec<Order> = (0..3).map(|_| o.classify(4, 11)).collect();
        assert_eq!(got, [Stale, Stale, New]);
        assert_eq!(o.classify(4, 12), New);
        // an old sample interleaved with others never insists
        assert_eq!(
            [o.classify(4, 5), o.classify(4, 6), o.classify(4, 5)],
            [Stale; 3]
        );
    }
}
