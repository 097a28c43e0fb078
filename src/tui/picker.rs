//! A fuzzy picker: a search line over a list of items, ranked by nucleo-matcher (the matcher of helix and
//! television). Pure state; `view::picker` draws it.

use nucleo_matcher::pattern::{CaseMatching, Normalization, Pattern};
use nucleo_matcher::{Config, Matcher, Utf32Str};
use std::collections::BTreeSet;

/// One entry of a picker.
#[derive(Debug, Clone, PartialEq)]
pub struct PickItem {
    /// What is matched and shown first (`G2`, `PSM1 position`).
    pub text: String,
    /// Shown after the text, also matched (`Positioning needle`, `3 channels`).
    pub detail: String,
}

impl PickItem {
    pub fn new(text: impl Into<String>, detail: impl Into<String>) -> Self {
        PickItem {
            text: text.into(),
            detail: detail.into(),
        }
    }

    fn haystack(&self) -> String {
        if self.detail.is_empty() {
            self.text.clone()
        } else {
            format!("{} {}", self.text, self.detail)
        }
    }
}

/// A match: the item and the matched character positions in its haystack (`text` + space + `detail`).
#[derive(Debug, Clone, PartialEq)]
pub struct Match {
    pub item: usize,
    pub indices: Vec<u32>,
}

pub struct Picker {
    pub title: String,
    pub items: Vec<PickItem>,
    pub query: String,
    /// Matching items, best first (all items in order when the query is empty).
    pub matches: Vec<Match>,
    /// Index into `matches`.
    pub selected: usize,
    /// Items marked for a multi-selection (indices into `items`).
    pub marked: BTreeSet<usize>,
    /// Whether marking several items is allowed (channel picker).
    pub multi: bool,
    matcher: Matcher,
}

impl std::fmt::Debug for Picker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Picker")
            .field("title", &self.title)
            .field("query", &self.query)
            .field("items", &self.items.len())
            .field("matches", &self.matches.len())
            .field("selected", &self.selected)
            .finish()
    }
}

impl Picker {
    pub fn new(title: impl Into<String>, items: Vec<PickItem>, multi: bool) -> Picker {
        let mut p = Picker {
            title: title.into(),
            items,
            query: String::new(),
            matches: Vec::new(),
            selected: 0,
            marked: BTreeSet::new(),
            multi,
            matcher: Matcher::new(Config::DEFAULT),
        };
        p.rematch();
        p
    }

    fn rematch(&mut self) {
        self.matches.clear();
        if self.query.trim().is_empty() {
            self.matches.extend((0..self.items.len()).map(|item| Match {
                item,
                indices: Vec::new(),
            }));
        } else {
            let pattern = Pattern::parse(&self.query, CaseMatching::Smart, Normalization::Smart);
            let mut buf = Vec::new();
            let mut scored: Vec<(u32, Match)> = Vec::new();
            for (i, it) in self.items.iter().enumerate() {
                let hay = it.haystack();
                let mut indices = Vec::new();
                if let Some(score) = pattern.indices(
                    Utf32Str::new(&hay, &mut buf),
                    &mut self.matcher,
                    &mut indices,
                ) {
                    indices.sort_unstable();
                    indices.dedup();
                    scored.push((score, Match { item: i, indices }));
                }
            }
            // Best score first; ties keep the list order (stable sort).
            scored.sort_by_key(|s| std::cmp::Reverse(s.0));
            self.matches.extend(scored.into_iter().map(|(_, m)| m));
        }
        self.selected = self.selected.min(self.matches.len().saturating_sub(1));
    }

    pub fn push_char(&mut self, c: char) {
        self.query.push(c);
        self.selected = 0;
        self.rematch();
    }

    pub fn delete_char(&mut self) {
        self.query.pop();
        self.rematch();
    }

    pub fn clear_query(&mut self) {
        self.query.clear();
        self.rematch();
    }

    pub fn up(&mut self) {
        if !self.matches.is_empty() {
            self.selected = (self.selected + self.matches.len() - 1) % self.matches.len();
        }
    }

    pub fn down(&mut self) {
        if !self.matches.is_empty() {
            self.selected = (self.selected + 1) % self.matches.len();
        }
    }

    /// Put the selection on `item` (with the empty query every item is listed in order); no effect when
    /// it is not listed.
    pub fn select_item(&mut self, item: usize) {
        if let Some(i) = self.matches.iter().position(|m| m.item == item) {
            self.selected = i;
        }
    }

    /// The item under the selection.
    pub fn selected_item(&self) -> Option<usize> {
        self.matches.get(self.selected).map(|m| m.item)
    }

    /// Mark or unmark the selected item (multi pickers only).
    pub fn toggle(&mut self) {
        if let (true, Some(i)) = (self.multi, self.selected_item()) {
            if !self.marked.remove(&i) {
                self.marked.insert(i);
            }
            self.down();
        }
    }

    /// What accepting takes: the marked items, or else the selected one.
    pub fn chosen(&self) -> Vec<usize> {
        if !self.marked.is_empty() {
            self.marked.iter().copied().collect()
        } else {
            self.selected_item().into_iter().collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels() -> Picker {
        Picker::new(
            "label",
            vec![
                PickItem::new("G1", "Reaching for needle with right hand"),
                PickItem::new("G2", "Positioning needle"),
                PickItem::new("G3", "Pushing needle through tissue"),
                PickItem::new("G6", "Pulling suture with left hand"),
            ],
            false,
        )
    }

    #[test]
    fn fuzzy_ranks_and_filters() {
        let mut p = labels();
        assert_eq!(p.matches.len(), 4);
        for c in "pull".chars() {
            p.push_char(c);
        }
        assert_eq!(p.selected_item(), Some(3));
        assert_eq!(p.matches.len(), 1);
        p.clear_query();
        for c in "posn".chars() {
            p.push_char(c);
        }
        assert_eq!(p.selected_item(), Some(1));
        p.push_char('z');
        p.push_char('z');
        assert!(p.matches.is_empty());
        assert_eq!(p.selected_item(), None);
        p.delete_char();
        p.delete_char();
        assert_eq!(p.selected_item(), Some(1));
    }

    #[test]
    fn navigation_wraps_and_marks() {
        let mut p = labels();
        p.up();
        assert_eq!(p.selected_item(), Some(3));
        p.down();
        assert_eq!(p.selected_item(), Some(0));
        p.toggle();
        assert!(p.marked.is_empty(), "single pickers do not mark");
        let mut m = Picker::new("ch", p.items.clone(), true);
        m.toggle();
        m.toggle();
        assert_eq!(m.chosen(), vec![0, 1]);
    }
}
