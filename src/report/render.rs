//! Pictures of a plan: HF1 and HF2 heat maps over the cells with the channel highlighted, and the channel's samples with the path (paper Fig. 3). For d > 2 a 2-d slice through start and goal, with the path and samples projected onto it.
//!
//! The figure has three square panels side by side, each showing the unit
//! square of slice coordinates `(u, v)` with `v` pointing up:
//!
//! 1. **HF1** as a heat map of `log10(-h)` with the channel cells outlined in
//!    green, the path and the start/goal markers;
//! 2. **HF2** as a heat map, with the optional guidance arrows;
//! 3. **channel samples and path**: obstacles in grey, channel cells lightly
//!    shaded, the roadmap samples as dots, the path in red, start and goal.
//!
//! Every panel pixel is mapped through a [`Slice`] to a point of `[0,1]^d`
//! and looked up with the planner's `locate`, so the 2^d-tree structure shows
//! as thin cell boundaries wherever the slice cuts it.

use std::path::{Path, PathBuf};

use image::{ImageFormat, Rgb, RgbImage};
use rayon::prelude::*;

/// Everything a plan picture needs, borrowed from the planner. Cell ids index the per-cell slices.
pub struct PlanPicture<'a> {
    /// Scene name, shown in the figure header.
    pub title: &'a str,
    /// C-space dimension `d`, in `1..=8`.
    pub dimension: usize,
    /// Start configuration in unit-cube coordinates, length `d`.
    pub start: &'a [f64],
    /// Goal configuration in unit-cube coordinates, length `d`.
    pub goal: &'a [f64],
    /// Id of the leaf cell containing a point of `[0,1]^d`.
    pub locate: &'a (dyn Fn(&[f64]) -> usize + Sync),
    /// Per cell: tree level (side = 2^-level).
    pub cell_level: &'a [u8],
    /// Per cell HF1 value in `[-1, 0]`; 0 = obstacle/unreached, -1 = goal.
    pub hf1: &'a [f64],
    /// Per cell HF2 value in `[-1, 0]`; 0 = obstacle/unreached, -1 = channel.
    pub hf2: &'a [f64],
    /// Per cell transparency in `[-1, 1]` (checked for length, not drawn).
    pub transparency: &'a [f64],
    /// Per cell: whether the cell belongs to the solution channel.
    pub in_channel: &'a [bool],
    /// Exact obstacle test of a point (unit-cube coordinates).
    pub is_obstacle: &'a (dyn Fn(&[f64]) -> bool + Sync),
    /// Free samples inside channel cells (roadmap vertices), each of length `d`.
    pub samples: &'a [Vec<f64>],
    /// Solution path vertices, start..goal, each of length `d`.
    pub path: &'a [Vec<f64>],
    /// Optional guidance arrows already in slice coordinates `(u, v)` in
    /// `[0,1]^2`: (tail, vector in the same units); may be empty.
    pub arrows: &'a [([f64; 2], [f64; 2])],
}

/// Why a plan picture could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The PNG could not be written (or moved into place) at `path`.
    #[error("cannot write picture {path}: {source}")]
    Write {
        /// The picture's intended path.
        path: PathBuf,
        /// The underlying encoder or I/O error.
        source: image::ImageError,
    },
    /// The picture's inputs are inconsistent (lengths, dimension, cell ids).
    #[error("invalid plan picture: {0}")]
    Invalid(String),
}

/// Slack allowed when deciding whether a slice point lies inside the cube;
/// points within it are clamped onto the cube.
const CUBE_TOLERANCE: f64 = 1e-12;

/// The 2-d slice used for d != 2 (and the identity for d = 2): maps slice coordinates
/// (u, v) in `[0,1]^2` to a point of `[0,1]^d`, or None where the slice leaves the cube.
///
/// * `d = 1`: `u = x0` and `v` is a dummy, so cells show as vertical bands.
/// * `d = 2`: the identity, `u = x0`, `v = x1`.
/// * `d >= 3`: the affine plane through start and goal spanned by the two
///   axes `a < b` along which start and goal differ most (ties go to the
///   lower index; missing axes are filled with the lowest remaining ones):
///   `x_a = u`, `x_b = v`, and every other coordinate moves linearly with `u`
///   from its start value (at `u = s_a`) to its goal value (at `u = g_a`).
#[derive(Debug, Clone, PartialEq)]
pub struct Slice {
    start: Vec<f64>,
    goal: Vec<f64>,
    a: usize,
    b: usize,
}

