//! Batch runner: many independent runs in parallel with rayon (one run per task, parallel only at
//! the outer level). Each job validates its own inputs, so a bad patient or a failing run is
//! reported as that job's error while the rest complete; every job's result is identical to
//! running it alone (runs share nothing).

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use rayon::prelude::*;

use crate::closed_loop::{ControllerSpec, LoopReport};
use crate::control::ConstantSpeed;
use crate::error::{Error, Result};
use crate::params::Params;
use crate::protocol::{run_protocol, tune_speed, Protocol, ProtocolOutput, Tuning};
use crate::schedule::{ChangeSpec, Schedule, ShiftSpec};
use crate::sim::{simulate, SimConfig, SimOutput, SpeedProgram};

/// What a job runs.
#[derive(Debug, Clone)]
pub enum JobKind {
    /// A fixed speed program (the training protocol: off, then constant speed).
    Program(Vec<(f64, f64)>),
    /// Speed tuning only.
    Tune(Protocol),
    /// The paper's protocol with the constant-speed controller; `tuned` skips the tuning.
    Protocol {
        protocol: Protocol,
        tuned: Option<f64>,
    },
    /// The paper's protocol with a preload controller (measured or CNN feedback).
    ClosedLoop {
        protocol: Protocol,
        tuned: Option<f64>,
        controller: Box<ControllerSpec>,
    },
}

/// One run: raw parameter values and schedule data (validated inside the job) and the settings.
#[derive(Debug, Clone)]
pub struct Job {
    pub params: Vec<f64>,
    pub changes: Vec<ChangeSpec>,
    pub shifts: Vec<ShiftSpec>,
    pub cfg: SimConfig,
    pub kind: JobKind,
}

/// What a job produced.
#[derive(Debug, Clone)]
pub enum JobOutput {
    Sim(SimOutput),
    Tune(Tuning),
    Protocol(ProtocolOutput),
    ClosedLoop(ProtocolOutput, LoopReport),
}

/// Run one job (what the batch runs for each member).
pub fn run_job(job: &Job) -> Result<JobOutput> {
    let p = Params::from_slice(&job.params)?;
    let schedule = Schedule::from_specs(&job.changes, &job.shifts)?;
    match &job.kind {
        JobKind::Program(segments) => {
            let mut program = SpeedProgram::new(segments.clone())?;
            simulate(&p, &schedule, &job.cfg, &mut program).map(JobOutput::Sim)
        }
        JobKind::Tune(protocol) => {
            tune_speed(&p, &schedule, &job.cfg, protocol).map(JobOutput::Tune)
        }
        JobKind::Protocol { protocol, tuned } => {
            let mut c = ConstantSpeed::default();
            run_protocol(
                &p,
                &schedule,
                &job.cfg,
                protocol,
                &mut c,
                given_tuning(*tuned),
            )
            .map(JobOutput::Protocol)
        }
        JobKind::ClosedLoop {
            protocol,
            tuned,
            controller,
        } => {
            let mut c = controller.build(job.cfg.fs)?;
            let out = run_protocol(
                &p,
                &schedule,
                &job.cfg,
                protocol,
                &mut c,
                given_tuning(*tuned),
            )?;
            Ok(JobOutput::ClosedLoop(out, c.into_report()))
        }
    }
}

/// A tuning result standing for a speed found earlier.
fn given_tuning(tuned: Option<f64>) -> Option<Tuning> {
    tuned.map(|speed| Tuning {
        speed,
        co: f64::NAN,
        map: f64::NAN,
        in_box: false,
        candidates: vec![],
    })
}

/// Shared state of a running batch: finished results waiting to be collected, and counters.
///
/// With `backlog` > 0 a worker starts no job while `backlog` results wait to be collected, so a
/// consumer slower than the simulations (one writing files) holds at most `backlog` + threads
/// results in memory instead of all of them (a 120 s run's channels are 3.5 MB). A consumer takes
/// results with `take` (which lets waiting workers go on); `cancel` also releases them.
#[derive(Default)]
pub struct BatchState {
    pub finished: Mutex<Vec<(usize, Result<JobOutput>)>>,
    pub done: AtomicUsize,
    pub cancel: AtomicBool,
    /// Most results waiting before workers pause (0: no limit).
    pub backlog: usize,
    room: Condvar,
}

impl BatchState {
    /// A state whose workers pause while `backlog` results wait (0: never).
    #[must_use]
    pub fn with_backlog(backlog: usize) -> Self {
        BatchState {
            backlog,
            ..BatchState::default()
        }
    }

    /// The results finished since the last call (and room for the workers).
    pub fn take(&self) -> Vec<(usize, Result<JobOutput>)> {
        let items = match self.finished.lock() {
            Ok(mut f) => std::mem::take(&mut *f),
            Err(p) => std::mem::take(&mut *p.into_inner()),
        };
        self.room.notify_all();
        items
    }

    /// Stop starting new jobs (running ones finish) and release the workers waiting for room.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
        self.room.notify_all();
    }

    /// Block while the backlog is full (returns at once without a limit or once cancelled).
    fn wait_for_room(&self) {
        if self.backlog == 0 {
            return;
        }
        let Ok(mut f) = self.finished.lock() else {
            return;
        };
        while f.len() >= self.backlog && !self.cancel.load(Ordering::Relaxed) {
            // The timeout only guards against a missed wake-up; `take` and `cancel` notify.
            f = match self.room.wait_timeout(f, Duration::from_millis(100)) {
                Ok((g, _)) => g,
                Err(_) => return,
            };
        }
    }
}

/// Run `jobs` on `threads` worker threads (0 = rayon's default), pushing each result into `state`
/// as soon as it is ready (see `BatchState` for the backlog limit). A panic inside a job is caught
/// and reported as that job's error.
pub fn run_batch(jobs: &[Job], threads: usize, state: &Arc<BatchState>) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Format {
            field: "threads".into(),
            message: e.to_string(),
        })?;
    pool.install(|| {
        jobs.par_iter().enumerate().for_each(|(i, job)| {
            state.wait_for_room();
            if state.cancel.load(Ordering::Relaxed) {
                return;
            }
            // A panic leaves nothing of the job reused: its result is this error and the job (a
            // custom law inside it included) is only read.
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_job(job)))
                .unwrap_or_else(|_| {
                    Err(Error::Simulation {
                        time_s: f64::NAN,
                        message: "internal error (Rust panic)".into(),
                    })
                });
            if let Ok(mut f) = state.finished.lock() {
                f.push((i, r));
            }
            state.done.fetch_add(1, Ordering::Relaxed);
        });
    });
    Ok(())
}
