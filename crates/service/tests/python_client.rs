//! The stdlib-only Python client (`examples/python/colmin_client.py`) against the service:
//! run with `python3` when there is one (SKIPPED otherwise), its grammar checked against
//! Python 3.7 where the interpreter can.

mod common;

use colmin_service::{negotiate, ServiceContext};
use std::io::Write;
use std::process::{Command, Stdio};

const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/python/colmin_client.py");
const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/python/crossing.json");

fn python() -> Option<String> {
    let ok = Command::new("python3").arg("--version").output().is_ok_and(|o| o.status.success());
    ok.then(|| "python3".to_string())
}

fn run(py: &str, args: &[&str], stdin: Option<&str>) -> (i32, String, String) {
    let mut child = Command::new(py)
        .arg(CLIENT)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    if let Some(mut input) = child.stdin.take() {
        input.write_all(stdin.unwrap_or("").as_bytes()).expect("stdin");
    }
    let out = child.wait_with_output().expect("python3 ends");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn the_python_client_gets_the_libraries_answer_and_the_field_of_a_refusal() {
    let Some(py) = python() else {
        println!("SKIPPED: no python3 on PATH");
        return;
    };
    // The client's grammar is Python 3.7's (ast's feature_version exists from Python 3.8).
    let check = "import ast, sys\nsrc = open(sys.argv[1]).read()\nif sys.version_info >= (3, 8):\n    ast.parse(src, feature_version=(3, 7))\nelse:\n    ast.parse(src)\n";
    let st = Command::new(&py).args(["-c", check, CLIENT]).status().expect("python3 runs");
    assert!(st.success(), "the client does not parse as Python 3.7");

    let s = common::serve(ServiceContext::embedded(), common::quick());
    let url = format!("http://{}", s.addr());
    let (code, out, err) = run(&py, &["--url", &url, EXAMPLE], None);
    assert_eq!(code, 0, "{err}");
    let got: serde_json::Value = serde_json::from_str(out.trim()).expect("the client prints JSON");
    let expected = serde_json::to_value(negotiate(&common::crossing(), &ServiceContext::embedded()).unwrap()).unwrap();
    assert_eq!(got, expected);

    let (code, out, _) = run(&py, &["--url", &url, "--health"], None);
    assert_eq!(code, 0);
    assert!(out.contains("\"status\": \"ok\""), "{out}");

    let mut bad = common::crossing_value();
    bad["members"][0]["speed"] = serde_json::json!("fast");
    let (code, _, err) = run(&py, &["--url", &url, "-"], Some(&bad.to_string()));
    assert_eq!(code, 1);
    assert!(err.contains("HTTP 400: members[0].speed:"), "{err}");

    // As a module: the error carries the status and the field.
    let script = format!(
        "import sys, json\nsys.path.insert(0, {dir:?})\nimport colmin_client as c\nclient = c.Client({url:?})\ntry:\n    client.negotiate({{'members': []}})\n    print('no error')\nexcept c.ColminError as e:\n    print(e.status, e.field)\na = client.negotiate(json.load(open({example:?})))\nprint(sorted(a['plan']))\n",
        dir = std::path::Path::new(CLIENT).parent().unwrap().display().to_string(),
        example = EXAMPLE,
    );
    let out = Command::new(&py).args(["-c", &script]).output().expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(text.trim(), "400 members\n['cav1', 'cav2', 'cav3']");
}