impl Slice {
    /// The slice through `start` and `goal` (both of length `d >= 1`).
    ///
    /// # Panics
    /// If `start` is empty or `start` and `goal` differ in length.
    pub fn through(start: &[f64], goal: &[f64]) -> Slice {
        assert!(!start.is_empty(), "slice needs at least one dimension");
        assert_eq!(
            start.len(),
            goal.len(),
            "start and goal differ in dimension"
        );
        let d = start.len();
        let (a, b) = match d {
            1 => (0, 0),
            2 => (0, 1),
            _ => {
                let mut order: Vec<usize> = (0..d).collect();
                // Stable sort: equal spreads keep ascending index order.
                order.sort_by(|&i, &j| {
                    let di = (goal[i] - start[i]).abs();
                    let dj = (goal[j] - start[j]).abs();
                    dj.total_cmp(&di)
                });
                (order[0].min(order[1]), order[0].max(order[1]))
            }
        };
        Slice {
            start: start.to_vec(),
            goal: goal.to_vec(),
            a,
            b,
        }
    }

    /// Which C-space axes `u` and `v` follow (for `d = 1` both are axis 0,
    /// `v` being a dummy).
    pub fn axes(&self) -> (usize, usize) {
        (self.a, self.b)
    }

    /// The C-space dimension of the slice's points.
    pub fn dimension(&self) -> usize {
        self.start.len()
    }

    /// The point of `[0,1]^d` at slice coordinates `(u, v)`, or `None` where
    /// the slice leaves the cube.
    pub fn point(&self, u: f64, v: f64) -> Option<Vec<f64>> {
        let d = self.dimension();
        let mut q = match d {
            1 => vec![u],
            2 => vec![u, v],
            _ => {
                let (sa, ga) = (self.start[self.a], self.goal[self.a]);
                let t = if ga == sa { 0.0 } else { (u - sa) / (ga - sa) };
                let mut q: Vec<f64> = self
                    .start
                    .iter()
                    .zip(&self.goal)
                    .map(|(&s, &g)| (1.0 - t) * s + t * g)
                    .collect();
                q[self.a] = u;
                q[self.b] = v;
                q
            }
        };
        for x in &mut q {
            if !(-CUBE_TOLERANCE..=1.0 + CUBE_TOLERANCE).contains(x) {
                return None;
            }
            *x = x.clamp(0.0, 1.0);
        }
        Some(q)
    }

    /// The slice coordinates `(u, v)` of a C-space point: its coordinates on
    /// the two slice axes (for `d = 1`, `v = 0.5`).
    ///
    /// # Panics
    /// If `q` is shorter than the slice's dimension requires.
    pub fn project(&self, q: &[f64]) -> [f64; 2] {
        if self.dimension() == 1 {
            [q[0], 0.5]
        } else {
            [q[self.a], q[self.b]]
        }
    }

    /// A short human-readable name of the slice, e.g. `"slice x0-x1"` or
    /// `"slice x2-x4 through start and goal"`.
    pub fn describe(&self) -> String {
        match self.dimension() {
            1 => "axis x0 (cells as vertical bands)".to_string(),
            2 => "slice x0-x1".to_string(),
            // The cells are cut by the slice; the path and samples, which leave it, are
            // drawn where they project onto it (so a path may cross a wall of the slice).
            _ => format!(
                "slice x{}-x{} through start and goal, path and samples projected onto it",
                self.a, self.b
            ),
        }
    }
}

// ---------------------------------------------------------------------------
// Layout and colours.

/// Side of a square panel in pixels.
const PANEL: u32 = 512;
/// Left/right margin and gap between panels.
const MARGIN: u32 = 32;
/// Top of the header text line.
const HEADER_Y: u32 = 8;
/// Top of the panel title line.
const TITLE_Y: u32 = 40;
/// Top edge of the panels.
const PANEL_TOP: u32 = 64;
/// Top edge of the colour bars.
const BAR_TOP: u32 = PANEL_TOP + PANEL + 10;
/// Height of the colour bars.
const BAR_HEIGHT: u32 = 12;
/// Top of the colour-bar labels.
const LABEL_Y: u32 = BAR_TOP + BAR_HEIGHT + 4;
/// Width of the whole figure.
const WIDTH: u32 = MARGIN + 3 * (PANEL + MARGIN);
/// Height of the whole figure.
const HEIGHT: u32 = LABEL_Y + 8 + 14; // 624
/// Decades shown by the heat maps: `log10(-h)` is clipped to `[-DECADES, 0]`.
const DECADES: f64 = 16.0;
/// Cells whose side is below this many pixels get no boundary lines (they
/// would merge into a solid blob).
const MIN_OUTLINED_SIDE_PX: f64 = 3.0;
/// Width in pixels of the green outline of the channel region on panel 1.
const CHANNEL_OUTLINE_PX: isize = 2;

type Colour = [u8; 3];

