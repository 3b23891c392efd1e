//! PNG plots of a run: the trajectory over the harmonic field (point scenes) or in the
//! workspace (rigid scenes: the part; robot scenes: the tool), force against time by
//! contribution, and the channel's energy against time (also for several runs at once, to
//! compare channels).

use std::path::Path;

use image::{Rgb, RgbImage};

use super::robot::physical;
use super::run::SimResult;
use crate::field::FieldView;
use crate::guidance::{BoxPenetration, PenetrationModel};
use crate::scene::{Scene, Space};
use crate::space::MAX_DIM;

/// An RGB colour.
pub type Colour = [u8; 3];

const WHITE: Colour = [255, 255, 255];
const TEXT: Colour = [20, 20, 20];
/// The HIP (master) traces, apart from the blue of the goal dot.
const HIP_PURPLE: Colour = [150, 40, 200];
const GRID: Colour = [225, 225, 225];
const GREY: Colour = [150, 150, 150];

/// Series colours in order.
pub const PALETTE: [Colour; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [20, 20, 20],
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: Colour) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

fn fill(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: Colour) {
    for yy in y..y + h {
        for xx in x..x + w {
            put(img, xx, yy, c);
        }
    }
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Colour) {
    for (n, ch) in s.chars().enumerate() {
        let code = if ch.is_ascii() {
            ch as usize
        } else {
            '?' as usize
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    put(img, x + n as i64 * 8 + col, y + row as i64, c);
                }
            }
        }
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Colour, width: i64) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as i64).clamp(1, 100_000);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let x = (a.0 + t * (b.0 - a.0)).round() as i64;
        let y = (a.1 + t * (b.1 - a.1)).round() as i64;
        fill(img, x - width / 2, y - width / 2, width, width, c);
    }
}

fn disc(img: &mut RgbImage, x: f64, y: f64, r: f64, c: Colour) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if (dx * dx + dy * dy) as f64 <= r * r {
                put(img, x.round() as i64 + dx, y.round() as i64 + dy, c);
            }
        }
    }
}

