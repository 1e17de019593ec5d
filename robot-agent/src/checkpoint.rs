//! Checkpoints of a brain: the whole [`Brain`] (cognitive map, behaviour state, random stream)
//! serialised with proto's bincode codec behind a small header, written atomically, so that a
//! restarted agent goes on exactly as the brain was at the checkpoint.
//!
//! Layout (little-endian), 80 bytes of header then the payload:
//! `magic "CSWMCKPT"`, `format u32` (2), `protocol u32`, `robot u32`, `reserved u32`, `tick u64`,
//! `place_cells u32`, `transition_cells u32`, `payload_len u64`, `mac [u8; 32]`: HMAC-SHA-256 of
//! the header's first 48 bytes and the payload, keyed by the run's [`CheckpointKey`] (derived from
//! the run's secret by the caller, which passes it in: this module knows no transport). A file
//! that is short, of another format or robot, of another length, whose MAC does not match (made
//! by another run, planted, or corrupt), or whose payload does not decode or is not a sound brain,
//! is refused with the reason.
//! Saved maps (`crate::maps`) are framed the same way, with their own magic and format, and
//! sealed by an unkeyed checksum (FNV-1a 64, 8 bytes: a 56-byte header) instead of the MAC: a
//! map is shipped with a scenario and read by any run, so it guards against corruption, not
//! forgery.

use crate::Brain;
use hmac::{Hmac, Mac};
use proto::wire::{codec, PROTOCOL_VERSION};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The first bytes of every checkpoint file.
pub const MAGIC: &[u8; 8] = b"CSWMCKPT";
/// Version of the checkpoint layout.
pub const FORMAT: u32 = 2;
/// Bytes of the header that the MAC covers (everything before the MAC).
const SIGNED_LEN: usize = 48;
/// Bytes of the MAC (HMAC-SHA-256).
const MAC_LEN: usize = 32;
/// Bytes before the payload.
pub const HEADER_LEN: usize = SIGNED_LEN + MAC_LEN;

/// The key of a run's checkpoints: only a process that holds it can make a checkpoint the run's
/// agents and supervisor accept.
#[derive(Clone)]
pub struct CheckpointKey([u8; 32]);

impl std::fmt::Debug for CheckpointKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CheckpointKey(..)")
    }
}

impl CheckpointKey {
    /// The key of a run whose secret is `secret` (SHA-256 of a label and the secret): every
    /// process holding the secret derives the same key.
    pub fn from_secret(secret: u64) -> CheckpointKey {
        let mut hash = Sha256::new();
        hash.update(b"cogswarm checkpoint key v1\0");
        hash.update(secret.to_le_bytes());
        CheckpointKey(hash.finalize().into())
    }

    /// The MAC of a checkpoint's signed header and payload.
    fn mac(&self, header: &[u8], payload: &[u8]) -> Hmac<Sha256> {
        let mut mac =
            <Hmac<Sha256> as Mac>::new_from_slice(&self.0).expect("HMAC takes a key of any length");
        mac.update(header);
        mac.update(payload);
        mac
    }
}

/// What a checkpoint's header says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckpointHeader {
    pub robot: u32,
    /// The tick the checkpointed brain was about to step.
    pub tick: u64,
    pub place_cells: u32,
    pub transition_cells: u32,
}

impl CheckpointHeader {
    /// Checks that the header announces the place cells and transitions the decoded `what`
    /// holds.
    pub(crate) fn check_counts(
        &self,
        what: &str,
        place_cells: usize,
        transitions: usize,
    ) -> Result<(), String> {
        if self.place_cells as usize != place_cells || self.transition_cells as usize != transitions
        {
            return Err(format!(
                "the header announces {} place cells and {} transitions, the {what} holds \
                 {place_cells} and {transitions}",
                self.place_cells, self.transition_cells
            ));
        }
        Ok(())
    }
}

