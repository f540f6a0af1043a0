//! `lcsd serve`: the web explorer (the GUI built for wasm32 by `tools/build_web.sh`) and the data
//! it loads, over HTTP/1.1 on localhost. The page fetches `sample_data/ckpt-gotoseq` and
//! `sample_data/gotoseq-100` from the same origin and runs the same session as the desktop GUI, in
//! the browser.
//!
//! Only GET and HEAD of files inside the web build folder and the data folders are answered;
//! paths with `..`, backslashes or NULs, and files reached through links that leave those
//! folders, are refused. HTTP/1.0 requests (which need no Host header) are answered in
//! HTTP/1.0; an HTTP/1.1 request without exactly one Host header gets 400. A client that
//! shuts down its write side after its request (`nc -N`) is answered before the connection
//! closes.
//!
//! HTTP is hyper's (one tokio thread for the sockets, a pool of [`FILE_THREADS`] for file reads),
//! so that what one client can make the server hold is bounded: a request head of at most
//! [`MAX_HEAD`] bytes (hyper answers 431 beyond it, 400 for a malformed or non-ASCII one), a
//! response file sent [`CHUNK`] bytes at a time as the client takes them (never read whole; HEAD
//! reads no file at all), at most [`MAX_CONNECTIONS`] connections at once, and `--timeout`
//! seconds for a request head to arrive (idle keep-alive included) and for a stalled client to
//! take more of a response before its connection is closed.

use anyhow::{bail, Context, Result};
use bytes::Bytes;
use clap::Args;
use hyper::body::{Body, Frame, Incoming, SizeHint};
use hyper::header::{self, HeaderValue};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use std::convert::Infallible;
use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Component, Path, PathBuf};
use std::pin::Pin;
use std::process::ExitCode;
use std::sync::Arc;
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// Longest request target (path and query) answered; a longer one gets 414.
pub const MAX_TARGET: usize = 8 * 1024;
/// hyper's buffer for one request head (request line and headers): a longer head gets 431 from
/// hyper, which then closes the connection.
pub const MAX_HEAD: usize = 16 * 1024;
/// Request bodies are never read: a GET or HEAD that declares a longer one gets 413, a shorter
/// one is ignored.
pub const MAX_IGNORED_BODY: u64 = 8 * 1024;
/// Connections served at once; further ones wait in the listen backlog until one closes (at most
/// `--timeout` later, since a connection that makes no progress for that long is closed).
pub const MAX_CONNECTIONS: usize = 256;
/// Threads that read files (tokio's blocking pool), whatever the number of clients.
pub const FILE_THREADS: usize = 8;
/// Bytes read from a file and handed to hyper at a time.
pub const CHUNK: usize = 64 * 1024;

