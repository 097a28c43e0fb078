//! Background jobs: one named worker thread per job, rate-limited progress, cancellation through an
//! `AtomicBool` checked in the progress callback, and exactly one final result per job.
//!
//! The body of a job runs under `catch_unwind`, so a panic in a fit becomes a [`JobOutcome::Failed`]
//! event instead of a dead thread and a UI waiting forever (STYLE.md, "Background work").
//!
//! Events go to a caller-supplied sink (`Fn(JobEvent<T>) + Send`), so the TUI can wrap them into its
//! own event enum on the channel its loop blocks on, the CLI can drive progress bars and tests can
//! collect them in a `Vec`.

use crate::core::progress::Progress;
use std::any::Any;
use std::fmt;
use std::ops::ControlFlow;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Identifier of a job, unique within the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JobId(pub u64);

impl fmt::Display for JobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "job {}", self.0)
    }
}

static NEXT_JOB_ID: AtomicU64 = AtomicU64::new(1);

/// A progress snapshot of a job, as the status area shows it:
/// "force states · gmm em 12/200 · ll -3.214" or "surgeme 5/16 · gmm em 7 · ll 1.02".
#[derive(Debug, Clone, PartialEq)]
pub struct JobProgress {
    /// Pipeline stage, e.g. "suturing: surgeme GMR".
    pub stage: String,
    /// Position within the stage (surgeme h of 16, fold f of F), when the stage has parts.
    pub part: Option<(usize, usize)>,
    /// The innermost fit's last report (EM iteration and log-likelihood, ...).
    pub fit: Option<Progress>,
}

impl JobProgress {
    pub fn stage(stage: impl Into<String>) -> Self {
        JobProgress {
            stage: stage.into(),
            part: None,
            fit: None,
        }
    }

    /// One line for a status area.
    pub fn summary(&self) -> String {
        let mut s = self.stage.clone();
        if let Some((i, n)) = self.part {
            s.push_str(&format!(" {i}/{n}"));
        }
        if let Some(p) = &self.fit {
            s.push_str(" · ");
            s.push_str(p.phase);
            match p.total {
                Some(t) => s.push_str(&format!(" {}/{}", p.step, t)),
                None => s.push_str(&format!(" {}", p.step)),
            }
            if let Some(v) = p.value {
                s.push_str(&format!(" · {v:.4}"));
            }
        }
        s
    }
}

/// Why a job did not produce a value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobError {
    /// The job was cancelled (by [`JobHandle::cancel`]) before it finished.
    #[error("cancelled")]
    Cancelled,
    /// The body returned an error.
    #[error("{0}")]
    Failed(String),
    /// The body panicked; the message is the panic payload.
    #[error("panicked: {0}")]
    Panicked(String),
}

/// The final result of a job.
pub type JobOutcome<T> = Result<T, JobError>;

/// What a job sends to its sink. Every job sends any number of `Progress` events followed by exactly
/// one `Finished`.
#[derive(Debug)]
pub enum JobEvent<T> {
    Progress {
        id: JobId,
        name: String,
        progress: JobProgress,
    },
    Finished {
        id: JobId,
        name: String,
        elapsed: Duration,
        outcome: JobOutcome<T>,
    },
}

impl<T> JobEvent<T> {
    pub fn id(&self) -> JobId {
        match self {
            JobEvent::Progress { id, .. } | JobEvent::Finished { id, .. } => *id,
        }
    }
}

/// Options of a job.
#[derive(Debug, Clone)]
pub struct JobOptions {
    /// Minimum interval between two progress events of the same stage (a new stage or part is always
    /// sent at once). A fit reporting every EM iteration must not flood the UI's channel.
    pub min_progress_interval: Duration,
    /// Run the body at a lower OS priority than the UI: the job thread and the threads of the
    /// job pool (a rayon pool of its own, which the body's parallel fits use) get nice
    /// [`JOB_NICE`] on Linux. With 2 cores, a retrain's parallel fits would otherwise take CPU
    /// time from the UI thread while it draws; niced, they give way whenever it wakes.
    pub background_priority: bool,
}

impl Default for JobOptions {
    fn default() -> Self {
        JobOptions {
            min_progress_interval: Duration::from_millis(50),
            background_priority: true,
        }
    }
}

/// The nice increment of background jobs (Linux; 0 = normal, 19 = lowest).
pub const JOB_NICE: i32 = 19;

/// Lower the calling thread's scheduling priority to the process's nice value (its main thread's)
/// plus [`JOB_NICE`], at most 19; a thread already that low stays as it is, so calling this again,
/// or from a thread that inherited it, changes nothing. On Linux a nice value belongs to a thread:
/// `setpriority(PRIO_PROCESS, tid, n)` changes only the thread `tid`, and new threads inherit their
/// creator's (setpriority(2), NOTES). Lowering one's own priority needs no privilege. Elsewhere this
/// does nothing.
pub fn lower_thread_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain system calls on this process's and this thread's ids; no memory is shared.
    unsafe {
        let main = nice_of(libc::getpid() as libc::id_t);
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        if let (Some(main), Some(now)) = (main, nice_of(tid)) {
            let want = (main + JOB_NICE).min(19);
            if now < want {
                let _ = libc::setpriority(libc::PRIO_PROCESS, tid, want);
            }
        }
    }
}

