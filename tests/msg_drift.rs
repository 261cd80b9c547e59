//! The .msg files in `msg/msg/` are the single source of truth for the wire types: every Rust
//! mirror in `ipiv::wire::msgs` must have the same fields, in the same order, with the matching
//! CDR types. serde-reflection traces what the struct really serialises.

use ipiv::wire::msgs::{CartPoleState, Command, Diagnostics, Header, RosMessage, Time};
use serde_reflection::{ContainerFormat, Format, Tracer, TracerConfig};

/// The fields of a .msg text: (name, type), comments and blank lines dropped.
fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(|l| {
            let mut parts = l.split_whitespace();
            let ty = parts.next().expect("a type").to_string();
            let name = parts
                .next()
                .unwrap_or_else(|| panic!("no field name in {l:?}"))
                .to_string();
            assert!(
                parts.next().is_none() && !l.contains('='),
                "constants/defaults not mirrored: {l:?}"
            );
            (name, ty)
        })
        .collect()
}

/// The serde format a .msg type must serialise as.
fn expected(ty: &str) -> Format {
    if let Some(inner) = ty.strip_suffix("[]") {
        return Format::Seq(Box::new(expected(inner)));
    }
    match ty {
        "bool" => Format::Bool,
        "uint8" => Format::U8,
        "uint32" => Format::U32,
        "int32" => Format::I32,
        "float64" => Format::F64,
        "string" => Format::Str,
        "std_msgs/Header" => Format::TypeName("Header".into()),
        "builtin_interfaces/Time" => Format::TypeName("Time".into()),
        other => panic!("no mapping for .msg type {other}"),
    }
}

fn check<T: RosMessage + serde::Serialize + serde::de::DeserializeOwned>(rust_name: &str) {
    let mut tracer = Tracer::new(TracerConfig::default());
    tracer.trace_simple_type::<T>().unwrap();
    let registry = tracer.registry().unwrap();
    let ContainerFormat::Struct(fields) = &registry[rust_name] else {
        panic!("{rust_name} is not a struct");
    };
    let traced: Vec<(String, Format)> = fields
        .iter()
        .map(|f| (f.name.clone(), f.value.clone()))
        .collect();
    let want: Vec<(String, Format)> = msg_fields(T::MSG_TEXT)
        .into_iter()
        .map(|(n, t)| (n, expected(&t)))
        .collect();
    assert_eq!(traced, want, "{} drifted from its .msg", T::TYPE_NAME);
}

#[test]
fn every_wire_struct_matches_its_msg_file() {
    check::<Time>("Time");
    check::<Header>("Header");
    check::<CartPoleState>("CartPoleState");
    check::<Command>("Command");
    check::<Diagnostics>("Diagnostics");
}

#[test]
fn the_interface_package_lists_every_msg_file() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/msg");
    let cmake = std::fs::read_to_string(format!("{root}/CMakeLists.txt")).unwrap();
    let mut files: Vec<String> = std::fs::read_dir(format!("{root}/msg"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".msg"))
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["CartPoleState.msg", "Command.msg", "Diagnostics.msg"]
    );
    for f in &files {
        assert!(
            cmake.contains(&format!("\"msg/{f}\"")),
            "{f} missing from CMakeLists.txt"
        );
    }
    let package = std::fs::read_to_string(format!("{root}/package.xml")).unwrap();
    assert!(
        package.contains("<name>ipiv_msgs</name>") && package.contains("rosidl_interface_packages")
    );
}
