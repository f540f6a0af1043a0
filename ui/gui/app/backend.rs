//! Where the GUI's session lives. The app only submits command lines (and read-only questions)
//! and receives events; it never touches the session itself.
//!
//! - [`Threaded`] (desktop): the session on [`lcsd::session::Worker`]'s thread (the same
//!   `apply_line_with`, progress and cancel protocol as the TUI's), the GUI's read-only questions
//!   run between commands as worker tasks. Loading, `run` and `map` never freeze the window.
//! - [`Inline`] (the web, which has no threads, and deterministic tests): the same work on the UI
//!   thread, one job per frame, so the frame before a slow job already shows it as running.

use lcsd::session::{code_usage, CodeUsage, Progress, Session, SessionView, WorkerEvent};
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

/// The skills of every dataset episode, computed for a code question and kept until the next
/// `load` (they change only with the checkpoint or the dataset).
type Skills = Option<Arc<Vec<Vec<u32>>>>;

/// Answers `q` about `session`, computing the skills into `skills` when they are not there.
fn answer(
    session: &Session,
    skills: &mut Skills,
    q: &Query,
    on_progress: &mut dyn FnMut(&Progress) -> bool,
) -> Answer {
    match *q {
        Query::CodeUsage(code) => {
            let ids = match skills {
                Some(s) => Ok(s.clone()),
                None => session
                    .dataset_skill_ids(on_progress)
                    .map(Arc::new)
                    .inspect(|s| *skills = Some(s.clone())),
            };
            Answer::CodeUsage(ids.and_then(|s| {
                let ds = session
                    .dataset()
                    .ok_or_else(|| "no dataset loaded: `load data PATH` first".to_string())?;
                Ok(code_usage(ds, &s, code))
            }))
        }
    }
}

enum Job {
    Line(String),
    Ask(Query),
}

/// The session on the UI thread: one job per [`Backend::poll`]. (The desktop binary uses
/// [`Threaded`]; the web build and the tests use this.)
#[cfg_attr(not(any(test, target_arch = "wasm32")), allow(dead_code))]
pub struct Inline {
    session: Session,
    skills: Skills,
    queue: VecDeque<Job>,
    ready: Option<Box<SessionView>>,
}

#[cfg_attr(not(any(test, target_arch = "wasm32")), allow(dead_code))]
impl Inline {
    pub fn new(session: Session) -> Inline {
        let ready = Some(Box::new(session.view()));
        Inline {
            session,
            skills: None,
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
                let outcome = self.session.apply_line_with(&line, &mut |_| true);
                if outcome.command.starts_with("load ") {
                    self.skills = None;
                }
                out.push(Event::Session(WorkerEvent::Finished {
                    line,
                    outcome,
                    view: Box::new(self.session.view()),
                }));
            }
            Some(Job::Ask(q)) => out.push(Event::Answer(answer(
                &self.session,
                &mut self.skills,
                &q,
                &mut |_| true,
            ))),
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
    use super::{answer, Answer, Backend, Event, Query, Skills};
    use lcsd::session::{parse, Command, Session, Worker};
    use std::sync::mpsc::{channel, Receiver, Sender};
    use std::sync::{Arc, Mutex};

    /// The skills cache and the number of `load` lines submitted when it was filled.
    type Cache = Arc<Mutex<(u64, Skills)>>;

    /// The session on [`Worker`]'s thread; questions run there as tasks between commands.
    pub struct Threaded {
        worker: Worker,
        answers: Receiver<Answer>,
        answer_tx: Sender<Answer>,
        /// Questions asked and not yet answered.
        asked: usize,
        /// `load` lines submitted so far: a question asked after one must not use skills
        /// computed before it (it runs after the load, the worker keeping the order).
        loads: u64,
        cache: Cache,
    }

    impl Threaded {
        /// Moves `session` onto the worker's thread; `wake` is called after every event (e.g.
        /// to request a repaint).
        pub fn spawn(session: Session, wake: impl Fn() + Send + 'static) -> Threaded {
            let (answer_tx, answers) = channel();
            Threaded {
                worker: Worker::spawn_with_wake(session, wake),
                answers,
                answer_tx,
                asked: 0,
                loads: 0,
                cache: Arc::new(Mutex::new((0, None))),
            }
        }
    }

    impl Backend for Threaded {
        fn submit(&mut self, line: String) {
            if matches!(
                parse(&line),
                Ok(Command::LoadCheckpoint(_) | Command::LoadData(_))
            ) {
                self.loads += 1;
            }
            self.worker.submit(line);
        }

        fn ask(&mut self, q: Query) {
            let (tx, cache, loads) = (self.answer_tx.clone(), self.cache.clone(), self.loads);
            let queued = self.worker.run_task(move |session, on_progress| {
                // A poisoned lock only means an earlier question panicked; its cache is still
                // a cache (or empty).
                let mut c = cache.lock().unwrap_or_else(|e| e.into_inner());
                if c.0 != loads {
                    *c = (loads, None);
                }
                let _ = tx.send(answer(session, &mut c.1, &q, on_progress));
            });
            if queued {
                self.asked += 1;
            }
        }

        fn poll(&mut self) -> Vec<Event> {
            let mut out = Vec::new();
            while let Some(e) = self.worker.try_recv() {
                out.push(Event::Session(e));
            }
            while let Ok(a) = self.answers.try_recv() {
                self.asked = self.asked.saturating_sub(1);
                out.push(Event::Answer(a));
            }
            out
        }

        fn cancel(&mut self) {
            self.worker.cancel();
        }

        fn pending(&self) -> usize {
            self.worker.pending() + self.asked
        }
    }
}
