//! The batch runner's backlog limit: workers pause while `backlog` results wait to be collected,
//! every job still runs once, results equal those of an unlimited batch, and `cancel` releases
//! workers that wait for room.

use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use lvadcore::batch::{run_batch, BatchState, Job, JobKind, JobOutput};
use lvadcore::sim::SimConfig;
use lvadcore::Preset;

fn job(speed: f64) -> Job {
    Job {
        params: Preset::Default.params().to_vec(),
        changes: vec![],
        shifts: vec![],
        cfg: SimConfig {
            duration: 2.0,
            ..SimConfig::default()
        },
        kind: JobKind::Program(vec![(0.0, speed)]),
    }
}

/// The sum of the first channel: a bit-exact fingerprint of a run.
fn channel0_sum(out: &JobOutput) -> f64 {
    match out {
        JobOutput::Sim(s) => s.channels[0].iter().sum::<f64>(),
        _ => panic!("not a simulation"),
    }
}

#[test]
fn backlog_bounds_waiting_results_and_loses_none() {
    let jobs: Vec<Job> = (0..12)
        .map(|i| job(2000.0 + 100.0 * f64::from(i)))
        .collect();
    let (backlog, threads) = (2, 2);
    let state = Arc::new(BatchState::with_backlog(backlog));
    let st = Arc::clone(&state);
    let js = jobs.clone();
    let handle = thread::spawn(move || run_batch(&js, threads, &st));
    // A slow consumer: look at the waiting results often, collect them rarely.
    let mut got = Vec::new();
    let mut most_waiting = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while got.len() < jobs.len() && Instant::now() < deadline {
        for _ in 0..20 {
            most_waiting = most_waiting.max(state.finished.lock().unwrap().len());
            thread::sleep(Duration::from_millis(5));
        }
        got.extend(state.take());
    }
    handle.join().unwrap().unwrap();
    assert!(
        most_waiting <= backlog + threads,
        "{most_waiting} results waited (backlog {backlog}, {threads} threads)"
    );
    let mut idx: Vec<usize> = got.iter().map(|(i, _)| *i).collect();
    idx.sort_unstable();
    assert_eq!(idx, (0..jobs.len()).collect::<Vec<_>>());
    // The same numbers as an unlimited batch.
    let free = Arc::new(BatchState::default());
    run_batch(&jobs, threads, &free).unwrap();
    let mut reference = free.take();
    reference.sort_by_key(|(i, _)| *i);
    got.sort_by_key(|(i, _)| *i);
    for ((i, a), (_, b)) in got.iter().zip(&reference) {
        let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
        assert!(
            channel0_sum(a).to_bits() == channel0_sum(b).to_bits(),
            "job {i}"
        );
    }
}

#[test]
fn cancel_releases_workers_waiting_for_room() {
    let jobs: Vec<Job> = (0..12).map(|_| job(2600.0)).collect();
    let state = Arc::new(BatchState::with_backlog(1));
    let st = Arc::clone(&state);
    let handle = thread::spawn(move || run_batch(&jobs, 2, &st));
    // Nobody collects: the workers fill the backlog and wait.
    let deadline = Instant::now() + Duration::from_secs(60);
    while state.finished.lock().unwrap().is_empty() && Instant::now() < deadline {
        thread::sleep(Duration::from_millis(10));
    }
    thread::sleep(Duration::from_millis(200));
    state.cancel();
    let t = Instant::now();
    handle.join().unwrap().unwrap();
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "the batch did not end after cancel"
    );
    let waiting = state.take().len();
    assert!(
        (1..12).contains(&waiting),
        "{waiting} results: the backlog did not hold the workers"
    );
}