fn save(img: &RgbImage, path: &Path) -> Result<(), String> {
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A time series for [`chart`].
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Colour.
    pub colour: Colour,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// A line chart with a legend and horizontal reference lines, written as PNG.
pub fn chart(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(f64, Colour, &str)],
) -> Result<(), String> {
    let (w, h) = (960i64, 440i64);
    let (l, r, t, b) = (70i64, 180i64, 36i64, 40i64);
    let mut img = RgbImage::from_pixel(w as u32, h as u32, Rgb(WHITE));
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0.0f64);
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    for &(y, _, _) in hlines {
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !(x1 > x0) {
        x0 = 0.0;
        x1 = 1.0;
    }
    if !(y1 > y0) {
        y1 = y0 + 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - if y0 < 0.0 { pad } else { 0.0 }, y1 + pad);
    let px = |x: f64| l as f64 + (x - x0) / (x1 - x0) * (w - l - r) as f64;
    let py = |y: f64| (h - b) as f64 - (y - y0) / (y1 - y0) * (h - t - b) as f64;
    for i in 0..=5 {
        let yv = y0 + (y1 - y0) * i as f64 / 5.0;
        line(&mut img, (px(x0), py(yv)), (px(x1), py(yv)), GRID, 1);
        text(&mut img, 4, py(yv) as i64 - 4, &format!("{yv:.3}"), TEXT);
        let xv = x0 + (x1 - x0) * i as f64 / 5.0;
        text(
            &mut img,
            px(xv) as i64 - 16,
            h - b + 8,
            &format!("{xv:.2}"),
            TEXT,
        );
    }
    line(&mut img, (px(x0), py(y0)), (px(x0), py(y1)), TEXT, 1);
    line(&mut img, (px(x0), py(y0)), (px(x1), py(y0)), TEXT, 1);
    if y0 < 0.0 {
        line(&mut img, (px(x0), py(0.0)), (px(x1), py(0.0)), GREY, 1);
    }
    text(&mut img, l, 10, title, TEXT);
    text(
        &mut img,
        l,
        h - 16,
        &format!("time (s)    y: {y_label}"),
        TEXT,
    );
    for &(y, c, label) in hlines {
        let yy = py(y);
        let mut x = px(x0);
        while x < px(x1) {
            line(&mut img, (x, yy), ((x + 6.0).min(px(x1)), yy), c, 1);
            x += 12.0;
        }
        text(&mut img, px(x1) as i64 + 6, yy as i64 - 4, label, c);
    }
    for (i, s) in series.iter().enumerate() {
        // Decimate to about two points per pixel column (keeping extremes visible).
        let step = (s.points.len() / (2 * (w - l - r) as usize)).max(1);
        let mut prev: Option<(f64, f64)> = None;
        for chunk in s.points.chunks(step) {
            let (mut lo, mut hi) = (chunk[0], chunk[0]);
            for &p in chunk {
                if p.1 < lo.1 {
                    lo = p;
                }
                if p.1 > hi.1 {
                    hi = p;
                }
            }
            for p in [lo, hi] {
                if !(p.0.is_finite() && p.1.is_finite()) {
                    continue;
                }
                let q = (px(p.0), py(p.1));
                if let Some(a) = prev {
                    line(&mut img, a, q, s.colour, 2);
                }
                prev = Some(q);
            }
        }
        let ly = t + 16 * i as i64 + 30;
        fill(&mut img, w - r + 60, ly, 14, 8, s.colour);
        text(&mut img, w - r + 80, ly, s.label, TEXT);
    }
    save(&img, path)
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Force magnitude against time by contribution.
pub fn forces(path: &Path, result: &SimResult) -> Result<(), String> {
    let tr = &result.trace;
    let pick = |f: &dyn Fn(&super::run::TraceRow) -> f64| -> Vec<(f64, f64)> {
        tr.iter().map(|r| (r.t, f(r))).collect()
    };
    let series = vec![
        Series {
            label: "cspace",
            colour: PALETTE[0],
            points: pick(&|r| norm3(&r.f_cspace)),
        },
        Series {
            label: "channel",
            colour: PALETTE[1],
            points: pick(&|r| norm3(&r.f_channel)),
        },
        Series {
            label: "path",
            colour: PALETTE[2],
            points: pick(&|r| norm3(&r.f_path)),
        },
        Series {
            label: "reaction",
            colour: PALETTE[3],
            points: pick(&|r| norm3(&r.f_reaction)),
        },
        Series {
            label: "feedback",
            colour: PALETTE[4],
            points: pick(&|r| norm3(&r.f_feedback)),
        },
        Series {
            label: "total (out)",
            colour: PALETTE[7],
            points: pick(&|r| norm3(&[r.total[0], r.total[1], r.total[2]])),
        },
    ];
    let s = &result.summary;
    chart(
        path,
        &format!(
            "{}: force at the device by contribution ({}, {}, guidance {})",
            s.scene, s.device, s.operator, s.guidance
        ),
        "|F| (N)",
        &series,
        &[
            (s.device_max_force_n, PALETTE[3], "max"),
            (s.continuous_force_n, PALETTE[1], "continuous"),
        ],
    )
}

/// The channel's energy against time for one or more runs: (label, result).
pub fn energy(path: &Path, title: &str, runs: &[(String, &SimResult)]) -> Result<(), String> {
    let series: Vec<Series> = runs
        .iter()
        .enumerate()
        .map(|(i, (label, r))| Series {
            label: label.as_str(),
            colour: PALETTE[i % PALETTE.len()],
            points: r.trace.iter().map(|row| (row.t, row.energy)).collect(),
        })
        .collect();
    chart(path, title, "channel energy (J)", &series, &[])
}

fn heat(t: f64) -> Colour {
    const STOPS: [Colour; 5] = [
        [68, 1, 84],
        [59, 82, 139],
        [33, 145, 140],
        [94, 201, 98],
        [253, 231, 37],
    ];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|k| (a[k] as f64 + f * (b[k] as f64 - a[k] as f64)).round() as u8)
}

fn lighten(c: Colour, f: f64) -> Colour {
    c.map(|x| (x as f64 + f * (255.0 - x as f64)).round() as u8)
}
/// The trajectory: over the HF2 field (point scenes; a slice through the start for
/// d = 3), or in two workspace views (rigid scenes: the part's origin; robot scenes: the
/// tool point).
pub fn trajectory(
    path: &Path,
    scene: &Scene,
    field: &FieldView,
    result: &SimResult,
) -> Result<(), String> {
    match &scene.space {
        Space::CSpace(boxes) => trajectory_field(path, scene, boxes, field, result),
        Space::Rigid(space) => {
            let axes = &space.axes;
            let pad = 0.012;
            let lo = [axes.lo[0] - pad, axes.lo[1] - pad, axes.lo[2] - 0.02];
            let hi = [axes.hi[0] + pad, axes.hi[1] + pad, axes.hi[2] + pad];
            let pos = |u: &[f64]| {
                let mut x = [0.0; 6];
                physical(axes, u, &mut x);
                [x[0], x[1], x[2]]
            };
            let view = WorkspaceView {
                lo,
                hi,
                obstacles: space.obstacles.pieces(),
                what: "part origin",
                slave_label: "part held by the robot",
            };
            let slave: Vec<[f64; 3]> = result.trace.iter().map(|r| pos(&r.slave)).collect();
            view.draw(path, scene, result, &pos, &slave)
        }
        Space::Robot(space) => {
            let pos = |u: &[f64]| {
                let p = space.tool_pose(&space.joints(u)).translation;
                [p.x, p.y, p.z]
            };
            let slave: Vec<[f64; 3]> = result
                .trace
                .iter()
                .map(|r| [r.tool[0], r.tool[1], r.tool[2]])
                .collect();
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            let path_points = result.path.iter().map(|u| pos(u));
            for p in slave.iter().copied().chain(path_points) {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - 0.05);
                    hi[k] = hi[k].max(p[k] + 0.05);
                }
            }
            if !lo.iter().chain(&hi).all(|x| x.is_finite()) {
                return Err(format!("{}: nothing to plot", scene.name));
            }
            let view = WorkspaceView {
                lo,
                hi,
                obstacles: space.obstacles.pieces(),
                what: "tool point",
                slave_label: "robot tool",
            };
            view.draw(path, scene, result, &pos, &slave)
        }
    }
}

