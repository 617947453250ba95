//! Visible overload: how far a session's replies are behind its stream, and whether the
//! server as a whole is over capacity.
//!
//! A session's **reply lag** is how much later than it could be a reply goes out: the time
//! from receiving the message to sending the reply, plus how long the message waited in the
//! transport before the session read it. The wait is estimated from the samples' own clock:
//! while the session keeps up (it waited at least 1 ms for the message), the lag is just the
//! receive-to-send time and the message's `wall - t` offset is the reference; while messages are found already waiting, every later message is compared
//! with that reference, so a queue that grows shows up as lag that grows by as much. A client
//! that sends slower than its samples' clock (a pause, a slow replay) is always waited for,
//! so it never looks late. Of a batch, only its newest sample counts (its older ones are old
//! on purpose).
//!
//! Past [`LagPolicy::max`] a session is warned once (`lagging`); past twice that, or still
//! past it [`LagPolicy::grace`] after the warning, it is closed with
//! [`super::protocol::close::OVERLOADED`] instead of being served later still.
//!
//! The server is **over capacity** while at least one open session, and at least one in
//! [`OVER_CAPACITY_ONE_IN`] of them, is lagging; new sessions are then refused with 503
//! before the upgrade. A lag the server causes is shared by the sessions on the same cores;
//! one client on a slow link lags alone and does not shut out the others.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::time::Instant;

/// The server is over capacity while one in this many open sessions (and at least one) lags.
pub const OVER_CAPACITY_ONE_IN: usize = 10;

/// How late a session's replies may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LagPolicy {
    /// A reply lag past this gets a `lagging` warning; twice this closes the session.
    pub max: Duration,
    /// A session still lagging this long after its warning is closed.
    pub grace: Duration,
}

impl LagPolicy {
    /// `max` with the default grace of ten times `max`; `None` for a zero `max` (no bound).
    pub fn new(max: Duration) -> Option<Self> {
        (!max.is_zero()).then_some(Self {
            max,
            grace: 10 * max,
        })
    }

    /// The lag at which a session is closed at once.
    pub fn close_at(&self) -> Duration {
        2 * self.max
    }
}

/// What to do about one reply's lag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    OnTime,
    /// Send the reply and then a `lagging` warning (the first reply past the bound).
    Warn,
    /// Send the reply; the warning was already given.
    StillLagging,
    /// Close instead of sending the reply.
    Close,
}

/// One session's reference for its reply lag.
#[derive(Debug, Default)]
pub struct LagClock {
    /// `wall - t` (seconds since `epoch` minus the sample's time) of the last message that
    /// found the session waiting, or less since; `None` at the start of a trajectory.
    reference: Option<f64>,
    epoch: Option<Instant>,
    /// When the current lagging spell was warned about.
    warned_at: Option<Instant>,
    /// Receive time and newest sample time of the message being answered.
    current: Option<(Instant, f64)>,
}

impl LagClock {
    /// A new trajectory: its sample times start again.
    pub fn reset(&mut self) {
        self.reference = None;
        self.current = None;
    }

    /// A message received at `received` whose newest sample has time `t`; `waited`: whether
    /// the session waited for it (it had caught up with its client).
    pub fn received(&mut self, received: Instant, t: f64, waited: bool) {
        let epoch = *self.epoch.get_or_insert(received);
        let offset = received.duration_since(epoch).as_secs_f64() - t;
        self.reference = Some(match self.reference {
            Some(r) if !waited => r.min(offset),
            _ => offset,
        });
        self.current = Some((received, t));
    }

    /// Receive-to-`now` time of the message being answered.
    pub fn server_time(&self, now: Instant) -> Duration {
        self.current
            .map_or(Duration::ZERO, |(received, _)| now.duration_since(received))
    }

    /// The lag of a reply sent `now` to the message being answered.
    pub fn lag(&self, now: Instant) -> Duration {
        let (Some((_, t)), Some(reference), Some(epoch)) =
            (self.current, self.reference, self.epoch)
        else {
            return Duration::ZERO;
        };
        let late = now.duration_since(epoch).as_secs_f64() - t - reference;
        Duration::try_from_secs_f64(late).unwrap_or(Duration::ZERO)
    }

    /// Whether the session is in a lagging spell.
    pub fn lagging(&self) -> bool {
        self.warned_at.is_some()
    }

    /// The verdict on a reply with lag `lag` sent `now`, and the spell it starts or ends.
    pub fn judge(&mut self, policy: &LagPolicy, lag: Duration, now: Instant) -> Verdict {
        if lag <= policy.max {
            self.warned_at = None;
            return Verdict::OnTime;
        }
        if lag > policy.close_at() {
            return Verdict::Close;
        }
        match self.warned_at {
            None => {
                self.warned_at = Some(now);
                Verdict::Warn
            }
            Some(at) if now.duration_since(at) > policy.grace => Verdict::Close,
            Some(_) => Verdict::StillLagging,
        }
    }
}

