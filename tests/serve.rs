//! `lcsd serve` through the binary: the page, the data, refused paths, a clear message when the
//! web build is missing, and (issue 10 item 7) bounded memory for clients that never read,
//! streamed files, HEAD without reading, request limits and their statuses.

mod common;

// The server, killed when the test ends, passing or not.
use common::KillOnDrop as Server;
use common::{lcsd_command, root};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// `(status line, body)` of a GET of `path` (sent as is).
fn get(port: u16, path: &str) -> (String, Vec<u8>) {
    let r = send(
        port,
        format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").as_bytes(),
    );
    (r.status, r.body)
}

/// What came back for one raw request.
struct Answer {
    status: String,
    head: String,
    body: Vec<u8>,
}

impl Answer {
    /// A header's value (names compared without case).
    fn header(&self, name: &str) -> Option<String> {
        self.head.lines().skip(1).find_map(|l| {
            let (n, v) = l.split_once(':')?;
            n.trim()
                .eq_ignore_ascii_case(name)
                .then(|| v.trim().to_string())
        })
    }
}

/// Sends `raw` and reads until the server closes (a reset after the answer counts as a close:
/// the server may close with part of an oversized request unread).
fn send(port: u16, raw: &[u8]) -> Answer {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    // A refused request may be answered and closed before all of it is written.
    let _ = s.write_all(raw);
    read_answer(&mut s)
}

/// Reads from `s` until the server closes, and splits what came into head and body.
fn read_answer(s: &mut TcpStream) -> Answer {
    let mut all = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => all.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break,
            Err(e) => panic!("reading the answer: {e} (after {} bytes)", all.len()),
        }
    }
    let end = all
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no HTTP head in {:?}", String::from_utf8_lossy(&all)));
    let head = String::from_utf8_lossy(&all[..end]).to_string();
    Answer {
        status: head.lines().next().unwrap_or("").to_string(),
        head,
        body: all[end + 4..].to_vec(),
    }
}

/// Sends `raw`, then shuts down the write side of the socket (as `nc -N`, or `curl` with some
/// options, do once the request is sent), and reads the answer until the server closes. Fails
/// the test if no close comes within 20 s.
fn send_half_closed(port: u16, raw: &[u8]) -> Answer {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(raw).unwrap();
    s.shutdown(Shutdown::Write).unwrap();
    read_answer(&mut s)
}

/// Starts `lcsd serve --port 0` in `dir` with `args`; returns the server and its port.
fn serve_in(dir: &Path, args: &[&str]) -> (Server, u16) {
    let mut child = lcsd_command()
        .current_dir(dir)
        .args(["serve", "--port", "0"])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let server = Server(child);
    let port = port_of(&line);
    (server, port)
}

/// The port in "lcsd serve: the web explorer on http://127.0.0.1:PORT/ ...".
fn port_of(line: &str) -> u16 {
    line.split("http://127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"))
}

/// A folder with `web/index.html` and `data/big.bin` of `big` bytes (sparse: no disk used).
fn site_with_big_file(big: u64) -> tempfile::TempDir {
    let t = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(t.path().join("web")).unwrap();
    std::fs::write(t.path().join("web/index.html"), "<html>lcsd</html>").unwrap();
    std::fs::create_dir_all(t.path().join("data")).unwrap();
    std::fs::File::create(t.path().join("data/big.bin"))
        .unwrap()
        .set_len(big)
        .unwrap();
    t
}

/// The server's resident memory in bytes (Linux: VmRSS of /proc/PID/status).
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("no VmRSS in /proc/{pid}/status"));
    kb * 1024
}

#[test]
fn serves_the_web_build_and_the_sample_data_only() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(web.path().join("index.html"), "<html>lcsd</html>").unwrap();
    std::fs::write(web.path().join("lcsd_web_bg.wasm"), b"\0asm").unwrap();
    let web_dir = web.path().to_str().unwrap();
    let (_server, port) = serve_in(root(), &["--web-dir", web_dir]);

    let (status, body) = get(port, "/");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert_eq!(body, b"<html>lcsd</html>");
    let (status, body) = get(port, "/sample_data/gotoseq-100/manifest.json");
    assert_eq!(status, "HTTP/1.1 200 OK");
    let want = std::fs::read(root().join("sample_data/gotoseq-100/manifest.json")).unwrap();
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
    let out = lcsd_command()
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