const WHITE: Colour = [255, 255, 255];
const BLACK: Colour = [0, 0, 0];
const TEXT: Colour = [20, 20, 20];
const ZERO_GREY: Colour = [60, 60, 60];
const OBSTACLE_GREY: Colour = [150, 150, 150];
const CHANNEL_GREEN: Colour = [0, 255, 0];
const CHANNEL_SHADE: Colour = [214, 232, 255];
const SAMPLE_DOT: Colour = [30, 30, 110];
const PATH_RED: Colour = [230, 0, 0];
const START_GREEN: Colour = [0, 190, 0];
const GOAL_BLUE: Colour = [20, 60, 255];

/// Viridis sampled at 8 evenly spaced stops.
const VIRIDIS: [Colour; 8] = [
    [68, 1, 84],
    [70, 50, 126],
    [54, 92, 141],
    [39, 127, 142],
    [31, 161, 135],
    [74, 193, 109],
    [160, 218, 57],
    [253, 231, 37],
];

/// Viridis-like colour of `t` in `[0, 1]` (clamped).
fn viridis(t: f64) -> Colour {
    let x = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    mix(VIRIDIS[i], VIRIDIS[i + 1], x - i as f64)
}

/// Heat-map colour of a harmonic-function value: viridis of `log10(-h)`
/// clipped to `[-16, 0]`; dark grey for `h == 0` (obstacle/unreached) and for
/// anything that is not a negative number.
fn heat_colour(h: f64) -> Colour {
    if h < 0.0 {
        let decade = (-h).log10().clamp(-DECADES, 0.0);
        viridis((decade + DECADES) / DECADES)
    } else {
        ZERO_GREY
    }
}

/// `(1 - t) * a + t * b`, per channel.
fn mix(a: Colour, b: Colour, t: f64) -> Colour {
    let t = t.clamp(0.0, 1.0);
    std::array::from_fn(|k| (a[k] as f64 + (b[k] as f64 - a[k] as f64) * t).round() as u8)
}

// ---------------------------------------------------------------------------
// What each panel pixel sees.

/// Per-pixel lookups of one panel, row-major from the top-left pixel.
struct SliceGrid {
    /// Leaf cell under the pixel centre, `None` outside the cube.
    cells: Vec<Option<usize>>,
    /// Whether the pixel centre lies in an obstacle.
    obstacle: Vec<bool>,
    /// Whether the pixel starts a new cell (differs from its left or upper neighbour).
    boundary: Vec<bool>,
    /// Whether the pixel is a channel pixel on the outline of the channel region.
    channel_edge: Vec<bool>,
}

impl SliceGrid {
    /// Evaluates `locate` and `is_obstacle` at every pixel centre, in parallel.
    fn sample(picture: &PlanPicture, slice: &Slice) -> Result<SliceGrid, RenderError> {
        let n = PANEL as usize;
        let looked_up: Vec<(Option<usize>, bool)> = (0..n * n)
            .into_par_iter()
            .map(|k| {
                let (i, j) = (k % n, k / n);
                let u = (i as f64 + 0.5) / n as f64;
                let v = 1.0 - (j as f64 + 0.5) / n as f64;
                match slice.point(u, v) {
                    Some(q) => (Some((picture.locate)(&q)), (picture.is_obstacle)(&q)),
                    None => (None, false),
                }
            })
            .collect();
        let (cells, obstacle): (Vec<_>, Vec<_>) = looked_up.into_iter().unzip();

        let cell_count = picture.hf1.len();
        if let Some(bad) = cells.iter().flatten().find(|&&c| c >= cell_count) {
            return Err(RenderError::Invalid(format!(
                "locate returned cell {bad} but only {cell_count} cells are given"
            )));
        }

        // Cells too small on screen are left without boundary lines.
        let outlined = |c: usize| {
            let side_px = PANEL as f64 * 0.5f64.powi(picture.cell_level[c] as i32);
            side_px >= MIN_OUTLINED_SIDE_PX
        };
        let at = |i: usize, j: usize| cells[j * n + i];
        // Whether the pixel `(di, dj)` away from `(i, j)` shows a channel cell
        // (pixels beyond the panel or the cube do not).
        let channel_at = |i: usize, j: usize, di: isize, dj: isize| {
            let (Some(ni), Some(nj)) = (i.checked_add_signed(di), j.checked_add_signed(dj)) else {
                return false;
            };
            ni < n && nj < n && at(ni, nj).is_some_and(|c| picture.in_channel[c])
        };
        let mut boundary = vec![false; n * n];
        let mut channel_edge = vec![false; n * n];
        for j in 0..n {
            for i in 0..n {
                let Some(c) = at(i, j) else { continue };
                if outlined(c) {
                    let left = i > 0 && at(i - 1, j).is_some_and(|l| l != c);
                    let up = j > 0 && at(i, j - 1).is_some_and(|a| a != c);
                    boundary[j * n + i] = left || up;
                }
                if picture.in_channel[c] {
                    channel_edge[j * n + i] = (1..=CHANNEL_OUTLINE_PX).any(|r| {
                        [(-r, 0), (r, 0), (0, -r), (0, r)]
                            .into_iter()
                            .any(|(di, dj)| !channel_at(i, j, di, dj))
                    });
                }
            }
        }
        Ok(SliceGrid {
            cells,
            obstacle,
            boundary,
            channel_edge,
        })
    }
}