/// The nice value of thread `tid` (Linux). getpriority may legitimately return -1, so errno is
/// cleared first and checked after (getpriority(2)).
#[cfg(target_os = "linux")]
fn nice_of(tid: libc::id_t) -> Option<i32> {
    // SAFETY: a plain system call; errno is this thread's.
    unsafe {
        *libc::__errno_location() = 0;
        let p = libc::getpriority(libc::PRIO_PROCESS, tid);
        if p == -1 && *libc::__errno_location() != 0 {
            return None;
        }
        Some(p)
    }
}

/// The calling thread's nice value (Linux), `None` where it cannot be read.
pub fn thread_nice() -> Option<i32> {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid has no arguments and cannot fail.
    unsafe {
        nice_of(libc::syscall(libc::SYS_gettid) as libc::id_t)
    }
    #[cfg(not(target_os = "linux"))]
    None
}

/// The pool background jobs run their parallel work on: as many threads as rayon's global pool,
/// each at lower priority ([`lower_thread_priority`]). `None` if the threads cannot be started (the
/// job then runs on the global pool).
pub fn job_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("surgemark-job-pool-{i}"))
            .start_handler(|_| lower_thread_priority())
            .build()
            .ok()
    })
    .as_ref()
}

type Sink<T> = Box<dyn Fn(JobEvent<T>) + Send>;

/// Handed to a job's body: report progress, learn whether to stop.
pub struct JobContext<T> {
    id: JobId,
    name: String,
    cancel: Arc<AtomicBool>,
    sink: Sink<T>,
    options: JobOptions,
    current: JobProgress,
    last_sent: Option<Instant>,
    last_key: Option<(String, Option<(usize, usize)>)>,
}

impl<T> JobContext<T> {
    pub fn id(&self) -> JobId {
        self.id
    }

    /// True once [`JobHandle::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// `Err(JobError::Cancelled)` when cancelled, for `?` between stages.
    pub fn check(&self) -> Result<(), JobError> {
        if self.is_cancelled() {
            Err(JobError::Cancelled)
        } else {
            Ok(())
        }
    }

    /// Enter a stage (sent at once).
    pub fn stage(&mut self, stage: impl Into<String>) -> ControlFlow<()> {
        self.current = JobProgress::stage(stage);
        self.emit()
    }

    /// Set the part within the current stage (surgeme h of n; sent at once).
    pub fn part(&mut self, i: usize, n: usize) -> ControlFlow<()> {
        self.current.part = Some((i, n));
        self.current.fit = None;
        self.emit()
    }

    /// A fit's progress report (rate-limited). Returns `Break` when the job is cancelled, so it can
    /// be returned straight from a core fit's `on_iter` callback.
    pub fn fit(&mut self, p: Progress) -> ControlFlow<()> {
        self.current.fit = Some(p);
        self.emit()
    }

    /// A core-style callback (`&mut dyn FnMut(Progress) -> ControlFlow<()>`) bound to this job.
    pub fn on_progress(&mut self) -> impl FnMut(Progress) -> ControlFlow<()> + '_ {
        move |p| self.fit(p)
    }

    fn emit(&mut self) -> ControlFlow<()> {
        if self.is_cancelled() {
            return ControlFlow::Break(());
        }
        let key = (self.current.stage.clone(), self.current.part);
        let now = Instant::now();
        let due = match (self.last_sent, &self.last_key) {
            (Some(t), Some(k)) if *k == key => {
                now.duration_since(t) >= self.options.min_progress_interval
            }
            _ => true,
        };
        if due {
            (self.sink)(JobEvent::Progress {
                id: self.id,
                name: self.name.clone(),
                progress: self.current.clone(),
            });
            self.last_sent = Some(now);
            self.last_key = Some(key);
        }
        ControlFlow::Continue(())
    }
}

/// The caller's side of a running job.
#[derive(Debug)]
pub struct JobHandle {
    id: JobId,
    name: String,
    cancel: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl JobHandle {
    pub fn id(&self) -> JobId {
        self.id
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Ask the job to stop. It stops at its next progress report (fits report every iteration).
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// True once the worker thread has returned (its `Finished` event has been sent).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Wait for the worker thread to end. The result itself arrives through the sink.
    pub fn join(mut self) {
        if let Some(t) = self.thread.take() {
            // The body runs under catch_unwind and the sink call after it cannot unwind past
            // `run_job` except through a panicking sink; nothing to report then but the thread end.
            let _ = t.join();
        }
    }
}

fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".to_string()
    }
}

