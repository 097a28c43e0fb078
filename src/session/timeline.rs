//! Session-level time sanity: a stream whose messages lie hours away from every other stream is dropped.
//!
//! The per-stream rules of [`crate::session::mcap::read`] cannot see a stream that is wrong as a whole: a
//! `/robot_description` published once, latched, with no log time (time 0) in a wall-clock recording, or a
//! stream recorded on another machine's clock five hours off. Either makes the session's time range, and so its
//! duration and every plot's x axis, span the distance between the two clocks (1.7e9 s for time 0).
//!
//! The rule: take each non-empty stream's time span `[first, last]`, sort the spans by start and join them into
//! groups, a span joining the current group when it starts at most [`OUTLIER_GAP_NS`] (1 hour, the same window
//! that decides whether a `header.stamp` belongs to the log time) after the group's latest end. One group is the
//! recording. With several groups, the recording is the group with the most messages (ties: more streams, then
//! the earlier group); every stream of another group is an outlier. An outlier's messages are dropped — there is
//! no way to know where on the recording's time line they belong, and moving them by a guessed offset would
//! invent times — and the stream is kept with no messages and no channels, so its topic and type still show
//! but no group, plot or export picks it up. Each outlier is a
//! warning naming the topic, how many messages it had, where they were and how far that is from the recording.
//!
//! A stream that starts late, ends early, or has a few messages anywhere within the recording (or within an hour
//! of it) overlaps the recording's group and is kept; a recording whose every stream pauses for hours is one
//! group (each stream's span bridges the pause) and is kept whole.

use super::Stream;

/// Largest distance between a stream and the rest of the recording at which it is still part of it.
pub const OUTLIER_GAP_NS: i64 = 3_600 * 1_000_000_000;

/// Streams joined into one group: their common span, members and message count.
struct Group {
    start: i64,
    end: i64,
    streams: Vec<usize>,
    messages: usize,
}

/// Drop the messages of streams that lie more than [`OUTLIER_GAP_NS`] away from the recording (see the module
/// docs). Returns one warning per outlier stream.
pub fn drop_outlier_streams(streams: &mut [Stream]) -> Vec<String> {
    let mut spans: Vec<(i64, i64, usize)> = streams
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            // Timestamps are non-decreasing after loading, but min/max cost nothing and hold either way.
            let lo = s.timestamps.iter().copied().min()?;
            let hi = s.timestamps.iter().copied().max()?;
            Some((lo, hi, i))
        })
        .collect();
    if spans.len() < 2 {
        return Vec::new();
    }
    spans.sort_unstable();
    let mut groups: Vec<Group> = Vec::new();
    for (lo, hi, i) in spans {
        match groups.last_mut() {
            Some(g) if lo.saturating_sub(g.end) <= OUTLIER_GAP_NS => {
                g.end = g.end.max(hi);
                g.streams.push(i);
                g.messages += streams[i].len();
            }
            _ => groups.push(Group {
                start: lo,
                end: hi,
                streams: vec![i],
                messages: streams[i].len(),
            }),
        }
    }
    if groups.len() < 2 {
        return Vec::new();
    }
    let main = groups
        .iter()
        .enumerate()
        // max_by_key keeps the last maximum; the reversed index makes it the earliest group among ties.
        .max_by_key(|(gi, g)| (g.messages, g.streams.len(), std::cmp::Reverse(*gi)))
        .map(|(gi, _)| gi)
        .expect("there are at least two groups");
    let (rec_start, rec_end) = (groups[main].start, groups[main].end);
    let kept = groups[main].streams.len();
    let mut warnings = Vec::new();
    for (gi, g) in groups.iter().enumerate() {
        if gi == main {
            continue;
        }
        for &si in &g.streams {
            let s = &mut streams[si];
            let n = s.len();
            let (lo, hi) = (s.timestamps[0], s.timestamps[n - 1]);
            let at = if lo == 0 && hi == 0 {
                "at time 0 (no log time or stamp was set)".to_string()
            } else if lo == hi {
                format!("at {}", fmt_time(lo))
            } else {
                format!("from {} to {}", fmt_time(lo), fmt_time(hi))
            };
            let (distance, side) = if hi < rec_start {
                (rec_start.saturating_sub(hi), "before")
            } else {
                (lo.saturating_sub(rec_end), "after")
            };
            warnings.push(format!(
                "topic {}: its {n} {} {at}, {} {side} the rest of the recording ({} to {}, {kept} {}); \
                 {} dropped so that the session's time line is the recording's",
                s.topic,
                if n == 1 { "message is" } else { "messages are" },
                fmt_distance(distance),
                fmt_time(rec_start),
                fmt_time(rec_end),
                if kept == 1 { "stream" } else { "streams" },
                if n == 1 { "it was" } else { "they were" },
            ));
            s.timestamps.clear();
            // Without its channels the stream is in no channel group, plot or export: the topic and type stay.
            s.channels.clear();
        }
    }
    warnings
}

/// A time on the recording's clock, in seconds.
fn fmt_time(ns: i64) -> String {
    format!("{:.3} s", ns as f64 * 1e-9)
}

