//! Pictures of the 3-d workspace of the `rigid` and `robot` kinds: the obstacles and the
//! moving part (or robot) at several configurations along the path, ray-cast with parry
//! in two orthographic views (oblique and front). [`compose`] stacks them under the HF
//! slice picture of [`crate::report::render`], so one `plan.png` shows both.

use image::{Rgb, RgbImage};
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::SharedShape;
use rayon::prelude::*;

use crate::space::workspace::Workspace;

/// Width and height of one view.
pub const VIEW: (u32, u32) = (640, 480);

struct Instance {
    pose: Pose,
    shape: SharedShape,
    colour: [f64; 3],
    obstacle: bool,
    /// Screen rectangle (pixels) that the instance can cover.
    rect: [i64; 4],
}

struct Camera {
    dir: Vector,
    right: Vector,
    up: Vector,
    centre: Vector,
    scale: f64,
    depth: f64,
}

impl Camera {
    fn looking(dir: Vector, bounds: &Aabb) -> Camera {
        let dir = dir.normalize();
        let right = dir.cross(Vector::Z).normalize();
        let up = right.cross(dir);
        let centre = bounds.center();
        let (w, h) = (VIEW.0 as f64, VIEW.1 as f64);
        let mut half_w: f64 = 1e-6;
        let mut half_h: f64 = 1e-6;
        for c in corners(bounds) {
            let v = c - centre;
            half_w = half_w.max(v.dot(right).abs());
            half_h = half_h.max(v.dot(up).abs());
        }
        let scale = (0.45 * w / half_w).min(0.45 * h / half_h);
        Camera {
            dir,
            right,
            up,
            centre,
            scale,
            depth: (bounds.maxs - bounds.mins).length() + 1.0,
        }
    }

    fn pixel(&self, p: Vector) -> (f64, f64) {
        let v = p - self.centre;
        (
            VIEW.0 as f64 / 2.0 + v.dot(self.right) * self.scale,
            VIEW.1 as f64 / 2.0 - v.dot(self.up) * self.scale,
        )
    }

    fn ray(&self, px: f64, py: f64) -> Ray {
        let x = (px - VIEW.0 as f64 / 2.0) / self.scale;
        let y = (VIEW.1 as f64 / 2.0 - py) / self.scale;
        Ray::new(
            self.centre + self.right * x + self.up * y - self.dir * self.depth,
            self.dir,
        )
    }
}

fn corners(b: &Aabb) -> Vec<Vector> {
    (0..8)
        .map(|k| {
            Vector::new(
                if k & 1 == 0 { b.mins.x } else { b.maxs.x },
                if k & 2 == 0 { b.mins.y } else { b.maxs.y },
                if k & 4 == 0 { b.mins.z } else { b.maxs.z },
            )
        })
        .collect()
}

/// Picks `count` configurations spread by arc length along `path` (its ends included).
pub fn along(path: &[Vec<f64>], count: usize) -> Vec<Vec<f64>> {
    if path.len() < 2 || count < 2 {
        return path.to_vec();
    }
    let dist = |a: &[f64], b: &[f64]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    };
    let seg: Vec<f64> = path.windows(2).map(|w| dist(&w[0], &w[1])).collect();
    let total: f64 = seg.iter().sum();
    (0..count)
        .map(|k| {
            let mut s = total * k as f64 / (count - 1) as f64;
            for (i, &l) in seg.iter().enumerate() {
                if s <= l || i + 1 == seg.len() {
                    let t = if l > 0.0 { (s / l).min(1.0) } else { 0.0 };
                    return path[i]
                        .iter()
                        .zip(&path[i + 1])
                        .map(|(a, b)| a + t * (b - a))
                        .collect();
                }
                s -= l;
            }
            path[path.len() - 1].clone()
        })
        .collect()
}

fn draw_view(instances: &[Instance], cam: &Camera, title: &str) -> RgbImage {
    let (w, h) = VIEW;
    let light = (-cam.dir * 0.8 + cam.up * 0.5 + cam.right * 0.3).normalize();
    let rows: Vec<Vec<[u8; 3]>> = (0..h)
        .into_par_iter()
        .map(|py| {
            (0..w)
                .map(|px| {
                    let (x, y) = (px as i64, py as i64);
                    let ray = cam.ray(px as f64 + 0.5, py as f64 + 0.5);
                    // Nearest body hit, and every obstacle hit in front of it: the body
                    // shows through the obstacles (they are drawn translucent over it).
                    let mut body: Option<(f64, [f64; 3])> = None;
                    let mut front: Vec<(f64, [f64; 3])> = Vec::new();
                    for inst in instances {
                        let [x0, y0, x1, y1] = inst.rect;
                        if x < x0 || x > x1 || y < y0 || y > y1 {
                            continue;
                        }
                        let max_toi = body.map(|b| b.0).unwrap_or(4.0 * cam.depth);
                        if let Some(hit) = inst
                            .shape
                            .cast_ray_and_get_normal(&inst.pose, &ray, max_toi, true)
                        {
                            let shade = 0.35 + 0.65 * hit.normal.dot(light).abs();
                            let c = inst.colour.map(|v| v * shade);
                            if inst.obstacle {
                                front.push((hit.time_of_impact, c));
                            } else if body.is_none_or(|b| hit.time_of_impact < b.0) {
                                body = Some((hit.time_of_impact, c));
                            }
                        }
                    }
                    let mut colour = [0.98, 0.98, 0.99];
                    front.sort_by(|a, b| b.0.total_cmp(&a.0));
                    match body {
                        Some((t, c)) => {
                            colour = c;
                            for (_, o) in front.iter().filter(|f| f.0 < t) {
                                for i in 0..3 {
                                    colour[i] = 0.3 * o[i] + 0.7 * colour[i];
                                }
                            }
                        }
                        None => {
                            if let Some((_, o)) = front.last() {
                                colour = *o;
                            }
                        }
                    }
                    colour.map(|v| (v.clamp(0.0, 1.0) * 255.0) as u8)
                })
                .collect()
        })
        .collect();
    let mut img = RgbImage::new(w, h);
    for (y, row) in rows.iter().enumerate() {
        for (x, p) in row.iter().enumerate() {
            img.put_pixel(x as u32, y as u32, Rgb(*p));
        }
    }
    text(&mut img, 8, 8, title);
    img
}