#[derive(Args, Clone)]
pub struct ServeArgs {
    /// Port to listen on (0: any free port, printed on start).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Address to listen on (the default serves this machine only; any other address is
    /// reachable by others and gets a warning).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// The web build (index.html, lcsd_web.js, lcsd_web_bg.wasm), made by tools/build_web.sh.
    #[arg(long, default_value = "target/web")]
    pub web_dir: PathBuf,
    /// A data folder the page may load, served under its own path (repeatable).
    #[arg(long = "data-dir", value_name = "DIR", default_value = "sample_data")]
    pub data_dirs: Vec<PathBuf>,
    /// Seconds a client may take to send a request head (an idle keep-alive connection
    /// included), and may leave a response untaken, before its connection is closed.
    #[arg(long, value_name = "SECS", default_value_t = 30,
          value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub timeout: u64,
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

/// A response body: a short text, nothing (HEAD), or the rest of an open file.
pub enum Payload {
    Text(Option<Bytes>),
    /// `left` more bytes of `file`, read [`CHUNK`] bytes at a time when hyper asks for them, that
    /// is when the client has taken the previous chunk.
    File {
        file: tokio::fs::File,
        left: u64,
        buf: Box<[u8]>,
    },
}

impl Body for Payload {
    type Data = Bytes;
    type Error = std::io::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
    ) -> Poll<Option<std::io::Result<Frame<Bytes>>>> {
        match self.get_mut() {
            Payload::Text(t) => Poll::Ready(t.take().map(|b| Ok(Frame::data(b)))),
            Payload::File { file, left, buf } => {
                if *left == 0 {
                    return Poll::Ready(None);
                }
                let want = (*left).min(buf.len() as u64) as usize;
                let mut rb = ReadBuf::new(&mut buf[..want]);
                match Pin::new(file).poll_read(cx, &mut rb) {
                    Poll::Pending => Poll::Pending,
                    Poll::Ready(Err(e)) => Poll::Ready(Some(Err(e))),
                    // The file shrank after its length was sent: end the connection rather than
                    // send a short body under a longer Content-Length.
                    Poll::Ready(Ok(())) if rb.filled().is_empty() => {
                        Poll::Ready(Some(Err(std::io::Error::new(
                            std::io::ErrorKind::UnexpectedEof,
                            format!("the file ended {left} bytes before the length sent"),
                        ))))
                    }
                    Poll::Ready(Ok(())) => {
                        *left -= rb.filled().len() as u64;
                        Poll::Ready(Some(Ok(Frame::data(Bytes::copy_from_slice(rb.filled())))))
                    }
                }
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        match self {
            Payload::Text(t) => t.is_none(),
            Payload::File { left, .. } => *left == 0,
        }
    }

    fn size_hint(&self) -> SizeHint {
        match self {
            Payload::Text(t) => SizeHint::with_exact(t.as_ref().map_or(0, |b| b.len() as u64)),
            Payload::File { left, .. } => SizeHint::with_exact(*left),
        }
    }
}

/// A response with the headers every answer carries.
fn reply(status: StatusCode, ctype: &'static str, len: u64, body: Payload) -> Response<Payload> {
    let mut r = Response::new(body);
    *r.status_mut() = status;
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(ctype));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    r
}

fn text(status: StatusCode, msg: &'static str) -> Response<Payload> {
    reply(
        status,
        "text/plain; charset=utf-8",
        msg.len() as u64,
        Payload::Text(Some(Bytes::from_static(msg.as_bytes()))),
    )
}

/// The answer to one request (hyper has already refused heads it cannot parse).
pub async fn answer(site: Arc<Site>, req: Request<Incoming>) -> Response<Payload> {
    // RFC 9112 section 3.2: an HTTP/1.1 request has exactly one Host header, or gets 400.
    // HTTP/1.0 has none to give (`printf 'GET / HTTP/1.0\r\n\r\n' | nc`) and is answered.
    if req.version() == hyper::Version::HTTP_11
        && req.headers().get_all(header::HOST).iter().count() != 1
    {
        return text(
            StatusCode::BAD_REQUEST,
            "an HTTP/1.1 request needs one Host header\n",
        );
    }
    let head = req.method() == Method::HEAD;
    if req.method() != Method::GET && !head {
        let mut r = text(StatusCode::METHOD_NOT_ALLOWED, "only GET and HEAD\n");
        r.headers_mut()
            .insert(header::ALLOW, HeaderValue::from_static("GET, HEAD"));
        return r;
    }
    let target = req
        .uri()
        .path_and_query()
        .map_or("/", |p| p.as_str())
        .to_string();
    if target.len() > MAX_TARGET {
        return text(StatusCode::URI_TOO_LONG, "request target over 8 KiB\n");
    }
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > MAX_IGNORED_BODY) {
        return text(
            StatusCode::PAYLOAD_TOO_LARGE,
            "GET and HEAD take no request body\n",
        );
    }
    // `resolve` touches the file system: off the thread that drives the sockets.
    let resolved = tokio::task::spawn_blocking(move || site.resolve(&target)).await;
    let path = match resolved {
        Ok(Ok(p)) => p,
        Ok(Err(Refusal::BadPath)) => return text(StatusCode::BAD_REQUEST, "bad path\n"),
        Ok(Err(Refusal::Forbidden)) => return text(StatusCode::FORBIDDEN, "forbidden\n"),
        Ok(Err(Refusal::NotFound)) => return text(StatusCode::NOT_FOUND, "not found\n"),
        Err(_) => return text(StatusCode::INTERNAL_SERVER_ERROR, "internal error\n"),
    };
    let ctype = content_type(&path);
    if head {
        // The length from the file's metadata; the file is not opened.
        return match tokio::fs::metadata(&path).await {
            Ok(m) => reply(StatusCode::OK, ctype, m.len(), Payload::Text(None)),
            Err(e) => io_refusal(&e),
        };
    }
    let file = match tokio::fs::File::open(&path).await {
        Ok(f) => f,
        Err(e) => return io_refusal(&e),
    };
    // The length of the file opened, which is what is streamed.
    let len = match file.metadata().await {
        Ok(m) => m.len(),
        Err(e) => return io_refusal(&e),
    };
    let body = Payload::File {
        file,
        left: len,
        buf: vec![0; CHUNK].into_boxed_slice(),
    };
    reply(StatusCode::OK, ctype, len, body)
}

/// A file that resolved but cannot be opened (removed since, or unreadable).
fn io_refusal(e: &std::io::Error) -> Response<Payload> {
    match e.kind() {
        std::io::ErrorKind::NotFound => text(StatusCode::NOT_FOUND, "not found\n"),
        std::io::ErrorKind::PermissionDenied => text(StatusCode::FORBIDDEN, "forbidden\n"),
        _ => text(StatusCode::INTERNAL_SERVER_ERROR, "cannot read the file\n"),
    }
}

