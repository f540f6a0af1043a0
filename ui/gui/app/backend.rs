//! Where the GUI's session lives. The app only submits command lines (and read-only questions)
//! and receives events; it never touches the session itself.
//!
//! - [`Threaded`] (desktop): the session on its own thread, as [`lcsd::session::Worker`] runs it
//!   (the same `apply_line_with`, progress and cancel protocol), plus the GUI's read-only
//!   questions between commands. Loading, `run` and `map` never freeze the window.
//! - [`Inline`] (the web, which has no threads, and deterministic tests): the same work on the UI
//!   thread, one job per frame, so the frame before a slow job already shows it as running.

use lcsd::session::{code_usage, CodeUsage, Outcome, Progress, Session, SessionView, WorkerEvent};
use std::collections::VecDeque;
use std::sync::Arc;

/// A read-only question about the session.
#[derive(Clone, Debug, PartialEq)]
pub enum Query {
    /// Which dataset instructions and steps use this skill code.
    CodeUsage(u32),
}

/// The answer to a [`Query`].
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    CodeUsage(Result<CodeUsage, String>),
}

/// What a backend reports.
#[derive(Clone, Debug)]
pub enum Event {
    /// The session's own events, as [`lcsd::session::Worker`] sends them.
    Session(WorkerEvent),
    Answer(Answer),
}

/// A session the app drives by command lines.
pub trait Backend {
    /// Queues a command line (run in order, after everything queued before).
    fn submit(&mut self, line: String);
    /// Queues a read-only question.
    fn ask(&mut self, q: Query);
    /// Everything reported since the last call; never blocks.
    fn poll(&mut self) -> Vec<Event>;
    /// Asks the running command to stop early (a `run` keeps the steps taken).
    fn cancel(&mut self);
    /// Jobs queued or running.
    fn pending(&self) -> usize;
    /// Whether work runs on the UI thread (a long `run` then holds the frame).
    fn is_inline(&self) -> bool {
        false
    }
}

enum Job {
    Line(String),
    Ask(Query),
}

/// The session plus what the GUI's questions need cached (each dataset episode's skills, which
/// only change when a checkpoint or a dataset is loaded).
struct Host {
    session: Session,
    skills: Option<Arc<Vec<Vec<u32>>>>,
}

impl Host {
    fn new(session: Session) -> Host {
        Host {
            session,
            skills: None,
        }
    }

    fn line(&mut self, line: &str, on_progress: &mut dyn FnMut(&Progress) -> bool) -> Outcome {
        let o = self.session.apply_line_with(line, on_progress);
        if o.command.starts_with("load ") {
            self.skills = None;
        }
        o
    }

    fn answer(&mut self, q: &Query, on_progress: &mut dyn FnMut(&Progress) -> bool) -> Answer {
        match *q {
            Query::CodeUsage(code) => {
                let skills = match &self.skills {
                    Some(s) => Ok(s.clone()),
                    None => self
                        .session
                        .dataset_skill_ids(on_progress)
                        .map(Arc::new)
                        .inspect(|s| self.skills = Some(s.clone())),
                };
                Answer::CodeUsage(skills.and_then(|s| {
                    let ds = self
                        .session
                        .dataset()
                        .ok_or_else(|| "no dataset loaded: `load data PATH` first".to_string())?;
                    Ok(code_usage(ds, &s, code))
                }))
            }
        }
    }
}

/// The session on the UI thread: one job per [`Backend::poll`]. (The desktop binary uses
/// [`Threaded`]; the web build and the tests use this.)
#[cfg_attr(not(any(test, target_arch = "wasm32")), allow(dead_code))]
pub struct Inline {
    host: Host,
    queue: VecDeque<Job>,
    ready: Option<Box<SessionView>>,
}

#[cfg_attr(not(any(test, target_arch = "wasm32")), allow(dead_code))]
impl Inline {
    pub fn new(session: Session) -> Inline {
        let ready = Some(Box::new(session.view()));
        Inline {
            host: Host::new(session),
            queue: VecDeque::new(),
            ready,
        }
    }
}

impl Backend for Inline {
    fn submit(&mut self, line: String) {
        self.queue.push_back(Job::Line(line));
    }

    fn ask(&mut self, q: Query) {
        self.queue.push_back(Job::Ask(q));
    }

