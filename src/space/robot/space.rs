//! Scene kind `robot`: a serial robot's joint space among static obstacles.
//!
//! C-space: the joint angles, each range (the URDF limits, or narrower ranges given in
//! the scene) mapped affinely onto [0, 1]; a range of a single value fixes that joint.
//! The local planner interpolates the joints linearly and checks at a physical resolution:
//! when joint j turns by δ_j, no point of the links beyond it moves more than δ_j · R_j,
//! R_j bounding the distance from joint j's axis to a point of those links (through the
//! chain: the next joint's distance from the axis, plus the joint offsets out to link k,
//! plus link k's extent). So the motion is checked at n = ⌈Σ_j |Δq_j| R_j / ε⌉ + 1
//! configurations.
//!
//! A cell of C-space is classified without samples from its centre configuration c:
//! link k moves at most Σ_{j<k} |Δq_j| R_j from its place at c (Δq_j the cell's half-range
//! of joint j), and link b relative to link a at most Σ_{a≤j<b} |Δq_j| R_j (only the
//! joints between them change their relative pose). The cell is free when every link at c
//! is farther than its bound from every obstacle and every checked pair of links farther
//! apart than theirs; obstacle when a convex piece at c penetrates a convex obstacle, or a
//! checked link, deeper than that.
//!
//! The base is fixed, so whatever it rests on is not a collision: links 1..n (and the
//! tool) are checked against the obstacles, and against each other for pairs that are not
//! adjacent and do not already touch at the zero configuration (their geometry overlaps by
//! design, like the allowed-collision matrix of MoveIt).
//!
//! ```toml
//! kind = "robot"
//! urdf = "robots/tx90.urdf"                  # relative to the scene file
//! base_position = [0.0, 0.0, 0.0]            # optional; base_rpy_deg too
//! joint_range_deg = [[-90, 90], ...]         # optional, within the URDF limits
//! motion_resolution = 0.005                  # ε (m)
//! start_deg = [0, 0, 90, 0, 90, 0]
//! goal_deg = [...]                           # or: goal_tool = { position, rpy_deg }
//! tcp = { position = [0, 0, 0.1] }           # tool point in the flange frame
//! [[tool]]                                   # shapes in the flange frame
//! [[obstacle]]                               # shapes in the world frame
//! ```

use parry3d_f64::math::{Pose, Vector};

use crate::rng::Lcg;
use crate::space::workspace::{
    all_in_bisection_order, steps_for, Axes, CheckCounter, Clearance, Obstacles, Piece, Workspace,
};
use crate::space::{CellClass, ValidityChecker};

use super::Chain;

/// Default ε: 5 mm.
pub const DEFAULT_RESOLUTION: f64 = 0.005;

/// A robot's joint space with its collision checker.
#[derive(Clone, Debug)]
pub struct RobotSpace {
    /// The kinematic chain; the tool is merged into its last link.
    pub chain: Chain,
    /// World pose of the base.
    pub base: Pose,
    /// Joint axes (radians).
    pub axes: Axes,
    /// Tool point in the flange frame.
    pub tcp: Pose,
    /// Static obstacles.
    pub obstacles: Obstacles,
    /// Link pairs checked for self-collision.
    pub self_pairs: Vec<(usize, usize)>,
    /// R_j: lever-arm bound of each joint (m).
    pub lever: Vec<f64>,
    /// ε (m).
    pub epsilon: f64,
    counter: CheckCounter,
}

impl RobotSpace {
    /// A space for `chain` (tool pieces already merged into its last link).
    pub fn new(
        chain: Chain,
        base: Pose,
        axes: Axes,
        tcp: Pose,
        obstacles: Obstacles,
        epsilon: f64,
    ) -> RobotSpace {
        let n = chain.dof();
        let offsets: Vec<f64> = chain
            .joints
            .iter()
            .map(|j| j.origin.translation.length())
            .collect();
        let reach: Vec<f64> = chain
            .links
            .iter()
            .map(|l| l.iter().map(Piece::reach).fold(0.0, f64::max))
            .collect();
        // Joint j (0-based) turns links j+1..=n about its axis, which is fixed in link
        // j+1's frame and passes through that frame's origin. Link j+1's pieces lie within
        // their bounding spheres of the axis; link k > j+1 sits at joint j+1's origin (fixed
        // in link j+1's frame, at `perp` from the axis) plus Σ_{i=j+2}^{k-1} offsets[i] in
        // directions the later joints turn, and its pieces within reach[k] of its origin.
        let lever: Vec<f64> = (0..n)
            .map(|j| {
                let axis = chain.joints[j].axis;
                let off_axis = |v: Vector| (v - axis * v.dot(axis)).length();
                let mut best: f64 = chain.links[j + 1]
                    .iter()
                    .map(|pc| {
                        let bs = pc.shape.compute_local_bounding_sphere();
                        off_axis(pc.pose.transform_point(bs.center)) + bs.radius
                    })
                    .fold(0.0, f64::max);
                if j + 1 < n {
                    let mut along = off_axis(chain.joints[j + 1].origin.translation);
                    for k in j + 2..=n {
                        if k > j + 2 {
                            along += offsets[k - 1];
                        }
                        best = best.max(along + reach[k]);
                    }
                }
                best
            })
            .collect();
        let mut space = RobotSpace {
            chain,
            base,
            axes,
            tcp,
            obstacles,
            self_pairs: Vec::new(),
            lever,
            epsilon,
            counter: CheckCounter::default(),
        };
        let zero: Vec<f64> = (0..n)
            .map(|i| 0.0f64.clamp(space.axes.lo[i], space.axes.hi[i]))
            .collect();
        let poses = space.chain.link_poses(&space.base, &zero);
        for a in 0..=n {
            for b in a + 2..=n {
                if !space.links_touch(&poses, a, b) {
                    space.self_pairs.push((a, b));
                }
            }
        }
        space
    }

