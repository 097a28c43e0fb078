//! Escape followed by a key's escape sequence in one terminal read.
//!
//! crossterm (0.28 and 0.29 alike) parses the bytes `ESC ESC [ 1 ~` — Escape, then Home as tmux's default
//! terminal sends it — as Escape followed by the plain keys `[`, `1`, `~`: its parser takes `ESC ESC` as one
//! Escape and loses the second ESC that started the sequence. Over a slow SSH link, or from a script that sends
//! keys faster than a person types, Escape and the next key arrive in one read, and the stray `[` would start a
//! segment. A person's keys arrive in separate reads, milliseconds apart; the input thread therefore looks only at
//! key events that were *already queued* when Escape arrived, and [`reassemble`] turns a `[`/`O` prefix and its
//! parameters back into the key the terminal meant (xterm / VT220 encodings, ECMA-48 CSI parameters with the
//! xterm modifier code `1 + shift + 2·alt + 4·ctrl`).

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// The longest sequence looked for after Escape (`[15;8~` is 6 keys).
pub const MAX_SEQUENCE: usize = 8;

/// The plain character of a key event without Ctrl/Alt (crossterm marks upper-case letters with SHIFT).
fn plain_char(k: &KeyEvent) -> Option<char> {
    match k.code {
        KeyCode::Char(c)
            if !k
                .modifiers
                .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT) =>
        {
            Some(c)
        }
        _ => None,
    }
}

/// What the keys queued after an Escape say.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sequence {
    /// A complete sequence: the key it encodes, from the first `len` queued keys.
    Key { key: KeyEvent, len: usize },
    /// Could still become a sequence with more keys.
    Partial,
    /// Not an escape sequence: deliver the keys as they came.
    No,
}

/// The key encoded by the characters `keys` (the sequence after its lost ESC), if they form one.
pub fn reassemble(keys: &[KeyEvent]) -> Sequence {
    let chars: Vec<char> = keys.iter().map_while(plain_char).collect();
    let Some(&intro) = chars.first() else {
        return if keys.is_empty() {
            Sequence::Partial
        } else {
            Sequence::No
        };
    };
    match intro {
        // SS3: ESC O <final>, as xterm sends F1–F4 and (in application mode) arrows, Home, End.
        'O' => match chars.get(1) {
            None if chars.len() == keys.len() => Sequence::Partial,
            None => Sequence::No,
            Some(&f) => match final_key(f) {
                Some(code) => Sequence::Key {
                    key: KeyEvent::new(code, KeyModifiers::NONE),
                    len: 2,
                },
                None => Sequence::No,
            },
        },
        // CSI: ESC [ <parameters: digits and ';'> <final byte>.
        '[' => {
            let mut params = String::new();
            for (i, &c) in chars.iter().enumerate().skip(1) {
                if c.is_ascii_digit() || c == ';' {
                    params.push(c);
                    if params.len() > MAX_SEQUENCE - 2 {
                        return Sequence::No;
                    }
                    continue;
                }
                return match csi_key(&params, c) {
                    Some(key) => Sequence::Key { key, len: i + 1 },
                    None => Sequence::No,
                };
            }
            if chars.len() == keys.len() {
                Sequence::Partial
            } else {
                Sequence::No
            }
        }
        _ => Sequence::No,
    }
}

/// The key of a letter final byte (CSI or SS3): arrows, Home, End, F1–F4.
fn final_key(f: char) -> Option<KeyCode> {
    Some(match f {
        'A' => KeyCode::Up,
        'B' => KeyCode::Down,
        'C' => KeyCode::Right,
        'D' => KeyCode::Left,
        'H' => KeyCode::Home,
        'F' => KeyCode::End,
        'P' => KeyCode::F(1),
        'Q' => KeyCode::F(2),
        'R' => KeyCode::F(3),
        'S' => KeyCode::F(4),
        'Z' => KeyCode::BackTab,
        _ => return None,
    })
}

/// xterm's modifier parameter: 1 + (shift 1 | alt 2 | ctrl 4).
fn modifiers(code: Option<&str>) -> Option<KeyModifiers> {
    let Some(code) = code else {
        return Some(KeyModifiers::NONE);
    };
    let m: u8 = code.parse().ok()?;
    let bits = m.checked_sub(1)?;
    if bits > 7 {
        return None;
    }
    let mut out = KeyModifiers::NONE;
    if bits & 1 != 0 {
        out |= KeyModifiers::SHIFT;
    }
    if bits & 2 != 0 {
        out |= KeyModifiers::ALT;
    }
    if bits & 4 != 0 {
        out |= KeyModifiers::CONTROL;
    }
    Some(out)
}