/// A client socket whose writes fail once one has waited `limit` for the client to take data,
/// so that a client that requests a file and never reads it lets go of its connection.
struct Stall {
    io: tokio::net::TcpStream,
    limit: Duration,
    /// Armed when a write first waits; dropped when any write goes through.
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl Stall {
    fn guard<T>(
        &mut self,
        cx: &mut TaskContext<'_>,
        r: Poll<std::io::Result<T>>,
    ) -> Poll<std::io::Result<T>> {
        if r.is_ready() {
            self.deadline = None;
            return r;
        }
        let limit = self.limit;
        let deadline = self
            .deadline
            .get_or_insert_with(|| Box::pin(tokio::time::sleep(limit)));
        match deadline.as_mut().poll(cx) {
            Poll::Ready(()) => Poll::Ready(Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("the client took no data for {limit:?}"),
            ))),
            Poll::Pending => Poll::Pending,
        }
    }
}

impl AsyncRead for Stall {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_read(cx, buf)
    }
}

impl AsyncWrite for Stall {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.io).poll_write(cx, buf);
        this.guard(cx, r)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.io).poll_write_vectored(cx, bufs);
        this.guard(cx, r)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.io).poll_flush(cx);
        this.guard(cx, r)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.io).poll_shutdown(cx);
        this.guard(cx, r)
    }
}

/// Accepts connections for ever, at most [`MAX_CONNECTIONS`] at once.
async fn serve(listener: tokio::net::TcpListener, site: Arc<Site>, timeout: Duration) {
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    loop {
        // The semaphore is never closed, so this always yields a permit.
        let Ok(permit) = slots.clone().acquire_owned().await else {
            return;
        };
        let stream = match listener.accept().await {
            Ok((s, _)) => s,
            Err(e) => {
                // Out of file descriptors and the like: say so, and try again shortly.
                eprintln!("note: accepting a connection failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let site = site.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let io = TokioIo::new(Stall {
                io: stream,
                limit: timeout,
                deadline: None,
            });
            let service = hyper::service::service_fn(move |req| {
                let site = site.clone();
                async move { Ok::<_, Infallible>(answer(site, req).await) }
            });
            // Errors are the client's (a timeout, a reset, a malformed head already answered by
            // hyper); the connection is closed and nothing else is affected.
            // `half_close`: a client that shuts down its write side once the request is sent
            // (`nc -N`, some `curl` options) is still answered; without it hyper takes the end
            // of the client's stream for an abort and drops the request unanswered. What such a
            // client can hold stays bounded: the answer is written under the same stall
            // timeout, a head cut short by the close is an error at once, and the connection
            // closes once the answers to the requests already received are sent.
            let _ = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(timeout)
                .max_buf_size(MAX_HEAD)
                .half_close(true)
                .serve_connection(io, service)
                .await;
        });
    }
}

/// The warning printed when the server listens where other machines can reach it.
pub fn exposure_warning(addr: SocketAddr) -> Option<String> {
    if addr.ip().is_loopback() {
        return None;
    }
    Some(format!(
        "warning: listening on {addr}, which is not a loopback address: anyone who can reach this \
         machine on port {} can read the web build and every --data-dir folder (no login, no \
         TLS). Use --host 127.0.0.1 to serve this machine only.",
        addr.port()
    ))
}

pub fn run(a: ServeArgs) -> Result<ExitCode> {
    let site = match Site::new(&a.web_dir, &a.data_dirs) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e:#}");
            return Ok(ExitCode::from(2));
        }
    };
    let listener = std::net::TcpListener::bind((a.host.as_str(), a.port)).with_context(|| {
        format!(
            "listening on {}:{} (is the port in use? try --port)",
            a.host, a.port
        )
    })?;
    let addr = listener.local_addr()?;
    if let Some(w) = exposure_warning(addr) {
        eprintln!("{w}");
    }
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
    listener
        .set_nonblocking(true)
        .context("setting the listening socket non-blocking")?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .max_blocking_threads(FILE_THREADS)
        .build()
        .context("starting the server's event loop")?;
    let site = Arc::new(site);
    let timeout = Duration::from_secs(a.timeout);
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::from_std(listener)
            .context("handing the listening socket to the event loop")?;
        serve(listener, site, timeout).await;
        Ok::<_, anyhow::Error>(())
    })?;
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
    fn only_a_non_loopback_address_is_warned_about_item7() {
        for quiet in ["127.0.0.1:8080", "[::1]:8080", "127.0.0.2:1"] {
            assert_eq!(exposure_warning(quiet.parse().unwrap()), None, "{quiet}");
        }
        for open in ["0.0.0.0:8080", "192.168.1.5:8080", "[::]:9000"] {
            let w = exposure_warning(open.parse().unwrap()).unwrap_or_default();
            assert!(
                w.starts_with("warning:") && w.contains("--host 127.0.0.1"),
                "{open}: {w:?}"
            );
        }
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
