//! Shape tables of the scene files: primitives and meshes, each with a pose.
//!
//! ```toml
//! [[obstacle]]
//! shape = "box"            # box | sphere | cylinder | capsule | convex | mesh
//! half_extents = [0.1, 0.1, 0.005]   # box
//! # radius = 0.01, half_length = 0.02 # sphere (radius); cylinder, capsule: axis = local z
//! # points = [[x, y, z], ...]         # convex: the convex hull of the points
//! # file = "meshes/part.stl"          # mesh: OBJ or STL, relative to the scene file
//! # scale = 0.001                     # mesh: multiply coordinates (e.g. mm to m)
//! # convex = true                     # mesh: use its convex hull
//! position = [0.0, 0.0, 0.0]          # metres, in the owner's frame
//! rpy_deg = [0.0, 0.0, 0.0]           # roll, pitch, yaw (R = Rz Ry Rx), degrees
//! ```

use std::path::Path;

use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::shape::SharedShape;
use serde::Deserialize;

use super::{mesh, rotation_rpy, Piece};

/// One shape table of a scene file (every key optional; which are needed depends on `shape`).
#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
pub struct ShapeKeys {
    /// box, sphere, cylinder, capsule, convex or mesh.
    pub shape: String,
    /// Box half extents (m).
    pub half_extents: Option<Vec<f64>>,
    /// Sphere, cylinder, capsule radius (m).
    pub radius: Option<f64>,
    /// Cylinder and capsule half length along local z (m; a capsule's excludes its caps).
    pub half_length: Option<f64>,
    /// Convex hull points (m).
    pub points: Option<Vec<Vec<f64>>>,
    /// Mesh file, OBJ or STL, relative to the scene file.
    pub file: Option<String>,
    /// Mesh scale factor.
    pub scale: Option<f64>,
    /// Use the mesh's convex hull instead of the mesh.
    pub convex: Option<bool>,
    /// Position (m) in the owner's frame.
    pub position: Option<Vec<f64>>,
    /// Orientation: roll, pitch, yaw in degrees.
    pub rpy_deg: Option<Vec<f64>>,
}

/// A convex hull whose volume is below this fraction of the cube of its points' extent is
/// flat (its points are coplanar up to round-off).
const FLAT_HULL: f64 = 1e-9;

/// Shape kinds understood.
pub const SHAPES: &[&str] = &["box", "sphere", "cylinder", "capsule", "convex", "mesh"];

/// A bad shape table: the key (relative to the table) and what is wrong.
pub type ShapeError = (String, String);

/// The largest magnitude of a length or coordinate in a scene's geometry (m, and degrees
/// for angles): far beyond any workspace, and far below where the collision queries'
/// squared distances overflow (beyond about 1e154 they do, and parry's penetration
/// queries then fail).
pub const MAX_MAGNITUDE: f64 = 1e6;

/// Why `x` is not a coordinate of a scene's geometry, if it is not: non-finite, or beyond
/// ±[`MAX_MAGNITUDE`].
pub fn bad_coordinate(x: f64) -> Option<String> {
    if !x.is_finite() {
        Some(format!("holds a non-finite value {x}"))
    } else if x.abs() > MAX_MAGNITUDE {
        Some(format!("holds {x:e}, beyond ±{MAX_MAGNITUDE:e}"))
    } else {
        None
    }
}

/// Why `x` is not a length of a scene's geometry, if it is not: positive, finite and at
/// most [`MAX_MAGNITUDE`] are.
pub fn bad_length(x: f64) -> Option<String> {
    if x.is_finite() && x > 0.0 && x <= MAX_MAGNITUDE {
        None
    } else if x > MAX_MAGNITUDE {
        Some(format!(
            "= {x:e} must be a positive length (m) of at most {MAX_MAGNITUDE:e}"
        ))
    } else {
        Some(format!("= {x} must be a positive length (m)"))
    }
}

fn positive(key: &str, v: Option<f64>) -> Result<f64, ShapeError> {
    match v {
        None => Err((key.into(), "is missing".into())),
        Some(x) => match bad_length(x) {
            None => Ok(x),
            Some(why) => Err((key.into(), why)),
        },
    }
}

/// Three finite numbers, none beyond ±[`MAX_MAGNITUDE`].
pub fn vec3(key: &str, v: &[f64]) -> Result<Vector, ShapeError> {
    if v.len() != 3 {
        return Err((key.into(), format!("has {} values, expected 3", v.len())));
    }
    if let Some(why) = v.iter().find_map(|&x| bad_coordinate(x)) {
        return Err((key.into(), why));
    }
    Ok(Vector::new(v[0], v[1], v[2]))
}

/// The pose given by `position` and `rpy_deg` (either may be absent).
pub fn pose_of(position: Option<&[f64]>, rpy_deg: Option<&[f64]>) -> Result<Pose, ShapeError> {
    let t = match position {
        Some(p) => vec3("position", p)?,
        None => Vector::ZERO,
    };
    let r = match rpy_deg {
        Some(r) => {
            let v = vec3("rpy_deg", r)?;
            rotation_rpy(v.x.to_radians(), v.y.to_radians(), v.z.to_radians())
        }
        None => parry3d_f64::math::Rotation::IDENTITY,
    };
    Ok(Pose::from_parts(t, r))
}

/// Parry's cylinders and capsules stand on local y; ours on z.
pub fn y_to_z() -> Pose {
    Pose::from_rotation(parry3d_f64::math::Rotation::from_rotation_x(
        std::f64::consts::FRAC_PI_2,
    ))
}

