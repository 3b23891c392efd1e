//! Exact nearest neighbours among a set of points, by a k-d tree. The roadmap joins each
//! vertex to its nearest vertices in the neighbouring channel cells; a densely sampled cell
//! holds thousands of them, where comparing every pair is what the roadmap would spend its
//! time on. A few hundred points are compared faster one by one, in the tree's contiguous
//! copy of their coordinates ([`Search`]): in 6-d a tree that small prunes little.
//!
//! Neighbours are ordered by (Euclidean distance, id), a total order, so the `k` nearest
//! are one well-defined set: the same that sorting all the distances would give.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Leaves hold at most this many points; they are compared one by one.
const LEAF: usize = 8;

/// Euclidean distance.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// A neighbour: its distance and id, ordered by both.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Distance to the query point.
    pub distance: f64,
    /// The point's id (its index in the points the tree was built over).
    pub id: u32,
}

impl Eq for Neighbour {}
impl Ord for Neighbour {
    fn cmp(&self, other: &Self) -> Ordering {
        self.distance
            .total_cmp(&other.distance)
            .then(self.id.cmp(&other.id))
    }
}
impl PartialOrd for Neighbour {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The `k` nearest neighbours found so far (a max-heap: the farthest on top).
pub struct Nearest {
    k: usize,
    heap: BinaryHeap<Neighbour>,
}

impl Nearest {
    /// Keeps the `k` nearest of what it is offered.
    pub fn new(k: usize) -> Self {
        Nearest {
            k,
            heap: BinaryHeap::with_capacity(k + 1),
        }
    }

    /// Forgets what it holds.
    pub fn clear(&mut self) {
        self.heap.clear();
    }

    /// The distance beyond which nothing can enter (infinite until `k` are held).
    fn bound(&self) -> f64 {
        match self.heap.peek() {
            Some(top) if self.heap.len() == self.k => top.distance,
            _ => f64::INFINITY,
        }
    }

    fn offer(&mut self, n: Neighbour) {
        if self.heap.len() < self.k {
            self.heap.push(n);
        } else if self.heap.peek().is_some_and(|top| n < *top) {
            self.heap.pop();
            self.heap.push(n);
        }
    }

    /// The neighbours held, nearest first.
    pub fn sorted(&self) -> Vec<Neighbour> {
        let mut out = self.heap.clone().into_vec();
        out.sort_unstable();
        out
    }
}

/// At most this many points in all are compared one by one rather than searched by their
/// trees ([`Search::nearest`]): in 6-d with 16 neighbours, scanning 200 points takes about
/// a third of the time three trees over them take, and the two break even near a thousand.
const SCAN_LIMIT: usize = 640;

/// The `k` nearest neighbours of a point among the points of some trees, found by their
/// k-d trees or, when they hold few points, by comparing every point; either way the set
/// that sorting every distance gives. Holds its work buffers, one per thread.
pub struct Search {
    k: usize,
    near: Nearest,
    scanned: Vec<Neighbour>,
}

impl Search {
    /// Searches for the `k` nearest.
    pub fn new(k: usize) -> Self {
        Search {
            k,
            near: Nearest::new(k),
            scanned: Vec::new(),
        }
    }

    /// The `k` nearest neighbours of `q` (but `skip`) among the points of `trees`, nearest
    /// first.
    pub fn nearest(&mut self, trees: &[&KdTree], q: &[f64], skip: u32) -> Vec<Neighbour> {
        if trees.iter().map(|t| t.ids.len()).sum::<usize>() > SCAN_LIMIT {
            self.near.clear();
            for tree in trees {
                tree.search(q, skip, &mut self.near);
            }
            return self.near.sorted();
        }
        self.scanned.clear();
        for tree in trees {
            tree.scan(q, skip, &mut self.scanned);
        }
        if self.scanned.len() > self.k && self.k > 0 {
            self.scanned.select_nth_unstable(self.k - 1);
        }
        self.scanned.truncate(self.k);
        self.scanned.sort_unstable();
        self.scanned.clone()
    }
}

/// A k-d tree over some of a slice's points. Each node's range of positions has its
/// splitting point in the middle, the points before it not above it on the node's axis and
/// those after it not below. The coordinates are copied in tree order, so that a leaf's
/// points lie together in memory.
pub struct KdTree {
    d: usize,
    /// Point ids in tree order.
    ids: Vec<u32>,
    /// Their coordinates, `d` per point, in the same order.
    coords: Vec<f64>,
    /// The splitting axis of the node whose middle is at this position.
    axes: Vec<u8>,
}

/// Relative margin on the squared bounds below which parts of the tree are searched: the
/// bounds are computed in another order than the distances they bound.
const MARGIN: f64 = 1e-9;

impl KdTree {
    /// The tree over `points[id]` for the given ids (all points of the same dimension).
    pub fn new(points: &[Vec<f64>], ids: &[u32]) -> Self {
        let d = ids.first().map_or(0, |&i| points[i as usize].len());
        let mut ids = ids.to_vec();
        let mut axes = vec![0; ids.len()];
        build(points, &mut ids, &mut axes, d);
        let coords = ids
            .iter()
            .flat_map(|&i| points[i as usize].iter().copied())
            .collect();
        KdTree {
            d,
            ids,
            coords,
            axes,
        }
    }

