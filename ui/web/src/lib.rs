//! The lcsd explorer in the browser: the desktop GUI's egui app (the `lcsd-gui` crate, ui/gui)
//! on a session that runs in the page. Built for `wasm32-unknown-unknown` by
//! `tools/build_web.sh` into `target/web/`, served with the sample data by `lcsd serve`.
//!
//! The browser has no file system and no threads, so two things differ from the desktop:
//! - `load checkpoint PATH` and `load data PATH` first fetch the folder's files from the page's
//!   origin into the library's in-memory file store (`lcsd::vfs`); then the same command runs
//!   with the same messages. The page starts with the bundled sample checkpoint and dataset
//!   (`?checkpoint=P&data=D` in the page's address names others; `&exec=LINE`, repeatable, runs
//!   command lines after loading).
//! - The session runs on the page's thread, one command per frame ([`Inline`]); a long
//!   `run` holds the page until it ends.
//!
//! On other targets this crate is empty.

#![cfg(target_arch = "wasm32")]

use lcsd::session::{parse, Command, Progress, Session, WorkerEvent};
use lcsd_gui::app::backend::Inline;
use lcsd_gui::app::{Backend, Event, LcsdApp};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use wasm_bindgen::prelude::*;
use wasm_bindgen::JsCast;

/// Files fetched for a `load`: the candidates in order, the first that exists wins per group.
fn files_for(cmd: &Command) -> Option<(PathBuf, Vec<Vec<PathBuf>>)> {
    match cmd {
        // A run folder or its ckpt/ folder, as `Checkpoint::open` resolves it.
        Command::LoadCheckpoint(p) => {
            Some((p.clone(), lcsd::checkpoint::layout::candidate_files(p)))
        }
        Command::LoadData(p) => Some((
            p.clone(),
            vec![
                vec![p.join("manifest.json")],
                vec![p.join("data.safetensors")],
            ],
        )),
        _ => None,
    }
}

/// A fetch in flight, shared with its async task.
#[derive(Default)]
struct Fetch {
    what: String,
    done: u64,
    total: u64,
    bytes: u64,
    finished: bool,
    failed: Vec<String>,
}

enum Held {
    Line(String),
}

/// The inline session, with `load` lines held back until their files are fetched.
struct Web {
    inline: Inline,
    held: VecDeque<Held>,
    fetch: Option<Rc<RefCell<Fetch>>>,
    announced: bool,
}

impl Web {
    fn new() -> Web {
        Web {
            inline: Inline::new(Session::new()),
            held: VecDeque::new(),
            fetch: None,
            announced: false,
        }
    }

    /// Passes held jobs on until one needs files that are not here yet.
    fn release(&mut self) {
        while self.fetch.is_none() {
            let Some(job) = self.held.pop_front() else {
                return;
            };
            match job {
                Held::Line(line) => {
                    if let Some((dir, groups)) = parse(&line).ok().as_ref().and_then(files_for) {
                        let missing = groups
                            .iter()
                            .any(|g| !g.iter().any(|p| lcsd::vfs::contains(p)));
                        if missing {
                            self.start_fetch(&dir, groups);
                            self.held.push_front(Held::Line(line));
                            return;
                        }
                    }
                    self.inline.submit(line);
                }
            }
        }
    }

    fn start_fetch(&mut self, dir: &Path, groups: Vec<Vec<PathBuf>>) {
        let state = Rc::new(RefCell::new(Fetch {
            what: dir.display().to_string(),
            total: groups.len() as u64,
            ..Default::default()
        }));
        self.fetch = Some(state.clone());
        self.announced = false;
        wasm_bindgen_futures::spawn_local(async move {
            for group in groups {
                let mut got = false;
                for p in &group {
                    if lcsd::vfs::contains(p) {
                        got = true;
                        break;
                    }
                    if let Ok(bytes) = fetch_bytes(&p.to_string_lossy()).await {
                        state.borrow_mut().bytes += bytes.len() as u64;
                        lcsd::vfs::insert(p, bytes);
                        got = true;
                        break;
                    }
                }
                let mut s = state.borrow_mut();
                if !got {
                    s.failed.push(group[0].display().to_string());
                }
                s.done += 1;
            }
            state.borrow_mut().finished = true;
        });
    }
}

impl Backend for Web {
    fn submit(&mut self, line: String) {
        self.held.push_back(Held::Line(line));
        self.release();
    }

