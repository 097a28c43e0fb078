//! Positions in the text files the program reads (keymaps, vocabularies, channel maps), for error
//! messages that name the line.

/// 1-based line of a byte offset in `text` (an offset past the end counts as the last line).
pub fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

#[cfg(test)]
mod tests {
    use super::line_of;

    #[test]
    fn lines_count_from_one_and_clamp_at_the_end() {
        let t = "a = 1\nb = 2\n\nc = é";
        assert_eq!(line_of(t, 0), 1);
        assert_eq!(line_of(t, 5), 1);
        assert_eq!(line_of(t, 6), 2);
        assert_eq!(line_of(t, 13), 4);
        // Inside a multi-byte character and past the end: no panic.
        assert_eq!(line_of(t, t.len() - 1), 4);
        assert_eq!(line_of(t, 1000), 4);
    }
}