impl ShapeKeys {
    /// Builds the piece; mesh files are resolved against `base`.
    pub fn build(&self, base: &Path) -> Result<Piece, ShapeError> {
        self.check_keys()?;
        let pose = pose_of(self.position.as_deref(), self.rpy_deg.as_deref())?;
        let primitive = |shape: SharedShape, local: Pose| Piece {
            pose: pose * local,
            shape,
            closed_mesh: false,
            probe: Vector::ZERO,
        };
        match self.shape.as_str() {
            "box" => {
                let h = vec3(
                    "half_extents",
                    self.half_extents
                        .as_deref()
                        .ok_or(("half_extents".to_string(), "is missing".to_string()))?,
                )?;
                if h.min_element() <= 0.0 {
                    return Err((
                        "half_extents".into(),
                        format!("= [{}, {}, {}] must be positive (m)", h.x, h.y, h.z),
                    ));
                }
                Ok(primitive(
                    SharedShape::cuboid(h.x, h.y, h.z),
                    Pose::IDENTITY,
                ))
            }
            "sphere" => Ok(primitive(
                SharedShape::ball(positive("radius", self.radius)?),
                Pose::IDENTITY,
            )),
            "cylinder" => Ok(primitive(
                SharedShape::cylinder(
                    positive("half_length", self.half_length)?,
                    positive("radius", self.radius)?,
                ),
                y_to_z(),
            )),
            "capsule" => Ok(primitive(
                SharedShape::capsule_z(
                    positive("half_length", self.half_length)?,
                    positive("radius", self.radius)?,
                ),
                Pose::IDENTITY,
            )),
            "convex" => {
                let pts = self
                    .points
                    .as_ref()
                    .ok_or(("points".to_string(), "is missing".to_string()))?;
                let pts: Vec<Vector> = pts
                    .iter()
                    .enumerate()
                    .map(|(k, p)| vec3(&format!("points[{k}]"), p))
                    .collect::<Result<_, _>>()?;
                let hull = SharedShape::convex_hull(&pts).ok_or((
                    "points".to_string(),
                    format!(
                        "({} points) span no volume: their convex hull is degenerate",
                        pts.len()
                    ),
                ))?;
                // A hull of coplanar points is a flat polygon, not a solid.
                let (lo, hi) = pts.iter().fold(
                    (
                        Vector::splat(f64::INFINITY),
                        Vector::splat(f64::NEG_INFINITY),
                    ),
                    |(lo, hi), p| (lo.min(*p), hi.max(*p)),
                );
                let size = (hi - lo).length();
                let volume = hull.mass_properties(1.0).mass();
                if !(volume > FLAT_HULL * size * size * size) {
                    return Err((
                        "points".to_string(),
                        format!(
                            "({} points) span no volume: they lie in one plane (hull \
                             volume {volume:e} m^3)",
                            pts.len()
                        ),
                    ));
                }
                let mut piece = primitive(hull, Pose::IDENTITY);
                piece.probe = pts.iter().copied().sum::<Vector>() / pts.len() as f64;
                Ok(piece)
            }
            "mesh" => {
                let file = self
                    .file
                    .as_ref()
                    .ok_or(("file".to_string(), "is missing".to_string()))?;
                let scale = match self.scale {
                    None => 1.0,
                    Some(s) if s.is_finite() && s > 0.0 => s,
                    Some(s) => return Err(("scale".into(), format!("= {s} must be positive"))),
                };
                // The scaled vertices are checked against MAX_MAGNITUDE by `mesh::load`.
                let path = base.join(file);
                let m = mesh::load(&path, scale)
                    .map_err(|e| ("file".to_string(), format!("= {file:?}: {e}")))?;
                let mut piece = mesh::solid(&m, self.convex.unwrap_or(false))
                    .map_err(|e| ("file".to_string(), format!("= {file:?}: {e}")))?;
                piece.pose = pose;
                Ok(piece)
            }
            other => Err((
                "shape".into(),
                format!(
                    "= {other:?} is not a known shape (known: {})",
                    SHAPES.join(", ")
                ),
            )),
        }
    }

    /// Refuses a key that the shape does not use (it would be silently ignored: a
    /// `radius` on a box, `half_extents` on a sphere).
    fn check_keys(&self) -> Result<(), ShapeError> {
        let uses: &[&str] = match self.shape.as_str() {
            "box" => &["half_extents"],
            "sphere" => &["radius"],
            "cylinder" | "capsule" => &["radius", "half_length"],
            "convex" => &["points"],
            "mesh" => &["file", "scale", "convex"],
            // The unknown shape is reported by `build`.
            _ => return Ok(()),
        };
        let given = [
            ("half_extents", self.half_extents.is_some()),
            ("radius", self.radius.is_some()),
            ("half_length", self.half_length.is_some()),
            ("points", self.points.is_some()),
            ("file", self.file.is_some()),
            ("scale", self.scale.is_some()),
            ("convex", self.convex.is_some()),
        ];
        match given.iter().find(|(k, set)| *set && !uses.contains(k)) {
            Some((key, _)) => Err((
                key.to_string(),
                format!(
                    "does not apply to shape = {:?} (its keys: {}, position, rpy_deg)",
                    self.shape,
                    uses.join(", ")
                ),
            )),
            None => Ok(()),
        }
    }
}
