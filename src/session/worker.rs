//! A session on its own thread: a UI submits [`Command`]s (or lines it parses on its own side,
//! [`Worker::submit_line`]: text is parsed once, at the edge) and receives progress and outcomes
//! (with a fresh [`SessionView`] to draw) over channels, so that loading a checkpoint, a long
//! `run` or a `map` over a large dataset never freezes it. Commands run one at a time in the
//! order submitted, through [`Session::apply_input_with`], exactly as a script runs them.
//!
//! Between commands, in the same order, it also runs a front end's read-only tasks
//! ([`Worker::run_task`]: the GUI's questions about the loaded data), with the same progress
//! reports and cancelling. A wake callback, called after every event, lets a UI that sleeps
//! between frames redraw.

use super::{Command, Input, Outcome, Progress, Session, SessionView};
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

/// A front end's work queued by [`Worker::run_task`].
type Task = Box<dyn FnOnce(&mut Session, &mut dyn FnMut(&Progress) -> bool) + Send>;

enum Job {
    Input(Input),
    Task(Task),
}

/// Runs a [`Session`] on a background thread.
pub struct Worker {
    tx: Option<Sender<Job>>,
    rx: Receiver<WorkerEvent>,
    cancel: Arc<AtomicBool>,
    pending: usize,
    handle: Option<JoinHandle<()>>,
}

impl Worker {
    /// Moves `session` onto a new thread.
    pub fn spawn(session: Session) -> Worker {
        Worker::spawn_with_wake(session, || {})
    }

    /// Moves `session` onto a new thread; `wake` is called after every event is sent and after
    /// every task (e.g. to ask a GUI for a repaint).
    pub fn spawn_with_wake(mut session: Session, wake: impl Fn() + Send + 'static) -> Worker {
        let (tx, job_rx) = channel::<Job>();
        let (ev_tx, rx) = channel::<WorkerEvent>();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let handle = std::thread::Builder::new()
            .name("lcsd-session".into())
            .spawn(move || {
                let send = |e: WorkerEvent| {
                    let ok = ev_tx.send(e).is_ok();
                    wake();
                    ok
                };
                send(WorkerEvent::Ready(Box::new(session.view())));
                while let Ok(job) = job_rx.recv() {
                    flag.store(false, Ordering::SeqCst);
                    let mut last = Instant::now() - PROGRESS_EVERY;
                    let mut on_progress = |p: &Progress| {
                        if last.elapsed() >= PROGRESS_EVERY || p.done == p.total {
                            last = Instant::now();
                            send(WorkerEvent::Progress(p.clone()));
                        }
                        !flag.load(Ordering::SeqCst)
                    };
                    match job {
                        Job::Input(input) => {
                            let line = input.line();
                            send(WorkerEvent::Started { line: line.clone() });
                            let outcome = session.apply_input_with(input, &mut on_progress);
                            let view = Box::new(session.view());
                            if !send(WorkerEvent::Finished {
                                line,
                                outcome,
                                view,
                            }) {
                                break;
                            }
                        }
                        Job::Task(task) => {
                            task(&mut session, &mut on_progress);
                            wake();
                        }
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

    /// Queues work for the worker's thread, to run after everything queued before it: `task`
    /// gets the session and a progress callback (reports go out as [`WorkerEvent::Progress`];
    /// `false` back means "cancelled, stop") and sends its result where it wants (e.g. its own
    /// channel); it sends no [`WorkerEvent`] of its own and is not counted in
    /// [`Worker::pending`]. Returns false when the thread has ended.
    pub fn run_task(
        &mut self,
        task: impl FnOnce(&mut Session, &mut dyn FnMut(&Progress) -> bool) + Send + 'static,
    ) -> bool {
        match &self.tx {
            Some(tx) => tx.send(Job::Task(Box::new(task))).is_ok(),
            None => false,
        }
    }

    /// Queues a command.
    pub fn submit(&mut self, cmd: Command) {
        self.submit_input(Input::Command(cmd));
    }

    /// Parses `line` here, on the caller's thread, and queues what it is: a command, or a
    /// comment or a line that is not a command, which give the outcome (and log entry) that
    /// [`Session::apply_line`] gives them, in their turn.
    pub fn submit_line(&mut self, line: &str) {
        self.submit_input(Input::read(line));
    }

    /// Queues a line parsed at the edge ([`Input::read`]).
    pub fn submit_input(&mut self, input: Input) {
        if let Some(tx) = &self.tx {
            if tx.send(Job::Input(input)).is_ok() {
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[test]
    fn tasks_run_in_order_with_commands_and_wake_the_ui_item4() {
        let wakes = Arc::new(AtomicUsize::new(0));
        let w2 = wakes.clone();
        let mut w = Worker::spawn_with_wake(Session::new(), move || {
            w2.fetch_add(1, Ordering::SeqCst);
        });
        let (tx, rx) = channel();
        w.submit(Command::Seed(5));
        let tx2 = tx.clone();
        assert!(w.run_task(move |s, _| tx2.send(s.view().seed).unwrap()));
        w.submit_line("seed 6");
        assert!(w.run_task(move |s, _| tx.send(s.view().seed).unwrap()));
        let got: Vec<u64> = (0..2)
            .map(|_| rx.recv_timeout(Duration::from_secs(30)).unwrap())
            .collect();
        assert_eq!(got, [5, 6], "each task sees the commands queued before it");
        let mut finished = 0;
        while finished < 2 {
            if let Some(WorkerEvent::Finished { .. }) = w.recv_timeout(Duration::from_secs(30)) {
                finished += 1;
            }
        }
        assert_eq!(w.pending(), 0, "tasks are not counted as commands");
        // Ready, 2 x (Started, Finished), 2 tasks (the last wake follows its event).
        let until = Instant::now() + Duration::from_secs(10);
        while wakes.load(Ordering::SeqCst) < 7 {
            assert!(
                Instant::now() < until,
                "{} wakes",
                wakes.load(Ordering::SeqCst)
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