    fn poll(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        if let Some(f) = &self.fetch {
            let s = f.borrow();
            if !self.announced {
                self.announced = true;
                out.push(Event::Session(WorkerEvent::Started {
                    line: format!("fetching {}", s.what),
                }));
            }
            let mut task = format!("fetching {} ({:.1} MB)", s.what, s.bytes as f64 / 1e6);
            if !s.failed.is_empty() {
                task.push_str(&format!(", not on the server: {}", s.failed.join(", ")));
            }
            out.push(Event::Session(WorkerEvent::Progress(Progress::new(
                task, s.done, s.total,
            ))));
            let finished = s.finished;
            drop(s);
            if finished {
                self.fetch = None;
                self.release();
            }
        }
        let t0 = js_sys::Date::now();
        let events = self.inline.poll();
        for e in &events {
            if let Event::Session(WorkerEvent::Finished { outcome, .. }) = e {
                // The page's console says what each command cost (it runs on the page's thread).
                web_sys::console::log_1(
                    &format!(
                        "lcsd: {} ({}) in {:.0} ms",
                        outcome.command,
                        if outcome.is_ok() { "ok" } else { "error" },
                        js_sys::Date::now() - t0
                    )
                    .into(),
                );
            }
        }
        out.extend(events);
        out
    }

    fn cancel(&mut self) {}

    fn pending(&self) -> usize {
        self.inline.pending() + self.held.len() + usize::from(self.fetch.is_some())
    }

    fn is_inline(&self) -> bool {
        true
    }
}

async fn fetch_bytes(url: &str) -> Result<Vec<u8>, JsValue> {
    let window = web_sys::window().ok_or("no window")?;
    let resp: web_sys::Response = wasm_bindgen_futures::JsFuture::from(window.fetch_with_str(url))
        .await?
        .dyn_into()?;
    if !resp.ok() {
        return Err(JsValue::from_str(&format!("{url}: HTTP {}", resp.status())));
    }
    let buf = wasm_bindgen_futures::JsFuture::from(resp.array_buffer()?).await?;
    Ok(js_sys::Uint8Array::new(&buf).to_vec())
}

/// Every value of `key` in the page address's query (`?checkpoint=P&data=D&exec=step+10`).
fn query_params(search: &str, key: &str) -> Vec<String> {
    search
        .trim_start_matches('?')
        .split('&')
        .filter_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            let v = v.replace('+', " ");
            (k == key).then(|| js_sys::decode_uri_component(&v).ok().map(String::from))?
        })
        .collect()
}

struct WebApp(LcsdApp);

impl eframe::App for WebApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.0.ui(ui);
    }
}

/// Starts the explorer on the page's `<canvas id="lcsd_canvas">`.
#[wasm_bindgen(start)]
pub fn start() {
    let Some(document) = web_sys::window().and_then(|w| w.document()) else {
        return;
    };
    let search = web_sys::window()
        .and_then(|w| w.location().search().ok())
        .unwrap_or_default();
    let first = |key: &str, default: &str| {
        query_params(&search, key)
            .pop()
            .unwrap_or_else(|| default.to_string())
    };
    let checkpoint = first("checkpoint", "sample_data/ckpt-gotoseq");
    let data = first("data", "sample_data/gotoseq-100");
    let exec = query_params(&search, "exec");
    let Some(canvas) = document
        .get_element_by_id("lcsd_canvas")
        .and_then(|e| e.dyn_into::<web_sys::HtmlCanvasElement>().ok())
    else {
        web_sys::console::error_1(&"lcsd: no <canvas id=\"lcsd_canvas\"> on the page".into());
        return;
    };
    wasm_bindgen_futures::spawn_local(async move {
        let started = eframe::WebRunner::new()
            .start(
                canvas,
                eframe::WebOptions::default(),
                Box::new(move |_cc| {
                    let mut app = LcsdApp::new(Box::new(Web::new()));
                    app.banner = Some("web explorer: the session runs in this page".into());
                    for (what, p) in [("checkpoint", &checkpoint), ("data", &data)] {
                        if !p.is_empty() {
                            app.submit(&format!("load {what} {}", lcsd::session::quote(p)));
                        }
                    }
                    for line in &exec {
                        app.submit(line);
                    }
                    Ok(Box::new(WebApp(app)))
                }),
            )
            .await;
        if let Some(el) = document.get_element_by_id("loading") {
            match started {
                Ok(()) => el.remove(),
                Err(e) => {
                    el.set_text_content(Some(&format!("The explorer failed to start: {e:?}")))
                }
            }
        }
    });
}
