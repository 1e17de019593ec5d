//! The lockstep's wake-ups: how the world wakes every agent of a run at once, and how the last
//! agent to answer a tick wakes the world.
//!
//! The perceptions and commands of a tick travel over iceoryx2; the wake-ups that tell the other
//! side to read them do not. An iceoryx2 0.10 event wakes its listeners one unix datagram each (a
//! `sendto` per listener, about 4.4 us of the world's time per robot here, the largest serial cost
//! of a tick at 60 robots), and the world, woken by the first commands, woke about ten times a
//! tick. The doorbell is one shared file of the run (`/dev/shm/csw<uid>-<run key>_doorbell`, 0600,
//! removed with the run's other shared memory, a page for up to 1008 robots) holding futex words:
//! - `rings`, bumped by the world after it publishes a batch; one `FUTEX_WAKE` wakes every agent
//!   sleeping in `FUTEX_WAIT` until the word moves past the value it last saw;
//! - `answers`, the tick (16 low bits) and the number of answers the world still awaits for it
//!   (16 bits), armed by the world before it publishes the batch; each agent takes one off after
//!   sending its command, for that tick only, and the one that takes the last wakes the world;
//! - one `joins` word per robot, bumped by the world after it published an answer to a join of
//!   that robot: an agent waiting for its answer sleeps on its robot's word alone, and is woken
//!   by its own answer, not by the others' (at admission, N agents wait at once).
//!
//! The world holds an exclusive `flock` on the file for as long as it lives: an agent asks
//! whether the world still lives by trying a shared lock ([`Doorbell::world_alive`]), one system
//! call, where listing the run's iceoryx2 nodes reads every node's details (O(N) per agent).
//!
//! The words only say "something was published": what was published, for which tick and by whom,
//! is checked on the iceoryx2 samples themselves, and the world still drains its command queue
//! and checks its deadlines, so a lost or a spurious wake-up costs time (at worst until the
//! world's next deadline check), never a message.

use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::PathBuf;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Marks a file as a cogswarm doorbell of this layout ("cswbell" and a layout version: 2 added
/// the robots' join words).
const MAGIC: u64 = 0x6373_7762_656c_6c02;
/// The file's size is a whole number of pages.
const PAGE_BYTES: usize = 4096;
/// Where the join words start (after the header).
const JOINS_OFFSET: usize = 64;
/// The most robots a doorbell has join words for (the scenario's bound on robots).
pub const MAX_ROBOTS: usize = 10_000;

/// The size of the doorbell file of a run of `robots` robots.
fn file_bytes(robots: usize) -> usize {
    (JOINS_OFFSET + 4 * robots).div_ceil(PAGE_BYTES) * PAGE_BYTES
}

/// The most answers one tick can await (the count has 16 bits).
pub const MAX_ANSWERS: u32 = 0xffff;

/// The shared page.
#[repr(C)]
struct Page {
    magic: AtomicU64,
    /// Bumped once per batch published; the agents' futex word.
    rings: AtomicU32,
    /// The tick's 16 low bits and the answers still awaited; the world's futex word.
    answers: AtomicU32,
    /// How many join words follow the header (at `JOINS_OFFSET`).
    robots: AtomicU32,
}

/// The `answers` word of `tick` awaiting `count` answers.
fn answers_word(tick: u64, count: u32) -> u32 {
    ((tick as u32 & 0xffff) << 16) | (count & MAX_ANSWERS)
}

/// `FUTEX_WAIT` on `word` while it holds `value`, for at most `left`.
fn futex_wait(word: &AtomicU32, value: u32, left: Duration) {
    let timeout = libc::timespec {
        tv_sec: left.as_secs() as libc::time_t,
        tv_nsec: left.subsec_nanos() as libc::c_long,
    };
    // SAFETY: FUTEX_WAIT on a valid, aligned u32 of a shared mapping with a relative timeout; it
    // sleeps only while the word still holds `value`. EINTR, EAGAIN and ETIMEDOUT all send the
    // caller back to its own check of the word.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            value,
            &timeout as *const libc::timespec,
            std::ptr::null::<u32>(),
            0,
        );
    }
}

/// `FUTEX_WAKE` of up to `waiters` processes sleeping on `word`.
fn futex_wake(word: &AtomicU32, waiters: i32) {
    // SAFETY: FUTEX_WAKE on a valid, aligned u32 of a shared mapping; no other memory is touched.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            waiters,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0,
        );
    }
}

