//! `pam-station tk3` against the contract: every vector of `../shared/protocol/tk3-vectors.json`
//! (LAAS's own codec's bytes) through the binary, stdout exactly the hex, exit 0.

use std::process::{Command, Output};

fn tk3(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .arg("tk3")
        .args(args)
        .output()
        .expect("run pam-station")
}

fn vectors() -> Vec<serde_json::Value> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/protocol/tk3-vectors.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (shared/ beside the checkout)", path.display()));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["vectors"].as_array().unwrap().clone()
}

/// A JSON number as the command line takes it: null is NaN, a float prints so that it reads
/// back to the same f64 (a negative zero as `-0.0`).
fn arg(x: &serde_json::Value) -> String {
    if x.is_null() {
        "nan".into()
    } else if let Some(i) = x.as_i64().filter(|_| !x.is_f64()) {
        i.to_string()
    } else {
        format!("{:?}", x.as_f64().unwrap())
    }
}

/// The command-line values of an `encode` vector.
fn values(v: &serde_json::Value) -> Vec<String> {
    let list = |k: &str| -> Vec<String> { v[k].as_array().unwrap().iter().map(arg).collect() };
    match v["message"].as_str().unwrap() {
        "w" => list("velocity_hz"),
        "q" => list("throttle"),
        "g" | "x" => v.get("motor").map(arg).into_iter().collect(),
        "~" => vec![arg(&v["frequency_hz"])],
        "?" => vec![],
        _ => vec![arg(&v["period_us"])],
    }
}

#[test]
fn every_vector_through_the_binary() {
    for v in vectors() {
        let name = v["name"].as_str().unwrap();
        let bytes = v["bytes"].as_str().unwrap();
        let o = match v["kind"].as_str().unwrap() {
            "encode" => {
                let vals = values(&v);
                let mut args = vec!["encode", "--", v["message"].as_str().unwrap()];
                args.extend(vals.iter().map(String::as_str));
                tk3(&args)
            }
            _ => tk3(&["decode", bytes]),
        };
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "{name}: {err}");
        let out = String::from_utf8(o.stdout).unwrap();
        let want = match v["kind"].as_str().unwrap() {
            "encode" => format!("{bytes}\n"),
            _ => v["messages"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| format!("{}\n", m.as_str().unwrap()))
                .collect(),
        };
        assert_eq!(out, want, "{name}: {err}");
    }
}

#[test]
fn negative_values_with_and_without_the_separator() {
    for args in [
        &["encode", "--", "w", "60", "-75.5", "0", "100"][..],
        &["encode", "w", "60", "-75.5", "0", "100"][..],
    ] {
        let o = tk3(args);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(
            String::from_utf8(o.stdout).unwrap(),
            "5e77208de6227fff138824\n"
        );
    }
}

#[test]
fn texts_and_counters_go_to_stderr_and_an_empty_frame_prints_nothing() {
    let o = tk3(&["decode", "5e245e4e68656c6c6f24"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(o.stdout.is_empty(), "{:?}", o.stdout);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("info: hello"), "{e}");
    assert!(e.contains("1 empty"), "{e}");
}

#[test]
fn bad_input_exits_2_naming_it() {
    for (args, what) in [
        (&["encode", "z"][..], "TYPE"),
        (&["encode", "w", "fast"][..], "fast"),
        (&["encode", "i"][..], "i takes 1"),
        (&["decode", "5e4"][..], "odd"),
        (&["decode", "zz"][..], "hexadecimal"),
    ] {
        let o = tk3(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(what) && e.lines().count() == 1, "{args:?}: {e}");
    }
}
