//! The shipped examples and the header: `examples/c/servo_loop.c` compiled with `cc` and run
//! against a real `hfguide serve`, `examples/python/servo_loop.py` run with `python3`
//! (ctypes), and `include/hfguide.h` checked against the library: it compiles without a
//! warning, it declares exactly the functions the library exports, each with the
//! parameter and return types of its Rust definition.

mod common;

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use common::{lib_dir, numbers, root, unique, Children, Client, FieldReader};
use hfguide::guidance::{Device, Guide};
use hfguide::ipc::{self, servo::field_mapping, Names};

fn lib_path() -> std::path::PathBuf {
    lib_dir().join("libhfguide_capi.so")
}

/// Compiles C file `src` against the header and the shared library.
fn compile(src: &std::path::Path, out: &std::path::Path) {
    let dir = lib_dir();
    let o = Command::new("cc")
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O2",
        ])
        .arg("-I")
        .arg(root().join("include"))
        .arg(src)
        .arg("-o")
        .arg(out)
        .arg(format!("-L{}", dir.display()))
        .arg("-lhfguide_capi")
        .arg(format!("-Wl,-rpath,{}", dir.display()))
        .arg("-lm")
        .output()
        .expect("run cc");
    assert!(
        o.status.success(),
        "cc {}: {}",
        src.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn the_c_servo_loop_runs_against_a_real_serve() {
    let name = unique("cloop");
    let mut kids = Children::new();
    kids.serve("serve", "scenes/bend_corridor.toml", &name, &[]);
    // The field first, so that the 2-second loop spends its time guided.
    let probe = Client::open(&name, None, "omni").unwrap();
    common::until(Duration::from_secs(60), "the field", || {
        (probe.update() == 1).then_some(())
    });
    let exe = kids.dir.path().join("servo_loop");
    compile(&root().join("examples/c/servo_loop.c"), &exe);
    let run = kids.spawn_program("loop", &exe, &[&name, "omni", "2"], &[]);
    let out = kids.finish(run, Duration::from_secs(30));
    let summary = out.lines().find(|l| l.starts_with("summary")).expect(&out);
    let fields: Vec<&str> = summary.split_whitespace().collect();
    let get = |k: &str| -> f64 {
        let i = fields.iter().position(|f| *f == k).unwrap();
        fields[i + 1].parse().unwrap()
    };
    assert_eq!(get("ticks"), 2000.0, "{summary}");
    assert_eq!(get("generation"), 1.0, "{summary}");
    let max_force = get("max_force");
    let limit = Device::by_name("omni").unwrap().max_force;
    assert!(max_force > 0.0 && max_force <= limit + 1e-9, "{summary}");
    assert!(get("active") > 1000.0, "{summary}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("tick 1900 generation 1 rc 0")),
        "{out}"
    );
}

#[test]
fn the_python_example_runs_and_agrees_with_the_rust_guidance() {
    let name = unique("py");
    let names = Names::new(&name).unwrap();
    let mut kids = Children::new();
    kids.serve("serve", "scenes/bend_corridor.toml", &name, &[]);
    let reader = FieldReader::new(&names);
    let sample = reader.first(Duration::from_secs(60));
    let lib = lib_path();
    let run = kids.spawn_program(
        "py",
        std::path::Path::new("python3"),
        &["examples/python/servo_loop.py", &name, "omni", "0.5"],
        &[("HFGUIDE_LIB", lib.to_str().unwrap())],
    );
    let out = kids.finish(run, Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).expect(&out);
    assert_eq!(v["generation"], 1, "{v}");
    assert_eq!(v["dimension"], 2, "{v}");
    assert!(v["active"].as_u64().unwrap() > 0, "{v}");
    // The first C-space query of a fresh loop state is the Rust probe at that point.
    let view = ipc::view(&sample).unwrap();
    let meta = *sample.user_header();
    let dev = Device::by_name("omni").unwrap();
    let guide = Guide::new(dev.clone(), field_mapping(&dev, &meta, 2));
    let (q, f) = (numbers(&v["first"]["q"]), numbers(&v["first"]["force"]));
    let want = guide.probe(&view, &q, None);
    for k in 0..2 {
        assert!(
            (f[k] - want.sum[k]).abs() <= 1e-9 * (1.0 + want.sum[k].abs()),
            "{f:?} vs {:?}",
            want.sum
        );
    }
}

/// Normalises a C type: one space between tokens, `T name[N]` parameters as pointers.
fn c_type(param: &str) -> String {
    let p = param.trim();
    let array = p.ends_with(']');
    let p = p.split('[').next().unwrap().trim();
    // Drop the parameter name (the last identifier).
    let ty = match p.rfind(|c: char| !(c.is_alphanumeric() || c == '_')) {
        Some(i) if p != "void" => &p[..=i],
        _ => p,
    };
    let mut t = ty
        .replace('*', " * ")
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    if array {
        t.push_str(" *");
    }
    t
}

/// The C type of a Rust FFI type.
fn rust_to_c(t: &str) -> String {
    let t = t.trim();
    if let Some(rest) = t.strip_prefix("*const ") {
        return format!("const {} *", rust_to_c(rest));
    }
    if let Some(rest) = t.strip_prefix("*mut ") {
        return format!("{} *", rust_to_c(rest));
    }
    match t {
        "f64" => "double",
        "usize" => "size_t",
        "u64" => "uint64_t",
        "c_int" => "int",
        "c_char" => "char",
        "hfg_client" => "hfg_client",
        "" | "()" => "void",
        other => panic!("no C type for Rust type {other}"),
    }
    .to_string()
}

/// Name → (return type, parameter types) of the header's prototypes.
fn header_functions(text: &str) -> BTreeMap<String, (String, Vec<String>)> {
    let no_comments = {
        let mut s = String::new();
        let mut rest = text;
        while let Some(i) = rest.find("/*") {
            s.push_str(&rest[..i]);
            rest = &rest[i + rest[i..].find("*/").unwrap() + 2..];
        }
        s.push_str(rest);
        s
    };
    let mut out = BTreeMap::new();
    for decl in no_comments.split(';') {
        let decl = decl.split_whitespace().collect::<Vec<_>>().join(" ");
        let Some(open) = decl.find("hfg_").filter(|_| decl.contains('(')) else {
            continue;
        };
        if decl.contains("typedef") || decl.starts_with('#') {
            continue;
        }
        let start = decl[..open].rfind(['}', '{']).map_or(0, |i| i + 1);
        let decl = decl[start..].trim();
        let paren = decl.find('(').unwrap();
        let head = &decl[..paren];
        let name_at = head.rfind("hfg_").unwrap();
        let name = head[name_at..].trim().to_string();
        let ret = c_type(&format!("{} x", head[..name_at].trim()));
        let args = &decl[paren + 1..decl.rfind(')').unwrap()];
        let params = if args.trim() == "void" {
            vec![]
        } else {
            args.split(',').map(c_type).collect()
        };
        out.insert(name, (ret, params));
    }
    out
}

/// Name → (return type, parameter types) of the library's `extern "C"` functions.
fn rust_functions(text: &str) -> BTreeMap<String, (String, Vec<String>)> {
    let mut out = BTreeMap::new();
    for chunk in text.split("#[no_mangle]").skip(1) {
        let sig = &chunk[..chunk.find('{').unwrap()];
        let sig = sig.split_whitespace().collect::<Vec<_>>().join(" ");
        let fn_at = sig.find("fn ").unwrap() + 3;
        let paren = sig.find('(').unwrap();
        let name = sig[fn_at..paren].trim().to_string();
        let close = sig.rfind(')').unwrap();
        let params = sig[paren + 1..close]
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| rust_to_c(p.split_once(':').unwrap().1))
            .collect();
        let ret = rust_to_c(sig[close + 1..].trim().trim_start_matches("->"));
        out.insert(name, (ret, params));
    }
    out
}