    fn links_touch(&self, poses: &[Pose], a: usize, b: usize) -> bool {
        self.chain.links[a].iter().any(|pa| {
            self.chain.links[b]
                .iter()
                .any(|pb| pa.overlaps(&(poses[a] * pa.pose), pb, &(poses[b] * pb.pose)))
        })
    }

    /// Joint angles (rad) of unit-cube point `u`.
    pub fn joints(&self, u: &[f64]) -> Vec<f64> {
        self.axes.physical(u)
    }

    /// Why joint configuration `q` (rad) collides: an obstacle or a link pair, if any.
    pub fn collision(&self, q: &[f64]) -> Option<String> {
        let poses = self.chain.link_poses(&self.base, q);
        for (k, pieces) in self.chain.links.iter().enumerate().skip(1) {
            for pc in pieces {
                if let Some(o) = self.obstacles.hit(pc, &(poses[k] * pc.pose)) {
                    return Some(format!(
                        "link {:?} collides with obstacle[{o}]",
                        self.chain.link_names[k]
                    ));
                }
            }
        }
        for &(a, b) in &self.self_pairs {
            if self.links_touch(&poses, a, b) {
                return Some(format!(
                    "links {:?} and {:?} collide",
                    self.chain.link_names[a], self.chain.link_names[b]
                ));
            }
        }
        None
    }

    /// Whether joint configuration `q` (rad) is free (counts a check).
    pub fn joints_free(&self, q: &[f64]) -> bool {
        self.counter.add();
        self.collision(q).is_none()
    }

    /// World pose of the tool point at joint angles `q` (rad).
    pub fn tool_pose(&self, q: &[f64]) -> Pose {
        self.chain.flange_pose(&self.base, q) * self.tcp
    }

    /// Upper bound on how far any link point moves from `a` to `b` (rad).
    pub fn displacement_bound(&self, a: &[f64], b: &[f64]) -> f64 {
        (0..a.len())
            .map(|j| (a[j] - b[j]).abs() * self.lever[j])
            .sum()
    }

    /// IK with restarts: a collision-free solution within the axes' ranges, closest to
    /// `seed`, or the best residual found.
    pub fn solve_ik(&self, target: &Pose, seed: &[f64]) -> Result<Vec<f64>, String> {
        let n = self.chain.dof();
        let (lo, hi) = (&self.axes.lo, &self.axes.hi);
        let mut seeds = vec![seed.to_vec()];
        let mut lcg = Lcg(0x9e3779b97f4a7c15);
        for _ in 0..24 {
            seeds.push(
                (0..n)
                    .map(|i| lo[i] + lcg.unit() * (hi[i] - lo[i]))
                    .collect(),
            );
        }
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut best_residual = f64::INFINITY;
        let mut colliding = None;
        for s in &seeds {
            let (q, residual) = self.chain.ik(&self.base, &self.tcp, target, s, lo, hi);
            best_residual = best_residual.min(residual);
            if residual > 1e-8 {
                continue;
            }
            if let Some(why) = self.collision(&q) {
                colliding = Some(why);
                continue;
            }
            let dist: f64 = q.iter().zip(seed).map(|(a, b)| (a - b).abs()).sum();
            if best.as_ref().is_none_or(|(d, _)| dist < *d) {
                best = Some((dist, q));
            }
        }
        match (best, colliding) {
            (Some((_, q)), _) => Ok(q),
            (None, Some(why)) => Err(format!(
                "every inverse-kinematics solution found collides ({why})"
            )),
            (None, None) => Err(format!(
                "no inverse-kinematics solution within the joint ranges (best residual {best_residual:.2e})"
            )),
        }
    }
}

impl ValidityChecker for RobotSpace {
    fn dimension(&self) -> usize {
        self.axes.dimension()
    }