/// Open sessions and how many of them lag, over the whole server.
#[derive(Debug, Default)]
pub struct Capacity {
    open: AtomicUsize,
    lagging: AtomicUsize,
}

/// Why the server is over capacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OverCapacity {
    pub open: usize,
    pub lagging: usize,
}

impl Capacity {
    /// `Some` while at least one open session, and one in [`OVER_CAPACITY_ONE_IN`], lags.
    pub fn over(&self) -> Option<OverCapacity> {
        let lagging = self.lagging.load(Ordering::Relaxed);
        let open = self.open.load(Ordering::Relaxed);
        (lagging > 0 && lagging * OVER_CAPACITY_ONE_IN >= open)
            .then_some(OverCapacity { open, lagging })
    }

    pub fn open(&self) -> usize {
        self.open.load(Ordering::Relaxed)
    }

    pub fn lagging(&self) -> usize {
        self.lagging.load(Ordering::Relaxed)
    }

    /// Counts a session as open until the seat is dropped.
    pub fn seat(self: &Arc<Self>) -> Seat {
        self.open.fetch_add(1, Ordering::Relaxed);
        Seat {
            capacity: self.clone(),
            lagging: false,
        }
    }
}

/// One open session in [`Capacity`].
#[derive(Debug)]
pub struct Seat {
    capacity: Arc<Capacity>,
    lagging: bool,
}

impl Seat {
    pub fn set_lagging(&mut self, lagging: bool) {
        if lagging != self.lagging {
            self.lagging = lagging;
            if lagging {
                self.capacity.lagging.fetch_add(1, Ordering::Relaxed);
            } else {
                self.capacity.lagging.fetch_sub(1, Ordering::Relaxed);
            }
        }
    }
}

impl Drop for Seat {
    fn drop(&mut self) {
        self.set_lagging(false);
        self.capacity.open.fetch_sub(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_waiting_session_is_never_late_and_a_growing_queue_is() {
        let t0 = Instant::now();
        let mut clock = LagClock::default();
        // A client that sends its 4 ms samples one second apart: always waited for.
        for k in 0..5u32 {
            let at = t0 + k * Duration::from_secs(1);
            clock.received(at, f64::from(k) * 0.004, true);
            assert_eq!(clock.lag(at + MS), MS);
        }
        // Then messages found waiting, each 4 ms of stream handled in 10 ms of wall time.
        let mut clock = LagClock::default();
        let mut lags = Vec::new();
        for k in 0..10u32 {
            let at = t0 + k * 10 * MS;
            clock.received(at, f64::from(k) * 0.004, k == 0);
            lags.push(clock.lag(at).as_secs_f64() * 1e3);
        }
        for (k, lag) in lags.iter().enumerate() {
            assert!((lag - 6.0 * k as f64).abs() < 1e-6, "{lags:?}");
        }
    }

    #[test]
    fn the_verdicts_warn_once_then_close() {
        let policy = LagPolicy::new(10 * MS).expect("a bound");
        let t0 = Instant::now();
        let mut clock = LagClock::default();
        assert_eq!(clock.judge(&policy, 5 * MS, t0), Verdict::OnTime);
        assert_eq!(clock.judge(&policy, 15 * MS, t0), Verdict::Warn);
        assert_eq!(
            clock.judge(&policy, 15 * MS, t0 + MS),
            Verdict::StillLagging
        );
        assert_eq!(clock.judge(&policy, 5 * MS, t0 + MS), Verdict::OnTime);
        assert_eq!(clock.judge(&policy, 15 * MS, t0 + MS), Verdict::Warn);
        let later = t0 + MS + policy.grace + MS;
        assert_eq!(clock.judge(&policy, 15 * MS, later), Verdict::Close);
        assert_eq!(clock.judge(&policy, 25 * MS, t0), Verdict::Close);
        assert_eq!(LagPolicy::new(Duration::ZERO), None);
    }

    #[test]
    fn over_capacity_takes_one_in_ten_lagging() {
        let capacity = Arc::new(Capacity::default());
        let mut seats: Vec<Seat> = (0..20).map(|_| capacity.seat()).collect();
        assert_eq!(capacity.over(), None);
        seats[0].set_lagging(true);
        assert_eq!(capacity.over(), None, "one slow client in 20");
        seats[1].set_lagging(true);
        assert_eq!(
            capacity.over(),
            Some(OverCapacity {
                open: 20,
                lagging: 2
            })
        );
        seats.truncate(1);
        assert_eq!(capacity.lagging(), 1);
        assert_eq!(capacity.open(), 1);
        assert!(capacity.over().is_some());
        drop(seats);
        assert_eq!((capacity.open(), capacity.lagging()), (0, 0));
    }
}
