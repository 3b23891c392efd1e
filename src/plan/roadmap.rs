//! The roadmap inside the solution channel (paper section 3.3): the free samples of the
//! channel cells plus start and goal, joined by the straight-line local planner, searched
//! with A*, then shortcut.
//!
//! Edges join samples of the same channel cell or of consecutive channel cells (each
//! vertex to its nearest candidates). Collision checks are lazy: A* runs on the candidate
//! edges, the edges of the path it finds are checked, blocked ones are removed and A*
//! runs again — so only edges that could lie on a shortest path are ever checked. The
//! results are kept for later roadmaps of the same scene ([`MotionCache`]): an edge checked
//! once is known there, blocked or free, and never checked again.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

use rayon::prelude::*;

use crate::plan::nearest::{distance, KdTree, Neighbour, Search};
use crate::plan::sampling::Sequence;
use crate::plan::tree::Tree;
use crate::space::MAX_DIM;
use crate::space::{CellClass, ValidityChecker};

/// Each vertex keeps at most this many candidate edges of its own.
const NEAREST: usize = 16;
/// Give up after this many A* rounds.
const MAX_ROUNDS: usize = 20_000;

/// Most segments a [`MotionCache`] holds (tens of bytes each: an 8-byte entry at each end,
/// and each end point's coordinates once); it starts empty again beyond. A roadmap checks
/// tens to a few thousand.
const MAX_CACHED: usize = 1 << 18;

/// The local planner's results of one scene, kept across roadmaps: a segment's result
/// depends on its two end points alone, and the roadmaps of later rounds and replans draw
/// many of the same samples (those of the cells that stay). A roadmap takes the known
/// edges as known, so A* does not route over an edge already shown blocked, and records
/// every edge it checks.
#[derive(Clone, Debug, Default)]
pub struct MotionCache {
    /// Point (its coordinates' bits) to its id.
    ids: HashMap<Box<[u64]>, u32>,
    /// Per point id, the other ends of its known segments and whether each is free.
    known: Vec<Vec<(u32, bool)>>,
    segments: usize,
}

impl MotionCache {
    /// The id of `p`, when it has one.
    fn id(&self, p: &[f64], bits: &mut Vec<u64>) -> Option<u32> {
        bits.clear();
        bits.extend(p.iter().map(|x| x.to_bits()));
        self.ids.get(&bits[..]).copied()
    }

    /// The id of `p`, given one when it has none.
    fn intern(&mut self, p: &[f64]) -> u32 {
        let key: Box<[u64]> = p.iter().map(|x| x.to_bits()).collect();
        let next = self.known.len() as u32;
        let id = *self.ids.entry(key).or_insert(next);
        if id == next {
            self.known.push(Vec::new());
        }
        id
    }

    /// The known result of the segment between the points of ids `a` and `b`.
    fn get(&self, a: u32, b: u32) -> Option<bool> {
        self.known[a as usize]
            .iter()
            .find(|&&(other, _)| other == b)
            .map(|&(_, free)| free)
    }

    /// Records that the segment from `a` to `b` is `free` or not.
    fn record(&mut self, a: &[f64], b: &[f64], free: bool) {
        if self.segments >= MAX_CACHED {
            *self = MotionCache::default();
        }
        let (ia, ib) = (self.intern(a), self.intern(b));
        self.known[ia as usize].push((ib, free));
        self.known[ib as usize].push((ia, free));
        self.segments += 1;
    }

    /// Segments held.
    pub fn len(&self) -> usize {
        self.segments
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.segments == 0
    }

    /// Every segment held, with its result.
    pub fn segments(&self) -> Vec<(Vec<f64>, Vec<f64>, bool)> {
        let mut points = vec![Vec::new(); self.known.len()];
        for (bits, &id) in &self.ids {
            points[id as usize] = bits.iter().map(|&b| f64::from_bits(b)).collect();
        }
        let mut out = Vec::with_capacity(self.segments);
        for (a, known) in self.known.iter().enumerate() {
            for &(b, free) in known.iter().filter(|&&(b, _)| b as usize > a) {
                out.push((points[a].clone(), points[b as usize].clone(), free));
            }
        }
        out
    }
}

