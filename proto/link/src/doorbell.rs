//! The lockstep's wake-ups: how the world wakes every agent of a run at once, and how the last
//! agent to answer a tick wakes the world.
//!
//! The perceptions and commands of a tick travel over iceoryx2; the wake-ups that tell the other
//! side to read them do not. An iceoryx2 0.10 event wakes its listeners one unix datagram each (a
//! `sendto` per listener, about 4.4 us of the world's time per robot here, the largest serial cost
//! of a tick at 60 robots), and the world, woken by the first commands, woke about ten times a
//! tick. The doorbell is one shared page of the run (`/dev/shm/csw<uid>-<run key>_doorbell`, 0600,
//! removed with the run's other shared memory) holding two futex words:
//! - `rings`, bumped by the world after it publishes a batch; one `FUTEX_WAKE` wakes every agent
//!   sleeping in `FUTEX_WAIT` until the word moves past the value it last saw;
//! - `answers`, the tick (16 low bits) and the number of answers the world still awaits for it
//!   (16 bits), armed by the world before it publishes the batch; each agent takes one off after
//!   sending its command, for that tick only, and the one that takes the last wakes the world.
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

/// Marks a page as a cogswarm doorbell of this layout ("cswbell" and a layout version).
const MAGIC: u64 = 0x6373_7762_656c_6c01;
/// The size of the shared file (one page).
const PAGE_BYTES: usize = 4096;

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

    /// Creates the doorbell of a run (the world does, once it holds the run's services, so that
    /// a second world of the same run id fails before it gets here), replacing one a crashed
    /// world left.
    pub fn create(run_id: &str) -> Result<Doorbell, DoorbellError> {
        let path = Self::path(run_id);
        let fail = |reason: String| DoorbellError::File {
            path: path.display().to_string(),
            reason,
        };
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
        file.set_len(PAGE_BYTES as u64)
            .map_err(|e| fail(format!("cannot size: {e}")))?;
        let meta = file
            .metadata()
            .map_err(|e| fail(format!("cannot inspect: {e}")))?;
        let mut doorbell = Self::map(&file, path.clone()).map_err(|e| fail(e.to_string()))?;
        doorbell.created = Some((meta.dev(), meta.ino()));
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
        let len = meta.len();
        if len != PAGE_BYTES as u64 {
            return Err(DoorbellError::NotADoorbell {
                path: path.display().to_string(),
            });
        }
        let doorbell = Self::map(&file, path.clone()).map_err(|e| fail(e.to_string()))?;
        if doorbell.page().magic.load(Ordering::Acquire) != MAGIC {
            return Err(DoorbellError::NotADoorbell {
                path: path.display().to_string(),
            });
        }
        Ok(doorbell)
    }

    fn map(file: &std::fs::File, path: PathBuf) -> std::io::Result<Doorbell> {
        // SAFETY: a fresh shared mapping of a file of PAGE_BYTES bytes; the kernel picks the
        // address. The file stays mapped after `file` closes.
        let address = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                PAGE_BYTES,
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
            path,
            created: None,
        })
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
            libc::munmap(self.page.as_ptr().cast(), PAGE_BYTES);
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
        let world = Doorbell::create(&id).unwrap();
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
        let world = Doorbell::create(&id).unwrap();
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
        let world = Doorbell::create(&id).unwrap();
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
    fn a_world_removes_only_the_doorbell_it_created() {
        let id = run_id("replaced");
        let first = Doorbell::create(&id).unwrap();
        let second = Doorbell::create(&id).unwrap();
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
            Doorbell::create(&id).unwrap_err(),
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
