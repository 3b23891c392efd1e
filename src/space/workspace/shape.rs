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

/// Shape kinds understood.
pub const SHAPES: &[&str] = &["box", "sphere", "cylinder", "capsule", "convex", "mesh"];

/// A bad shape table: the key (relative to the table) and what is wrong.
pub type ShapeError = (String, String);

fn positive(key: &str, v: Option<f64>) -> Result<f64, ShapeError> {
    match v {
        None => Err((key.into(), "is missing".into())),
        Some(x) if x.is_finite() && x > 0.0 => Ok(x),
        Some(x) => Err((key.into(), format!("= {x} must be a positive length (m)"))),
    }
}

/// Three finite numbers.
pub fn vec3(key: &str, v: &[f64]) -> Result<Vector, ShapeError> {
    if v.len() != 3 {
        return Err((key.into(), format!("has {} values, expected 3", v.len())));
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err((key.into(), format!("holds a non-finite value {x}")));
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
}
