//! Bad input to the 6-dof scene kinds: each a clear error naming the file, the field and
//! the value, exit code 2, and nothing written.

use std::path::Path;
use std::process::Command;

/// A valid rigid scene, edited by each test into a bad one.
const RIGID: &str = include_str!("scenes/sphere_over_plate.toml");

const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
f 1 4 3\nf 1 3 2\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";

fn run(dir: &Path, scene: &str, extra: &[(&str, &str)]) -> (i32, String) {
    std::fs::write(dir.join("s.toml"), scene).unwrap();
    for (name, text) in extra {
        std::fs::write(dir.join(name), text).unwrap();
    }
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .arg("plan")
        .arg(dir.join("s.toml"))
        .arg("--out")
        .arg(&out)
        .arg("-q")
        .output()
        .unwrap();
    assert!(!out.exists(), "something was written");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn expect(scene: &str, extra: &[(&str, &str)], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let (code, err) = run(dir.path(), scene, extra);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("s.toml"), "no file name: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} missing from: {err}");
    }
}

fn with_obstacle(extra: &str) -> String {
    format!("{RIGID}[[obstacle]]\n{extra}\n")
}

/// A key another shape uses would be ignored: refused, naming the key and the shape.
#[test]
fn a_key_of_another_shape_is_refused() {
    for (table, key) in [
        (
            "shape = \"box\"\nhalf_extents = [0.1, 0.1, 0.1]\nradius = 0.01",
            "radius",
        ),
        (
            "shape = \"box\"\nhalf_extents = [0.1, 0.1, 0.1]\nscale = -3.0",
            "scale",
        ),
        (
            "shape = \"sphere\"\nradius = 0.1\nhalf_extents = [5.0, 5.0, 5.0]",
            "half_extents",
        ),
        (
            "shape = \"capsule\"\nradius = 0.1\nhalf_length = 0.1\npoints = [[0.0, 0.0, 0.0]]",
            "points",
        ),
        (
            "shape = \"convex\"\npoints = [[0,0,0],[1,0,0],[0,1,0],[0,0,1]]\nfile = \"x.obj\"",
            "file",
        ),
    ] {
        expect(
            &with_obstacle(&format!("{table}\nposition = [0.5, 0.5, -2.0]")),
            &[],
            &[&format!("obstacle[1].{key}"), "does not apply"],
        );
    }
}

/// Coplanar points make a flat hull, not a solid.
#[test]
fn coplanar_convex_points_are_refused() {
    expect(
        &with_obstacle(
            "shape = \"convex\"\npoints = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], \
             [1.0, 1.0, 0.0]]\nposition = [0.5, 0.5, -2.0]",
        ),
        &[],
        &["obstacle[1].points", "one plane"],
    );
}

#[test]
fn missing_mesh() {
    expect(
        &with_obstacle("shape = \"mesh\"\nfile = \"nowhere.stl\""),
        &[],
        &["obstacle[1].file", "nowhere.stl", "does not exist"],
    );
}

#[test]
fn empty_mesh() {
    expect(
        &with_obstacle("shape = \"mesh\"\nfile = \"empty.obj\""),
        &[("empty.obj", "# nothing\n")],
        &["obstacle[1].file", "empty.obj"],
    );
}

#[test]
fn open_mesh_is_not_a_solid() {
    // The cube without its top two triangles.
    let open = CUBE_OBJ.replace("f 5 6 7\nf 5 7 8\n", "");
    expect(
        &with_obstacle("shape = \"mesh\"\nfile = \"open.obj\"\nposition = [0.5, 0.5, 0.5]"),
        &[("open.obj", &open)],
        &[
            "obstacle[1].file",
            "open.obj",
            "not a closed 2-manifold",
            "convex = true",
        ],
    );
}

