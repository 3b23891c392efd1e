//! The deterministic sampling sequence of Rosell et al. (J. Intell. Robot. Syst. 2007).
//!
//! Sample index `k` is written in base 2^d; each digit, read as a bit vector, is
//! transformed by the matrix `T_d` (mod 2) and chooses the child at successive levels of
//! the 2^d-tree (lowest digit at level 1). The sequence therefore covers the tree
//! uniformly and gradually: the first 2^(d·m) samples visit every m-cell once.
//!
//! Restricted to one cell of level `m`, the samples of the global sequence that fall in it
//! are those whose first `m` digits name the cell; the `j`-th of them has the digits of `j`
//! below the cell. [`Sequence::sample_in_cell`] draws exactly those, so a cell can be
//! sampled on its own and, once split, each child already holds a prefix of its own
//! subsequence.

use crate::rng::splitmix64;
use crate::space::MAX_DIM;

/// The sampling sequence for one dimension and maximum level.
#[derive(Clone, Debug)]
pub struct Sequence {
    dimension: usize,
    max_level: u8,
    /// Sampling resolution R >= M: the sequence runs on the 2^R grid so that the finest
    /// cells (level M) can still draw many samples; cells stop at M.
    resolution: u8,
    /// `digit_to_child[a]` = the child offset (bit i for axis i) that digit `a` selects.
    digit_to_child: Vec<u32>,
    /// Inverse permutation of `digit_to_child`.
    child_to_digit: Vec<u32>,
    jitter: Option<u64>,
}

/// The transformation matrix `T_d` as rows of 0/1 entries (REFERENCE.md).
pub fn transform_matrix(d: usize) -> Vec<Vec<u8>> {
    fn kron(a: &[Vec<u8>], b: &[Vec<u8>]) -> Vec<Vec<u8>> {
        let (na, nb) = (a.len(), b.len());
        let mut out = vec![vec![0u8; na * nb]; na * nb];
        for i in 0..na {
            for j in 0..na {
                for k in 0..nb {
                    for l in 0..nb {
                        out[i * nb + k][j * nb + l] = a[i][j] * b[k][l];
                    }
                }
            }
        }
        out
    }
    fn top_left(m: &[Vec<u8>], d: usize) -> Vec<Vec<u8>> {
        m.iter().take(d).map(|row| row[..d].to_vec()).collect()
    }
    let t1 = vec![vec![1u8]];
    let t2 = vec![vec![1, 0], vec![1, 1]];
    let t3 = vec![vec![1, 0, 0], vec![0, 1, 0], vec![1, 1, 1]];
    match d {
        0 | 1 => t1,
        2 => t2,
        3 => t3,
        4 => kron(&t2, &t2),
        5 => top_left(&kron(&t2, &t3), 5),
        6 => kron(&t2, &t3),
        7 => top_left(&kron(&kron(&t2, &t2), &t2), 7),
        _ => kron(&kron(&t2, &t2), &t2),
    }
}

impl Sequence {
    /// The sequence for dimension `d` (1..=8) and maximum level `max_level`. With
    /// `jitter = Some(seed)` each sample lies at a seeded pseudo-random offset inside its
    /// cell of the sampling grid (side 2^-R, R = M + ceil(12/d), finer than the finest
    /// cells); with `None` at the centre of that grid cell.
    pub fn new(dimension: usize, max_level: u8, jitter: Option<u64>) -> Self {
        let t = transform_matrix(dimension);
        let children = 1usize << dimension;
        let mut digit_to_child = vec![0u32; children];
        let mut child_to_digit = vec![0u32; children];
        for (a, slot) in digit_to_child.iter_mut().enumerate() {
            let mut w = 0u32;
            for (i, row) in t.iter().enumerate() {
                let bit = row
                    .iter()
                    .enumerate()
                    .fold(0u8, |acc, (j, &tij)| acc ^ (tij & ((a >> j) & 1) as u8));
                w |= (bit as u32) << i;
            }
            *slot = w;
        }
        for (a, &w) in digit_to_child.iter().enumerate() {
            child_to_digit[w as usize] = a as u32;
        }
        let extra = 12u32.div_ceil(dimension.max(1) as u32) as u8;
        Sequence {
            dimension,
            max_level,
            resolution: (max_level + extra).min(30),
            digit_to_child,
            child_to_digit,
            jitter,
        }
    }

    /// The child offset (bit i for axis i) that digit `a` selects.
    pub fn child_of_digit(&self, a: usize) -> u32 {
        self.digit_to_child[a]
    }

    /// The digit that selects child offset `child`.
    pub fn digit_of_child(&self, child: usize) -> u32 {
        self.child_to_digit[child]
    }

