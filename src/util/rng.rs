//! RNG state that is saved in a checkpoint and restored exactly, and seeds derived from (seed, tags).

use crate::error::{Error, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The complete state of a `ChaCha8Rng`: its 32-byte key, stream and 128-bit word position.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The key as 64 hex digits.
    pub seed: String,
    /// The stream number.
    pub stream: u64,
    /// The word position, in decimal (a u128 does not fit every JSON reader's numbers).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`'s state.
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        let seed = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        RngState { seed, stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    /// Rebuilds the generator exactly where it was captured.
    pub fn restore(&self) -> Result<ChaCha8Rng> {
        let bad = |msg: String| Error::data("checkpoint rng state", msg);
        if self.seed.len() != 64 || !self.seed.is_ascii() {
            return Err(bad(format!("seed `{}` is not 64 hex digits", self.seed)));
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16)
                .map_err(|_| bad(format!("seed `{}` is not 64 hex digits", self.seed)))?;
        }
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| bad(format!("word_pos `{}` is not an integer", self.word_pos)))?;
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// A generator seeded from `seed` and a list of tags (epoch, index, purpose), so that every random choice
/// of a run can be made independently of thread timing and of the order in which it is made.
pub fn derived_rng(seed: u64, tags: &[u64]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(tags.iter().fold(splitmix(seed), |h, &t| splitmix(h ^ splitmix(t))))
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
