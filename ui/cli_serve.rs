//! `lcsd serve`: the web explorer (the GUI built for wasm32 by `tools/build_web.sh`) and the data
//! it loads, on a small static HTTP/1.1 server on localhost. The page fetches
//! `sample_data/ckpt-gotoseq` and `sample_data/gotoseq-100` from the same origin and runs the same
//! session as the desktop GUI, in the browser.
//!
//! Only GET and HEAD of files inside the web build folder and the data folders are answered;
//! paths with `..`, backslashes or NULs, and files reached through links that leave those
//! folders, are refused.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Args, Clone)]
pub struct ServeArgs {
    /// Port to listen on (0: any free port, printed on start).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Address to listen on (the default serves this machine only).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// The web build (index.html, lcsd_web.js, lcsd_web_bg.wasm), made by tools/build_web.sh.
    #[arg(long, default_value = "target/web")]
    pub web_dir: PathBuf,
    /// A data folder the page may load, served under its own path (repeatable).
    #[arg(long = "data-dir", value_name = "DIR", default_value = "sample_data")]
    pub data_dirs: Vec<PathBuf>,
}

/// How the web build is made, for the message when it is missing.
pub const BUILD_HINT: &str = "build it with `tools/build_web.sh` (needs `rustup target add wasm32-unknown-unknown` and `cargo install wasm-bindgen-cli --version` at the wasm-bindgen version of Cargo.lock; the script says which)";

/// What the server may hand out.
pub struct Site {
    web: PathBuf,
    /// (URL prefix, folder): `sample_data` -> `./sample_data`.
    data: Vec<(String, PathBuf)>,
}

/// Why a request gets no file.
#[derive(Debug, PartialEq, Eq)]
pub enum Refusal {
    /// 400: not a path we parse.
    BadPath,
    /// 403: outside the served folders.
    Forbidden,
    /// 404.
    NotFound,
}

impl Site {
    pub fn new(web_dir: &Path, data_dirs: &[PathBuf]) -> Result<Site> {
        if !web_dir.join("index.html").is_file() {
            bail!(
                "the web explorer is not built: {} has no index.html\n{BUILD_HINT}",
                web_dir.display()
            );
        }
        let web = web_dir
            .canonicalize()
            .with_context(|| format!("reading {}", web_dir.display()))?;
        let mut data = Vec::new();
        for d in data_dirs {
            let prefix = clean(&d.to_string_lossy()).map_err(|_| {
                anyhow::anyhow!(
                    "--data-dir {}: give a folder below the current one, without `..`",
                    d.display()
                )
            })?;
            if prefix.as_os_str().is_empty() {
                bail!(
                    "--data-dir {}: give a folder below the current one",
                    d.display()
                );
            }
            if !d.is_dir() {
                eprintln!("note: data folder {} not found; not served", d.display());
                continue;
            }
            let dir = d.canonicalize()?;
            data.push((prefix.to_string_lossy().replace('\\', "/"), dir));
        }
        Ok(Site { web, data })
    }

    /// The file a request path names.
    pub fn resolve(&self, url_path: &str) -> Result<PathBuf, Refusal> {
        let path = url_path.split(['?', '#']).next().unwrap_or("");
        let decoded = percent_decode(path).ok_or(Refusal::BadPath)?;
        let rel = clean(&decoded)?;
        let rel_s = rel.to_string_lossy().replace('\\', "/");
        let (root, inner) = match self
            .data
            .iter()
            .find(|(p, _)| rel_s == *p || rel_s.starts_with(&format!("{p}/")))
        {
            Some((p, dir)) => (dir, PathBuf::from(rel_s[p.len()..].trim_start_matches('/'))),
            None => (&self.web, rel),
        };
        let mut file = root.join(&inner);
        if file.is_dir() {
            file = file.join("index.html");
        }
        let real = file.canonicalize().map_err(|_| Refusal::NotFound)?;
        // A link inside the folder must not lead out of it.
        if !real.starts_with(root) {
            return Err(Refusal::Forbidden);
        }
        if !real.is_file() {
            return Err(Refusal::NotFound);
        }
        Ok(real)
    }
}