#[test]
fn the_header_declares_exactly_the_exported_functions_with_their_types() {
    let header = std::fs::read_to_string(root().join("include/hfguide.h")).unwrap();
    let rust = std::fs::read_to_string(root().join("capi/src/lib.rs")).unwrap();
    let declared = header_functions(&header);
    let defined = rust_functions(&rust);
    assert_eq!(
        declared, defined,
        "include/hfguide.h and capi/src/lib.rs disagree"
    );
    for f in [
        "hfg_open",
        "hfg_update",
        "hfg_dimension",
        "hfg_cspace_force",
        "hfg_device_force",
        "hfg_close",
        "hfg_version",
    ] {
        assert!(declared.contains_key(f), "{f} missing");
    }
    // The shared library exports each of them.
    let nm = Command::new("nm")
        .args(["-D", "--defined-only"])
        .arg(lib_path())
        .output()
        .expect("run nm");
    let symbols = String::from_utf8_lossy(&nm.stdout);
    let exported: Vec<&str> = symbols
        .lines()
        .filter_map(|l| l.split_whitespace().last())
        .filter(|s| s.starts_with("hfg_"))
        .collect();
    let mut want: Vec<&str> = declared.keys().map(|s| s.as_str()).collect();
    let mut got = exported.clone();
    want.sort();
    got.sort();
    assert_eq!(got, want);
    // The header compiles on its own as C99 without a warning.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("h.c");
    std::fs::write(
        &src,
        "#include \"hfguide.h\"\nint main(void) { return hfg_version() == 0; }\n",
    )
    .unwrap();
    compile(&src, &dir.path().join("h"));
}