/// The trajectory of a point scene over its HF2 field.
fn trajectory_field(
    path: &Path,
    scene: &Scene,
    boxes: &crate::space::boxes::BoxObstacles,
    field: &FieldView,
    result: &SimResult,
) -> Result<(), String> {
    let d = scene.dimension;
    let n = 640i64;
    let (ox, oy) = (20i64, 40i64);
    let mut img = RgbImage::from_pixel((n + 40) as u32, (n + 100) as u32, Rgb(WHITE));
    let pen = BoxPenetration::new(d, boxes.boxes(), false);
    let hf2 = field.hf2();
    let mut x = [0.0; MAX_DIM];
    x[..d].copy_from_slice(&scene.start);
    for j in 0..n {
        for i in 0..n {
            x[0] = (i as f64 + 0.5) / n as f64;
            if d > 1 {
                x[1] = 1.0 - (j as f64 + 0.5) / n as f64;
            }
            let c = if pen.penetration(&x[..d]).is_some() {
                GREY
            } else {
                let cell = field.locate(&x[..d]) as usize;
                let h = hf2.get(cell).copied().unwrap_or(0.0);
                let v = if h < 0.0 {
                    ((-h).log10() + 12.0) / 12.0
                } else {
                    0.0
                };
                let c = heat(v);
                if field.flags(cell) & crate::field::CHANNEL != 0 {
                    lighten(c, 0.55)
                } else {
                    c
                }
            };
            put(&mut img, ox + i, oy + j, c);
        }
    }
    let p = |q: &[f64]| {
        (
            ox as f64 + q[0] * n as f64,
            oy as f64 + (1.0 - q.get(1).copied().unwrap_or(0.5)) * n as f64,
        )
    };
    for w in result.path.windows(2) {
        line(&mut img, p(&w[0]), p(&w[1]), [230, 0, 0], 2);
    }
    let mut prev = p(&scene.start);
    for v in &result.operator_plan {
        let q = p(v);
        let mut k = 0.0;
        while k < 1.0 {
            let a = (prev.0 + k * (q.0 - prev.0), prev.1 + k * (q.1 - prev.1));
            disc(&mut img, a.0, a.1, 1.0, [255, 255, 255]);
            k += 0.02;
        }
        disc(&mut img, q.0, q.1, 3.0, [255, 255, 255]);
        prev = q;
    }
    // The slave first: the thinner HIP line stays visible where the two coincide.
    for w in result.trace.windows(2).step_by(5) {
        line(&mut img, p(&w[0].slave), p(&w[1].slave), [255, 150, 0], 3);
    }
    for w in result.trace.windows(2).step_by(5) {
        line(&mut img, p(&w[0].hip), p(&w[1].hip), HIP_PURPLE, 1);
    }
    let s = p(&scene.start);
    disc(&mut img, s.0, s.1, 6.0, [0, 190, 0]);
    let g = p(&scene.goal);
    disc(&mut img, g.0, g.1, 6.0, [20, 60, 255]);
    let sm = &result.summary;
    text(
        &mut img,
        ox,
        10,
        &format!(
            "{}: {} operator, guidance {}, {} ms{}: {}",
            sm.scene,
            sm.operator,
            sm.guidance,
            sm.delay_ms,
            if sm.wave { " wave" } else { "" },
            if sm.success { "success" } else { "no success" }
        ),
        TEXT,
    );
    text(
        &mut img,
        ox,
        oy + n + 12,
        "HF2 (log), channel light; red: planned path; white: operator's plan;",
        TEXT,
    );
    text(
        &mut img,
        ox,
        oy + n + 28,
        "purple: HIP (master); orange: robot tool (slave); grey: obstacles",
        TEXT,
    );
    text(
        &mut img,
        ox,
        oy + n + 44,
        "dots: start green, goal blue",
        TEXT,
    );
    save(&img, path)
}