const MB: u64 = 1024 * 1024;

/// Ten clients that request a 50 MB file and never read: the server holds a few chunks for each,
/// not the file (the hand-written server held the whole file per client: 1.08 GB for ten
/// clients of the 110 MB dataset), and a normal client is still served meanwhile.
#[cfg(target_os = "linux")]
#[test]
fn clients_that_never_read_cost_little_memory_item7() {
    let big = 50 * MB;
    let t = site_with_big_file(big);
    let (server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    let pid = server.0.id();
    let before = rss(pid);
    let slow: Vec<TcpStream> = (0..10)
        .map(|_| {
            let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
            s.write_all(b"GET /data/big.bin HTTP/1.1\r\nHost: localhost\r\n\r\n")
                .unwrap();
            s
        })
        .collect();
    // Let the server fill every socket buffer it can, watching its memory as it does.
    let mut peak = 0;
    let watch = Instant::now();
    while watch.elapsed() < Duration::from_secs(3) {
        peak = peak.max(rss(pid));
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        peak < 100 * MB,
        "server RSS {} MB with 10 stalled clients of a {} MB file (before: {} MB)",
        peak / MB,
        big / MB,
        before / MB
    );
    // The stalled clients were being served the file, not refused.
    let mut first = slow[0].try_clone().unwrap();
    first
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut head = vec![0u8; 512];
    let n = first.read(&mut head).unwrap();
    let head = String::from_utf8_lossy(&head[..n]).to_string();
    assert!(head.starts_with("HTTP/1.1 200 OK"), "{head}");
    assert!(
        head.to_ascii_lowercase()
            .contains(&format!("content-length: {big}")),
        "{head}"
    );
    // Meanwhile a normal client is answered at once.
    let asked = Instant::now();
    let (status, body) = get(port, "/");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert_eq!(body, b"<html>lcsd</html>");
    assert!(
        asked.elapsed() < Duration::from_secs(5),
        "{:?}",
        asked.elapsed()
    );
    eprintln!(
        "serve RSS: {} KiB before, {} KiB peak with 10 stalled clients of a {} MB file",
        before / 1024,
        peak / 1024,
        big / MB
    );
    drop(slow);
}

/// A client that stops reading is cut off after `--timeout` (so stalled clients cannot keep
/// connection slots for ever), and one that sends nothing is closed too.
#[test]
fn a_stalled_client_is_cut_off_after_the_timeout_item7() {
    let big = 200 * MB;
    let t = site_with_big_file(big);
    let (_server, port) = serve_in(
        t.path(),
        &["--web-dir", "web", "--data-dir", "data", "--timeout", "2"],
    );
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all(b"GET /data/big.bin HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .unwrap();
    let mut idle = TcpStream::connect(("127.0.0.1", port)).unwrap();
    std::thread::sleep(Duration::from_secs(5));
    // Now read all that comes: what was in the socket buffers, then the close.
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut got = 0u64;
    let mut buf = vec![0u8; 1 << 20];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got += n as u64,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break,
            Err(e) => panic!("after {got} bytes: {e} (the server did not close)"),
        }
    }
    assert!(
        got > 0 && got < big,
        "got {got} of {big} bytes from a stalled download"
    );
    idle.set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut one = [0u8; 1];
    let n = match idle.read(&mut one) {
        Ok(n) => n,
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => 0,
        Err(e) => panic!("an idle connection was not closed: {e}"),
    };
    assert_eq!(n, 0, "an idle connection got data");
}