    /// Offers `near` the tree's points nearest to `q`, but `skip`.
    pub fn search(&self, q: &[f64], skip: u32, near: &mut Nearest) {
        let mut offsets = [0.0; crate::space::MAX_DIM];
        self.visit(0, self.ids.len(), q, skip, near, &mut offsets);
    }

    /// Pushes every point of the tree but `skip` onto `out`, with its distance to `q`
    /// computed as [`distance`] does.
    fn scan(&self, q: &[f64], skip: u32, out: &mut Vec<Neighbour>) {
        let d = self.d;
        if d == 0 {
            return;
        }
        let unrolled = match (d, q.len() == d) {
            (2, true) => self.scan_fixed::<2>(q, skip, out),
            (3, true) => self.scan_fixed::<3>(q, skip, out),
            (4, true) => self.scan_fixed::<4>(q, skip, out),
            (6, true) => self.scan_fixed::<6>(q, skip, out),
            _ => false,
        };
        if !unrolled {
            for (&id, p) in self.ids.iter().zip(self.coords.chunks_exact(d)) {
                if id != skip {
                    out.push(Neighbour {
                        distance: distance(q, p),
                        id,
                    });
                }
            }
        }
    }

    /// [`KdTree::scan`] in dimension `D`, unrolled: the same sums in the same order.
    /// Returns false, scanning nothing, when `q` is not of dimension `D`.
    fn scan_fixed<const D: usize>(&self, q: &[f64], skip: u32, out: &mut Vec<Neighbour>) -> bool {
        let Ok(q) = <&[f64; D]>::try_from(q) else {
            return false;
        };
        out.reserve(self.ids.len());
        for (&id, p) in self.ids.iter().zip(self.coords.chunks_exact(D)) {
            let mut sum = -0.0;
            for i in 0..D {
                sum += (q[i] - p[i]) * (q[i] - p[i]);
            }
            if id != skip {
                out.push(Neighbour {
                    distance: sum.sqrt(),
                    id,
                });
            }
        }
        true
    }

    fn point(&self, k: usize) -> &[f64] {
        &self.coords[k * self.d..(k + 1) * self.d]
    }

    /// Offers the point at position `k`: its distance is computed as [`distance`] does,
    /// and given up as soon as its partial sum shows it farther than what `near` holds.
    fn consider(&self, k: usize, q: &[f64], skip: u32, near: &mut Nearest) {
        let id = self.ids[k];
        if id == skip {
            return;
        }
        let bound = near.bound();
        let limit = bound * bound * (1.0 + MARGIN);
        let mut sum = 0.0;
        for (x, y) in q.iter().zip(self.point(k)) {
            sum += (x - y) * (x - y);
            if sum > limit {
                return;
            }
        }
        near.offer(Neighbour {
            distance: sum.sqrt(),
            id,
        });
    }