fn csi_key(params: &str, f: char) -> Option<KeyEvent> {
    let mut parts = params.split(';');
    let first = parts.next().filter(|p| !p.is_empty());
    let mods = modifiers(parts.next())?;
    if parts.next().is_some() {
        return None;
    }
    let code = if f == '~' {
        // VT220 keys: ESC [ n ~.
        match first?.parse::<u8>().ok()? {
            1 | 7 => KeyCode::Home,
            2 => KeyCode::Insert,
            3 => KeyCode::Delete,
            4 | 8 => KeyCode::End,
            5 => KeyCode::PageUp,
            6 => KeyCode::PageDown,
            n @ 11..=15 => KeyCode::F(n - 10),
            n @ 17..=21 => KeyCode::F(n - 11),
            n @ 23..=24 => KeyCode::F(n - 12),
            _ => return None,
        }
    } else {
        // ESC [ <final> or ESC [ 1 ; m <final>.
        if first.is_some_and(|p| p != "1") {
            return None;
        }
        final_key(f)?
    };
    let mods = if code == KeyCode::BackTab {
        mods | KeyModifiers::SHIFT
    } else {
        mods
    };
    Some(KeyEvent::new(code, mods))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(s: &str) -> Vec<KeyEvent> {
        s.chars()
            .map(|c| {
                let m = if c.is_uppercase() {
                    KeyModifiers::SHIFT
                } else {
                    KeyModifiers::NONE
                };
                KeyEvent::new(KeyCode::Char(c), m)
            })
            .collect()
    }

    fn key(code: KeyCode, m: KeyModifiers, len: usize) -> Sequence {
        Sequence::Key {
            key: KeyEvent::new(code, m),
            len,
        }
    }

    #[test]
    fn tmux_and_xterm_sequences_become_their_keys() {
        let none = KeyModifiers::NONE;
        assert_eq!(reassemble(&keys("[1~")), key(KeyCode::Home, none, 3));
        assert_eq!(reassemble(&keys("[4~")), key(KeyCode::End, none, 3));
        assert_eq!(reassemble(&keys("[H")), key(KeyCode::Home, none, 2));
        assert_eq!(reassemble(&keys("[F")), key(KeyCode::End, none, 2));
        assert_eq!(reassemble(&keys("OH")), key(KeyCode::Home, none, 2));
        assert_eq!(reassemble(&keys("[C")), key(KeyCode::Right, none, 2));
        assert_eq!(reassemble(&keys("[5~")), key(KeyCode::PageUp, none, 3));
        assert_eq!(reassemble(&keys("[6~")), key(KeyCode::PageDown, none, 3));
        assert_eq!(reassemble(&keys("[3~")), key(KeyCode::Delete, none, 3));
        assert_eq!(reassemble(&keys("[15~")), key(KeyCode::F(5), none, 4));
        assert_eq!(reassemble(&keys("[24~")), key(KeyCode::F(12), none, 4));
        assert_eq!(reassemble(&keys("OP")), key(KeyCode::F(1), none, 2));
        assert_eq!(
            reassemble(&keys("[Z")),
            key(KeyCode::BackTab, KeyModifiers::SHIFT, 2)
        );
    }

    #[test]
    fn xterm_modifier_parameters_are_decoded() {
        assert_eq!(
            reassemble(&keys("[1;2C")),
            key(KeyCode::Right, KeyModifiers::SHIFT, 5)
        );
        assert_eq!(
            reassemble(&keys("[1;5D")),
            key(KeyCode::Left, KeyModifiers::CONTROL, 5)
        );
        assert_eq!(
            reassemble(&keys("[5;3~")),
            key(KeyCode::PageUp, KeyModifiers::ALT, 5)
        );
        assert_eq!(
            reassemble(&keys("[1;8H")),
            key(
                KeyCode::Home,
                KeyModifiers::SHIFT | KeyModifiers::ALT | KeyModifiers::CONTROL,
                5
            )
        );
    }

    #[test]
    fn only_the_sequence_is_taken_and_the_rest_stays() {
        // Escape, End, then `x` all in one read: End is 3 keys, `x` is left for the caller.
        assert_eq!(
            reassemble(&keys("[4~x")),
            key(KeyCode::End, KeyModifiers::NONE, 3)
        );
    }

    #[test]
    fn incomplete_sequences_wait_and_non_sequences_pass_through() {
        assert_eq!(reassemble(&[]), Sequence::Partial);
        assert_eq!(reassemble(&keys("[")), Sequence::Partial);
        assert_eq!(reassemble(&keys("[1")), Sequence::Partial);
        assert_eq!(reassemble(&keys("[1;")), Sequence::Partial);
        assert_eq!(reassemble(&keys("O")), Sequence::Partial);
        // Escape then a plain key typed in the same read: not a sequence.
        assert_eq!(reassemble(&keys("x")), Sequence::No);
        assert_eq!(reassemble(&keys("]")), Sequence::No);
        // `[` then `x`: the user's segment-begin key followed by another key.
        assert_eq!(reassemble(&keys("[x")), Sequence::No);
        assert_eq!(reassemble(&keys("Ox")), Sequence::No);
        // Unknown VT220 number, bad modifier, too many parameters, runaway digits.
        assert_eq!(reassemble(&keys("[9~")), Sequence::No);
        assert_eq!(reassemble(&keys("[1;9C")), Sequence::No);
        assert_eq!(reassemble(&keys("[1;2;3C")), Sequence::No);
        assert_eq!(reassemble(&keys("[2C")), Sequence::No);
        assert_eq!(reassemble(&keys("[1111111111~")), Sequence::No);
        // A Ctrl key in the queue ends the look-ahead.
        let mut k = keys("[");
        k.push(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert_eq!(reassemble(&k), Sequence::No);
    }
}