/// The header's `HFG_*` constants have the library's values, and the header names every
/// one of them.
#[test]
fn the_headers_constants_are_the_librarys() {
    let header = std::fs::read_to_string(root().join("include/hfguide.h")).unwrap();
    let mut declared = BTreeMap::new();
    for line in header.lines() {
        let Some(rest) = line.trim().strip_prefix("#define HFG_") else {
            continue;
        };
        let mut words = rest.split_whitespace();
        let name = format!("HFG_{}", words.next().unwrap());
        let value: i32 = words
            .next()
            .unwrap()
            .trim_matches(|c| c == '(' || c == ')')
            .parse()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        declared.insert(name, value);
    }
    let library: BTreeMap<String, i32> = [
        ("HFG_OK", hfguide_capi::HFG_OK),
        ("HFG_IDLE", hfguide_capi::HFG_IDLE),
        ("HFG_ENULL", hfguide_capi::HFG_ENULL),
        ("HFG_EDIM", hfguide_capi::HFG_EDIM),
        ("HFG_ENONFINITE", hfguide_capi::HFG_ENONFINITE),
        ("HFG_ECLIENT", hfguide_capi::HFG_ECLIENT),
        ("HFG_EALIGN", hfguide_capi::HFG_EALIGN),
        ("HFG_ERANGE", hfguide_capi::HFG_ERANGE),
        ("HFG_EINTERNAL", hfguide_capi::HFG_EINTERNAL),
        ("HFG_FIELD_NONE", hfguide_capi::HFG_FIELD_NONE),
        ("HFG_FIELD_LIVE", hfguide_capi::HFG_FIELD_LIVE),
        ("HFG_FIELD_STALE", hfguide_capi::HFG_FIELD_STALE),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    assert_eq!(declared, library);
    // Every `pub const HFG_` of the library is in the list above.
    let rust = std::fs::read_to_string(root().join("capi/src/lib.rs")).unwrap();
    let consts = rust.matches("pub const HFG_").count();
    assert_eq!(
        consts,
        library.len(),
        "a constant of capi/src/lib.rs is not checked"
    );
}