    /// Searches positions `lo..hi`, whose region lies `offsets[i]` from `q` along axis i.
    fn visit(
        &self,
        lo: usize,
        hi: usize,
        q: &[f64],
        skip: u32,
        near: &mut Nearest,
        offsets: &mut [f64; crate::space::MAX_DIM],
    ) {
        if hi - lo <= LEAF {
            for k in lo..hi {
                self.consider(k, q, skip, near);
            }
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let axis = self.axes[mid] as usize;
        self.consider(mid, q, skip, near);
        let gap = q[axis] - self.point(mid)[axis];
        let (first, second) = if gap < 0.0 {
            ((lo, mid), (mid + 1, hi))
        } else {
            ((mid + 1, hi), (lo, mid))
        };
        self.visit(first.0, first.1, q, skip, near, offsets);
        // The far side lies at least |gap| from `q` along the axis (the coordinate
        // differences round monotonically, and sqrt(x * x) is x), and as far as before
        // along the others: it is skipped only when that is clearly farther than the k-th
        // nearest, so that ties are still decided by id.
        let old = offsets[axis];
        offsets[axis] = gap.abs().max(old);
        let reach: f64 = offsets[..self.d].iter().map(|o| o * o).sum();
        let bound = near.bound();
        if reach <= bound * bound * (1.0 + MARGIN) {
            self.visit(second.0, second.1, q, skip, near, offsets);
        }
        offsets[axis] = old;
    }
}

/// Arranges `ids` (and `axes`) into the tree: the widest axis split at its median.
fn build(points: &[Vec<f64>], ids: &mut [u32], axes: &mut [u8], d: usize) {
    let n = ids.len();
    if n <= LEAF {
        return;
    }
    let mut axis = 0;
    let mut widest = f64::NEG_INFINITY;
    for a in 0..d {
        let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
        for &i in ids.iter() {
            let x = points[i as usize][a];
            min = min.min(x);
            max = max.max(x);
        }
        if max - min > widest {
            widest = max - min;
            axis = a;
        }
    }
    let mid = n / 2;
    ids.select_nth_unstable_by(mid, |&i, &j| {
        points[i as usize][axis]
            .total_cmp(&points[j as usize][axis])
            .then(i.cmp(&j))
    });
    axes[mid] = axis as u8;
    let (left, right) = ids.split_at_mut(mid);
    let (aleft, aright) = axes.split_at_mut(mid);
    build(points, left, aleft, d);
    build(points, &mut right[1..], &mut aright[1..], d);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::splitmix64;

    fn brute(points: &[Vec<f64>], ids: &[u32], q: &[f64], skip: u32, k: usize) -> Vec<Neighbour> {
        let mut all: Vec<Neighbour> = ids
            .iter()
            .filter(|&&i| i != skip)
            .map(|&i| Neighbour {
                distance: distance(q, &points[i as usize]),
                id: i,
            })
            .collect();
        all.sort_unstable();
        all.truncate(k);
        all
    }

    #[test]
    fn the_k_nearest_are_those_of_sorting_every_distance_ties_included() {
        let mut h = 7u64;
        let mut next = || {
            h = splitmix64(h);
            (h >> 11) as f64 / (1u64 << 53) as f64
        };
        for (d, n, grid) in [
            (2, 300, false),
            (6, 2000, false),
            (6, 500, true),
            (3, 5, false),
        ] {
            // On a coarse grid many distances tie exactly.
            let points: Vec<Vec<f64>> = (0..n)
                .map(|_| {
                    (0..d)
                        .map(|_| {
                            if grid {
                                (next() * 4.0).floor() / 4.0
                            } else {
                                next()
                            }
                        })
                        .collect()
                })
                .collect();
            let ids: Vec<u32> = (0..n as u32).filter(|i| i % 3 != 1).collect();
            let tree = KdTree::new(&points, &ids);
            let mut near = Nearest::new(16);
            for v in (0..n as u32).step_by(7) {
                near.clear();
                tree.search(&points[v as usize], v, &mut near);
                assert_eq!(
                    near.sorted(),
                    brute(&points, &ids, &points[v as usize], v, 16),
                    "d = {d}, n = {n}, vertex {v}"
                );
            }
        }
    }

    #[test]
    fn a_search_scans_few_points_and_searches_many_and_finds_the_sorted_nearest_either_way() {
        let mut h = 11u64;
        let mut next = || {
            h = splitmix64(h);
            (h >> 11) as f64 / (1u64 << 53) as f64
        };
        // Below and above the scan limit, in the unrolled dimensions and another, on a grid
        // where distances tie.
        let mut paths = [false; 2];
        for (d, per_tree, grid) in [
            (6, 60, false),
            (6, 60, true),
            (6, 400, false),
            (6, 400, true),
            (5, 100, true),
            (2, 300, true),
            (3, 2, false),
        ] {
            let n = 3 * per_tree;
            paths[usize::from(n > SCAN_LIMIT)] = true;
            let points: Vec<Vec<f64>> = (0..n)
                .map(|_| {
                    (0..d)
                        .map(|_| {
                            let x = next();
                            if grid {
                                (x * 3.0).floor() / 3.0
                            } else {
                                x
                            }
                        })
                        .collect()
                })
                .collect();
            let groups: Vec<Vec<u32>> = (0..3)
                .map(|g| ((g * per_tree) as u32..((g + 1) * per_tree) as u32).collect())
                .collect();
            let trees: Vec<KdTree> = groups.iter().map(|ids| KdTree::new(&points, ids)).collect();
            let all: Vec<u32> = (0..n as u32).collect();
            let mut search = Search::new(16);
            for v in (0..n as u32).step_by(5) {
                let q = &points[v as usize];
                let around: Vec<&KdTree> = trees.iter().collect();
                assert_eq!(
                    search.nearest(&around, q, v),
                    brute(&points, &all, q, v, 16),
                    "d = {d}, n = {n}, grid {grid}, vertex {v}"
                );
                assert_eq!(
                    search.nearest(&around[..1], q, v),
                    brute(&points, &groups[0], q, v, 16),
                    "d = {d}, one tree, vertex {v}"
                );
            }
        }
        assert_eq!(paths, [true, true], "both the scan and the trees ran");
    }

    #[test]
    fn several_trees_offer_the_nearest_of_their_union() {
        let points: Vec<Vec<f64>> = (0..400)
            .map(|i| {
                let x = splitmix64(i as u64);
                vec![
                    (x & 0xffff) as f64,
                    ((x >> 16) & 0xffff) as f64,
                    (i % 5) as f64,
                ]
            })
            .collect();
        let a: Vec<u32> = (0..200).collect();
        let b: Vec<u32> = (200..400).collect();
        let (ta, tb) = (KdTree::new(&points, &a), KdTree::new(&points, &b));
        let all: Vec<u32> = (0..400).collect();
        let mut near = Nearest::new(10);
        for v in [0u32, 57, 199, 200, 333] {
            near.clear();
            ta.search(&points[v as usize], v, &mut near);
            tb.search(&points[v as usize], v, &mut near);
            assert_eq!(
                near.sorted(),
                brute(&points, &all, &points[v as usize], v, 10)
            );
        }
    }
}