/// `/a/b/` -> `a/b`; refuses `..`, backslashes, NULs and drive prefixes.
fn clean(p: &str) -> Result<PathBuf, Refusal> {
    if p.contains('\\') || p.contains('\0') {
        return Err(Refusal::Forbidden);
    }
    let mut out = PathBuf::new();
    for c in Path::new(p.trim_start_matches('/')).components() {
        match c {
            Component::Normal(s) => out.push(s),
            Component::CurDir => {}
            Component::ParentDir | Component::RootDir | Component::Prefix(_) => {
                return Err(Refusal::Forbidden)
            }
        }
    }
    Ok(out)
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let h = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(h, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

fn content_type(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" => "text/javascript; charset=utf-8",
        "wasm" => "application/wasm",
        "json" | "jsonl" => "application/json",
        "css" => "text/css; charset=utf-8",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "txt" | "md" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

fn respond(
    s: &mut TcpStream,
    status: &str,
    ctype: &str,
    body: &[u8],
    head_only: bool,
) -> std::io::Result<()> {
    write!(
        s,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-cache\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    if !head_only {
        s.write_all(body)?;
    }
    s.flush()
}

/// Answers one request on `stream` (then closes it).
pub fn handle(site: &Site, mut stream: TcpStream) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream.try_clone()?.take(64 * 1024));
    let mut request = String::new();
    reader.read_line(&mut request)?;
    // Skip the headers (nothing in them changes the answer).
    loop {
        let mut h = String::new();
        if reader.read_line(&mut h)? == 0 || h == "\r\n" || h == "\n" {
            break;
        }
    }
    let mut parts = request.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let head = method == "HEAD";
    if method != "GET" && !head {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"only GET and HEAD\n",
            false,
        );
    }
    match site.resolve(target) {
        Ok(file) => match std::fs::read(&file) {
            Ok(body) => respond(&mut stream, "200 OK", content_type(&file), &body, head),
            Err(_) => respond(
                &mut stream,
                "404 Not Found",
                "text/plain",
                b"not found\n",
                head,
            ),
        },
        Err(Refusal::BadPath) => respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"bad path\n",
            head,
        ),
        Err(Refusal::Forbidden) => respond(
            &mut stream,
            "403 Forbidden",
            "text/plain",
            b"forbidden\n",
            head,
        ),
        Err(Refusal::NotFound) => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            b"not found\n",
            head,
        ),
    }
}

pub fn run(a: ServeArgs) -> Result<ExitCode> {
    let site = match Site::new(&a.web_dir, &a.data_dirs) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e:#}");
            return Ok(ExitCode::from(2));
        }
    };
    let listener = TcpListener::bind((a.host.as_str(), a.port)).with_context(|| {
        format!(
            "listening on {}:{} (is the port in use? try --port)",
            a.host, a.port
        )
    })?;
    let addr = listener.local_addr()?;
    println!(
        "lcsd serve: the web explorer on http://{addr}/ (page {}; data {}); Ctrl-C stops",
        a.web_dir.display(),
        site.data
            .iter()
            .map(|(p, _)| format!("/{p}/"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    std::io::stdout().flush()?;
    let site = std::sync::Arc::new(site);
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        let site = site.clone();
        std::thread::spawn(move || {
            let _ = handle(&site, stream);
        });
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> (tempfile::TempDir, Site) {
        let t = tempfile::tempdir().unwrap();
        let web = t.path().join("web");
        std::fs::create_dir_all(&web).unwrap();
        std::fs::write(web.join("index.html"), "<html></html>").unwrap();
        std::fs::write(web.join("app.js"), "x").unwrap();
        let data = t.path().join("data/set");
        std::fs::create_dir_all(&data).unwrap();
        std::fs::write(data.join("manifest.json"), "{}").unwrap();
        std::fs::write(t.path().join("secret.txt"), "no").unwrap();
        let s = Site {
            web: web.canonicalize().unwrap(),
            data: vec![("data".into(), t.path().join("data").canonicalize().unwrap())],
        };
        (t, s)
    }

    #[test]
    fn serves_the_page_and_data_and_refuses_traversal() {
        let (_t, s) = site();
        assert!(s.resolve("/").unwrap().ends_with("index.html"));
        assert!(s.resolve("/app.js?v=1").unwrap().ends_with("app.js"));
        assert!(s
            .resolve("/data/set/manifest.json")
            .unwrap()
            .ends_with("manifest.json"));
        assert!(s
            .resolve("/data/./set/%6danifest.json")
            .unwrap()
            .ends_with("manifest.json"));
        assert_eq!(s.resolve("/../secret.txt"), Err(Refusal::Forbidden));
        assert_eq!(s.resolve("/data/../../secret.txt"), Err(Refusal::Forbidden));
        assert_eq!(s.resolve("/%2e%2e/secret.txt"), Err(Refusal::Forbidden));
        assert_eq!(s.resolve("/data\\..\\secret.txt"), Err(Refusal::Forbidden));
        assert_eq!(s.resolve("/nope.js"), Err(Refusal::NotFound));
        assert_eq!(s.resolve("/bad%zz"), Err(Refusal::BadPath));
    }

    #[cfg(unix)]
    #[test]
    fn a_link_out_of_the_folder_is_refused() {
        let (t, s) = site();
        std::os::unix::fs::symlink(t.path().join("secret.txt"), t.path().join("web/leak.txt"))
            .unwrap();
        assert_eq!(s.resolve("/leak.txt"), Err(Refusal::Forbidden));
    }

    #[test]
    fn a_missing_build_says_how_to_make_it() {
        let t = tempfile::tempdir().unwrap();
        let e = Site::new(t.path(), &[]).err().unwrap().to_string();
        assert!(
            e.contains("not built") && e.contains("tools/build_web.sh"),
            "{e}"
        );
    }
}