    fn poll(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        if let Some(v) = self.ready.take() {
            out.push(Event::Session(WorkerEvent::Ready(v)));
        }
        match self.queue.pop_front() {
            Some(Job::Line(line)) => {
                out.push(Event::Session(WorkerEvent::Started { line: line.clone() }));
                let outcome = self.host.line(&line, &mut |_| true);
                out.push(Event::Session(WorkerEvent::Finished {
                    line,
                    outcome,
                    view: Box::new(self.host.session.view()),
                }));
            }
            Some(Job::Ask(q)) => out.push(Event::Answer(self.host.answer(&q, &mut |_| true))),
            None => {}
        }
        out
    }

    fn cancel(&mut self) {}

    fn pending(&self) -> usize {
        self.queue.len()
    }

    fn is_inline(&self) -> bool {
        true
    }
}

#[cfg(not(target_arch = "wasm32"))]
pub use threaded::Threaded;

#[cfg(not(target_arch = "wasm32"))]
mod threaded {
    use super::{Answer, Backend, Event, Host, Job, Query};
    use lcsd::session::{Session, WorkerEvent};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc::{channel, Receiver, Sender};
    use std::sync::Arc;
    use std::thread::JoinHandle;
    use std::time::{Duration, Instant};

    /// Progress reports are sent at most this often.
    const PROGRESS_EVERY: Duration = Duration::from_millis(40);

    /// The session on its own thread.
    pub struct Threaded {
        tx: Option<Sender<Job>>,
        rx: Receiver<Event>,
        cancel: Arc<AtomicBool>,
        pending: usize,
        handle: Option<JoinHandle<()>>,
    }

    impl Threaded {
        /// Moves `session` onto a new thread; `wake` is called after every event (e.g. to
        /// request a repaint).
        pub fn spawn(session: Session, wake: impl Fn() + Send + 'static) -> Threaded {
            let (tx, job_rx) = channel::<Job>();
            let (ev_tx, rx) = channel::<Event>();
            let cancel = Arc::new(AtomicBool::new(false));
            let flag = cancel.clone();
            let handle = std::thread::Builder::new()
                .name("lcsd-gui-session".into())
                .spawn(move || {
                    let send = |e: Event| {
                        let ok = ev_tx.send(e).is_ok();
                        wake();
                        ok
                    };
                    let mut host = Host::new(session);
                    send(Event::Session(WorkerEvent::Ready(Box::new(
                        host.session.view(),
                    ))));
                    while let Ok(job) = job_rx.recv() {
                        flag.store(false, Ordering::SeqCst);
                        let mut last = Instant::now() - PROGRESS_EVERY;
                        let mut on_progress = |p: &lcsd::session::Progress| {
                            if last.elapsed() >= PROGRESS_EVERY || p.done == p.total {
                                last = Instant::now();
                                send(Event::Session(WorkerEvent::Progress(p.clone())));
                            }
                            !flag.load(Ordering::SeqCst)
                        };
                        let ev = match job {
                            Job::Line(line) => {
                                send(Event::Session(WorkerEvent::Started { line: line.clone() }));
                                let outcome = host.line(&line, &mut on_progress);
                                Event::Session(WorkerEvent::Finished {
                                    line,
                                    outcome,
                                    view: Box::new(host.session.view()),
                                })
                            }
                            Job::Ask(q) => Event::Answer(host.answer(&q, &mut on_progress)),
                        };
                        if !send(ev) {
                            break;
                        }
                    }
                })
                .expect("spawning the GUI's session thread");
            Threaded {
                tx: Some(tx),
                rx,
                cancel,
                pending: 0,
                handle: Some(handle),
            }
        }

        fn send(&mut self, job: Job) {
            if let Some(tx) = &self.tx {
                if tx.send(job).is_ok() {
                    self.pending += 1;
                }
            }
        }
    }

    impl Backend for Threaded {
        fn submit(&mut self, line: String) {
            self.send(Job::Line(line));
        }

        fn ask(&mut self, q: Query) {
            self.send(Job::Ask(q));
        }

        fn poll(&mut self) -> Vec<Event> {
            let mut out = Vec::new();
            while let Ok(e) = self.rx.try_recv() {
                if matches!(
                    e,
                    Event::Session(WorkerEvent::Finished { .. })
                        | Event::Answer(Answer::CodeUsage(_))
                ) {
                    self.pending = self.pending.saturating_sub(1);
                }
                out.push(e);
            }
            out
        }

        fn cancel(&mut self) {
            self.cancel.store(true, Ordering::SeqCst);
        }

        fn pending(&self) -> usize {
            self.pending
        }
    }

    impl Drop for Threaded {
        fn drop(&mut self) {
            self.cancel();
            self.tx = None; // ends the thread's loop after the running job
            if let Some(h) = self.handle.take() {
                let _ = h.join();
            }
        }
    }
}
