//! The in-process engine's fork-join team: the thread that runs the tick loop and `threads - 1`
//! helpers that share each tick's per-robot work with it.
//!
//! Why not rayon's pool, as before: a 60-robot tick spends about 100 us in its parallel part and
//! under 10 us between two of them. rayon's idle workers give up spinning after a few dozen
//! yields and sleep on a futex, so every tick paid a futex wake-up and, on this virtual machine,
//! the tens of microseconds a sleeping vCPU takes to come back; the parallel part took as long on
//! two threads as on one. A helper here spins for [`SPIN_BUDGET`] after each piece of work
//! before it parks, which covers the serial part of a tick at every population that has one
//! shorter than that; a longer serial part (thousands of robots, milliseconds a tick) pays one
//! wake-up a tick, which is then negligible.
//!
//! Each thread owns an equal run of the items and works it from the front; one whose run is done
//! takes items from the back of the others' (`Run`). Which thread steps which robot can vary
//! from run to run, but no result does: each item is written only by the thread that claimed it,
//! and nothing reads another item during the pass.

use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// How long a helper spins for the next piece of work before it parks.
pub(crate) const SPIN_BUDGET: Duration = Duration::from_micros(300);

/// The tick loop's thread and its helpers.
pub(crate) struct Team {
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
    /// Not `Sync`: one `run` at a time, since a second (from another thread, or from inside a
    /// job, whose closure must be `Sync`) would overwrite the job and the count the first
    /// waits on.
    _one_run_at_a_time: std::marker::PhantomData<std::cell::Cell<()>>,
}

/// A borrowed work loop with its lifetime erased, so that a helper can hold it (see
/// [`Team::run`] for why that is sound).
#[derive(Clone, Copy)]
struct Job(*const (dyn Fn(usize) + Sync));

// SAFETY: the pointee is `Sync`, and `Team::run` keeps it alive while any helper may use it.
unsafe impl Send for Job {}

struct Shared {
    /// Bumped by [`Team::run`] to hand out a new job; a helper runs each generation once.
    generation: AtomicU64,
    job: Mutex<Option<Job>>,
    /// Helpers that have not finished the current generation.
    busy: AtomicUsize,
    /// Whether helper `k` is parked (or about to be), so needs an unpark.
    parked: Vec<AtomicBool>,
    /// The first panic of a helper in the current generation, resumed by [`Team::run`].
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
    quit: AtomicBool,
}

impl Team {
    /// A team of `threads` threads in all: this one and `threads - 1` helpers (none for 1).
    pub(crate) fn new(threads: usize) -> std::io::Result<Team> {
        let helpers = threads.saturating_sub(1);
        let shared = Arc::new(Shared {
            generation: AtomicU64::new(0),
            job: Mutex::new(None),
            busy: AtomicUsize::new(0),
            parked: (0..helpers).map(|_| AtomicBool::new(false)).collect(),
            panic: Mutex::new(None),
            quit: AtomicBool::new(false),
        });
        let mut team = Team {
            shared: shared.clone(),
            helpers: Vec::with_capacity(helpers),
            _one_run_at_a_time: std::marker::PhantomData,
        };
        for k in 0..helpers {
            let shared = shared.clone();
            // On an error the team built so far is dropped, which stops its helpers.
            team.helpers.push(
                thread::Builder::new()
                    .name(format!("cogswarm-tick-{}", k + 1))
                    .spawn(move || shared.help(k))?,
            );
        }
        Ok(team)
    }

