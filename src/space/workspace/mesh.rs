//! Triangle meshes from OBJ ([`tobj`]) and STL ([`stl_io`]) files, checked before use.
//!
//! A mesh used as a solid must be a closed, consistently oriented 2-manifold: every edge
//! shared by exactly two triangles that traverse it in opposite directions. Otherwise its
//! inside is undefined, and a part could pass through it unseen. A mesh with `convex = true`
//! only contributes its convex hull, which is always a solid.

use std::collections::HashMap;
use std::path::Path;

use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::shape::{SharedShape, TriMeshFlags};

use super::Piece;

/// Vertices and triangles as read.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Vector>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Reads an OBJ or STL file (by extension), multiplying coordinates by `scale`.
pub fn load(path: &Path, scale: f64) -> Result<Mesh, String> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !path.exists() {
        return Err(format!("mesh file {} does not exist", path.display()));
    }
    let mesh = match ext.as_str() {
        "obj" => load_obj(path)?,
        "stl" => load_stl(path)?,
        other => {
            return Err(format!(
                "{}: unknown mesh format {other:?} (use .obj or .stl)",
                path.display()
            ))
        }
    };
    if mesh.triangles.is_empty() {
        return Err(format!("mesh file {} holds no triangles", path.display()));
    }
    if let Some(v) = mesh.vertices.iter().find(|v| !v.is_finite()) {
        return Err(format!(
            "mesh file {} holds a non-finite vertex {v:?}",
            path.display()
        ));
    }
    let vertices: Vec<Vector> = mesh.vertices.iter().map(|v| *v * scale).collect();
    if let Some((v, why)) = vertices.iter().find_map(|v| {
        [v.x, v.y, v.z]
            .into_iter()
            .find_map(super::shape::bad_coordinate)
            .map(|why| (v, why))
    }) {
        return Err(format!(
            "mesh file {}, scaled by {scale}, has a vertex {v:?} that {why} m",
            path.display()
        ));
    }
    Ok(Mesh {
        vertices,
        triangles: mesh.triangles,
    })
}

fn load_obj(path: &Path) -> Result<Mesh, String> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj(path, &options)
        .map_err(|e| format!("cannot read OBJ {}: {e}", path.display()))?;
    let mut mesh = Mesh::default();
    for m in models {
        let base = mesh.vertices.len() as u32;
        let p = &m.mesh.positions;
        for c in p.chunks_exact(3) {
            mesh.vertices
                .push(Vector::new(c[0] as f64, c[1] as f64, c[2] as f64));
        }
        for t in m.mesh.indices.chunks_exact(3) {
            mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    Ok(mesh)
}

fn load_stl(path: &Path) -> Result<Mesh, String> {
    let mut file = std::fs::File::open(path)
        .map_err(|e| format!("cannot open STL {}: {e}", path.display()))?;
    let stl = stl_io::read_stl(&mut file)
        .map_err(|e| format!("cannot read STL {}: {e}", path.display()))?;
    Ok(Mesh {
        vertices: stl
            .vertices
            .iter()
            .map(|v| Vector::new(v[0] as f64, v[1] as f64, v[2] as f64))
            .collect(),
        triangles: stl
            .faces
            .iter()
            .map(|f| {
                [
                    f.vertices[0] as u32,
                    f.vertices[1] as u32,
                    f.vertices[2] as u32,
                ]
            })
            .collect(),
    })
}

impl Mesh {
    /// Merges vertices at identical positions (STL and OBJ may repeat them).
    pub fn welded(&self) -> Mesh {
        let mut index: HashMap<[u64; 3], u32> = HashMap::new();
        let mut vertices = Vec::new();
        let remap: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                let key = [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
                *index.entry(key).or_insert_with(|| {
                    vertices.push(*v);
                    (vertices.len() - 1) as u32
                })
            })
            .collect();
        Mesh {
            vertices,
            triangles: self
                .triangles
                .iter()
                .map(|t| {
                    [
                        remap[t[0] as usize],
                        remap[t[1] as usize],
                        remap[t[2] as usize],
                    ]
                })
                .collect(),
        }
    }

    /// Why the mesh does not bound a solid, if it does not: an index out of range, a
    /// degenerate triangle, an open or non-manifold edge, or inconsistent orientation.
    pub fn manifold_defect(&self) -> Option<String> {
        let n = self.vertices.len() as u32;
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for (k, t) in self.triangles.iter().enumerate() {
            if let Some(&i) = t.iter().find(|&&i| i >= n) {
                return Some(format!("triangle {k} names vertex {i} of {n}"));
            }
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                return Some(format!("triangle {k} is degenerate ({t:?})"));
            }
            for e in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *directed.entry(e).or_default() += 1;
            }
        }
        let mut edges: Vec<(&(u32, u32), &u32)> = directed.iter().collect();
        edges.sort();
        for (&(a, b), &count) in edges {
            let back = directed.get(&(b, a)).copied().unwrap_or(0);
            if count > 1 {
                return Some(format!(
                    "edge {a}-{b} is used {count} times in the same direction (non-manifold or \
                     inconsistently oriented)"
                ));
            }
            if back == 0 {
                return Some(format!(
                    "edge {a}-{b} belongs to one triangle only: the mesh is open (has a hole)"
                ));
            }
        }
        None
    }
}

/// The mesh as a solid piece: its convex hull, or the closed mesh itself.
pub fn solid(mesh: &Mesh, convex: bool) -> Result<Piece, String> {
    let mesh = mesh.welded();
    if convex {
        let hull = SharedShape::convex_hull(&mesh.vertices).ok_or_else(|| {
            "its convex hull is degenerate (the mesh spans no volume)".to_string()
        })?;
        return Ok(Piece {
            pose: Pose::IDENTITY,
            shape: hull,
            closed_mesh: false,
            probe: mesh.vertices.iter().copied().sum::<Vector>() / mesh.vertices.len() as f64,
        });
    }
    if let Some(defect) = mesh.manifold_defect() {
        return Err(format!(
            "is not a closed 2-manifold, so it bounds no solid: {defect}; repair the mesh or \
             set convex = true to use its convex hull"
        ));
    }
    let probe = mesh.vertices[mesh.triangles[0][0] as usize];
    let shape = SharedShape::trimesh_with_flags(
        mesh.vertices,
        mesh.triangles,
        TriMeshFlags::ORIENTED | TriMeshFlags::HALF_EDGE_TOPOLOGY,
    )
    .map_err(|e| format!("parry rejects it: {e}"))?;
    Ok(Piece {
        pose: Pose::IDENTITY,
        shape,
        closed_mesh: true,
        probe,
    })
}