    /// How many samples of a cell's subsequence exist at all (`None`: more than `u64`).
    pub fn capacity(&self, level: u8) -> Option<u64> {
        let bits = self.dimension as u32 * (self.resolution - level) as u32;
        1u64.checked_shl(bits).filter(|_| bits < 64)
    }

    /// The `j`-th sample of the subsequence of the cell at `level` with integer `coords`
    /// (level units): its finest-cell coordinates `q` (level M) and its point `x` in the
    /// unit cube.
    /// The digits of `j` choose the children level by level as in the global sequence;
    /// with jitter the choice is scrambled by the seed (see the comment in the body).
    /// Returns `false` when the cell's subsequence has fewer than `j + 1` samples.
    pub fn sample_in_cell(
        &self,
        level: u8,
        coords: &[u32],
        j: u64,
        q: &mut [u32; MAX_DIM],
        x: &mut [f64],
    ) -> bool {
        if let Some(cap) = self.capacity(level) {
            if j >= cap {
                return false;
            }
        }
        let d = self.dimension;
        let below = (self.resolution - level) as u32;
        for i in 0..d {
            q[i] = coords[i] << below;
        }
        let mask = (1u64 << d) - 1;
        // With jitter, the child chosen at each absolute level L >= 2 is scrambled: XOR-ed
        // with a seeded hash of the cell it lies in (its prefix), a bijection of the 2^d
        // children (Owen-style scrambling). The sequence's stratification is kept — the
        // first 2^(d m) samples still visit every m-cell once, and a cell's subsequence is
        // still the global one restricted to it — but where a sample's index has no more
        // digits, it lands anywhere in its sub-cell instead of always in the corner that
        // zero digits pick (which would hide thin obstacles from the first samples).
        for l in 0..below {
            let shift = d as u32 * l;
            let digit = if shift < 64 { (j >> shift) & mask } else { 0 };
            let mut prefix = [0u32; MAX_DIM];
            for i in 0..d {
                prefix[i] = q[i] >> (below - l);
            }
            let w = self.digit_to_child[digit as usize] ^ self.scramble(level + l as u8, &prefix);
            for (i, qi) in q.iter_mut().enumerate().take(d) {
                *qi |= ((w >> i) & 1) << (below - 1 - l);
            }
        }
        let scale = 1.0 / (1u64 << self.resolution) as f64;
        let mut h = match self.jitter {
            Some(seed) => splitmix64(seed ^ 0x5EED),
            None => 0,
        };
        for i in 0..d {
            let r = match self.jitter {
                Some(_) => {
                    h = splitmix64(h ^ q[i] as u64 ^ ((i as u64) << 40));
                    // 52 random bits in [0, 1), kept away from 1 so q + r stays in cell q.
                    ((h >> 12) as f64 * (1.0 / (1u64 << 52) as f64)).min(0.999_999)
                }
                None => 0.5,
            };
            x[i] = (q[i] as f64 + r) * scale;
        }
        let down = self.resolution - self.max_level;
        for qi in q.iter_mut().take(d) {
            *qi >>= down;
        }
        true
    }

    /// The XOR scramble applied to the child chosen at absolute level `level + 1` inside
    /// the cell at `level` with `coords` (0 without jitter, and for the root's children).
    fn scramble(&self, level: u8, coords: &[u32]) -> u32 {
        let absolute = level as u32 + 1;
        match (self.jitter, absolute >= 2) {
            (Some(seed), true) => {
                let mut key = splitmix64(seed ^ 0x5C2A_3B1E ^ absolute as u64);
                for &c in coords.iter().take(self.dimension) {
                    key = splitmix64(key ^ c as u64);
                }
                (key & ((1u64 << self.dimension) - 1)) as u32
            }
            _ => 0,
        }
    }

    /// The digit `a` whose samples of the cell (`level`, `coords`) fall in its child with
    /// offset `child`: the cell's samples `j` with `j mod 2^d = a` are that child's samples
    /// `j div 2^d`, in order.
    pub fn child_digit(&self, level: u8, coords: &[u32], child: usize) -> u32 {
        let w = child as u32 ^ self.scramble(level, coords);
        self.child_to_digit[w as usize]
    }

