//! Seeds of the random streams: every stream is a function of (scenario seed, trial, stream).
//!
//! A stream is a robot (its id) or the world; the seed never comes from the process, the thread
//! or the clock.

/// Which random stream a seed is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// The brain of robot `id`.
    Robot(u32),
    /// The world: start positions, initial essential variables.
    World,
    /// Random fault plans.
    Faults,
}

/// SplitMix64 finaliser: a bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 32-byte seed of one stream.
pub fn stream_seed(scenario_seed: u64, trial: u64, stream: Stream) -> [u8; 32] {
    let tag = match stream {
        Stream::Robot(id) => id as u64,
        Stream::World => 1 << 40,
        Stream::Faults => 2 << 40,
    };
    let mut state = mix(mix(mix(scenario_seed) ^ trial) ^ tag);
    let mut out = [0u8; 32];
    for chunk in out.chunks_mut(8) {
        state = mix(state);
        chunk.copy_from_slice(&state.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_each_coordinate() {
        let base = stream_seed(1, 0, Stream::Robot(0));
        assert_eq!(base, stream_seed(1, 0, Stream::Robot(0)));
        assert_ne!(base, stream_seed(2, 0, Stream::Robot(0)));
        assert_ne!(base, stream_seed(1, 1, Stream::Robot(0)));
        assert_ne!(base, stream_seed(1, 0, Stream::Robot(1)));
        assert_ne!(base, stream_seed(1, 0, Stream::World));
        assert_ne!(
            stream_seed(1, 0, Stream::World),
            stream_seed(1, 0, Stream::Faults)
        );
    }
}
