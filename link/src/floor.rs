//! The lockstep's floor: what one tick of N agent processes costs on this machine when they do
//! nothing but wake on the run's doorbell and answer it (no iceoryx2, no world, no brain).
//!
//! A process-engine tick at N robots can never be faster than this: every agent still has to be
//! woken, switched in, answer, and sleep again. `cogswarm bench --floor` measures it beside the
//! engines, so that a figure such as "2,000 ticks/s at 60 robots" can be read against what the
//! machine allows for 60 processes at all.
//!
//! The leader (in `cogswarm bench`) creates the doorbell of a run of `followers` robots and arms
//! tick 0 before it starts them. Tick 0 is the start line: each follower answers it as soon as it
//! has opened the doorbell, and the leader times the ticks after it. From then on every tick is
//! the process engine's exchange without its payloads: the leader arms tick `t`, rings, and
//! sleeps until the last follower's answer wakes it; a follower sleeps until the ring, answers
//! `t`, and sleeps again. A follower leaves after answering the last tick, or when the leader's
//! lock on the doorbell is gone (the leader died).

use crate::doorbell::{Doorbell, DoorbellError};
use std::time::{Duration, Instant};

/// How long a follower sleeps on the doorbell before it checks that its leader still lives.
const LIVENESS_EVERY: Duration = Duration::from_millis(100);
/// How long the leader sleeps on the answers before it asks whether its followers still live.
const FOLLOWERS_EVERY: Duration = Duration::from_millis(50);

/// The floor could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum FloorError {
    #[error(transparent)]
    Doorbell(#[from] DoorbellError),
    #[error("only {answered} of {followers} followers answered tick {tick} within {within:?}")]
    Silent {
        tick: u64,
        answered: u32,
        followers: u32,
        within: Duration,
    },
    #[error("the leader of floor run {run_id} is gone (at tick {tick})")]
    LeaderGone { run_id: String, tick: u64 },
    #[error("{reason}, at tick {tick}")]
    FollowerGone { tick: u64, reason: String },
    #[error("the doorbell of floor run {run_id} was not armed for the start line: another leader, or one that gave up")]
    NotArmed { run_id: String },
    #[error("a floor needs between 1 and {max} followers, not {followers}")]
    Followers { followers: usize, max: u32 },
}

/// The leader's side: the doorbell of the floor run, created and locked.
pub struct FloorLeader {
    doorbell: Doorbell,
    followers: u32,
    created: Instant,
}

/// What a floor run took.
#[derive(Clone, Copy, Debug)]
pub struct FloorTimes {
    /// From the doorbell's creation to the last follower's answer to the start line (the
    /// followers' start-up).
    pub start_line: Duration,
    /// The ticks after the start line.
    pub ticks: Duration,
}

impl FloorLeader {
    /// Creates the doorbell of floor run `run_id` for `followers` processes and arms the start
    /// line (tick 0): start the followers after this.
    pub fn create(run_id: &str, followers: usize) -> Result<FloorLeader, FloorError> {
        let max = crate::doorbell::MAX_ANSWERS.min(crate::doorbell::MAX_ROBOTS as u32);
        if followers == 0 || followers > max as usize {
            return Err(FloorError::Followers { followers, max });
        }
        let created = Instant::now();
        let doorbell = Doorbell::create(run_id, followers)?;
        doorbell.arm(0, followers);
        Ok(FloorLeader {
            doorbell,
            followers: followers as u32,
            created,
        })
    }

    /// Waits until every follower answered the start line, then runs ticks `1..=ticks` and
    /// says how long both took. `within` bounds the start line and each tick. While it waits
    /// for answers it asks `gone` now and then whether a follower ended (the reason, if one
    /// did), and stops with it rather than waiting out `within`.
    pub fn run(
        &self,
        ticks: u64,
        within: Duration,
        mut gone: impl FnMut() -> Option<String>,
    ) -> Result<FloorTimes, FloorError> {
        self.await_answers(0, within, &mut gone)?;
        let started = Instant::now();
        for tick in 1..=ticks {
            self.doorbell.arm(tick, self.followers as usize);
            self.doorbell.ring();
            self.await_answers(tick, within, &mut gone)?;
        }
        Ok(FloorTimes {
            start_line: started - self.created,
            ticks: started.elapsed(),
        })
    }

    fn await_answers(
        &self,
        tick: u64,
        within: Duration,
        gone: &mut impl FnMut() -> Option<String>,
    ) -> Result<(), FloorError> {
        let until = Instant::now() + within;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            if self.doorbell.wait_answers(tick, left.min(FOLLOWERS_EVERY)) {
                return Ok(());
            }
            if let Some(reason) = gone() {
                return Err(FloorError::FollowerGone { tick, reason });
            }
            if left.is_zero() {
                return Err(FloorError::Silent {
                    tick,
                    answered: self.followers - self.doorbell.awaited(tick),
                    followers: self.followers,
                    within,
                });
            }
        }
    }
}