/// Top and side views of a workspace box: obstacle outlines, the planned path, the HIP
/// and the slave, as positions of the part origin or the tool point.
struct WorkspaceView<'a> {
    lo: [f64; 3],
    hi: [f64; 3],
    obstacles: &'a [crate::space::workspace::Piece],
    what: &'a str,
    slave_label: &'a str,
}

impl WorkspaceView<'_> {
    /// Draws the views; `pos` is the position of a C-space point, `slave` the slave's
    /// position per trace row.
    fn draw(
        &self,
        path: &Path,
        scene: &Scene,
        result: &SimResult,
        pos: &dyn Fn(&[f64]) -> [f64; 3],
        slave: &[[f64; 3]],
    ) -> Result<(), String> {
        let (pw, ph) = (440i64, 440i64);
        let mut img = RgbImage::from_pixel((2 * pw + 60) as u32, (ph + 104) as u32, Rgb(WHITE));
        let (lo, hi) = (self.lo, self.hi);
        for (panel, (a, b)) in [(0usize, (0usize, 1usize)), (1, (0, 2))] {
            let ox = 20 + panel as i64 * (pw + 20);
            let oy = 40i64;
            let p = |x: [f64; 3]| {
                (
                    ox as f64 + (x[a] - lo[a]) / (hi[a] - lo[a]) * pw as f64,
                    oy as f64 + (1.0 - (x[b] - lo[b]) / (hi[b] - lo[b])) * ph as f64,
                )
            };
            fill(&mut img, ox, oy, pw, ph, [245, 245, 250]);
            for ob in self.obstacles {
                let bb = ob.shape.compute_aabb(&ob.pose);
                let (m0, m1) = (bb.mins, bb.maxs);
                let c0 = p([m0.x, m0.y, m0.z]);
                let c1 = p([m1.x, m1.y, m1.z]);
                let (x0, x1) = (
                    c0.0.min(c1.0).max(ox as f64),
                    c0.0.max(c1.0).min((ox + pw) as f64),
                );
                let (y0, y1) = (
                    c0.1.min(c1.1).max(oy as f64),
                    c0.1.max(c1.1).min((oy + ph) as f64),
                );
                if x1 > x0 && y1 > y0 {
                    fill(
                        &mut img,
                        x0 as i64,
                        y0 as i64,
                        (x1 - x0) as i64,
                        (y1 - y0) as i64,
                        GREY,
                    );
                }
            }
            for w in result.path.windows(2) {
                line(&mut img, p(pos(&w[0])), p(pos(&w[1])), [230, 0, 0], 2);
            }
            // The slave first: the thinner HIP line stays visible where the two coincide.
            for w in slave.windows(2).step_by(5) {
                line(&mut img, p(w[0]), p(w[1]), [255, 150, 0], 3);
            }
            for w in result.trace.windows(2).step_by(5) {
                line(
                    &mut img,
                    p(pos(&w[0].hip)),
                    p(pos(&w[1].hip)),
                    HIP_PURPLE,
                    1,
                );
            }
            let s = p(pos(&scene.start));
            disc(&mut img, s.0, s.1, 5.0, [0, 190, 0]);
            let g = p(pos(&scene.goal));
            disc(&mut img, g.0, g.1, 5.0, [20, 60, 255]);
            let names = ["x", "y", "z"];
            text(
                &mut img,
                ox,
                oy + ph + 8,
                &format!(
                    "{} view: {} across, {} up ({:.0}x{:.0} mm)",
                    if panel == 0 { "top" } else { "side" },
                    names[a],
                    names[b],
                    (hi[a] - lo[a]) * 1e3,
                    (hi[b] - lo[b]) * 1e3
                ),
                TEXT,
            );
        }
        let sm = &result.summary;
        text(
            &mut img,
            20,
            10,
            &format!(
                "{}: {}; {} operator, guidance {}: {}",
                sm.scene,
                self.what,
                sm.operator,
                sm.guidance,
                if sm.success { "success" } else { "no success" }
            ),
            TEXT,
        );
        text(
            &mut img,
            20,
            ph + 70,
            &format!(
                "red: planned path; purple: HIP (master); orange: {}; grey: obstacles",
                self.slave_label
            ),
            TEXT,
        );
        text(&mut img, 20, ph + 86, "dots: start green, goal blue", TEXT);
        save(&img, path)
    }
}
