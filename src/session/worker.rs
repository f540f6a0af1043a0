//! A session on its own thread: a UI submits command lines and receives progress and outcomes
//! (with a fresh [`SessionView`] to draw) over channels, so that loading a checkpoint, a long
//! `run` or a `map` over a large dataset never freezes it. Commands run one at a time in the
//! order submitted, through [`Session::apply_line_with`], exactly as a script runs them.

use super::{Outcome, Progress, Session, SessionView};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Progress reports are sent at most this often.
const PROGRESS_EVERY: Duration = Duration::from_millis(40);

/// What the worker thread reports.
#[derive(Clone, Debug)]
pub enum WorkerEvent {
    /// The state before any command (sent once, first).
    Ready(Box<SessionView>),
    /// A command started.
    Started { line: String },
    /// Slow work advanced.
    Progress(Progress),
    /// A command finished; `view` is the state after it.
    Finished {
        line: String,
        outcome: Outcome,
        view: Box<SessionView>,
    },
}

/// Runs a [`Session`] on a background thread.
pub struct Worker {
    tx: Option<Sender<String>>,
    rx: Receiver<WorkerEvent>,
    cancel: Arc<AtomicBool>,
    pending: usize,
    handle: Option<JoinHandle<()>>,
}

impl Worker {
    /// Moves `session` onto a new thread.
    pub fn spawn(mut session: Session) -> Worker {
        let (tx, cmd_rx) = channel::<String>();
        let (ev_tx, rx) = channel::<WorkerEvent>();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let handle = std::thread::Builder::new()
            .name("lcsd-session".into())
            .spawn(move || {
                let _ = ev_tx.send(WorkerEvent::Ready(Box::new(session.view())));
                while let Ok(line) = cmd_rx.recv() {
                    flag.store(false, Ordering::SeqCst);
                    let _ = ev_tx.send(WorkerEvent::Started { line: line.clone() });
                    let mut last = Instant::now() - PROGRESS_EVERY;
                    let outcome = session.apply_line_with(&line, &mut |p| {
                        if last.elapsed() >= PROGRESS_EVERY || p.done == p.total {
                            last = Instant::now();
                            let _ = ev_tx.send(WorkerEvent::Progress(p.clone()));
                        }
                        !flag.load(Ordering::SeqCst)
                    });
                    let view = Box::new(session.view());
                    if ev_tx
                        .send(WorkerEvent::Finished {
                            line,
                            outcome,
                            view,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            })
            .expect("spawning the session thread");
        Worker {
            tx: Some(tx),
            rx,
            cancel,
            pending: 0,
            handle: Some(handle),
        }
    }

    /// Queues a command line.
    pub fn submit(&mut self, line: impl Into<String>) {
        if let Some(tx) = &self.tx {
            if tx.send(line.into()).is_ok() {
                self.pending += 1;
            }
        }
    }

    /// Asks the running command to stop early (a `run` keeps the steps taken).
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// Whether commands are queued or running.
    pub fn busy(&self) -> bool {
        self.pending > 0
    }

    /// Commands queued or running.
    pub fn pending(&self) -> usize {
        self.pending
    }

    fn note(&mut self, e: &WorkerEvent) {
        if matches!(e, WorkerEvent::Finished { .. }) {
            self.pending = self.pending.saturating_sub(1);
        }
    }

    /// The next event, if one is waiting.
    pub fn try_recv(&mut self) -> Option<WorkerEvent> {
        let e = self.rx.try_recv().ok()?;
        self.note(&e);
        Some(e)
    }

    /// The next event, waiting at most `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<WorkerEvent> {
        match self.rx.recv_timeout(timeout) {
            Ok(e) => {
                self.note(&e);
                Some(e)
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => None,
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.cancel();
        self.tx = None; // ends the thread's loop after the running command
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