fn text(img: &mut RgbImage, x: u32, y: u32, s: &str) {
    for (k, ch) in s.chars().enumerate() {
        let code = (ch as usize).min(127);
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits >> col & 1 == 1 {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let px = x + (k as u32 * 8 + col) * 2 + dx;
                        let py = y + row as u32 * 2 + dy;
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, Rgb([20, 20, 20]));
                        }
                    }
                }
            }
        }
    }
}

/// Two views (oblique, front) of the workspace with the body drawn at `configs` (unit-cube
/// coordinates; coloured from green at the first to blue at the last, the colours of the
/// start and goal markers of the HF pictures), side by side.
pub fn render_workspace(ws: &dyn Workspace, configs: &[Vec<f64>]) -> RgbImage {
    let mut items: Vec<(Pose, SharedShape, [f64; 3])> = ws
        .obstacles()
        .iter()
        .map(|p| (p.pose, p.shape.clone(), [0.72, 0.72, 0.7]))
        .collect();
    let last = configs.len().saturating_sub(1).max(1) as f64;
    for (k, u) in configs.iter().enumerate() {
        let t = k as f64 / last;
        // From render.rs's START_GREEN (0, 190, 0) to GOAL_BLUE (20, 60, 255).
        let colour = [0.08 * t, 0.75 - 0.51 * t, t];
        for (pose, piece) in ws.body_at(u) {
            items.push((pose, piece.shape.clone(), colour));
        }
    }
    let mut bounds = Aabb::new_invalid();
    for (pose, shape, _) in &items {
        bounds.merge(&shape.compute_aabb(pose));
    }
    // Huge obstacles (a floor) would shrink everything else: frame the moving body's
    // sweep with a margin, clipped to the obstacles' extent.
    let mut body_bounds = Aabb::new_invalid();
    for (pose, shape, _) in items.iter().skip(ws.obstacles().len()) {
        body_bounds.merge(&shape.compute_aabb(pose));
    }
    if body_bounds.mins.x <= body_bounds.maxs.x {
        let margin = (body_bounds.maxs - body_bounds.mins).max_element() * 0.4;
        let grown = Aabb::new(
            body_bounds.mins - Vector::splat(margin),
            body_bounds.maxs + Vector::splat(margin),
        );
        bounds = Aabb::new(bounds.mins.max(grown.mins), bounds.maxs.min(grown.maxs));
    }
    let views = [
        (Vector::new(-1.0, 1.6, -0.9), "workspace, oblique view"),
        (Vector::new(0.0, 1.0, -0.0001), "workspace, front view (+y)"),
    ];
    let imgs: Vec<RgbImage> = views
        .iter()
        .map(|(dir, title)| {
            let cam = Camera::looking(*dir, &bounds);
            let n_obstacles = ws.obstacles().len();
            let instances: Vec<Instance> = items
                .iter()
                .enumerate()
                .map(|(k, (pose, shape, colour))| {
                    let b = shape.compute_aabb(pose);
                    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
                    for c in corners(&b) {
                        let (x, y) = cam.pixel(c);
                        x0 = x0.min(x);
                        y0 = y0.min(y);
                        x1 = x1.max(x);
                        y1 = y1.max(y);
                    }
                    Instance {
                        pose: *pose,
                        shape: shape.clone(),
                        colour: *colour,
                        obstacle: k < n_obstacles,
                        rect: [
                            x0.floor() as i64 - 1,
                            y0.floor() as i64 - 1,
                            x1.ceil() as i64 + 1,
                            y1.ceil() as i64 + 1,
                        ],
                    }
                })
                .collect();
            draw_view(&instances, &cam, title)
        })
        .collect();
    let mut out = RgbImage::from_pixel(VIEW.0 * 2, VIEW.1, Rgb([255, 255, 255]));
    for (k, img) in imgs.iter().enumerate() {
        image::imageops::replace(&mut out, img, (k as u32 * VIEW.0) as i64, 0);
    }
    out
}

/// `top` above `bottom`, centred, on white.
pub fn compose(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
    let w = top.width().max(bottom.width());
    let mut out = RgbImage::from_pixel(w, top.height() + bottom.height(), Rgb([255, 255, 255]));
    image::imageops::replace(&mut out, top, ((w - top.width()) / 2) as i64, 0);
    image::imageops::replace(
        &mut out,
        bottom,
        ((w - bottom.width()) / 2) as i64,
        top.height() as i64,
    );
    out
}