    /// The number of threads that share a job.
    pub(crate) fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Calls `work(i, &mut items[i])` once for every item, on all the team's threads, and
    /// returns when every call has returned. A panic in `work` is resumed here.
    ///
    /// Thread `k` owns the `k`-th of `threads` equal runs of items and works it from the front;
    /// a thread whose run is done takes items from the back of the others' runs. So robot `i`
    /// is stepped on the same thread tick after tick (its brain stays in that core's cache),
    /// unless the runs' costs differ, and then the work still evens out.
    pub(crate) fn for_each_mut<T: Send>(
        &self,
        items: &mut [T],
        work: impl Fn(usize, &mut T) + Sync,
    ) {
        let len = items.len();
        assert!(
            u32::try_from(len).is_ok(),
            "a team works at most 2^32 - 1 items at once"
        );
        let threads = self.threads();
        let runs: Vec<Run> = (0..threads)
            .map(|k| Run::new(k * len / threads, (k + 1) * len / threads))
            .collect();
        let base = Items(items.as_mut_ptr());
        let body = |me: usize| {
            let base = &base;
            let step = |i: usize| {
                // SAFETY: `i < len`, every index is handed out by exactly one claim on its
                // run (see `Run`), and `items` stays borrowed mutably for this call.
                work(i, unsafe { &mut *base.0.add(i) });
            };
            while let Some(i) = runs[me].take_front() {
                step(i);
            }
            for other in (1..threads).map(|d| (me + d) % threads) {
                while let Some(i) = runs[other].take_back() {
                    step(i);
                }
            }
        };
        self.run(&body);
    }

