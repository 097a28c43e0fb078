//! The job framework: cancel within 100 ms, a panic becomes a failed job, exactly one result.

use std::ops::ControlFlow;
use std::sync::mpsc;
use std::time::{Duration, Instant};
use surgemark::core::progress::Progress;
use surgemark::train::{JobError, JobEvent, JobOptions, spawn_job};

/// A fake long fit: 10 s of 1 ms "iterations", each reported through the callback, the way the
/// core's EM loops call `on_iter`.
fn long_fit(on_iter: &mut dyn FnMut(Progress) -> ControlFlow<()>) -> Result<u64, JobError> {
    let start = Instant::now();
    let mut it = 0u64;
    while start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(1));
        it += 1;
        let p = Progress {
            phase: "gmm em",
            step: it as usize,
            total: None,
            value: Some(-(it as f64)),
        };
        if on_iter(p).is_break() {
            return Err(JobError::Cancelled);
        }
    }
    Ok(it)
}

#[test]
fn cancel_takes_effect_within_100_ms() {
    let (tx, rx) = mpsc::channel::<JobEvent<u64>>();
    let handle = spawn_job(
        "fake-fit",
        JobOptions::default(),
        move |e| {
            let _ = tx.send(e);
        },
        |ctx| {
            let _ = ctx.stage("fake fit");
            long_fit(&mut ctx.on_progress())
        },
    )
    .expect("spawn");
    // Wait until the fit is demonstrably running (first progress event).
    let first = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("a progress event");
    assert!(matches!(first, JobEvent::Progress { .. }));
    std::thread::sleep(Duration::from_millis(100));
    let t0 = Instant::now();
    handle.cancel();
    let mut finished = 0;
    let mut latency = None;
    while let Ok(e) = rx.recv_timeout(Duration::from_secs(5)) {
        if let JobEvent::Finished { outcome, .. } = e {
            latency = Some(t0.elapsed());
            assert_eq!(outcome, Err(JobError::Cancelled));
            finished += 1;
        }
    }
    assert_eq!(finished, 1, "exactly one final result");
    let latency = latency.expect("finished");
    assert!(
        latency < Duration::from_millis(100),
        "cancel took {latency:?}"
    );
    handle.join();
}

#[test]
fn panic_becomes_failed_job_with_message() {
    let (tx, rx) = mpsc::channel::<JobEvent<u64>>();
    let handle = spawn_job(
        "panicky",
        JobOptions::default(),
        move |e| {
            let _ = tx.send(e);
        },
        |ctx| {
            let _ = ctx.stage("about to fail");
            let v: Vec<u64> = Vec::new();
            let i = v.len() + 3;
            if i > 2 {
                panic!("index {i} out of range in a fit");
            }
            Ok(1)
        },
    )
    .expect("spawn");
    let events: Vec<_> = rx.iter().collect();
    handle.join();
    let finished: Vec<_> = events
        .iter()
        .filter(|e| matches!(e, JobEvent::Finished { .. }))
        .collect();
    assert_eq!(finished.len(), 1);
    match finished[0] {
        JobEvent::Finished {
            outcome: Err(JobError::Panicked(m)),
            name,
            ..
        } => {
            assert!(m.contains("index 3 out of range"), "{m}");
            assert_eq!(name, "panicky");
        }
        other => panic!("expected a panicked outcome, got {other:?}"),
    }
    assert!(
        matches!(events.last(), Some(JobEvent::Finished { .. })),
        "Finished comes last"
    );
}

