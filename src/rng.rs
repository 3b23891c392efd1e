//! Small deterministic generators: no allocation, the same stream for the same seed on
//! every machine. Two kinds, kept apart because shipped results depend on each stream:
//! [`SplitMix`] (splitmix64, well mixed: sampling jitter, synthetic fields, the simulated
//! operator and noise) and [`Lcg`] (Knuth's MMIX linear congruential generator: the IK
//! restarts and the collision-rate probe).

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// splitmix64 as a hash: the output of a [`SplitMix`] whose state is `z`.
pub fn splitmix64(z: u64) -> u64 {
    let mut z = z.wrapping_add(GOLDEN);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The splitmix64 generator over its raw 64-bit state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// A generator for `seed`; streams for different seeds are unrelated.
    pub fn new(seed: u64) -> SplitMix {
        let mut r = SplitMix(seed ^ GOLDEN);
        r.next_u64();
        r
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let z = splitmix64(self.0);
        self.0 = self.0.wrapping_add(GOLDEN);
        z
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        to_unit(self.next_u64())
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A generator derived from this one (an independent sub-stream).
    pub fn fork(&mut self, salt: u64) -> SplitMix {
        SplitMix::new(self.next_u64() ^ salt.wrapping_mul(0xd6e8_feb8_6659_fd93))
    }
}

/// Knuth's MMIX linear congruential generator over its raw state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lcg(pub u64);

impl Lcg {
    /// The next state (its high bits are the random ones).
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }

    /// Uniform in [0, 1), from the top 53 bits of the next state.
    pub fn unit(&mut self) -> f64 {
        to_unit(self.next_u64())
    }
}

fn to_unit(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_streams_are_the_documented_recurrences() {
        let mut s = SplitMix(5);
        let (a, b) = (s.next_u64(), s.next_u64());
        assert_eq!(a, splitmix64(5));
        assert_eq!(b, splitmix64(5u64.wrapping_add(GOLDEN)));
        let mut l = Lcg(1);
        assert_eq!(
            l.next_u64(),
            6364136223846793005u64.wrapping_add(1442695040888963407)
        );
        let u = Lcg(9).unit();
        assert!((0.0..1.0).contains(&u));
    }
}