/// A path found through the channel.
#[derive(Clone, Debug)]
pub struct ChannelPath {
    /// Path vertices from start to goal exactly, after shortcutting.
    pub path: Vec<Vec<f64>>,
    /// The roadmap's vertices (start, goal, and the channel's free samples).
    pub vertices: Vec<Vec<f64>>,
    /// Number of candidate edges.
    pub edges: usize,
    /// Number of local-planner checks made.
    pub checks: usize,
}

/// Why no path was found in the channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NoConnection {
    /// Number of local-planner checks made.
    pub checks: usize,
    /// The furthest channel position whose samples the start still reaches: the roadmap
    /// is stuck between this channel cell and the next.
    pub frontier: usize,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum EdgeState {
    Unknown,
    Free,
    Blocked,
}

struct Edge {
    a: u32,
    b: u32,
    length: f64,
    state: EdgeState,
}

#[derive(PartialEq)]
struct Entry {
    f: f64,
    vertex: u32,
}
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on f, ties by vertex id, so the search is deterministic.
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.vertex.cmp(&self.vertex))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Connects start and goal through the free samples of the channel cells (`per_cell`
/// samples in each cell certified free). Edges whose result `cache` knows are not checked
/// again, and the edges checked are recorded there; `checks` counts the checks made.
#[allow(clippy::too_many_arguments)]
pub fn connect(
    tree: &Tree,
    sequence: &Sequence,
    per_cell: u64,
    channel: &[u32],
    start: &[f64],
    goal: &[f64],
    checker: &dyn ValidityChecker,
    cache: &mut MotionCache,
) -> Result<ChannelPath, NoConnection> {
    // Vertices grouped by channel position.
    let mut vertices: Vec<Vec<f64>> = vec![start.to_vec(), goal.to_vec()];
    let mut group: Vec<usize> = vec![0, channel.len().saturating_sub(1)];
    let mut q = [0u32; MAX_DIM];
    let mut p = vec![0.0; start.len()];
    for (g, &cell) in channel.iter().enumerate() {
        let leaf = tree.leaf(cell as usize);
        // A cell that geometry certified free holds no samples: its first `per_cell` are
        // drawn here, all free without a check.
        let certified = leaf.certified == CellClass::Free;
        let count = if certified { per_cell } else { leaf.drawn };
        for j in 0..count {
            if (certified || leaf.sample_is_free(j))
                && sequence.sample_in_cell(leaf.level, &leaf.coords, j, &mut q, &mut p)
            {
                vertices.push(p.clone());
                group.push(g);
            }
        }
    }
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); channel.len()];
    for (v, &g) in group.iter().enumerate() {
        members[g].push(v as u32);
    }
    // Candidate edges: each vertex to its nearest vertices in its own and the
    // neighbouring cells.
    let trees: Vec<KdTree> = members.iter().map(|m| KdTree::new(&vertices, m)).collect();
    let nearest: Vec<Vec<Neighbour>> = (0..vertices.len())
        .into_par_iter()
        .with_min_len(64)
        .map_init(
            || Search::new(NEAREST),
            |search, v| {
                let g = group[v];
                let around: Vec<&KdTree> = [Some(g), Some(g + 1), g.checked_sub(1)]
                    .into_iter()
                    .flatten()
                    .filter_map(|h| trees.get(h))
                    .collect();
                search.nearest(&around, &vertices[v], v as u32)
            },
        )
        .collect();
    // An edge is listed once, when the first of its two vertices (in id order) that finds
    // the other among its nearest is reached: at the smaller end when it finds the larger,
    // else at the larger end.
    let mut edges: Vec<Edge> = Vec::new();
    for (v, near) in nearest.iter().enumerate() {
        for n in near {
            let u = n.id as usize;
            if u < v && nearest[u].iter().any(|m| m.id as usize == v) {
                continue;
            }
            edges.push(Edge {
                a: v.min(u) as u32,
                b: v.max(u) as u32,
                length: n.distance,
                state: EdgeState::Unknown,
            });
        }
    }
    if !edges.iter().any(|e| (e.a, e.b) == (0, 1)) {
        edges.push(Edge {
            a: 0,
            b: 1,
            length: distance(start, goal),
            state: EdgeState::Unknown,
        });
    }
    if !cache.is_empty() {
        let mut bits = Vec::new();
        let ids: Vec<Option<u32>> = vertices.iter().map(|v| cache.id(v, &mut bits)).collect();
        for edge in &mut edges {
            if let (Some(a), Some(b)) = (ids[edge.a as usize], ids[edge.b as usize]) {
                edge.state = match cache.get(a, b) {
                    Some(true) => EdgeState::Free,
                    Some(false) => EdgeState::Blocked,
                    None => EdgeState::Unknown,
                };
            }
        }
    }
    let adjacency = Adjacency::new(vertices.len(), &edges);
    // A*'s heuristic: the distance of each vertex to the goal vertex.
    let to_goal: Vec<f64> = vertices.iter().map(|v| distance(v, &vertices[1])).collect();
    let mut checks = 0;
    let mut search = Astar::default();
    for _ in 0..MAX_ROUNDS {
        let route = match search.run(&to_goal, &edges, &adjacency, 0, 1) {
            Ok(route) => route,
            Err(reached) => {
                let frontier = farthest(&reached, &group);
                return Err(NoConnection { checks, frontier });
            }
        };
        let mut blocked = false;
        for &e in &route {
            let edge = &mut edges[e as usize];
            if edge.state == EdgeState::Unknown {
                checks += 1;
                let (a, b) = (&vertices[edge.a as usize], &vertices[edge.b as usize]);
                let ok = checker.motion_free(a, b);
                cache.record(a, b, ok);
                edge.state = if ok {
                    EdgeState::Free
                } else {
                    EdgeState::Blocked
                };
                if !ok {
                    blocked = true;
                    break;
                }
            }
        }
        if !blocked {
            let mut path = vec![start.to_vec()];
            let mut at = 0u32;
            for &e in &route {
                let edge = &edges[e as usize];
                at = if edge.a == at { edge.b } else { edge.a };
                path.push(vertices[at as usize].clone());
            }
            let (path, shortcut_checks) = shortcut(path, checker);
            return Ok(ChannelPath {
                path,
                vertices,
                edges: edges.len(),
                checks: checks + shortcut_checks,
            });
        }
    }
    // Out of rounds: the roadmap got as far as the edges it has shown free.
    let frontier = farthest(&proven_reach(&edges, &adjacency, 0), &group);
    Err(NoConnection { checks, frontier })
}