/// A distance of an hour or more, in hours (and years when it is more than one).
fn fmt_distance(ns: i64) -> String {
    let h = ns as f64 / 3.6e12;
    let years = h / (24.0 * 365.25);
    if years >= 1.0 {
        format!("{h:.0} h ({years:.1} years)")
    } else {
        format!("{h:.2} h")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Channel;

    const T0: i64 = 1_718_000_000_000_000_000;
    const S: i64 = 1_000_000_000;

    fn stream(topic: &str, ts: Vec<i64>) -> Stream {
        let values = ts.iter().map(|&t| t as f64).collect();
        Stream {
            topic: topic.to_string(),
            schema: String::new(),
            timestamps: ts,
            channels: vec![Channel {
                name: "x".to_string(),
                values,
            }],
        }
    }

    fn regular(topic: &str, start: i64, n: i64, period: i64) -> Stream {
        stream(topic, (0..n).map(|k| start + k * period).collect())
    }

    #[test]
    fn single_message_at_time_zero_is_dropped() {
        let mut s = vec![
            stream("/robot_description", vec![0]),
            regular("/a", T0, 100, S / 100),
            regular("/b", T0 + S / 2, 100, S / 100),
        ];
        let w = drop_outlier_streams(&mut s);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].starts_with("topic /robot_description: its 1 message is at time 0"));
        assert!(w[0].contains("477222 h (54.4 years) before"), "{}", w[0]);
        assert!(w[0].contains("2 streams"), "{}", w[0]);
        assert!(s[0].is_empty() && s[0].channels.is_empty());
        assert_eq!(s[1].len(), 100);
        assert_eq!(s[2].len(), 100);
    }

    #[test]
    fn stream_five_hours_later_is_dropped_and_the_distance_named() {
        let mut s = vec![
            regular("/a", T0, 200, S / 100),
            regular("/late", T0 + 5 * 3600 * S, 50, S / 100),
            regular("/b", T0, 200, S / 100),
        ];
        let w = drop_outlier_streams(&mut s);
        assert_eq!(w.len(), 1, "{w:?}");
        // The recording ends at T0 + 1.99 s; the late stream starts 5 h after T0.
        assert!(w[0].starts_with("topic /late: its 50 messages are from "));
        assert!(w[0].contains("5.00 h after"), "{}", w[0]);
        assert!(s[1].is_empty() && s[1].channels.is_empty());
        assert_eq!(s[0].len() + s[2].len(), 400);
        assert_eq!(s[0].channels[0].values.len(), 200);
    }

    #[test]
    fn late_start_short_streams_and_sparse_messages_are_kept() {
        let mut s = vec![
            regular("/a", T0, 3600, S), // one hour at 1 Hz
            regular("/late", T0 + 1800 * S, 10, S),
            stream("/once", vec![T0 + 600 * S]),
            // Starts 50 minutes after the recording ends: within the 1-hour window.
            regular("/after", T0 + 3599 * S + 3000 * S, 5, S),
        ];
        assert!(drop_outlier_streams(&mut s).is_empty());
        assert_eq!(s.iter().map(Stream::len).sum::<usize>(), 3600 + 10 + 1 + 5);
    }

    #[test]
    fn a_pause_of_every_stream_is_kept() {
        let both = |topic| {
            let mut ts: Vec<i64> = (0..10).map(|k| T0 + k * S).collect();
            ts.extend((0..10).map(|k| T0 + 3 * 3600 * S + k * S));
            stream(topic, ts)
        };
        let mut s = vec![both("/a"), both("/b")];
        assert!(drop_outlier_streams(&mut s).is_empty());
        assert_eq!(s[0].len() + s[1].len(), 40);
    }

    #[test]
    fn simulation_time_from_zero_is_one_group() {
        let mut s = vec![
            stream("/robot_description", vec![0]),
            regular("/a", 0, 100, S / 100),
        ];
        assert!(drop_outlier_streams(&mut s).is_empty());
        assert_eq!(s[0].len(), 1);
    }

    #[test]
    fn the_group_with_more_messages_is_the_recording() {
        // Two wall-clock streams of few messages and a long sim-time stream: the sim-time stream wins.
        let mut s = vec![
            regular("/wall1", T0, 3, S),
            regular("/sim", 0, 1000, S / 100),
            regular("/wall2", T0, 3, S),
        ];
        let w = drop_outlier_streams(&mut s);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[0].starts_with("topic /wall1: its 3 messages are from "));
        assert!(w[1].starts_with("topic /wall2: "));
        assert_eq!(s[1].len(), 1000);
    }

    #[test]
    fn ties_keep_the_earlier_group_and_empty_or_lone_streams_are_untouched() {
        let mut s = vec![regular("/b", T0, 5, S), regular("/a", 0, 5, S)];
        let w = drop_outlier_streams(&mut s);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("topic /b: "), "{}", w[0]);
        assert_eq!(s[1].len(), 5);

        let mut lone = vec![stream("/only", vec![0, T0]), stream("/empty", vec![])];
        assert!(drop_outlier_streams(&mut lone).is_empty());
        assert!(drop_outlier_streams(&mut []).is_empty());
    }

    #[test]
    fn extreme_times_do_not_overflow() {
        let mut s = vec![
            stream("/min", vec![i64::MIN]),
            stream("/max", vec![i64::MAX, i64::MAX]),
        ];
        let w = drop_outlier_streams(&mut s);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("topic /min: "), "{}", w[0]);
    }
}