/// The follower's side, run by one process (`cogswarm floor-agent`): opens the doorbell of floor
/// run `run_id` (retrying for `connect_timeout` while the leader makes it), answers the start
/// line and ticks `1..=ticks`, and returns when it answered the last.
pub fn follow(run_id: &str, ticks: u64, connect_timeout: Duration) -> Result<(), FloorError> {
    let deadline = Instant::now() + connect_timeout;
    let doorbell = loop {
        match Doorbell::open(run_id) {
            Ok(doorbell) => break doorbell,
            Err(e) if Instant::now() >= deadline => return Err(e.into()),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    };
    // No ring comes before every follower answered the start line, so the count read now is
    // the one that tick 1's ring moves past.
    let mut seen = doorbell.rings();
    if !doorbell.answer(0) {
        return Err(FloorError::NotArmed {
            run_id: run_id.to_string(),
        });
    }
    for tick in 1..=ticks {
        while !doorbell.wait_past(seen, LIVENESS_EVERY) {
            if doorbell.world_alive() == Some(false) {
                return Err(FloorError::LeaderGone {
                    run_id: run_id.to_string(),
                    tick,
                });
            }
        }
        seen = doorbell.rings();
        doorbell.answer(tick);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_id(name: &str) -> String {
        format!("floor-test-{name}-{}", std::process::id())
    }

    #[test]
    fn every_follower_answers_every_tick() {
        let id = run_id("ticks");
        let leader = FloorLeader::create(&id, 3).unwrap();
        let followers: Vec<_> = (0..3)
            .map(|_| {
                let id = id.clone();
                std::thread::spawn(move || follow(&id, 200, Duration::from_secs(5)))
            })
            .collect();
        let times = leader.run(200, Duration::from_secs(5), || None).unwrap();
        assert!(times.ticks > Duration::ZERO && times.start_line > Duration::ZERO);
        for f in followers {
            f.join().unwrap().unwrap();
        }
    }

    #[test]
    fn the_leader_names_a_follower_that_never_came() {
        let id = run_id("silent");
        let leader = FloorLeader::create(&id, 2).unwrap();
        let one = {
            let id = id.clone();
            std::thread::spawn(move || follow(&id, 5, Duration::from_secs(5)))
        };
        // Once the one follower answered the start line (however slow its thread is to start).
        let until = Instant::now() + Duration::from_secs(30);
        while leader.doorbell.awaited(0) != 1 {
            assert!(Instant::now() < until, "the follower never answered");
            std::thread::sleep(Duration::from_millis(5));
        }
        let e = leader
            .run(5, Duration::from_millis(300), || None)
            .unwrap_err();
        assert!(
            matches!(
                e,
                FloorError::Silent {
                    tick: 0,
                    answered: 1,
                    followers: 2,
                    ..
                }
            ),
            "{e}"
        );
        // Its leader gone, the follower that came leaves instead of waiting for ever.
        drop(leader);
        let e = one.join().unwrap().unwrap_err();
        assert!(matches!(e, FloorError::LeaderGone { tick: 1, .. }), "{e}");
    }

    #[test]
    fn the_leader_stops_when_a_follower_is_gone() {
        let leader = FloorLeader::create(&run_id("gone"), 2).unwrap();
        let mut asked = 0;
        let e = leader
            .run(5, Duration::from_secs(30), || {
                asked += 1;
                (asked == 3).then(|| "follower 1 exited (signal 9)".to_string())
            })
            .unwrap_err();
        assert!(matches!(e, FloorError::FollowerGone { tick: 0, .. }), "{e}");
        assert_eq!(e.to_string(), "follower 1 exited (signal 9), at tick 0");
    }

    #[test]
    fn a_follower_of_a_doorbell_not_armed_for_it_says_so() {
        let id = run_id("unarmed");
        let leader = FloorLeader::create(&id, 1).unwrap();
        // The start line taken already: a second follower of a one-follower floor.
        leader.doorbell.answer(0);
        let e = follow(&id, 5, Duration::from_secs(5)).unwrap_err();
        assert!(matches!(e, FloorError::NotArmed { .. }), "{e}");
    }

    #[test]
    fn a_floor_of_no_followers_is_refused() {
        let e = FloorLeader::create(&run_id("none"), 0).err().unwrap();
        assert!(e.to_string().contains("not 0"), "{e}");
    }
}