#[test]
fn closed_mesh_is_a_solid_and_convex_hull_of_an_open_one_works() {
    // A closed 0.04 m cube (scaled OBJ) holds the start inside it: a collision.
    let scene = with_obstacle(
        "shape = \"mesh\"\nfile = \"cube.obj\"\nscale = 0.04\nposition = [-0.02, -0.02, 0.13]",
    );
    expect(&scene, &[("cube.obj", CUBE_OBJ)], &["start", "obstacle[1]"]);
    // The same cube, far away, as the convex hull of an open mesh: loads and plans.
    let open = CUBE_OBJ.replace("f 5 6 7\nf 5 7 8\n", "");
    let scene = with_obstacle(
        "shape = \"mesh\"\nfile = \"open.obj\"\nconvex = true\nscale = 0.01\nposition = [0.5, 0.5, 0.5]",
    );
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("s.toml"), &scene).unwrap();
    std::fs::write(dir.path().join("open.obj"), &open).unwrap();
    let s = hfguide::scene::Scene::load(&dir.path().join("s.toml")).unwrap();
    assert_eq!(s.dimension, 5);
}

#[test]
fn stl_mesh_loads() {
    // An ASCII STL tetrahedron, outward normals.
    let stl = "solid t\n\
facet normal 0 0 -1\nouter loop\nvertex 0 0 0\nvertex 0 1 0\nvertex 1 0 0\nendloop\nendfacet\n\
facet normal 0 -1 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 0 1\nendloop\nendfacet\n\
facet normal -1 0 0\nouter loop\nvertex 0 0 0\nvertex 0 0 1\nvertex 0 1 0\nendloop\nendfacet\n\
facet normal 1 1 1\nouter loop\nvertex 1 0 0\nvertex 0 1 0\nvertex 0 0 1\nendloop\nendfacet\n\
endsolid t\n";
    let dir = tempfile::tempdir().unwrap();
    let scene = with_obstacle(
        "shape = \"mesh\"\nfile = \"t.stl\"\nscale = 0.1\nposition = [-0.02, -0.02, 0.13]",
    );
    std::fs::write(dir.path().join("s.toml"), &scene).unwrap();
    std::fs::write(dir.path().join("t.stl"), stl).unwrap();
    let s = hfguide::scene::Scene::load(&dir.path().join("s.toml"));
    // The start (0, 0, 0.15) lies inside the tetrahedron (x + y + z <= 0.1 from its corner
    // at (-0.02, -0.02, 0.13)): a collision found by the containment test, not the surface.
    let err = s.unwrap_err().to_string();
    assert!(
        err.contains("start") && err.contains("obstacle[1]"),
        "{err}"
    );
}

#[test]
fn position_box_must_contain_start() {
    expect(
        &RIGID.replace(
            "start = { position = [0.0, 0.0, 0.15] }",
            "start = { position = [0.0, 0.0, 0.35] }",
        ),
        &[],
        &["start.position", "z_m = 0.35", "position_max"],
    );
}

#[test]
fn goal_angle_outside_its_range() {
    expect(
        &RIGID.replace(
            "goal = { position = [0.05, 0.0, 0.15] }",
            "goal = { position = [0.05, 0.0, 0.15], rpy_deg = [30.0, 0.0, 0.0] }",
        ),
        &[],
        &["goal.rpy_deg", "roll_deg", "30"],
    );
}

#[test]
fn start_in_collision() {
    expect(
        &RIGID.replace(
            "start = { position = [0.0, 0.0, 0.15] }",
            "start = { position = [0.0, 0.0, 0.005] }",
        ),
        &[],
        &["start", "collides with obstacle[0]"],
    );
}

fn robot(extra: &str) -> String {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/robots/tx90.urdf");
    format!(
        "kind = \"robot\"\nurdf = {:?}\nstart_deg = [0.0, 0.0, 90.0, 0.0, 45.0, 0.0]\n{extra}\n",
        urdf.display().to_string()
    )
}

#[test]
fn urdf_that_does_not_load() {
    expect(
        "kind = \"robot\"\nurdf = \"bad.urdf\"\nstart_deg = [0.0]\ngoal_deg = [0.0]\n",
        &[("bad.urdf", "<robot name=\"x\"><link name=\"a\"></robot")],
        &["urdf", "bad.urdf", "does not load"],
    );
    expect(
        "kind = \"robot\"\nurdf = \"missing.urdf\"\nstart_deg = [0.0]\ngoal_deg = [0.0]\n",
        &[],
        &["urdf", "missing.urdf", "does not exist"],
    );
}