    /// How many of the first `drawn` samples of a parent's subsequence have digit `digit`
    /// (see [`Sequence::child_digit`]): after a split that child holds exactly that prefix
    /// of its own subsequence.
    pub fn inherited(&self, drawn: u64, digit: u32) -> u64 {
        let a = digit as u64;
        let n = 1u64 << self.dimension;
        if drawn > a {
            (drawn - a).div_ceil(n)
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cells_at_level1(d: usize, count: usize) -> Vec<Vec<u32>> {
        let seq = Sequence::new(d, 3, None);
        let mut q = [0u32; MAX_DIM];
        let mut x = vec![0.0; d];
        (0..count as u64)
            .map(|j| {
                assert!(seq.sample_in_cell(0, &[0; MAX_DIM], j, &mut q, &mut x));
                q[..d].iter().map(|&c| c >> 2).collect()
            })
            .collect()
    }

    #[test]
    fn first_cells_match_the_reference() {
        assert_eq!(
            cells_at_level1(2, 4),
            vec![vec![0, 0], vec![1, 1], vec![0, 1], vec![1, 0]]
        );
        assert_eq!(
            cells_at_level1(3, 4),
            vec![vec![0, 0, 0], vec![1, 0, 1], vec![0, 1, 1], vec![1, 1, 0]]
        );
    }

    #[test]
    fn transform_permutes_children_for_every_dimension() {
        for d in 1..=8 {
            let seq = Sequence::new(d, 2, None);
            let mut seen = vec![false; 1 << d];
            for a in 0..1usize << d {
                let w = seq.child_of_digit(a) as usize;
                assert!(!seen[w], "d = {d}: child {w} twice");
                seen[w] = true;
                assert_eq!(seq.digit_of_child(w) as usize, a);
            }
        }
    }

    #[test]
    fn first_samples_visit_every_cell_of_a_level_once() {
        for d in 1..=4 {
            let m = 2u8;
            let seq = Sequence::new(d, 4, Some(7));
            let mut q = [0u32; MAX_DIM];
            let mut x = vec![0.0; d];
            let mut seen = std::collections::HashSet::new();
            for j in 0..1u64 << (d * m as usize) {
                assert!(seq.sample_in_cell(0, &[0; MAX_DIM], j, &mut q, &mut x));
                let cell: Vec<u32> = q[..d].iter().map(|&c| c >> (4 - m)).collect();
                assert!(seen.insert(cell), "d = {d}: a 2-cell was visited twice");
                for i in 0..d {
                    assert_eq!((x[i] * 16.0).floor() as u32, q[i], "point outside its cell");
                }
            }
        }
    }

    #[test]
    fn a_cells_subsequence_is_the_global_sequence_restricted_to_it() {
        let d = 2;
        let seq = Sequence::new(d, 5, Some(3));
        let mut q = [0u32; MAX_DIM];
        let mut x = vec![0.0; d];
        let mut global = Vec::new();
        for k in 0..1u64 << 10 {
            seq.sample_in_cell(0, &[0; MAX_DIM], k, &mut q, &mut x);
            if q[0] >> 3 == 1 && q[1] >> 3 == 2 {
                global.push((q[0], q[1], x[0], x[1]));
            }
        }
        let local: Vec<_> = (0..global.len() as u64)
            .map(|j| {
                let mut c = [0u32; MAX_DIM];
                c[0] = 1;
                c[1] = 2;
                seq.sample_in_cell(2, &c, j, &mut q, &mut x);
                (q[0], q[1], x[0], x[1])
            })
            .collect();
        assert_eq!(global, local);
    }

    #[test]
    fn children_inherit_a_prefix_of_their_subsequence() {
        let d = 3;
        let seq = Sequence::new(d, 4, Some(9));
        let coords = [1u32, 0, 1, 0, 0, 0, 0, 0];
        let (mut q, mut x) = ([0u32; MAX_DIM], vec![0.0; d]);
        for drawn in 0..40u64 {
            let total: u64 = (0..8)
                .map(|c| seq.inherited(drawn, seq.child_digit(1, &coords, c)))
                .sum();
            assert_eq!(total, drawn);
        }
        // The parent's sample j lands in the child whose digit is j mod 2^d, and is that
        // child's sample j div 2^d.
        for j in 0..64u64 {
            seq.sample_in_cell(1, &coords, j, &mut q, &mut x);
            let child: usize = (0..d).map(|i| (((q[i] >> 2) & 1) as usize) << i).sum();
            let digit = seq.child_digit(1, &coords, child) as u64;
            assert_eq!(digit, j % 8);
            let mut cc = [0u32; MAX_DIM];
            for i in 0..d {
                cc[i] = (coords[i] << 1) | ((child >> i) & 1) as u32;
            }
            let (mut q2, mut x2) = ([0u32; MAX_DIM], vec![0.0; d]);
            seq.sample_in_cell(2, &cc, j / 8, &mut q2, &mut x2);
            assert_eq!((q, x.clone()), (q2, x2));
        }
    }
}
