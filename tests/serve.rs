//! `lcsd serve` through the binary: the page, the data, refused paths, and a clear message when
//! the web build is missing.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};

fn lcsd() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lcsd"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// Kills the server when the test ends, passing or not.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `(status line, body)` of a GET of `path` (sent as is).
fn get(port: u16, path: &str) -> (String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let end = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&all[..end]).to_string();
    (
        head.lines().next().unwrap().to_string(),
        all[end + 4..].to_vec(),
    )
}

#[test]
fn serves_the_web_build_and_the_sample_data_only() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(web.path().join("index.html"), "<html>lcsd</html>").unwrap();
    std::fs::write(web.path().join("lcsd_web_bg.wasm"), b"\0asm").unwrap();
    let mut child = lcsd()
        .args(["serve", "--port", "0", "--web-dir"])
        .arg(web.path())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let _server = Server(child);
    // "lcsd serve: the web explorer on http://127.0.0.1:PORT/ ..."
    let port: u16 = line
        .split("http://127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));

    let (status, body) = get(port, "/");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert_eq!(body, b"<html>lcsd</html>");
    let (status, body) = get(port, "/sample_data/gotoseq-100/manifest.json");
    assert_eq!(status, "HTTP/1.1 200 OK");
    let want = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sample_data/gotoseq-100/manifest.json"
    ))
    .unwrap();
    assert_eq!(body, want);
    for bad in [
        "/../Cargo.toml",
        "/sample_data/../Cargo.toml",
        "/%2e%2e/Cargo.toml",
    ] {
        assert_eq!(get(port, bad).0, "HTTP/1.1 403 Forbidden", "{bad}");
    }
    assert_eq!(get(port, "/Cargo.toml").0, "HTTP/1.1 404 Not Found");
    assert_eq!(get(port, "/nothing.js").0, "HTTP/1.1 404 Not Found");
}

#[test]
fn a_missing_web_build_says_how_to_build_it() {
    let empty = tempfile::tempdir().unwrap();
    let out = lcsd()
        .args(["serve", "--port", "0", "--web-dir"])
        .arg(empty.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not built") && err.contains("tools/build_web.sh"),
        "{err}"
    );
}