    fn is_free(&self, q: &[f64]) -> bool {
        self.joints_free(&self.joints(q))
    }

    fn motion_free(&self, a: &[f64], b: &[f64]) -> bool {
        self.motion_free_within(a, b, self.epsilon)
    }

    /// One distance query of the robot at the cell's centre (every link against the
    /// obstacles and every checked link pair); when it overlaps there, one contact query
    /// more. See the module documentation for the bounds.
    fn classify_cell(&self, lo: &[f64], hi: &[f64]) -> (CellClass, u64) {
        let (qlo, qhi) = (self.joints(lo), self.joints(hi));
        let centre: Vec<f64> = qlo.iter().zip(&qhi).map(|(a, b)| 0.5 * (a + b)).collect();
        // arm[j]: how far joint j's half-range moves any point of the links after it.
        let arm: Vec<f64> = (0..centre.len())
            .map(|j| (qhi[j] - centre[j]).abs() * self.lever[j])
            .collect();
        let moved = |from: usize, to: usize| -> f64 { arm[from..to].iter().sum() };
        if !arm.iter().all(|x| x.is_finite()) {
            return (CellClass::Unknown, 0);
        }
        let poses = self.chain.link_poses(&self.base, &centre);
        let links = &self.chain.links;
        let mut worst = Clearance::Beyond;
        'obstacles: for (k, pieces) in links.iter().enumerate().skip(1) {
            let bound = moved(0, k);
            for pc in pieces {
                worst = worst.max(self.obstacles.clearance(pc, &(poses[k] * pc.pose), bound));
                if worst == Clearance::Overlap {
                    break 'obstacles;
                }
            }
        }
        if worst != Clearance::Overlap {
            'pairs: for &(a, b) in &self.self_pairs {
                let bound = moved(a, b);
                for pa in &links[a] {
                    for pb in &links[b] {
                        let c =
                            pa.clearance(&(poses[a] * pa.pose), pb, &(poses[b] * pb.pose), bound);
                        worst = worst.max(c);
                        if worst == Clearance::Overlap {
                            break 'pairs;
                        }
                    }
                }
            }
        }
        match worst {
            Clearance::Beyond => return (CellClass::Free, 1),
            Clearance::Near => return (CellClass::Unknown, 1),
            Clearance::Overlap => {}
        }
        let into_obstacle = links.iter().enumerate().skip(1).any(|(k, pieces)| {
            let bound = moved(0, k);
            pieces.iter().any(|pc| {
                self.obstacles
                    .penetrated_deeper(pc, &(poses[k] * pc.pose), bound)
            })
        });
        let into_link = || {
            self.self_pairs.iter().any(|&(a, b)| {
                let bound = moved(a, b);
                links[a].iter().any(|pa| {
                    links[b].iter().any(|pb| {
                        pa.penetrates_deeper(
                            &(poses[a] * pa.pose),
                            pb,
                            &(poses[b] * pb.pose),
                            bound,
                        )
                    })
                })
            })
        };
        let class = if into_obstacle || into_link() {
            CellClass::Obstacle
        } else {
            CellClass::Unknown
        };
        (class, 2)
    }
}

impl Workspace for RobotSpace {
    fn physical_axes(&self) -> Vec<String> {
        self.chain
            .joints
            .iter()
            .map(|j| format!("{}_deg", j.name))
            .collect()
    }

    fn physical(&self, u: &[f64]) -> Vec<f64> {
        self.joints(u).into_iter().map(f64::to_degrees).collect()
    }

    fn obstacles(&self) -> &[Piece] {
        self.obstacles.pieces()
    }

    fn body_at(&self, u: &[f64]) -> Vec<(Pose, Piece)> {
        let poses = self.chain.link_poses(&self.base, &self.joints(u));
        self.chain
            .links
            .iter()
            .enumerate()
            .flat_map(|(k, l)| {
                let at = poses[k];
                l.iter().map(move |pc| (at * pc.pose, pc.clone()))
            })
            .collect()
    }

    fn free_at(&self, u: &[f64]) -> bool {
        self.collision(&self.joints(u)).is_none()
    }

    fn motion_free_within(&self, a: &[f64], b: &[f64], epsilon: f64) -> bool {
        let (qa, qb) = (self.joints(a), self.joints(b));
        let Some(n) = steps_for(self.displacement_bound(&qa, &qb), epsilon) else {
            return false; // more checks than any motion may take: not shown free
        };
        let mut q = qa.clone();
        all_in_bisection_order(n, |k| {
            let t = k as f64 / n as f64;
            for i in 0..q.len() {
                q[i] = qa[i] + t * (qb[i] - qa[i]);
            }
            self.joints_free(&q)
        })
    }

    fn resolution(&self) -> f64 {
        self.epsilon
    }

    fn checks(&self) -> u64 {
        self.counter.get()
    }
}