/// A doorbell could not be created or opened.
#[derive(Debug, thiserror::Error)]
pub enum DoorbellError {
    #[error("{path}: {reason}")]
    File { path: String, reason: String },
    #[error("{path}: not a cogswarm doorbell (or not finished by its world yet)")]
    NotADoorbell { path: String },
    #[error("{path}: bears this run's doorbell name but belongs to uid {owner}, not to this user (uid {me}): another user planted it; cogswarm never uses a file it does not own (remove it as its owner or root)")]
    Foreign { path: String, owner: u32, me: u32 },
}

/// Refuses a doorbell file (of `meta`) that another user owns.
fn refuse_foreign(path: &std::path::Path, meta: &std::fs::Metadata) -> Result<(), DoorbellError> {
    let me = crate::run::current_uid();
    if meta.uid() != me {
        return Err(DoorbellError::Foreign {
            path: path.display().to_string(),
            owner: meta.uid(),
            me,
        });
    }
    Ok(())
}

/// One run's doorbell, mapped into this process.
pub struct Doorbell {
    page: NonNull<Page>,
    /// The mapping's length (the file's size).
    len: usize,
    /// The robots that have a join word.
    robots: usize,
    /// Kept open: the world's holds its exclusive lock, an agent's tests it.
    file: std::fs::File,
    path: PathBuf,
    /// The creator (the world) removes the file when it drops the doorbell, if the path still
    /// names the file it created (device and inode); processes that still map it keep their
    /// mapping.
    created: Option<(u64, u64)>,
}

// SAFETY: the mapping holds atomics only; every access goes through them.
unsafe impl Send for Doorbell {}
// SAFETY: as above.
unsafe impl Sync for Doorbell {}

impl std::fmt::Debug for Doorbell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Doorbell")
            .field("path", &self.path)
            .field("rings", &self.rings())
            .finish()
    }
}

impl Doorbell {
    /// Where the doorbell of a run lives.
    pub fn path(run_id: &str) -> PathBuf {
        PathBuf::from("/dev/shm").join(format!("{}doorbell", crate::run::shm_prefix(run_id)))
    }

