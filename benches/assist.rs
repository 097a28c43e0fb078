//! What the annotator waits for while tapping and correcting (issue #28): a 5-minute trial at the
//! segmenter's 10 Hz (3000 frames), 15 gestures × 3 sub-states, a left-to-right grammar like the
//! fitted chains, 30 taps. `cargo bench --bench assist`; figures in docs/benchmarks.md. The lattice is
//! synthetic (seeded): the cost depends on its shape, not on its values.
use criterion::{Criterion, criterion_group, criterion_main};
use surgemark::pipeline::assist::{Clamp, Lattice, Tap};

fn lattice() -> Lattice {
    let (labels, k, frames) = (15usize, 3usize, 3000usize);
    let ns = labels * k;
    let mut state = 42u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let em: Vec<f64> = (0..frames * ns).map(|_| -5.0 * next()).collect();
    // Each sub-state stays (0.9) or moves on (0.1); the last sub-state of a label leaves to the first
    // sub-state of any other label.
    let mut trans = vec![f64::NEG_INFINITY; ns * ns];
    for l in 0..labels {
        for a in 0..k {
            let s = l * k + a;
            trans[s * ns + s] = 0.9f64.ln();
            if a + 1 < k {
                trans[s * ns + s + 1] = 0.1f64.ln();
            } else {
                for m in (0..labels).filter(|&m| m != l) {
                    trans[s * ns + m * k] = (0.1 / (labels - 1) as f64).ln();
                }
            }
        }
    }
    let start: Vec<f64> = (0..ns)
        .map(|s| {
            if s % k == 0 {
                -(labels as f64).ln()
            } else {
                f64::NEG_INFINITY
            }
        })
        .collect();
    Lattice::new(labels, k, 3, frames * 3, em, start, trans)
}

fn bench(c: &mut Criterion) {
    let l = lattice();
    let taps: Vec<Tap> = (0..30)
        .map(|i| Tap {
            frame: i * 300 + 150,
            label: i % 15,
        })
        .collect();
    let clamps: Vec<Clamp> = (0..10)
        .map(|i| Clamp {
            start: i * 900,
            end: i * 900 + 400,
            label: Some(i % 15),
        })
        .collect();
    c.bench_function("align 30 taps, 5-minute trial", |b| {
        b.iter(|| l.align_taps(std::hint::black_box(&taps)).unwrap())
    });
    c.bench_function(
        "constrained Viterbi, 10 manual segments, 5-minute trial",
        |b| b.iter(|| l.decode_constrained(std::hint::black_box(&clamps), &[])),
    );
    c.bench_function("label posteriors (confidence), 5-minute trial", |b| {
        b.iter(|| l.label_posteriors(std::hint::black_box(&clamps), &[]))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