#[test]
fn exactly_one_result_and_rate_limited_progress() {
    let (tx, rx) = mpsc::channel::<JobEvent<(usize, Duration)>>();
    let opts = JobOptions {
        min_progress_interval: Duration::from_millis(20),
        ..JobOptions::default()
    };
    let handle = spawn_job(
        "counted",
        opts,
        move |e| {
            let _ = tx.send(e);
        },
        |ctx| {
            let _ = ctx.stage("loop");
            let start = Instant::now();
            let mut n = 0;
            // 2000 reports at least 0.1 ms apart (at least 200 ms, longer on a loaded machine): with a 20 ms
            // interval, far fewer events than reports. The count is checked against the time it really took, so
            // the test holds however slow the machine is.
            while n < 2000 || start.elapsed() < Duration::from_millis(200) {
                n += 1;
                let _ = ctx.fit(Progress {
                    phase: "em",
                    step: n,
                    total: None,
                    value: None,
                });
                std::thread::sleep(Duration::from_micros(100));
            }
            Ok((n, start.elapsed()))
        },
    )
    .expect("spawn");
    let events: Vec<_> = rx.iter().collect();
    handle.join();
    let progress = events
        .iter()
        .filter(|e| matches!(e, JobEvent::Progress { .. }))
        .count();
    let finished: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            JobEvent::Finished { outcome, .. } => Some(outcome.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(finished.len(), 1);
    let (n, took) = finished[0].clone().expect("ok");
    assert!(n >= 2000, "the loop ran {n} times");
    // At most one event per 20 ms interval (plus the first), at least a few over >= 200 ms.
    let most = (took.as_millis() / 20) as usize + 2;
    assert!(
        (3..=most).contains(&progress),
        "{progress} progress events for {n} reports in {took:?} (at most {most})"
    );
}

#[test]
fn error_outcome_is_reported_and_thread_is_named() {
    let (tx, rx) = mpsc::channel::<JobEvent<String>>();
    // In the foreground the body runs on the job's own named thread (in the background, on the job
    // pool's threads: see background_jobs_run_niced_on_their_own_pool).
    let handle = spawn_job(
        "named",
        JobOptions {
            background_priority: false,
            ..JobOptions::default()
        },
        move |e| {
            let _ = tx.send(e);
        },
        |_ctx| {
            let n = std::thread::current().name().unwrap_or("").to_string();
            if n == "surgemark-job-named" {
                Err(JobError::Failed(format!("thread {n}: no training data")))
            } else {
                Ok(n)
            }
        },
    )
    .expect("spawn");
    let events: Vec<_> = rx.iter().collect();
    handle.join();
    assert_eq!(events.len(), 1);
    match &events[0] {
        JobEvent::Finished {
            outcome: Err(JobError::Failed(m)),
            ..
        } => assert!(m.contains("surgemark-job-named")),
        other => panic!("{other:?}"),
    }
}

/// A background job runs below the UI's priority: its thread and the pool threads its parallel work
/// lands on are niced by JOB_NICE; with `background_priority: false` nothing changes.
#[cfg(target_os = "linux")]
#[test]
fn background_jobs_run_niced_on_their_own_pool() {
    use surgemark::train::job::{JOB_NICE, thread_nice};
    let base = thread_nice().expect("nice readable");
    let run = |background: bool| {
        let (tx, rx) = mpsc::channel::<JobEvent<Vec<(String, i32)>>>();
        let opts = JobOptions {
            background_priority: background,
            ..JobOptions::default()
        };
        let h = spawn_job(
            "nice",
            opts,
            move |e| {
                let _ = tx.send(e);
            },
            |_ctx| {
                let me = |_| {
                    let name = std::thread::current().name().unwrap_or("").to_string();
                    (name, thread_nice().unwrap_or(i32::MIN))
                };
                let (a, b) = rayon::join(|| me(0), || me(1));
                Ok(vec![me(2), a, b])
            },
        )
        .expect("spawn");
        let out = loop {
            if let JobEvent::Finished { outcome, .. } = rx.recv().expect("finished") {
                break outcome.expect("ok");
            }
        };
        h.join();
        out
    };
    let want = (base + JOB_NICE).min(19);
    for (name, nice) in run(true) {
        assert!(name.starts_with("surgemark-job-pool-"), "ran on {name}");
        assert_eq!(nice, want, "{name}");
    }
    for (name, nice) in run(false) {
        assert!(!name.starts_with("surgemark-job-pool-"), "ran on {name}");
        assert_eq!(nice, base, "{name}");
    }
}