    /// Runs `body(k)` on this thread (`k` = 0) and on every helper (`k` = 1, 2, ...) at once;
    /// returns when all have returned.
    fn run(&self, body: &(dyn Fn(usize) + Sync)) {
        if self.helpers.is_empty() {
            body(0);
            return;
        }
        let shared = &*self.shared;
        // SAFETY of the erased lifetime: helpers reach `body` only through `shared.job`, only
        // for this generation, and this function returns only after every helper has said it
        // is done with it (`busy` back at 0) and the job is cleared.
        let erased: *const (dyn Fn(usize) + Sync + '_) = body;
        #[allow(clippy::missing_transmute_annotations)]
        let job = Job(unsafe { std::mem::transmute(erased) });
        *shared.job.lock().expect("team job lock") = Some(job);
        shared.busy.store(self.helpers.len(), Ordering::SeqCst);
        shared.generation.fetch_add(1, Ordering::SeqCst);
        for (k, helper) in self.helpers.iter().enumerate() {
            if shared.parked[k].load(Ordering::SeqCst) {
                helper.thread().unpark();
            }
        }
        let mine = panic::catch_unwind(AssertUnwindSafe(|| body(0)));
        let mut spins = 0u32;
        while shared.busy.load(Ordering::Acquire) != 0 {
            spins += 1;
            if spins < 1 << 12 {
                std::hint::spin_loop();
            } else {
                thread::yield_now();
            }
        }
        *shared.job.lock().expect("team job lock") = None;
        // Taken in any case, so that a helper's panic is not resumed by a later, clean job.
        let helpers_panic = shared.panic.lock().expect("team panic lock").take();
        if let Err(payload) = mine {
            panic::resume_unwind(payload);
        }
        if let Some(payload) = helpers_panic {
            panic::resume_unwind(payload);
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        for helper in &self.helpers {
            helper.thread().unpark();
        }
        for helper in self.helpers.drain(..) {
            // A helper catches the panics of its jobs, so it cannot end in one.
            let _ = helper.join();
        }
    }
}

/// One thread's run of items, `front..back`, both ends in one word so that the owner taking
/// from the front and a thief taking from the back never hand out the same item.
struct Run(AtomicU64);

impl Run {
    fn new(front: usize, back: usize) -> Run {
        Run(AtomicU64::new(Self::pack(front as u32, back as u32)))
    }

    fn pack(front: u32, back: u32) -> u64 {
        (u64::from(back) << 32) | u64::from(front)
    }

    /// Takes the run's first item (for its owner).
    fn take_front(&self) -> Option<usize> {
        self.take(|front, back| (front < back).then(|| (front, Self::pack(front + 1, back))))
    }

    /// Takes the run's last item (for a thief).
    fn take_back(&self) -> Option<usize> {
        self.take(|front, back| (front < back).then(|| (back - 1, Self::pack(front, back - 1))))
    }

    fn take(&self, claim: impl Fn(u32, u32) -> Option<(u32, u64)>) -> Option<usize> {
        let mut word = self.0.load(Ordering::Acquire);
        loop {
            let (item, next) = claim(word as u32, (word >> 32) as u32)?;
            match self
                .0
                .compare_exchange_weak(word, next, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(item as usize),
                Err(now) => word = now,
            }
        }
    }
}

/// The base of the items of one `for_each_mut`, shared by the threads that claim them.
struct Items<T>(*mut T);

// SAFETY: threads reach the items only through indices they claimed alone (`for_each_mut`).
unsafe impl<T: Send> Sync for Items<T> {}

impl Shared {
    /// Helper `k`'s loop: wait for a generation, run its job, say so; until told to quit.
    fn help(&self, k: usize) {
        let mut seen = 0u64;
        loop {
            let Some(generation) = self.wait_past(seen, k) else {
                return;
            };
            seen = generation;
            let job = *self.job.lock().expect("team job lock");
            if let Some(job) = job {
                // SAFETY: see `Team::run`: the job lives until `busy` is back at 0.
                let body = unsafe { &*job.0 };
                if let Err(payload) = panic::catch_unwind(AssertUnwindSafe(|| body(k + 1))) {
                    self.panic
                        .lock()
                        .expect("team panic lock")
                        .get_or_insert(payload);
                }
            }
            self.busy.fetch_sub(1, Ordering::Release);
        }
    }

    /// Waits until the generation is past `seen` (spinning, then parked); `None` to quit.
    fn wait_past(&self, seen: u64, k: usize) -> Option<u64> {
        let started = Instant::now();
        let mut spins = 0u32;
        loop {
            if self.quit.load(Ordering::SeqCst) {
                return None;
            }
            let generation = self.generation.load(Ordering::Acquire);
            if generation != seen {
                return Some(generation);
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) || started.elapsed() < SPIN_BUDGET {
                std::hint::spin_loop();
                continue;
            }
            // Park, unless a generation or the quit came in since the last look: `run` bumps
            // the generation before it reads `parked`, and an unpark before the park makes the
            // park return at once.
            self.parked[k].store(true, Ordering::SeqCst);
            if self.generation.load(Ordering::SeqCst) == seen && !self.quit.load(Ordering::SeqCst) {
                thread::park();
            }
            self.parked[k].store(false, Ordering::SeqCst);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_is_worked_once_on_any_number_of_threads() {
        for threads in [1, 2, 3, 5] {
            let team = Team::new(threads).expect("team");
            for len in [0, 1, 7, 60, 1000] {
                let mut items = vec![0u64; len];
                for round in 1..=3u64 {
                    team.for_each_mut(&mut items, |i, item| *item += i as u64 * round);
                }
                let expected: Vec<u64> = (0..len as u64).map(|i| i * 6).collect();
                assert_eq!(items, expected, "{threads} threads, {len} items");
            }
        }
    }

    #[test]
    fn helpers_that_parked_wake_for_the_next_job() {
        let team = Team::new(2).expect("team");
        let mut items = vec![0u32; 64];
        for _ in 0..3 {
            // Longer than the spin budget: the helper parks between the jobs.
            thread::sleep(SPIN_BUDGET * 4);
            team.for_each_mut(&mut items, |_, item| *item += 1);
        }
        assert!(items.iter().all(|&v| v == 3));
    }

    #[test]
    fn a_panic_in_the_work_reaches_the_caller_and_the_team_goes_on() {
        let team = Team::new(2).expect("team");
        let mut items = vec![0u32; 256];
        let caught = panic::catch_unwind(AssertUnwindSafe(|| {
            team.for_each_mut(&mut items, |i, _| assert!(i != 200, "item 200 refused"));
        }));
        let message = caught.expect_err("the panic is resumed");
        let text = message
            .downcast_ref::<&str>()
            .copied()
            .or_else(|| message.downcast_ref::<String>().map(String::as_str));
        assert_eq!(text, Some("item 200 refused"));
        team.for_each_mut(&mut items, |_, item| *item += 1);
        assert!(items.iter().all(|&v| v == 1));
    }
}
