//! A robot scene is checked once at load for an obstacle through its fixed base (a link the
//! planner never checks): exit 2 naming the obstacle. Touching (the table it stands on) is
//! allowed.

use std::path::Path;
use std::process::Command;

fn fixture_with(extra: &str, dir: &Path) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    let text = std::fs::read_to_string(root.join("tx90_fixture.toml")).unwrap();
    let urdf = root.join("robots/tx90.urdf");
    let text = text.replace(
        "urdf = \"robots/tx90.urdf\"",
        &format!("urdf = {:?}", urdf.to_str().unwrap()),
    );
    let path = dir.join("fixture.toml");
    std::fs::write(&path, format!("{text}\n{extra}")).unwrap();
    path
}

#[test]
fn an_obstacle_through_the_base_is_refused_at_load() {
    let dir = tempfile::tempdir().unwrap();
    // A post through the base cylinder (the sixth obstacle: index 5).
    let scene = fixture_with(
        "[[obstacle]]\nshape = \"box\"\nhalf_extents = [0.03, 0.03, 0.3]\nposition = [0.05, 0.0, 0.3]\n",
        dir.path(),
    );
    let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .args(["plan", scene.to_str().unwrap(), "-q", "--out"])
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("obstacle[5]"), "{err}");
    assert!(err.contains("base link"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!dir.path().join("out").join("plan.json").exists());
}

#[test]
fn the_table_the_base_stands_on_is_not_an_intersection() {
    let dir = tempfile::tempdir().unwrap();
    let scene = fixture_with("", dir.path());
    let loaded = hfguide::scene::Scene::load(&scene);
    assert!(loaded.is_ok(), "{:?}", loaded.err());
}