/// The farthest channel position (`group` of each vertex) among the vertices `reached`
/// marks (0 when it marks none).
fn farthest(reached: &[bool], group: &[usize]) -> usize {
    reached
        .iter()
        .zip(group)
        .filter(|(&r, _)| r)
        .map(|(_, &g)| g)
        .max()
        .unwrap_or(0)
}

/// The vertices that edges checked free join to `from`.
fn proven_reach(edges: &[Edge], adjacency: &Adjacency, from: usize) -> Vec<bool> {
    let mut reached = vec![false; adjacency.len()];
    reached[from] = true;
    let mut stack = vec![from];
    while let Some(v) = stack.pop() {
        for arc in adjacency.arcs(v) {
            if edges[arc.edge as usize].state != EdgeState::Free {
                continue;
            }
            let u = arc.to as usize;
            if !reached[u] {
                reached[u] = true;
                stack.push(u);
            }
        }
    }
    reached
}

/// One end of an edge as seen from the other: the edge, the vertex at its far end and its
/// length.
#[derive(Clone, Copy)]
struct Arc {
    edge: u32,
    to: u32,
    length: f64,
}

/// The edges incident to each vertex, in edge order, as one contiguous row per vertex
/// (CSR), so that a search reads a row per expansion.
struct Adjacency {
    offsets: Vec<usize>,
    arcs: Vec<Arc>,
}

impl Adjacency {
    fn new(vertices: usize, edges: &[Edge]) -> Adjacency {
        let mut offsets = vec![0; vertices + 1];
        for edge in edges {
            offsets[edge.a as usize + 1] += 1;
            offsets[edge.b as usize + 1] += 1;
        }
        for v in 0..vertices {
            offsets[v + 1] += offsets[v];
        }
        let mut next = offsets.clone();
        let blank = Arc {
            edge: 0,
            to: 0,
            length: 0.0,
        };
        let mut arcs = vec![blank; offsets[vertices]];
        for (e, edge) in edges.iter().enumerate() {
            for (from, to) in [(edge.a, edge.b), (edge.b, edge.a)] {
                arcs[next[from as usize]] = Arc {
                    edge: e as u32,
                    to,
                    length: edge.length,
                };
                next[from as usize] += 1;
            }
        }
        Adjacency { offsets, arcs }
    }

    fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    fn arcs(&self, v: usize) -> &[Arc] {
        &self.arcs[self.offsets[v]..self.offsets[v + 1]]
    }
}

/// A* over the edges not known to be blocked, its work arrays kept from one search to
/// the next.
#[derive(Default)]
struct Astar {
    cost: Vec<f64>,
    via: Vec<u32>,
    done: Vec<bool>,
    heap: BinaryHeap<Entry>,
}

impl Astar {
    /// The search from `from` to `to`, with `to_goal[v]` the straight-line distance from
    /// vertex `v` to `to` as its heuristic; returns the edge ids of the route, or the
    /// vertices reached from `from` when there is none.
    fn run(
        &mut self,
        to_goal: &[f64],
        edges: &[Edge],
        adjacency: &Adjacency,
        from: u32,
        to: u32,
    ) -> Result<Vec<u32>, Vec<bool>> {
        let n = to_goal.len();
        let (cost, via, done, heap) = (
            &mut self.cost,
            &mut self.via,
            &mut self.done,
            &mut self.heap,
        );
        cost.clear();
        cost.resize(n, f64::INFINITY);
        via.clear();
        via.resize(n, u32::MAX);
        done.clear();
        done.resize(n, false);
        heap.clear();
        cost[from as usize] = 0.0;
        heap.push(Entry {
            f: to_goal[from as usize],
            vertex: from,
        });
        while let Some(Entry { vertex, .. }) = heap.pop() {
            let v = vertex as usize;
            if done[v] {
                continue;
            }
            done[v] = true;
            if vertex == to {
                let mut route = Vec::new();
                let mut at = to;
                while at != from {
                    let e = via[at as usize];
                    route.push(e);
                    let edge = &edges[e as usize];
                    at = if edge.a == at { edge.b } else { edge.a };
                }
                route.reverse();
                return Ok(route);
            }
            for arc in adjacency.arcs(v) {
                if edges[arc.edge as usize].state == EdgeState::Blocked {
                    continue;
                }
                let u = arc.to as usize;
                let c = cost[v] + arc.length;
                if c < cost[u] {
                    cost[u] = c;
                    via[u] = arc.edge;
                    heap.push(Entry {
                        f: c + to_goal[u],
                        vertex: arc.to,
                    });
                }
            }
        }
        Err(done.clone())
    }
}

/// Greedy shortcutting: from each kept vertex jump to the farthest later vertex that the
/// local planner reaches directly. Returns the new path and the number of checks.
pub fn shortcut(path: Vec<Vec<f64>>, checker: &dyn ValidityChecker) -> (Vec<Vec<f64>>, usize) {
    let mut out = vec![path[0].clone()];
    let mut checks = 0;
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 {
            checks += 1;
            if checker.motion_free(&path[i], &path[j]) {
                break;
            }
            j -= 1;
        }
        out.push(path[j].clone());
        i = j;
    }
    (out, checks)
}

/// Total Euclidean length of a path.
pub fn path_length(path: &[Vec<f64>]) -> f64 {
    path.windows(2).map(|w| distance(&w[0], &w[1])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frontier_after_the_last_round_is_as_far_as_free_edges_reach() {
        let edge = |a: u32, b: u32, state: EdgeState| Edge {
            a,
            b,
            length: 1.0,
            state,
        };
        // 0 -free- 1 -blocked- 2 -free- 4, and 1 -unchecked- 3.
        let edges = vec![
            edge(0, 1, EdgeState::Free),
            edge(1, 2, EdgeState::Blocked),
            edge(1, 3, EdgeState::Unknown),
            edge(2, 4, EdgeState::Free),
        ];
        let reached = proven_reach(&edges, &Adjacency::new(5, &edges), 0);
        assert_eq!(reached, [true, true, false, false, false]);
        let group = [0, 1, 2, 2, 3];
        assert_eq!(farthest(&reached, &group), 1);
        assert_eq!(farthest(&[false; 5], &group), 0);
    }
}