/// A checkpoint that cannot be written or used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("truncated: {len} bytes, shorter than the {header}-byte header")]
    TooShort { len: usize, header: usize },
    #[error("not a cogswarm checkpoint (bad magic bytes)")]
    BadMagic,
    #[error("checkpoint format {format}, protocol {protocol}: this agent reads format {FORMAT}, protocol {PROTOCOL_VERSION}")]
    Version { format: u32, protocol: u32 },
    #[error("the checkpoint is robot {found}'s, not robot {expected}'s")]
    WrongRobot { found: u32, expected: u32 },
    #[error("truncated or padded: the header announces {declared} payload bytes, the file holds {actual}")]
    Length { declared: u64, actual: u64 },
    #[error("refused: its keyed checksum (HMAC-SHA-256 with the run's secret) does not match: written by another run, planted, or corrupt")]
    Mac,
    #[error("corrupt: the checksum does not match")]
    Checksum,
    #[error("corrupt: the brain does not decode: {0}")]
    Decode(String),
    #[error("corrupt: the brain decodes but is not sound: {0}")]
    Content(String),
}

/// FNV-1a, 64 bits: any change of one byte changes it.
fn fnv1a(parts: &[&[u8]]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for part in parts {
        for &b in *part {
            h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// The layout of a framed file (a checkpoint, or a saved map: `crate::maps`): its magic bytes,
/// its format and the protocol it is tied to, with the header layout of the module doc.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Framing {
    pub magic: &'static [u8; 8],
    pub format: u32,
    pub protocol: u32,
}

/// What seals a framed file after its first 48 header bytes.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Seal<'a> {
    /// An unkeyed checksum (FNV-1a 64): corruption only (saved maps).
    Checksum,
    /// HMAC-SHA-256 with the run's key: only the run can make one (checkpoints).
    Keyed(&'a CheckpointKey),
}

impl Seal<'_> {
    /// Bytes before the payload.
    pub(crate) fn header_len(&self) -> usize {
        SIGNED_LEN
            + match self {
                Seal::Checksum => 8,
                Seal::Keyed(_) => MAC_LEN,
            }
    }
}

/// The framing of checkpoints.
const CHECKPOINT: Framing = Framing {
    magic: MAGIC,
    format: FORMAT,
    protocol: PROTOCOL_VERSION,
};

/// `payload` behind a header of `framing` naming robot `robot`, `tick` and the map's size,
/// sealed by `seal`.
pub(crate) fn frame(
    framing: &Framing,
    header: &CheckpointHeader,
    payload: &[u8],
    seal: Seal,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(seal.header_len() + payload.len());
    out.extend_from_slice(framing.magic);
    out.extend_from_slice(&framing.format.to_le_bytes());
    out.extend_from_slice(&framing.protocol.to_le_bytes());
    out.extend_from_slice(&header.robot.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&header.tick.to_le_bytes());
    out.extend_from_slice(&header.place_cells.to_le_bytes());
    out.extend_from_slice(&header.transition_cells.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    match seal {
        Seal::Checksum => {
            let checksum = fnv1a(&[&out, payload]);
            out.extend_from_slice(&checksum.to_le_bytes());
        }
        Seal::Keyed(key) => {
            let mac = key.mac(&out, payload).finalize().into_bytes();
            out.extend_from_slice(&mac);
        }
    }
    out.extend_from_slice(payload);
    out
}

/// Checks a framed file's magic, format, length and seal; its header and its payload.
pub(crate) fn unframe<'b>(
    framing: &Framing,
    bytes: &'b [u8],
    seal: Seal,
) -> Result<(CheckpointHeader, &'b [u8]), CheckpointError> {
    let header_len = seal.header_len();
    if bytes.len() < header_len {
        return Err(CheckpointError::TooShort {
            len: bytes.len(),
            header: header_len,
        });
    }
    if &bytes[..8] != framing.magic {
        return Err(CheckpointError::BadMagic);
    }
    let (format, protocol) = (u32_at(bytes, 8), u32_at(bytes, 12));
    if format != framing.format || protocol != framing.protocol {
        return Err(CheckpointError::Version { format, protocol });
    }
    let declared = u64_at(bytes, 40);
    let actual = (bytes.len() - header_len) as u64;
    if declared != actual {
        return Err(CheckpointError::Length { declared, actual });
    }
    let payload = &bytes[header_len..];
    match seal {
        Seal::Checksum => {
            if fnv1a(&[&bytes[..SIGNED_LEN], payload]) != u64_at(bytes, SIGNED_LEN) {
                return Err(CheckpointError::Checksum);
            }
        }
        Seal::Keyed(key) => {
            // Compared in constant time.
            if key
                .mac(&bytes[..SIGNED_LEN], payload)
                .verify_slice(&bytes[SIGNED_LEN..header_len])
                .is_err()
            {
                return Err(CheckpointError::Mac);
            }
        }
    }
    let header = CheckpointHeader {
        robot: u32_at(bytes, 16),
        tick: u64_at(bytes, 24),
        place_cells: u32_at(bytes, 32),
        transition_cells: u32_at(bytes, 36),
    };
    Ok((header, payload))
}

/// The checkpoint of `brain`, about to step `tick`, signed with `key`.
pub fn encode(brain: &Brain, tick: u64, key: &CheckpointKey) -> Vec<u8> {
    let header = CheckpointHeader {
        robot: brain.id(),
        tick,
        place_cells: brain.place_cells().len() as u32,
        transition_cells: brain.transitions().len() as u32,
    };
    frame(
        &CHECKPOINT,
        &header,
        &codec::encode(brain),
        Seal::Keyed(key),
    )
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(bytes: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"))
}

/// Checks a checkpoint's header, length and MAC (with `key`), without decoding the brain.
pub fn verify(
    bytes: &[u8],
    robot: u32,
    key: &CheckpointKey,
) -> Result<CheckpointHeader, CheckpointError> {
    let (header, _) = unframe(&CHECKPOINT, bytes, Seal::Keyed(key))?;
    if header.robot != robot {
        return Err(CheckpointError::WrongRobot {
            found: header.robot,
            expected: robot,
        });
    }
    Ok(header)
}

/// Decodes the checkpoint of robot `robot`, checked with `key`.
pub fn decode(
    bytes: &[u8],
    robot: u32,
    key: &CheckpointKey,
) -> Result<(CheckpointHeader, Brain), CheckpointError> {
    let header = verify(bytes, robot, key)?;
    let brain: Brain =
        codec::decode(&bytes[HEADER_LEN..]).map_err(|e| CheckpointError::Decode(e.0))?;
    if brain.id() != robot {
        return Err(CheckpointError::WrongRobot {
            found: brain.id(),
            expected: robot,
        });
    }
    brain.check().map_err(CheckpointError::Content)?;
    header
        .check_counts(
            "brain",
            brain.place_cells().len(),
            brain.transitions().len(),
        )
        .map_err(CheckpointError::Content)?;
    Ok((header, brain))
}

/// The checkpoint file of robot `robot` in `dir`.
pub fn path(dir: &Path, robot: u32) -> PathBuf {
    dir.join(format!("robot-{robot}.ckpt"))
}

/// Writes the checkpoint of `brain` (about to step `tick`) to `dir` with the one atomic write,
/// readable by its owner only, so that a reader (or a kill) only ever sees a whole checkpoint.
///
/// Not durable (no fsync): a checkpoint serves a restart after the agent's death within the same
/// run, which the page cache survives, while the run's scratch directory does not outlive a crash
/// of the machine; and the write happens inside the agent's tick, under the world's command
/// deadline, which an fsync (milliseconds, more on a busy disk) would eat into.
pub fn write(
    dir: &Path,
    brain: &Brain,
    tick: u64,
    key: &CheckpointKey,
) -> Result<(), CheckpointError> {
    let target = path(dir, brain.id());
    let options = proto::files::WriteOptions {
        mode: 0o600,
        durable: false,
    };
    proto::files::write_atomic_with(&target, &encode(brain, tick, key), options).map_err(|source| {
        CheckpointError::Io {
            path: target.display().to_string(),
            source,
        }
    })
}

/// Reads the header of robot `robot`'s checkpoint in `dir`, checked whole (length, MAC with
/// `key`); `Ok(None)` when there is none.
pub fn read_header(
    dir: &Path,
    robot: u32,
    key: &CheckpointKey,
) -> Result<Option<CheckpointHeader>, CheckpointError> {
    let file = path(dir, robot);
    match std::fs::read(&file) {
        Ok(bytes) => verify(&bytes, robot, key).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(CheckpointError::Io {
            path: file.display().to_string(),
            source,
        }),
    }
}

/// Reads robot `robot`'s checkpoint in `dir`, checked with `key`; `Ok(None)` when there is none.
pub fn read(
    dir: &Path,
    robot: u32,
    key: &CheckpointKey,
) -> Result<Option<(CheckpointHeader, Brain)>, CheckpointError> {
    let file = path(dir, robot);
    match std::fs::read(&file) {
        Ok(bytes) => decode(&bytes, robot, key).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(CheckpointError::Io {
            path: file.display().to_string(),
            source,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BrainConfig;
    use proptest::prelude::*;
    use proto::{PeerPose, Perception, Scenario};

    fn key() -> CheckpointKey {
        CheckpointKey::from_secret(0x5eed)
    }

    /// A brain that has walked a little and learned some places.
    fn trained(id: u32, ticks: u64) -> (Brain, Scenario) {
        let scenario = Scenario::paper();
        let mut brain = Brain::new(id, BrainConfig::for_robot(&scenario, id), 3, 0);
        let mut world = world_server_free_perception(&scenario);
        for t in 0..ticks {
            world.tick = t;
            world.compass = (t as f64 * 0.05).sin();
            for (i, l) in world.landmarks.iter_mut().enumerate().take(8) {
                l.id = i as u32;
                l.azimuth = (i as f64 * 0.8 + t as f64 * 0.01).sin() * 3.0;
            }
            world.landmark_count = 8;
            brain.step(&world, &[PeerPose::default(); 4]);
        }
        (brain, scenario)
    }

    fn world_server_free_perception(scenario: &Scenario) -> Perception {
        let mut p = Perception::empty(0, scenario.goal_types());
        p.essential[..3].copy_from_slice(&[1.0, 1.0, 1.0]);
        p
    }

    #[test]
    fn a_checkpoint_round_trips_and_goes_on_identically() {
        let (mut brain, scenario) = trained(2, 300);
        assert!(brain.place_cells().len() > 1, "the brain learned places");
        let bytes = encode(&brain, 300, &key());
        let (header, mut copy) = decode(&bytes, 2, &key()).unwrap();
        assert_eq!(header.tick, 300);
        assert_eq!(header.place_cells as usize, brain.place_cells().len());
        let mut p = world_server_free_perception(&scenario);
        for t in 300..400 {
            p.tick = t;
            p.compass = (t as f64 * 0.07).cos();
            p.landmark_count = 8;
            assert_eq!(brain.step(&p, &[]), copy.step(&p, &[]));
        }
    }

    #[test]
    fn corrupt_truncated_and_foreign_checkpoints_are_refused_with_the_reason() {
        let (brain, _) = trained(1, 100);
        let bytes = encode(&brain, 100, &key());
        let msg = |r: Result<(CheckpointHeader, Brain), CheckpointError>| {
            r.map(|_| ()).unwrap_err().to_string()
        };
        assert!(msg(decode(&bytes[..10], 1, &key())).contains("truncated"));
        assert!(msg(decode(&bytes[..bytes.len() - 1], 1, &key())).contains("truncated"));
        let mut padded = bytes.clone();
        padded.push(0);
        assert!(msg(decode(&padded, 1, &key())).contains("padded"));
        assert!(msg(decode(&bytes, 2, &key())).contains("robot 1's"));
        let mut flipped = bytes.clone();
        let at = HEADER_LEN + (bytes.len() - HEADER_LEN) / 2;
        flipped[at] ^= 0x40;
        assert!(msg(decode(&flipped, 1, &key())).contains("keyed checksum"));
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert!(msg(decode(&magic, 1, &key())).contains("magic"));
        let mut version = bytes.clone();
        version[8] = 9;
        assert!(msg(decode(&version, 1, &key())).contains("format 9"));
    }

    /// A checkpoint made without the run's key (by another run, or planted by a process that
    /// lacks the secret, even one that re-computes every other field right) is refused.
    #[test]
    fn a_checkpoint_signed_with_another_key_is_refused() {
        let (brain, _) = trained(1, 100);
        let bytes = encode(&brain, 100, &CheckpointKey::from_secret(0x5eee));
        let e = decode(&bytes, 1, &key()).map(|_| ()).unwrap_err();
        assert!(matches!(e, CheckpointError::Mac), "{e}");
        assert!(e.to_string().contains("another run, planted"), "{e}");
        assert!(verify(&bytes, 1, &CheckpointKey::from_secret(0x5eee)).is_ok());
        assert!(
            format!("{:?}", key()).ends_with("(..)"),
            "the key is never printed"
        );
    }

    #[test]
    fn writing_is_atomic_and_reading_an_absent_checkpoint_is_none() {
        let dir = std::env::temp_dir().join(format!("cogswarm-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(read(&dir, 0, &key()).unwrap().is_none());
        let (brain, _) = trained(0, 50);
        write(&dir, &brain, 50, &key()).unwrap();
        write(&dir, &brain, 50, &key()).unwrap();
        let (header, _) = read(&dir, 0, &key()).unwrap().unwrap();
        assert_eq!(header.tick, 50);
        assert_eq!(read_header(&dir, 0, &key()).unwrap(), Some(header));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, vec!["robot-0.ckpt".to_string()]);
        std::fs::write(path(&dir, 0), b"garbage").unwrap();
        assert!(read(&dir, 0, &key()).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// No byte string makes the checkpoint reader panic.
        #[test]
        fn decoding_garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode(&bytes, 0, &key());
        }

        /// A checkpoint whose checksum is valid but whose brain is unsound (an index past its
        /// map, a landmark that does not exist, a number that is not finite, a count that
        /// lies) is refused with the reason, never used and never a panic.
        #[test]
        fn a_valid_checksum_over_wrong_content_is_refused(
            case in 0u8..Brain::FORGERIES,
            value in 0u32..100_000,
            ticks in 30u64..200,
        ) {
            let (brain, _) = trained(0, ticks);
            prop_assert!(brain.place_cells().len() > 1);
            let forged = brain.forged(case, value);
            let bytes = encode(&forged, ticks, &key());
            prop_assert!(verify(&bytes, 0, &key()).is_ok(), "the checksum is valid");
            match decode(&bytes, 0, &key()) {
                Err(CheckpointError::Content(reason)) => prop_assert!(!reason.is_empty()),
                Err(other) => prop_assert!(false, "case {}: refused for another reason: {}", case, other),
                Ok(_) => prop_assert!(false, "case {}: an unsound brain was accepted", case),
            }
        }

        /// A checkpoint cut anywhere or with any one byte changed is refused.
        #[test]
        fn any_cut_or_changed_byte_is_refused(cut in 0usize..100_000, at in 0usize..100_000, delta in 1u8..=255) {
            let (brain, _) = trained(0, 60);
            let bytes = encode(&brain, 60, &key());
            let cut = cut % bytes.len();
            prop_assert!(decode(&bytes[..cut], 0, &key()).is_err());
            let mut changed = bytes.clone();
            let at = at % bytes.len();
            changed[at] = changed[at].wrapping_add(delta);
            prop_assert!(decode(&changed, 0, &key()).is_err());
        }
    }
}