// ---------------------------------------------------------------------------
// Drawing primitives.

/// Sets a pixel, ignoring coordinates outside the image.
fn put(img: &mut RgbImage, x: i64, y: i64, c: Colour) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// Fills the axis-aligned rectangle `[x, x + w) x [y, y + h)`.
fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: Colour) {
    for yy in y..y + h {
        for xx in x..x + w {
            put(img, xx, yy, c);
        }
    }
}

/// Width in pixels of `text` drawn at `scale`.
fn text_width(text: &str, scale: u32) -> i64 {
    text.chars().count() as i64 * 8 * scale as i64
}

/// Draws `text` with the 8x8 bitmap font, top-left at `(x, y)`; characters
/// outside ASCII are drawn as `?` (dashes as `-`).
fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, c: Colour) {
    let s = scale as i64;
    for (n, ch) in text.chars().enumerate() {
        let code = match ch {
            c if c.is_ascii() => c as usize,
            '\u{2010}'..='\u{2015}' | '\u{2212}' => '-' as usize,
            _ => '?' as usize,
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        let gx = x + n as i64 * 8 * s;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    fill_rect(img, gx + col * s, y + row as i64 * s, s, s, c);
                }
            }
        }
    }
}

/// A panel's place in the figure; maps slice coordinates to pixels and clips
/// overlays to its square.
#[derive(Clone, Copy)]
struct Panel {
    x0: u32,
    y0: u32,
}

impl Panel {
    /// The `index`-th panel from the left.
    fn nth(index: u32) -> Panel {
        Panel {
            x0: MARGIN + index * (PANEL + MARGIN),
            y0: PANEL_TOP,
        }
    }

    /// Image coordinates (continuous, pixel centres at `+0.5`) of slice point `(u, v)`.
    fn to_image(self, [u, v]: [f64; 2]) -> [f64; 2] {
        [
            self.x0 as f64 + u * PANEL as f64,
            self.y0 as f64 + (1.0 - v) * PANEL as f64,
        ]
    }

    /// Paints panel pixel `(i, j)` (from the panel's top-left).
    fn set(self, img: &mut RgbImage, i: usize, j: usize, c: Colour) {
        img.put_pixel(self.x0 + i as u32, self.y0 + j as u32, Rgb(c));
    }

    /// Paints every pixel whose centre is within `reach` of `[x, y]` and
    /// satisfies `inside(dx, dy)` (offsets from `[x, y]`), clipped to the panel.
    fn fill_where(
        self,
        img: &mut RgbImage,
        [x, y]: [f64; 2],
        reach: f64,
        c: Colour,
        inside: impl Fn(f64, f64) -> bool,
    ) {
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        let (lo_x, hi_x) = (self.x0 as f64, (self.x0 + PANEL) as f64);
        let (lo_y, hi_y) = (self.y0 as f64, (self.y0 + PANEL) as f64);
        let x_from = (x - reach).floor().max(lo_x) as i64;
        let x_to = (x + reach).ceil().min(hi_x) as i64;
        let y_from = (y - reach).floor().max(lo_y) as i64;
        let y_to = (y + reach).ceil().min(hi_y) as i64;
        for py in y_from..y_to {
            for px in x_from..x_to {
                if inside(px as f64 + 0.5 - x, py as f64 + 0.5 - y) {
                    put(img, px, py, c);
                }
            }
        }
    }

    /// A filled disk of radius `r` pixels at slice point `at`.
    fn disk(self, img: &mut RgbImage, at: [f64; 2], r: f64, c: Colour) {
        self.fill_where(img, self.to_image(at), r + 1.0, c, |dx, dy| {
            dx * dx + dy * dy <= r * r
        });
    }

