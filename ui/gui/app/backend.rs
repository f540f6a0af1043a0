//! Where the GUI's session lives. The app only submits command lines (a click is the line a
//! script would hold, `code N` for a code clicked in the codebook chart) and receives events; it
//! never touches the session itself. A line is parsed once, here, at the edge
//! ([`lcsd::session::Input::read`]); the session behind only sees what it parsed to.
//!
//! - [`Threaded`] (desktop): the session on [`lcsd::session::Worker`]'s thread (the same
//!   progress and cancel protocol as the TUI's). Loading, `run`, `map` and `code N` never freeze
//!   the window.
//! - [`Inline`] (the web, which has no threads, and deterministic tests): the same work on the UI
//!   thread, one command per frame, so the frame before a slow one already shows it as running.

use lcsd::session::{Input, Session, SessionView, WorkerEvent};
use std::collections::VecDeque;

/// What a backend reports: the session's own events, as [`lcsd::session::Worker`] sends them.
#[derive(Clone, Debug)]
pub enum Event {
    Session(WorkerEvent),
}

/// A session the app drives by command lines.
pub trait Backend {
    /// Queues a command line (run in order, after everything queued before).
    fn submit(&mut self, line: String);
    /// Everything reported since the last call; never blocks.
    fn poll(&mut self) -> Vec<Event>;
    /// Asks the running command to stop early (a `run` keeps the steps taken).
    fn cancel(&mut self);
    /// Commands queued or running.
    fn pending(&self) -> usize;
    /// Whether work runs on the UI thread (a long `run` then holds the frame).
    fn is_inline(&self) -> bool {
        false
    }
}

/// The session on the UI thread: one command per [`Backend::poll`]. (The desktop binary uses
/// [`Threaded`]; the web build and the tests use this.)
pub struct Inline {
    session: Session,
    queue: VecDeque<Input>,
    ready: Option<Box<SessionView>>,
}

impl Inline {
    pub fn new(session: Session) -> Inline {
        let ready = Some(Box::new(session.view()));
        Inline {
            session,
            queue: VecDeque::new(),
            ready,
        }
    }
}

impl Backend for Inline {
    fn submit(&mut self, line: String) {
        self.queue.push_back(Input::read(&line));
    }

    fn poll(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        if let Some(v) = self.ready.take() {
            out.push(Event::Session(WorkerEvent::Ready(v)));
        }
        if let Some(input) = self.queue.pop_front() {
            let line = input.line();
            out.push(Event::Session(WorkerEvent::Started { line: line.clone() }));
            let outcome = self.session.apply_input_with(input, &mut |_| true);
            out.push(Event::Session(WorkerEvent::Finished {
                line,
                outcome,
                view: Box::new(self.session.view()),
            }));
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
    use super::{Backend, Event};
    use lcsd::session::{Session, Worker};

    /// The session on [`Worker`]'s thread.
    pub struct Threaded {
        worker: Worker,
    }

    impl Threaded {
        /// Moves `session` onto the worker's thread; `wake` is called after every event (e.g.
        /// to request a repaint).
        pub fn spawn(session: Session, wake: impl Fn() + Send + 'static) -> Threaded {
            Threaded {
                worker: Worker::spawn_with_wake(session, wake),
            }
        }
    }

    impl Backend for Threaded {
        fn submit(&mut self, line: String) {
            self.worker.submit_line(&line);
        }

        fn poll(&mut self) -> Vec<Event> {
            let mut out = Vec::new();
            while let Some(e) = self.worker.try_recv() {
                out.push(Event::Session(e));
            }
            out
        }

        fn cancel(&mut self) {
            self.worker.cancel();
        }

        fn pending(&self) -> usize {
            self.worker.pending()
        }
    }
}