#[test]
fn joint_value_outside_its_limits() {
    expect(
        &robot("goal_deg = [0.0, 0.0, 150.0, 0.0, 45.0, 0.0]"),
        &[],
        &["goal_deg[2]", "150", "joint_3", "[-145.0, 145.0]"],
    );
}

#[test]
fn robot_start_in_collision() {
    expect(
        &robot(
            "goal_deg = [0.0, 0.0, 90.0, 0.0, 0.0, 0.0]\n[[obstacle]]\nshape = \"sphere\"\nradius = 0.1\nposition = [0.05, 0.05, 0.9]",
        ),
        &[],
        &["start_deg", "collides with obstacle[0]"],
    );
}

#[test]
fn unreachable_tool_goal() {
    expect(
        &robot("goal_tool = { position = [3.0, 0.0, 0.5] }"),
        &[],
        &["goal_tool", "inverse-kinematics"],
    );
}

#[test]
fn absurd_or_non_finite_geometry() {
    // Beyond about 1e154 m squared distances overflow and parry's penetration query fails.
    expect(
        &with_obstacle("shape = \"box\"\nhalf_extents = [0.1, 1e300, 0.1]"),
        &[],
        &["obstacle[1].half_extents", "1e300", "beyond"],
    );
    expect(
        &with_obstacle("shape = \"sphere\"\nradius = 1e300"),
        &[],
        &["obstacle[1].radius", "1e300", "at most"],
    );
    expect(
        &with_obstacle("shape = \"sphere\"\nradius = 0.1\nposition = [0.0, -1e200, 0.0]"),
        &[],
        &["obstacle[1].position", "-1e200"],
    );
    expect(
        &with_obstacle("shape = \"mesh\"\nfile = \"cube.obj\"\nscale = 1e300"),
        &[("cube.obj", CUBE_OBJ)],
        &["obstacle[1].file", "cube.obj", "scaled by"],
    );
}

/// The TX-90's URDF with `from` replaced by `to` (exactly once), written as `tx90.urdf`.
fn tx90_with(from: &str, to: &str) -> (String, String) {
    let urdf = include_str!("../scenes/robots/tx90.urdf");
    assert_eq!(urdf.matches(from).count(), 1, "{from:?} must occur once");
    (
        "kind = \"robot\"\nurdf = \"tx90.urdf\"\nstart_deg = [0.0, 0.0, 90.0, 0.0, 45.0, 0.0]\n\
         goal_deg = [0.0, 0.0, 90.0, 0.0, 0.0, 0.0]\n"
            .to_string(),
        urdf.replacen(from, to, 1),
    )
}

#[test]
fn urdf_with_non_finite_or_absurd_numbers() {
    // A NaN origin would make every pose NaN and every collision query "free": a plan of
    // garbage.
    for (from, to, needles) in [
        (
            "<origin xyz=\"0 0 0.478\"",
            "<origin xyz=\"0 0 nan\"",
            &["urdf", "tx90.urdf", "joint_1", "origin xyz", "non-finite"][..],
        ),
        (
            "<origin xyz=\"0 0 0.478\" rpy=\"0 0 0\"",
            "<origin xyz=\"0 0 0.478\" rpy=\"0 inf 0\"",
            &["joint_1", "origin rpy", "non-finite"][..],
        ),
        (
            "<origin xyz=\"0 0 0.478\"",
            "<origin xyz=\"0 0 1e300\"",
            &["joint_1", "origin xyz", "beyond"][..],
        ),
        (
            "radius=\"0.12\" length=\"0.30\"",
            "radius=\"1e300\" length=\"0.30\"",
            &["link \"base_link\"", "radius", "at most"][..],
        ),
    ] {
        let (scene, urdf) = tx90_with(from, to);
        expect(&scene, &[("tx90.urdf", &urdf)], needles);
    }
}