/// HEAD gives the file's length and no body; GET streams the same bytes as the file.
#[test]
fn head_gives_the_length_without_a_body_and_get_streams_the_file_item7() {
    let t = site_with_big_file(3 * MB + 17);
    // A file of several chunks with content that shows misordered or lost chunks.
    let pattern: Vec<u8> = (0..1_000_003u32).map(|i| (i % 251) as u8).collect();
    std::fs::write(t.path().join("data/pattern.bin"), &pattern).unwrap();
    let (_server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    let r = send(
        port,
        b"HEAD /data/big.bin HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    assert_eq!(r.header("content-length"), Some((3 * MB + 17).to_string()));
    assert_eq!(r.body, b"", "HEAD sent a body");
    assert_eq!(r.header("cache-control").as_deref(), Some("no-store"));
    assert_eq!(
        r.header("x-content-type-options").as_deref(),
        Some("nosniff")
    );
    let r = send(
        port,
        b"GET /data/pattern.bin HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    assert_eq!(r.header("content-length"), Some(pattern.len().to_string()));
    assert_eq!(
        r.header("content-type").as_deref(),
        Some("application/octet-stream")
    );
    assert!(r.body == pattern, "the body differs from the file");
    let r = send(
        port,
        b"GET / HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(
        r.header("content-type").as_deref(),
        Some("text/html; charset=utf-8")
    );
}

/// Oversized, malformed and unsupported requests get a status line, not a reset.
#[test]
fn bad_requests_get_4xx_statuses_item7() {
    let t = site_with_big_file(1);
    let (_server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    let ask = |raw: Vec<u8>| send(port, &raw);
    let line = |target: &[u8]| {
        let mut r = b"GET ".to_vec();
        r.extend_from_slice(target);
        r.extend_from_slice(b" HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
        r
    };
    // A 100 KiB request line: over the 16 KiB head, answered by hyper.
    let long = format!("/{}", "a".repeat(100 * 1024));
    let r = ask(line(long.as_bytes()));
    assert_eq!(r.status, "HTTP/1.1 431 Request Header Fields Too Large");
    // A 10 KiB target fits the head but not the 8 KiB target limit.
    let r = ask(line(format!("/{}", "a".repeat(10 * 1024)).as_bytes()));
    assert_eq!(r.status, "HTTP/1.1 414 URI Too Long");
    // 100 KiB of headers.
    let mut many = b"GET / HTTP/1.1\r\nHost: localhost\r\n".to_vec();
    for i in 0..1000 {
        many.extend_from_slice(format!("X-Filler-{i}: {}\r\n", "b".repeat(90)).as_bytes());
    }
    many.extend_from_slice(b"\r\n");
    let r = ask(many);
    assert_eq!(r.status, "HTTP/1.1 431 Request Header Fields Too Large");
    // Invalid UTF-8, raw (refused by hyper) and percent-encoded (refused by the path check).
    assert_eq!(
        ask(line(b"/\xff\xfe.html")).status,
        "HTTP/1.1 400 Bad Request"
    );
    assert_eq!(
        ask(line(b"/%ff%fe.html")).status,
        "HTTP/1.1 400 Bad Request"
    );
    assert_eq!(ask(line(b"/bad%zz")).status, "HTTP/1.1 400 Bad Request");
    assert_eq!(
        ask(line(b"/../data/big.bin")).status,
        "HTTP/1.1 403 Forbidden"
    );
    // Methods other than GET and HEAD.
    for method in ["POST", "PUT", "DELETE", "OPTIONS"] {
        let r = ask(
            format!(
                "{method} / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
            )
            .into_bytes(),
        );
        assert_eq!(r.status, "HTTP/1.1 405 Method Not Allowed", "{method}");
        assert_eq!(r.header("allow").as_deref(), Some("GET, HEAD"), "{method}");
    }
    // A GET that claims a huge body is refused; a small one is ignored.
    let r = ask(
        b"GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 1000000000\r\nConnection: close\r\n\r\n"
            .to_vec(),
    );
    assert_eq!(r.status, "HTTP/1.1 413 Payload Too Large");
    let r = ask(
        b"GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 5\r\nConnection: close\r\n\r\nhello"
            .to_vec(),
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    assert_eq!(r.body, b"<html>lcsd</html>");
    // Not HTTP at all.
    assert_eq!(
        ask(b"hello\r\n\r\n".to_vec()).status,
        "HTTP/1.1 400 Bad Request"
    );
}

/// Browsers reuse connections: two requests on one keep-alive connection are both answered.
#[test]
fn two_requests_on_one_connection_are_both_answered_item7() {
    let t = site_with_big_file(1);
    let (_server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    let r = send(
        port,
        b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\nHEAD /data/big.bin HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    let rest = String::from_utf8_lossy(&r.body).to_string();
    assert!(
        rest.starts_with("<html>lcsd</html>HTTP/1.1 200 OK\r\n"),
        "{rest:?}"
    );
    assert!(
        rest.to_ascii_lowercase().contains("content-length: 1\r\n"),
        "{rest:?}"
    );
}

/// A client that sends a whole request and then shuts down its write side (`printf 'GET /
/// HTTP/1.0\r\n\r\n' | nc -N`, some `curl` options) is answered in full, and its connection is
/// closed once the answer is sent, not after `--timeout`. Before, hyper took the end of the
/// client's stream for an abort and closed the connection unanswered.
#[test]
fn serve_answers_half_closed_client_item7() {
    let t = site_with_big_file(3 * MB);
    let pattern: Vec<u8> = (0..1_000_003u32).map(|i| (i % 251) as u8).collect();
    std::fs::write(t.path().join("data/pattern.bin"), &pattern).unwrap();
    let (_server, port) = serve_in(
        t.path(),
        &["--web-dir", "web", "--data-dir", "data", "--timeout", "30"],
    );
    let started = Instant::now();
    // nc's case: HTTP/1.0, no Host.
    let r = send_half_closed(port, b"GET / HTTP/1.0\r\n\r\n");
    assert_eq!(r.status, "HTTP/1.0 200 OK", "{}", r.head);
    assert_eq!(r.body, b"<html>lcsd</html>");
    // HTTP/1.1, closing and keep-alive: both answered, both closed after the answer.
    for extra in ["Connection: close\r\n", ""] {
        let r = send_half_closed(
            port,
            format!("GET /data/pattern.bin HTTP/1.1\r\nHost: localhost\r\n{extra}\r\n").as_bytes(),
        );
        assert_eq!(r.status, "HTTP/1.1 200 OK", "{extra:?}");
        assert!(
            r.body == pattern,
            "{extra:?}: the body differs from the file"
        );
    }
    // HEAD of a large file: the length, no body.
    let r = send_half_closed(
        port,
        b"HEAD /data/big.bin HTTP/1.1\r\nHost: localhost\r\n\r\n",
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    assert_eq!(r.header("content-length"), Some((3 * MB).to_string()));
    assert_eq!(r.body, b"");
    // Two pipelined requests, then the half-close: both answered, in order.
    let r = send_half_closed(
        port,
        b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\nHEAD /data/big.bin HTTP/1.1\r\nHost: localhost\r\n\r\n",
    );
    assert_eq!(r.status, "HTTP/1.1 200 OK");
    let rest = String::from_utf8_lossy(&r.body).to_string();
    assert!(
        rest.starts_with("<html>lcsd</html>HTTP/1.1 200 OK\r\n"),
        "{rest:?}"
    );
    // A refusal is answered too.
    let r = send_half_closed(port, b"GET /../x HTTP/1.1\r\nHost: localhost\r\n\r\n");
    assert_eq!(r.status, "HTTP/1.1 403 Forbidden");
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "half-closed connections waited for the timeout: {:?}",
        started.elapsed()
    );
    // A head cut short by the half-close can never be completed: the connection is closed at
    // once, with at most a 400, and never a file.
    let asked = Instant::now();
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: localhost\r\n")
        .unwrap();
    s.shutdown(Shutdown::Write).unwrap();
    let mut got = Vec::new();
    match s.read_to_end(&mut got) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => {}
        Err(e) => panic!("a cut-short head was not closed: {e}"),
    }
    let got = String::from_utf8_lossy(&got).to_string();
    assert!(
        got.is_empty() || got.starts_with("HTTP/1.1 400 "),
        "{got:?}"
    );
    assert!(
        asked.elapsed() < Duration::from_secs(5),
        "{:?}",
        asked.elapsed()
    );
}

/// HTTP/1.0 needs no Host header: such a request is answered (in HTTP/1.0) and its connection
/// closed after the answer, as HTTP/1.0 wants. An HTTP/1.1 request without exactly one Host
/// gets 400 (RFC 9112 section 3.2).
#[test]
fn http10_without_host_is_answered_and_http11_needs_one_host_item7() {
    let t = site_with_big_file(5 * MB);
    let (_server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    // `send` reads until the server closes: a connection kept open fails the test.
    let r = send(port, b"GET / HTTP/1.0\r\n\r\n");
    assert_eq!(r.status, "HTTP/1.0 200 OK", "{}", r.head);
    assert_eq!(r.body, b"<html>lcsd</html>");
    let r = send(port, b"HEAD /data/big.bin HTTP/1.0\r\n\r\n");
    assert_eq!(r.status, "HTTP/1.0 200 OK", "{}", r.head);
    assert_eq!(r.header("content-length"), Some((5 * MB).to_string()));
    assert_eq!(r.body, b"");
    assert_eq!(
        send(port, b"GET /../x HTTP/1.0\r\n\r\n").status,
        "HTTP/1.0 403 Forbidden"
    );
    for raw in [
        &b"GET / HTTP/1.1\r\nConnection: close\r\n\r\n"[..],
        b"GET / HTTP/1.1\r\nHost: a\r\nHost: b\r\nConnection: close\r\n\r\n",
        b"HEAD /data/big.bin HTTP/1.1\r\nConnection: close\r\n\r\n",
    ] {
        let r = send(port, raw);
        let shown = String::from_utf8_lossy(raw);
        assert_eq!(r.status, "HTTP/1.1 400 Bad Request", "{shown:?}");
        assert!(
            String::from_utf8_lossy(&r.body).contains("Host") || raw.starts_with(b"HEAD"),
            "{shown:?}: {:?}",
            String::from_utf8_lossy(&r.body)
        );
    }
}

/// The bytes the process `pid` has read so far (Linux: `rchar` of /proc/PID/io, the bytes the
/// `read` calls of all its threads returned, its file reads among them).
#[cfg(target_os = "linux")]
fn bytes_read(pid: u32) -> u64 {
    let io = std::fs::read_to_string(format!("/proc/{pid}/io")).unwrap();
    io.lines()
        .find_map(|l| l.strip_prefix("rchar:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no rchar in /proc/{pid}/io"))
}

/// HEAD of a large file reads none of it (the length comes from its metadata), where GET of
/// the same file reads all of it: the server's own read count tells them apart.
#[cfg(target_os = "linux")]
#[test]
fn head_of_a_large_file_reads_none_of_it_item7() {
    let big = 64 * MB;
    let t = site_with_big_file(big);
    let (server, port) = serve_in(t.path(), &["--web-dir", "web", "--data-dir", "data"]);
    let pid = server.0.id();
    // Settle the first request's one-off reads (thread start-up and the like).
    assert_eq!(get(port, "/").0, "HTTP/1.1 200 OK");
    let before = bytes_read(pid);
    for _ in 0..5 {
        let r = send(
            port,
            b"HEAD /data/big.bin HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        );
        assert_eq!(r.status, "HTTP/1.1 200 OK");
        assert_eq!(r.header("content-length"), Some(big.to_string()));
        assert_eq!(r.body, b"");
    }
    let head_read = bytes_read(pid) - before;
    assert!(
        head_read < MB,
        "five HEADs of a {} MB file made the server read {head_read} bytes",
        big / MB
    );
    // The measure can tell: one GET reads the whole file.
    let before = bytes_read(pid);
    let r = send(
        port,
        b"GET /data/big.bin HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(r.body.len() as u64, big);
    let get_read = bytes_read(pid) - before;
    assert!(get_read >= big, "a GET read only {get_read} bytes");
}