    /// Creates the doorbell of a run of `robots` robots (the world does, once it holds the run's
    /// services, so that a second world of the same run id fails before it gets here), replacing
    /// one a crashed world left, and locks it for as long as it is held.
    pub fn create(run_id: &str, robots: usize) -> Result<Doorbell, DoorbellError> {
        let path = Self::path(run_id);
        let fail = |reason: String| DoorbellError::File {
            path: path.display().to_string(),
            reason,
        };
        if robots > MAX_ROBOTS {
            return Err(fail(format!(
                "{robots} robots: a doorbell has words for at most {MAX_ROBOTS}"
            )));
        }
        if let Ok(meta) = path.symlink_metadata() {
            refuse_foreign(&path, &meta)?;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => tracing::warn!(path = %path.display(), "replaced a stale doorbell"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(fail(format!("cannot replace: {e}"))),
        }
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
            .map_err(|e| fail(format!("cannot create: {e}")))?;
        file.set_len(file_bytes(robots) as u64)
            .map_err(|e| fail(format!("cannot size: {e}")))?;
        // SAFETY: flock on the descriptor of the file just created; no memory is involved.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            return Err(fail(format!(
                "cannot lock: {}",
                std::io::Error::last_os_error()
            )));
        }
        let meta = file
            .metadata()
            .map_err(|e| fail(format!("cannot inspect: {e}")))?;
        let mut doorbell =
            Self::map(file, file_bytes(robots), path.clone()).map_err(|e| fail(e.to_string()))?;
        doorbell.created = Some((meta.dev(), meta.ino()));
        doorbell.robots = robots;
        doorbell
            .page()
            .robots
            .store(robots as u32, Ordering::Release);
        doorbell.page().magic.store(MAGIC, Ordering::Release);
        Ok(doorbell)
    }

    /// Opens the doorbell the world of a run created.
    pub fn open(run_id: &str) -> Result<Doorbell, DoorbellError> {
        let path = Self::path(run_id);
        let fail = |reason: String| DoorbellError::File {
            path: path.display().to_string(),
            reason,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
            .map_err(|e| fail(format!("cannot open: {e}")))?;
        let meta = file
            .metadata()
            .map_err(|e| fail(format!("cannot inspect: {e}")))?;
        refuse_foreign(&path, &meta)?;
        let not_a_doorbell = || DoorbellError::NotADoorbell {
            path: path.display().to_string(),
        };
        let len = usize::try_from(meta.len()).map_err(|_| not_a_doorbell())?;
        if len < PAGE_BYTES || len > file_bytes(MAX_ROBOTS) || len % PAGE_BYTES != 0 {
            return Err(not_a_doorbell());
        }
        let mut doorbell = Self::map(file, len, path.clone()).map_err(|e| fail(e.to_string()))?;
        if doorbell.page().magic.load(Ordering::Acquire) != MAGIC {
            return Err(not_a_doorbell());
        }
        let robots = doorbell.page().robots.load(Ordering::Acquire) as usize;
        if robots > MAX_ROBOTS || file_bytes(robots) != len {
            return Err(not_a_doorbell());
        }
        doorbell.robots = robots;
        Ok(doorbell)
    }

    fn map(file: std::fs::File, len: usize, path: PathBuf) -> std::io::Result<Doorbell> {
        // SAFETY: a fresh shared mapping of the whole file (`len` bytes, a multiple of the page
        // size); the kernel picks the address.
        let address = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if address == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error());
        }
        let page = NonNull::new(address.cast::<Page>()).expect("mmap never returns null here");
        Ok(Doorbell {
            page,
            len,
            robots: 0,
            file,
            path,
            created: None,
        })
    }

    /// The join word of `robot` (`None` for a robot the run does not have).
    fn join_word(&self, robot: u32) -> Option<&AtomicU32> {
        let robot = robot as usize;
        if robot >= self.robots {
            return None;
        }
        // SAFETY: `robot < self.robots` and the file holds `self.robots` words from
        // JOINS_OFFSET (checked against its length when mapped); the offset is 4-aligned in a
        // page-aligned mapping, and an AtomicU32 is valid for any bit pattern.
        Some(unsafe {
            &*self
                .page
                .as_ptr()
                .cast::<u8>()
                .add(JOINS_OFFSET + 4 * robot)
                .cast::<AtomicU32>()
        })
    }

    /// The join word of `robot` now (`None` for a robot the run does not have): read before
    /// sending a join, so that an answer published meanwhile is not slept through.
    pub fn joins(&self, robot: u32) -> Option<u32> {
        self.join_word(robot).map(|w| w.load(Ordering::Acquire))
    }

    /// The world published an answer to a join of `robot`: wakes the agents waiting for it.
    pub fn answered_join(&self, robot: u32) {
        if let Some(word) = self.join_word(robot) {
            word.fetch_add(1, Ordering::SeqCst);
            futex_wake(word, i32::MAX);
        }
    }

    /// Waits until the join word of `robot` moved past `seen` (true) or `timeout` passed
    /// (false); false at once for a robot the run does not have.
    pub fn wait_join(&self, robot: u32, seen: u32, timeout: Duration) -> bool {
        let Some(word) = self.join_word(robot) else {
            return false;
        };
        let until = Instant::now() + timeout;
        loop {
            if word.load(Ordering::Acquire) != seen {
                return true;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            futex_wait(word, seen, left);
        }
    }

    /// Whether the world that created this doorbell still lives: it holds the file's exclusive
    /// lock until it exits (or drops the doorbell). `None` when the lock could not be tested.
    pub fn world_alive(&self) -> Option<bool> {
        let fd = self.file.as_raw_fd();
        // SAFETY: flock on a descriptor this doorbell owns; no memory is involved.
        if unsafe { libc::flock(fd, libc::LOCK_SH | libc::LOCK_NB) } == 0 {
            // SAFETY: as above; gives back the shared lock just taken.
            unsafe { libc::flock(fd, libc::LOCK_UN) };
            return Some(false);
        }
        match std::io::Error::last_os_error().raw_os_error() {
            Some(libc::EWOULDBLOCK) => Some(true),
            _ => None,
        }
    }

    fn page(&self) -> &Page {
        // SAFETY: the mapping is page-aligned, PAGE_BYTES long and lives as long as `self`; Page
        // is made of atomics, valid for any bit pattern (zeroes on creation).
        unsafe { self.page.as_ref() }
    }

    /// How many times the doorbell rang (wrapping).
    pub fn rings(&self) -> u32 {
        self.page().rings.load(Ordering::Acquire)
    }

    /// The world will publish the batch of `tick` and await `answers` commands for it (more than
    /// [`MAX_ANSWERS`] counts as that many). Called before the batch is sent, so that an agent
    /// that takes the batch without waiting for the ring answers a tick already armed.
    pub fn arm(&self, tick: u64, answers: usize) {
        let answers = answers.min(MAX_ANSWERS as usize) as u32;
        self.page()
            .answers
            .store(answers_word(tick, answers), Ordering::SeqCst);
    }

    /// The world published a batch: every agent waiting on the doorbell wakes.
    pub fn ring(&self) {
        let rings = &self.page().rings;
        rings.fetch_add(1, Ordering::SeqCst);
        futex_wake(rings, i32::MAX);
    }

    /// Waits until the doorbell has rung since it said `seen` (returns true), or `timeout`
    /// passed (false). Returns at once when it already rang. A reader takes `seen` from
    /// [`Doorbell::rings`] before it joins, then before each receive, so that no ring is missed.
    pub fn wait_past(&self, seen: u32, timeout: Duration) -> bool {
        let word = &self.page().rings;
        if word.load(Ordering::Acquire) != seen {
            return true;
        }
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            futex_wait(word, seen, left);
            if word.load(Ordering::Acquire) != seen {
                return true;
            }
        }
    }

    /// One answer to `tick` was sent (an agent calls it after sending its command, or the world
    /// for a robot it gave up on): the last awaited one wakes the world. An answer to another
    /// tick, or beyond those awaited, changes nothing; returns whether it was counted.
    pub fn answer(&self, tick: u64) -> bool {
        let word = &self.page().answers;
        let tick_bits = answers_word(tick, 0);
        let taken = word.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |w| {
            (w & !MAX_ANSWERS == tick_bits && w & MAX_ANSWERS > 0).then(|| w - 1)
        });
        match taken {
            Ok(before) => {
                if before & MAX_ANSWERS == 1 {
                    futex_wake(word, 1);
                }
                true
            }
            Err(_) => false,
        }
    }

    /// How many answers to `tick` are still awaited (0 when the word belongs to another tick).
    pub fn awaited(&self, tick: u64) -> u32 {
        let w = self.page().answers.load(Ordering::SeqCst);
        if w & !MAX_ANSWERS == answers_word(tick, 0) {
            w & MAX_ANSWERS
        } else {
            0
        }
    }

    /// Waits until every answer to `tick` came (true) or `timeout` passed (false).
    pub fn wait_answers(&self, tick: u64, timeout: Duration) -> bool {
        let word = &self.page().answers;
        let until = Instant::now() + timeout;
        loop {
            let w = word.load(Ordering::SeqCst);
            if w & !MAX_ANSWERS != answers_word(tick, 0) || w & MAX_ANSWERS == 0 {
                return true;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            futex_wait(word, w, left);
        }
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `map`; nothing refers to it after `self`.
        unsafe {
            libc::munmap(self.page.as_ptr().cast(), self.len);
        }
        if let Some((dev, ino)) = self.created {
            let ours =
                std::fs::metadata(&self.path).is_ok_and(|m| m.dev() == dev && m.ino() == ino);
            if ours {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_id(name: &str) -> String {
        format!("doorbell-test-{name}-{}", std::process::id())
    }

    #[test]
    fn a_ring_wakes_every_waiter_and_counts() {
        let id = run_id("wake");
        let world = Doorbell::create(&id, 4).unwrap();
        let seen = world.rings();
        let waiters: Vec<_> = (0..4)
            .map(|_| {
                let id = id.clone();
                std::thread::spawn(move || {
                    let agent = Doorbell::open(&id).unwrap();
                    agent.wait_past(seen, Duration::from_secs(10))
                })
            })
            .collect();
        std::thread::sleep(Duration::from_millis(50));
        world.arm(0, 4);
        world.ring();
        for w in waiters {
            assert!(w.join().unwrap(), "a waiter timed out instead of waking");
        }
        assert_eq!(world.rings(), seen.wrapping_add(1));
        // The world's doorbell goes with it.
        drop(world);
        assert!(!Doorbell::path(&id).exists());
    }

    #[test]
    fn a_wait_times_out_without_a_ring_and_returns_at_once_after_one() {
        let id = run_id("timeout");
        let world = Doorbell::create(&id, 4).unwrap();
        let agent = Doorbell::open(&id).unwrap();
        let seen = agent.rings();
        let started = std::time::Instant::now();
        assert!(!agent.wait_past(seen, Duration::from_millis(30)));
        assert!(started.elapsed() >= Duration::from_millis(30));
        world.ring();
        assert!(agent.wait_past(seen, Duration::from_secs(10)));
    }

    #[test]
    fn the_last_answer_of_a_tick_wakes_the_world_and_stale_answers_do_not_count() {
        let id = run_id("answers");
        let world = Doorbell::create(&id, 4).unwrap();
        world.arm(7, 3);
        world.ring();
        assert_eq!(world.awaited(7), 3);
        assert!(!world.wait_answers(7, Duration::from_millis(10)));
        let agents: Vec<_> = (0..3)
            .map(|_| {
                let id = id.clone();
                std::thread::spawn(move || {
                    let agent = Doorbell::open(&id).unwrap();
                    // A late answer to the tick before is not one of tick 7.
                    assert!(!agent.answer(6));
                    std::thread::sleep(Duration::from_millis(20));
                    assert!(agent.answer(7));
                })
            })
            .collect();
        assert!(world.wait_answers(7, Duration::from_secs(10)));
        assert_eq!(world.awaited(7), 0);
        for a in agents {
            a.join().unwrap();
        }
        // Beyond those awaited, an answer is not counted (no wrap-around).
        assert!(!world.answer(7));
        assert_eq!(world.awaited(7), 0);
        // Ticks are told apart modulo 2^16, far beyond any lag a live agent has.
        world.arm(7 + 0x1_0000 + 1, 1);
        assert!(!world.answer(7));
        assert!(world.answer(7 + 0x1_0000 + 1));
    }

    #[test]
    fn a_join_answer_wakes_its_own_robot_and_the_lock_tells_whether_the_world_lives() {
        let id = run_id("joins");
        // 2000 robots: the join words take a second page.
        let world = Doorbell::create(&id, 2000).unwrap();
        let agent = Doorbell::open(&id).unwrap();
        assert_eq!(agent.world_alive(), Some(true));
        let seen = agent.joins(1999).unwrap();
        let other = agent.joins(7).unwrap();
        assert_eq!(agent.joins(2000), None, "no word for a robot the run lacks");
        let waiter = {
            let id = id.clone();
            std::thread::spawn(move || {
                let agent = Doorbell::open(&id).unwrap();
                agent.wait_join(1999, seen, Duration::from_secs(10))
            })
        };
        world.answered_join(1999);
        assert!(
            waiter.join().unwrap(),
            "the waiter timed out instead of waking"
        );
        assert_ne!(agent.joins(1999), Some(seen));
        assert_eq!(
            agent.joins(7),
            Some(other),
            "another robot's word did not move"
        );
        assert!(!agent.wait_join(2000, 0, Duration::from_secs(10)));
        // The world's lock goes with it: the agent's doorbell tells it the world is gone.
        drop(world);
        assert_eq!(agent.world_alive(), Some(false));
    }

    #[test]
    fn a_world_removes_only_the_doorbell_it_created() {
        let id = run_id("replaced");
        let first = Doorbell::create(&id, 4).unwrap();
        let second = Doorbell::create(&id, 4).unwrap();
        // The first world's file was replaced: dropping it leaves the second one's alone.
        drop(first);
        assert!(Doorbell::path(&id).exists());
        drop(second);
        assert!(!Doorbell::path(&id).exists());
    }

    #[test]
    fn a_file_that_is_not_a_doorbell_is_refused() {
        let id = run_id("foreign");
        std::fs::write(Doorbell::path(&id), b"not a doorbell").unwrap();
        let e = Doorbell::open(&id).unwrap_err();
        assert!(e.to_string().contains("not a cogswarm doorbell"), "{e}");
        // The right size is not enough: the magic must be there.
        std::fs::write(Doorbell::path(&id), vec![0u8; PAGE_BYTES]).unwrap();
        let e = Doorbell::open(&id).unwrap_err();
        assert!(e.to_string().contains("not a cogswarm doorbell"), "{e}");
        std::fs::remove_file(Doorbell::path(&id)).unwrap();
        let e = Doorbell::open(&id).unwrap_err();
        assert!(e.to_string().contains("cannot open"), "{e}");
    }

    /// A doorbell file of the run's name that another user made (root stands in for us here:
    /// it can chown a file to uid 65534) is refused by the world and by the agents, naming its
    /// owner, not replaced and not mapped.
    #[test]
    fn a_doorbell_planted_by_another_user_is_refused_naming_its_owner() {
        if crate::run::current_uid() != 0 {
            eprintln!("skipped: only root can give a file to another uid");
            return;
        }
        let id = run_id("planted");
        let path = Doorbell::path(&id);
        std::fs::write(&path, vec![0u8; PAGE_BYTES]).unwrap();
        std::os::unix::fs::chown(&path, Some(65534), Some(65534)).unwrap();
        for e in [
            Doorbell::create(&id, 4).unwrap_err(),
            Doorbell::open(&id).unwrap_err(),
        ] {
            let text = e.to_string();
            assert!(
                text.contains("belongs to uid 65534") && text.contains("planted"),
                "{text}"
            );
        }
        assert!(path.exists());
        std::fs::remove_file(&path).unwrap();
    }
}
