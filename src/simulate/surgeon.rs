//! Simulated surgeons: each has a skill level and a personal style drawn once (per dataset seed) from the
//! distribution of that level. Skill is a property of how the motion is generated — movement duration,
//! endpoint accuracy and corrective submovements, path detours, hesitations, errors, and (modestly) tremor —
//! never a label painted on afterwards.
//!
//! The levels follow what is reported for real trainees on the da Vinci (e.g. JIGSAWS, Gao et al. 2014;
//! Reiley et al. 2011): novices take roughly twice as long as experts, with longer and less efficient paths
//! and more idle time; physiological tremor (8–12 Hz) is present in everyone and is small on the patient side
//! because of motion scaling and the da Vinci's tremor filter, so it is a weak cue.

use super::{normal, uniform};
use crate::session::Skill;
use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How one surgeon moves.
#[derive(Debug, Clone, PartialEq)]
pub struct Style {
    /// Multiplier on nominal movement durations (≈ 1.1–1.35 for experts, about twice that for novices).
    pub speed: f64,
    /// Standard deviation of the primary submovement's endpoint error, as a fraction of the distance.
    pub endpoint_error: f64,
    /// Floor of that error in metres.
    pub min_error: f64,
    /// Error of each corrective submovement as a fraction of the error it corrects.
    pub correction_error: f64,
    /// Lateral detour of a reach as a fraction of its distance (path inefficiency).
    pub detour: f64,
    /// Probability of a hesitation pause before a gesture or between its steps.
    pub hesitation: f64,
    /// Range of a pause in seconds.
    pub pause_s: (f64, f64),
    /// RMS physiological tremor at the master hand, metres.
    pub tremor_m: f64,
    /// Multiplier on the probability of errors (dropped needle, regrasp, failed insertion, missed loop).
    pub error_rate: f64,
    /// Log-normal σ of trial-to-trial and gesture-to-gesture duration variation.
    pub variability: f64,
    /// Preferred jaw opening when reaching for an object, rad.
    pub jaw_open: f64,
    /// Where this surgeon tends to hold the tools, added to the scene's rest positions (m).
    pub workspace_offset: Vector3<f64>,
    /// Probability of the optional extra gestures a careful surgeon adds (G9 helping to tighten, G8 checks).
    pub extra_gestures: f64,
}

/// A simulated surgeon.
#[derive(Debug, Clone, PartialEq)]
pub struct Surgeon {
    pub id: String,
    pub skill: Skill,
    pub style: Style,
}

impl Surgeon {
    /// Draw the style of surgeon `id` at `skill` from the dataset seed's generator for that surgeon.
    pub fn draw(rng: &mut ChaCha8Rng, id: &str, skill: Skill) -> Surgeon {
        let u = |rng: &mut ChaCha8Rng, a: f64, b: f64| uniform(rng, a, b);
        let style = match skill {
            Skill::Expert => Style {
                speed: u(rng, 1.1, 1.35),
                endpoint_error: u(rng, 0.03, 0.06),
                min_error: u(rng, 1.5e-4, 3e-4),
                correction_error: u(rng, 0.15, 0.3),
                detour: u(rng, 0.02, 0.05),
                hesitation: u(rng, 0.03, 0.08),
                pause_s: (0.2, 0.7),
                tremor_m: u(rng, 40e-6, 60e-6),
                error_rate: u(rng, 0.15, 0.3),
                variability: u(rng, 0.07, 0.11),
                jaw_open: u(rng, 0.6, 0.8),
                workspace_offset: Vector3::zeros(),
                extra_gestures: u(rng, 0.05, 0.2),
            },
            Skill::Intermediate => Style {
                speed: u(rng, 1.6, 1.95),
                endpoint_error: u(rng, 0.06, 0.1),
                min_error: u(rng, 3e-4, 5e-4),
                correction_error: u(rng, 0.25, 0.4),
                detour: u(rng, 0.05, 0.1),
                hesitation: u(rng, 0.12, 0.2),
                pause_s: (0.4, 1.6),
                tremor_m: u(rng, 55e-6, 85e-6),
                error_rate: u(rng, 0.5, 0.8),
                variability: u(rng, 0.1, 0.15),
                jaw_open: u(rng, 0.65, 0.9),
                workspace_offset: Vector3::zeros(),
                extra_gestures: u(rng, 0.15, 0.3),
            },
            Skill::Novice => Style {
                speed: u(rng, 2.1, 2.7),
                endpoint_error: u(rng, 0.1, 0.16),
                min_error: u(rng, 4e-4, 8e-4),
                correction_error: u(rng, 0.3, 0.5),
                detour: u(rng, 0.09, 0.16),
                hesitation: u(rng, 0.25, 0.4),
                pause_s: (0.8, 3.5),
                tremor_m: u(rng, 70e-6, 120e-6),
                error_rate: u(rng, 0.9, 1.2),
                variability: u(rng, 0.14, 0.2),
                jaw_open: u(rng, 0.7, 1.0),
                workspace_offset: Vector3::zeros(),
                extra_gestures: u(rng, 0.2, 0.35),
            },
        };
        let spread = match skill {
            Skill::Expert => 0.003,
            Skill::Intermediate => 0.005,
            Skill::Novice => 0.007,
        };
        let workspace_offset = Vector3::new(
            spread * normal(rng),
            spread * normal(rng),
            0.5 * spread * normal(rng),
        );
        // A little idiosyncrasy on top of the level's distribution: some people are simply quicker.
        let personal: f64 = rng.gen_range(-0.04..0.04);
        Surgeon {
            id: id.to_string(),
            skill,
            style: Style {
                workspace_offset,
                speed: style.speed * (1.0 + personal),
                ..style
            },
        }
    }
}