/// Start a job on a named thread (`surgemark-job-<name>`).
///
/// `body` gets a [`JobContext`] to report progress; it should pass `ctx.on_progress()` (or a closure
/// calling `ctx.fit`) to every long fit, so that a cancel takes effect at the fit's next iteration.
/// The sink receives the progress events and exactly one `Finished` event: the body's value, its
/// error, `Cancelled` if the cancel flag was set when it returned an error or when it returned at all
/// after a cancel, or `Panicked`.
pub fn spawn_job<T, F, S>(
    name: impl Into<String>,
    options: JobOptions,
    sink: S,
    body: F,
) -> std::io::Result<JobHandle>
where
    T: Send + 'static,
    F: FnOnce(&mut JobContext<T>) -> Result<T, JobError> + Send + 'static,
    S: Fn(JobEvent<T>) + Send + 'static,
{
    let name = name.into();
    let id = JobId(NEXT_JOB_ID.fetch_add(1, Ordering::Relaxed));
    let cancel = Arc::new(AtomicBool::new(false));
    let thread_name = format!("surgemark-job-{name}");
    let job_name = name.clone();
    let job_cancel = Arc::clone(&cancel);
    let thread = std::thread::Builder::new()
        .name(thread_name)
        .spawn(move || {
            let start = Instant::now();
            let mut ctx = JobContext {
                id,
                name: job_name.clone(),
                cancel: job_cancel,
                sink: Box::new(sink),
                options,
                current: JobProgress::stage(job_name.clone()),
                last_sent: None,
                last_key: None,
            };
            let background = ctx.options.background_priority;
            let pool = if background {
                lower_thread_priority();
                job_pool()
            } else {
                None
            };
            // catch_unwind inside the pool: a panic of the body (or of a parallel task, which rayon
            // re-raises in the body) becomes this job's one `Panicked` result.
            let run = || catch_unwind(AssertUnwindSafe(|| body(&mut ctx)));
            let result = match pool {
                Some(pool) => pool.install(run),
                None => run(),
            };
            let cancelled = ctx.is_cancelled();
            let outcome = match result {
                Ok(Ok(_)) if cancelled => Err(JobError::Cancelled),
                Ok(Ok(v)) => Ok(v),
                Ok(Err(_)) if cancelled => Err(JobError::Cancelled),
                Ok(Err(e)) => Err(e),
                Err(payload) => Err(JobError::Panicked(panic_message(payload.as_ref()))),
            };
            (ctx.sink)(JobEvent::Finished {
                id,
                name: job_name,
                elapsed: start.elapsed(),
                outcome,
            });
        })?;
    Ok(JobHandle {
        id,
        name,
        cancel,
        thread: Some(thread),
    })
}

/// The jobs a UI knows about: the latest progress of the running ones and the outcome summary of
/// the finished ones, for a status area.
#[derive(Debug, Default)]
pub struct JobBoard {
    running: Vec<(JobHandle, Option<JobProgress>)>,
    /// Last finished jobs, newest last: (name, one-line outcome, ok?).
    pub finished: Vec<(String, String, bool)>,
}

impl JobBoard {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn add(&mut self, handle: JobHandle) {
        self.running.push((handle, None));
    }

    pub fn is_busy(&self) -> bool {
        !self.running.is_empty()
    }

    pub fn running_names(&self) -> impl Iterator<Item = &str> {
        self.running.iter().map(|(h, _)| h.name())
    }

    /// Is a job of this name running?
    pub fn is_running(&self, name: &str) -> bool {
        self.running.iter().any(|(h, _)| h.name() == name)
    }

    /// Record an event. Returns the outcome of a `Finished` event for the caller to use.
    pub fn apply<T>(&mut self, event: JobEvent<T>) -> Option<(String, JobOutcome<T>)> {
        match event {
            JobEvent::Progress { id, progress, .. } => {
                if let Some(slot) = self.running.iter_mut().find(|(h, _)| h.id() == id) {
                    slot.1 = Some(progress);
                }
                None
            }
            JobEvent::Finished {
                id,
                name,
                elapsed,
                outcome,
            } => {
                if let Some(i) = self.running.iter().position(|(h, _)| h.id() == id) {
                    let (h, _) = self.running.remove(i);
                    h.join();
                }
                let (line, ok) = match &outcome {
                    Ok(_) => (
                        format!("{name}: done in {:.2} s", elapsed.as_secs_f64()),
                        true,
                    ),
                    Err(e) => (format!("{name}: {e}"), false),
                };
                self.finished.push((name.clone(), line, ok));
                if self.finished.len() > 16 {
                    self.finished.remove(0);
                }
                Some((name, outcome))
            }
        }
    }

    /// Cancel every running job (the TUI's cancel key).
    pub fn cancel_all(&self) {
        for (h, _) in &self.running {
            h.cancel();
        }
    }

    /// One line per running job for a status area.
    pub fn status_lines(&self) -> Vec<String> {
        self.running
            .iter()
            .map(|(h, p)| match p {
                Some(p) => format!("{}: {}", h.name(), p.summary()),
                None => format!("{}: starting", h.name()),
            })
            .collect()
    }
}