    /// A segment of `width` pixels between image points `p` and `q`.
    fn stroke_px(self, img: &mut RgbImage, p: [f64; 2], q: [f64; 2], width: f64, c: Colour) {
        let half = width / 2.0;
        let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
        let len2 = ex * ex + ey * ey;
        if !len2.is_finite() {
            return;
        }
        // Cover the segment with its bounding disk around the midpoint.
        let mid = [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0];
        let reach = len2.sqrt() / 2.0 + half + 1.0;
        let (ox, oy) = (p[0] - mid[0], p[1] - mid[1]);
        self.fill_where(img, mid, reach, c, |dx, dy| {
            // Offset from p, then distance to the segment.
            let (rx, ry) = (dx - ox, dy - oy);
            let t = if len2 > 0.0 {
                ((rx * ex + ry * ey) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (fx, fy) = (rx - t * ex, ry - t * ey);
            fx * fx + fy * fy <= half * half
        });
    }

    /// A polyline of `width` pixels through slice points.
    fn polyline(self, img: &mut RgbImage, points: &[[f64; 2]], width: f64, c: Colour) {
        for pair in points.windows(2) {
            self.stroke_px(
                img,
                self.to_image(pair[0]),
                self.to_image(pair[1]),
                width,
                c,
            );
        }
        if let [only] = points {
            self.disk(img, *only, width / 2.0, c);
        }
    }

    /// An arrow from slice point `tail` along slice vector `vector`.
    fn arrow(self, img: &mut RgbImage, tail: [f64; 2], vector: [f64; 2], c: Colour) {
        let p = self.to_image(tail);
        let q = self.to_image([tail[0] + vector[0], tail[1] + vector[1]]);
        let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
        let len = ex.hypot(ey);
        if !len.is_finite() || len < 0.5 {
            self.fill_where(img, p, 2.0, c, |dx, dy| dx * dx + dy * dy <= 1.0);
            return;
        }
        self.stroke_px(img, p, q, 1.2, c);
        let head = (0.35 * len).clamp(2.0, 7.0);
        let (ux, uy) = (ex / len, ey / len);
        let (cos, sin) = (0.5f64.cos(), 0.5f64.sin());
        for side in [-1.0, 1.0] {
            let (rx, ry) = (ux * cos - side * uy * sin, side * ux * sin + uy * cos);
            let back = [q[0] - head * rx, q[1] - head * ry];
            self.stroke_px(img, q, back, 1.2, c);
        }
    }

    /// Start (green) and goal (blue) markers with a black rim.
    fn endpoints(self, img: &mut RgbImage, start: [f64; 2], goal: [f64; 2]) {
        for (at, c) in [(start, START_GREEN), (goal, GOAL_BLUE)] {
            self.disk(img, at, 7.0, BLACK);
            self.disk(img, at, 5.5, c);
        }
    }

    /// A 1-pixel black frame just outside the panel and its title above it.
    fn frame(self, img: &mut RgbImage, title: &str) {
        let (x, y, s) = (self.x0 as i64, self.y0 as i64, PANEL as i64);
        fill_rect(img, x - 1, y - 1, s + 2, 1, BLACK);
        fill_rect(img, x - 1, y + s, s + 2, 1, BLACK);
        fill_rect(img, x - 1, y - 1, 1, s + 2, BLACK);
        fill_rect(img, x + s, y - 1, 1, s + 2, BLACK);
        draw_text(img, x, TITLE_Y as i64, title, 2, TEXT);
    }

    /// The heat-map colour bar under the panel, with decade labels and a
    /// swatch for the value 0.
    fn colour_bar(self, img: &mut RgbImage) {
        let (x, y) = (self.x0 as i64, BAR_TOP as i64);
        let bar = PANEL as i64 - 64;
        for k in 0..bar {
            let t = (k as f64 + 0.5) / bar as f64;
            fill_rect(img, x + k, y, 1, BAR_HEIGHT as i64, viridis(t));
        }
        let label_y = LABEL_Y as i64;
        for decade in [-16i32, -12, -8, -4, 0] {
            let label = if decade == 0 {
                "1".to_string()
            } else {
                format!("1e{decade}")
            };
            let at = x + (bar as f64 * (decade as f64 + DECADES) / DECADES).round() as i64;
            let w = text_width(&label, 1);
            let left = (at - w / 2).clamp(x, x + bar - w);
            fill_rect(img, at.min(x + bar - 1), y + BAR_HEIGHT as i64, 1, 3, TEXT);
            draw_text(img, left, label_y, &label, 1, TEXT);
        }
        let swatch = x + bar + 24;
        fill_rect(
            img,
            swatch,
            y,
            BAR_HEIGHT as i64,
            BAR_HEIGHT as i64,
            ZERO_GREY,
        );
        draw_text(img, swatch + 2, label_y, "0", 1, TEXT);
    }
}

// ---------------------------------------------------------------------------
// The figure.

/// Checks that the picture's pieces fit together.
fn validate(picture: &PlanPicture) -> Result<(), RenderError> {
    let d = picture.dimension;
    let invalid = |msg: String| Err(RenderError::Invalid(msg));
    if !(1..=8).contains(&d) {
        return invalid(format!("dimension {d} is outside 1..=8"));
    }
    if picture.start.len() != d || picture.goal.len() != d {
        return invalid(format!(
            "start/goal have {}/{} coordinates, expected {d}",
            picture.start.len(),
            picture.goal.len()
        ));
    }
    let n = picture.hf1.len();
    for (name, len) in [
        ("cell_level", picture.cell_level.len()),
        ("hf2", picture.hf2.len()),
        ("transparency", picture.transparency.len()),
        ("in_channel", picture.in_channel.len()),
    ] {
        if len != n {
            return invalid(format!("{name} has {len} entries but hf1 has {n}"));
        }
    }
    for (name, points) in [("sample", picture.samples), ("path vertex", picture.path)] {
        if let Some(q) = points.iter().find(|q| q.len() != d) {
            return invalid(format!(
                "a {name} has {} coordinates, expected {d}",
                q.len()
            ));
        }
    }
    Ok(())
}

/// Draws the whole figure in memory.
fn draw(picture: &PlanPicture) -> Result<RgbImage, RenderError> {
    validate(picture)?;
    let slice = Slice::through(picture.start, picture.goal);
    let grid = SliceGrid::sample(picture, &slice)?;
    let mut img = RgbImage::from_pixel(WIDTH, HEIGHT, Rgb(WHITE));

    let header = format!("{} - {}", picture.title, slice.describe());
    draw_text(&mut img, MARGIN as i64, HEADER_Y as i64, &header, 2, TEXT);

    let panels = [Panel::nth(0), Panel::nth(1), Panel::nth(2)];
    let n = PANEL as usize;
    for j in 0..n {
        for i in 0..n {
            let k = j * n + i;
            let Some(c) = grid.cells[k] else { continue };
            let edge = grid.boundary[k];
            let shade = |base: Colour| if edge { mix(base, BLACK, 0.35) } else { base };

            let hf1 = if grid.channel_edge[k] {
                CHANNEL_GREEN
            } else {
                shade(heat_colour(picture.hf1[c]))
            };
            panels[0].set(&mut img, i, j, hf1);
            panels[1].set(&mut img, i, j, shade(heat_colour(picture.hf2[c])));

            let free = if picture.in_channel[c] {
                CHANNEL_SHADE
            } else {
                WHITE
            };
            let space = if grid.obstacle[k] {
                OBSTACLE_GREY
            } else if edge {
                mix(free, BLACK, 0.15)
            } else {
                free
            };
            panels[2].set(&mut img, i, j, space);
        }
    }

    let path: Vec<[f64; 2]> = picture.path.iter().map(|q| slice.project(q)).collect();
    let start = slice.project(picture.start);
    let goal = slice.project(picture.goal);

    // Panel 1: HF1, channel, path.
    panels[0].polyline(&mut img, &path, 3.0, PATH_RED);
    panels[0].endpoints(&mut img, start, goal);

    // Panel 2: HF2 and guidance arrows.
    for &(tail, vector) in picture.arrows {
        panels[1].arrow(&mut img, tail, vector, BLACK);
    }

    // Panel 3: samples and path.
    for q in picture.samples {
        panels[2].disk(&mut img, slice.project(q), 1.6, SAMPLE_DOT);
    }
    panels[2].polyline(&mut img, &path, 4.0, PATH_RED);
    panels[2].endpoints(&mut img, start, goal);

    let titles = ["HF1, channel in green", "HF2", "channel samples and path"];
    for (panel, title) in panels.iter().zip(titles) {
        panel.frame(&mut img, title);
    }
    panels[0].colour_bar(&mut img);
    panels[1].colour_bar(&mut img);
    Ok(img)
}

/// The three-panel picture as an image, for callers that add panels of their own (the
/// workspace views of [`crate::report::render_workspace`]).
pub fn plan_image(picture: &PlanPicture) -> Result<RgbImage, RenderError> {
    draw(picture)
}

/// Render the three-panel picture to `path` as PNG (write to a temp file in the same dir then rename, so nothing half-written remains on error).
///
/// The figure is 1664 x 624 pixels: three 512 x 512 panels with titles, a
/// header naming the scene and the slice, and colour bars under the heat maps.
pub fn render_plan(picture: &PlanPicture, path: &Path) -> Result<(), RenderError> {
    let img = draw(picture)?;
    let write_error = |source| RenderError::Write {
        path: path.to_path_buf(),
        source,
    };
    let file_name = path.file_name().ok_or_else(|| {
        write_error(image::ImageError::IoError(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path names no file",
        )))
    })?;
    let mut temp_name = std::ffi::OsString::from(".");
    temp_name.push(file_name);
    temp_name.push(format!(".{}.tmp", std::process::id()));
    let temp = path.with_file_name(temp_name);

    let written = img
        .save_with_format(&temp, ImageFormat::Png)
        .and_then(|()| std::fs::rename(&temp, path).map_err(image::ImageError::IoError));
    if let Err(source) = written {
        // Best effort: the temp file may not even exist.
        let _ = std::fs::remove_file(&temp);
        return Err(write_error(source));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slice_is_identity_in_2d() {
        let slice = Slice::through(&[0.1, 0.9], &[0.8, 0.2]);
        assert_eq!(slice.axes(), (0, 1));
        assert_eq!(slice.point(0.3, 0.7), Some(vec![0.3, 0.7]));
        assert_eq!(slice.project(&[0.25, 0.5]), [0.25, 0.5]);
        assert_eq!(slice.describe(), "slice x0-x1");
        assert_eq!(slice.point(1.2, 0.5), None);
    }

    #[test]
    fn slice_4d_passes_through_start_and_goal() {
        let start = [0.1, 0.2, 0.9, 0.45];
        let goal = [0.7, 0.25, 0.1, 0.5];
        let slice = Slice::through(&start, &goal);
        // Largest spreads: x2 (0.8) and x0 (0.6).
        assert_eq!(slice.axes(), (0, 2));
        assert_eq!(
            slice.describe(),
            "slice x0-x2 through start and goal, path and samples projected onto it"
        );
        for q in [&start, &goal] {
            let [u, v] = slice.project(q);
            let back = slice.point(u, v).expect("inside the cube");
            for (x, y) in back.iter().zip(q) {
                assert!((x - y).abs() < 1e-12, "{back:?} != {q:?}");
            }
        }
        assert_eq!(slice.point(-0.1, 0.5), None);
        assert_eq!(slice.point(0.5, 1.1), None);
        // At u = 1 the other axes are x1 = 0.275 and x3 = 0.525: inside.
        assert!(slice.point(1.0, 0.0).is_some());
    }

    #[test]
    fn slice_axis_ties_and_degenerate_cases() {
        // Only x3 differs: the second axis is the lowest other one.
        let slice = Slice::through(&[0.5; 5], &[0.5, 0.5, 0.5, 0.9, 0.5]);
        assert_eq!(slice.axes(), (0, 3));
        assert_eq!(slice.point(0.2, 0.6), Some(vec![0.2, 0.5, 0.5, 0.6, 0.5]));
        // Nothing differs in 8-d.
        let slice = Slice::through(&[0.3; 8], &[0.3; 8]);
        assert_eq!(slice.axes(), (0, 1));
        assert_eq!(slice.point(0.0, 1.0).map(|q| q.len()), Some(8));
        // Ties go to the lower index.
        let slice = Slice::through(&[0.0, 0.0, 0.0], &[0.5, 0.5, 0.5]);
        assert_eq!(slice.axes(), (0, 1));
        // 1-d: v is a dummy.
        let slice = Slice::through(&[0.2], &[0.8]);
        assert_eq!(slice.point(0.4, 0.9), Some(vec![0.4]));
        assert_eq!(slice.project(&[0.4]), [0.4, 0.5]);
    }

    /// A 4x4 uniform grid over the unit square with an obstacle block in
    /// cell (1, 2) and a channel along the bottom row and the left column.
    struct Scene {
        hf1: Vec<f64>,
        hf2: Vec<f64>,
        level: Vec<u8>,
        transparency: Vec<f64>,
        channel: Vec<bool>,
        samples: Vec<Vec<f64>>,
        path: Vec<Vec<f64>>,
    }

    fn grid_cell(q: &[f64]) -> usize {
        let index = |x: f64| ((x * 4.0).floor() as usize).min(3);
        let row = if q.len() > 1 { index(q[1]) } else { 0 };
        row * 4 + index(q[0])
    }

    fn obstacle(q: &[f64]) -> bool {
        grid_cell(q) == 2 * 4 + 1
    }

    fn scene() -> Scene {
        let mut hf1 = Vec::new();
        let mut hf2 = Vec::new();
        let mut channel = Vec::new();
        for row in 0..4 {
            for col in 0..4 {
                let id = row * 4 + col;
                let blocked = id == 2 * 4 + 1;
                let in_channel = row == 0 || col == 0;
                hf1.push(if blocked {
                    0.0
                } else {
                    -(10f64.powi(-3 * (row + col)))
                });
                hf2.push(match (blocked, in_channel) {
                    (true, _) => 0.0,
                    (false, true) => -1.0,
                    (false, false) => -1e-6,
                });
                channel.push(in_channel && !blocked);
            }
        }
        Scene {
            hf1,
            hf2,
            level: vec![2; 16],
            transparency: vec![0.0; 16],
            channel,
            samples: vec![vec![0.1, 0.1], vec![0.2, 0.6], vec![0.6, 0.12]],
            path: vec![vec![0.9, 0.1], vec![0.1, 0.1], vec![0.1, 0.9]],
        }
    }

    fn picture<'a>(s: &'a Scene, arrows: &'a [([f64; 2], [f64; 2])]) -> PlanPicture<'a> {
        PlanPicture {
            title: "test corridor",
            dimension: 2,
            start: &s.path[0],
            goal: &s.path[2],
            locate: &grid_cell,
            cell_level: &s.level,
            hf1: &s.hf1,
            hf2: &s.hf2,
            transparency: &s.transparency,
            in_channel: &s.channel,
            is_obstacle: &obstacle,
            samples: &s.samples,
            path: &s.path,
            arrows,
        }
    }

    /// Image pixel of slice point `(u, v)` on panel `index`.
    fn pixel(img: &image::RgbImage, index: u32, uv: [f64; 2]) -> [u8; 3] {
        let [x, y] = Panel::nth(index).to_image(uv);
        img.get_pixel(x as u32, y as u32).0
    }

    #[test]
    fn renders_a_readable_png() {
        let s = scene();
        let arrows = [([0.5, 0.5], [0.1, 0.05])];
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("plan.png");
        render_plan(&picture(&s, &arrows), &file).unwrap();

        let img = image::open(&file).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (WIDTH, HEIGHT));
        assert_eq!(img.dimensions(), (1664, 624));

        let is_red = |[r, g, b]: [u8; 3]| r > 200 && g < 60 && b < 60;
        // Midway along the first path segment, on panels 1 and 3.
        assert!(is_red(pixel(&img, 0, [0.5, 0.1])));
        assert!(is_red(pixel(&img, 2, [0.5, 0.1])));
        // Inside the obstacle cell on panel 3 (away from its boundary).
        let [r, g, b] = pixel(&img, 2, [0.4, 0.6]);
        assert!(r == g && g == b && (100..=200).contains(&r), "{r} {g} {b}");
        // The obstacle (h = 0) is dark grey on the heat maps.
        assert_eq!(pixel(&img, 0, [0.4, 0.6]), ZERO_GREY);
        assert_eq!(pixel(&img, 1, [0.4, 0.6]), ZERO_GREY);
        // The channel (bottom row and left column) is outlined in green on
        // panel 1, along its border with cell (1, 1) but not inside.
        assert_eq!(pixel(&img, 0, [0.249, 0.6]), CHANNEL_GREEN);
        assert_ne!(pixel(&img, 0, [0.2, 0.4]), CHANNEL_GREEN);
        // Start and goal markers.
        assert_eq!(pixel(&img, 2, [0.9, 0.1]), START_GREEN);
        assert_eq!(pixel(&img, 2, [0.1, 0.9]), GOAL_BLUE);
        // No temp file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn renders_one_and_eight_dimensions() {
        let level = [3u8; 8];
        let hf = [-1.0, -0.1, -1e-3, -1e-6, -1e-9, -1e-12, -1e-20, 0.0];
        let transparency = [0.0; 8];
        let channel = [true, true, false, false, false, false, false, false];
        for d in [1usize, 8] {
            let start: Vec<f64> = (0..d).map(|k| 0.1 + 0.05 * k as f64).collect();
            let goal: Vec<f64> = (0..d).map(|k| 0.9 - 0.07 * k as f64).collect();
            let locate = |q: &[f64]| ((q[0] * 8.0).floor() as usize).min(7);
            let is_obstacle = |q: &[f64]| q[0] > 0.45 && q[0] < 0.5;
            let path = vec![start.clone(), goal.clone()];
            let pic = PlanPicture {
                title: "bands",
                dimension: d,
                start: &start,
                goal: &goal,
                locate: &locate,
                cell_level: &level,
                hf1: &hf,
                hf2: &hf,
                transparency: &transparency,
                in_channel: &channel,
                is_obstacle: &is_obstacle,
                samples: &path,
                path: &path,
                arrows: &[],
            };
            let img = draw(&pic).unwrap();
            assert_eq!(img.dimensions(), (WIDTH, HEIGHT));
        }
    }

    #[test]
    fn rejects_inconsistent_inputs() {
        let s = scene();
        let mut pic = picture(&s, &[]);
        pic.hf2 = &s.hf2[..3];
        assert!(matches!(draw(&pic), Err(RenderError::Invalid(_))));
        let mut pic = picture(&s, &[]);
        pic.cell_level = &s.level[..15];
        pic.hf1 = &s.hf1[..15];
        pic.hf2 = &s.hf2[..15];
        pic.transparency = &s.transparency[..15];
        pic.in_channel = &s.channel[..15];
        // locate now returns a cell id past the end.
        assert!(matches!(draw(&pic), Err(RenderError::Invalid(_))));
    }

    #[test]
    fn unwritable_directory_is_a_write_error() {
        let s = scene();
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no such dir");
        let file = missing.join("plan.png");
        let err = render_plan(&picture(&s, &[]), &file).unwrap_err();
        assert!(matches!(err, RenderError::Write { ref path, .. } if path == &file));
        assert!(!file.exists());
        assert!(!missing.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
