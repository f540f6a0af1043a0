//! "Did you mean" help for names typed by hand (level names, explorer commands): the edit
//! distance both use to find the closest valid name.

/// Levenshtein distance between `a` and `b`, counted in `char`s: the fewest single-character
/// insertions, deletions and substitutions that turn one into the other.
///
/// ```
/// use lcsd::suggest::edit_distance;
/// assert_eq!(edit_distance("kitten", "sitting"), 3);
/// assert_eq!(edit_distance("", "abc"), 3);
/// assert_eq!(edit_distance("GoToSeq", "GoToSeq"), 0);
/// ```
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::edit_distance;

    #[test]
    fn edit_distance_counts_chars_and_is_symmetric_item6() {
        let cases = [
            ("", "", 0),
            ("a", "", 1),
            ("flaw", "lawn", 2),
            ("kitten", "sitting", 3),
            ("gotoseq", "gotoseg", 1),
            // Characters, not bytes: `é` is one substitution.
            ("café", "cafe", 1),
            ("level", "lvl", 2),
        ];
        for (a, b, d) in cases {
            assert_eq!(edit_distance(a, b), d, "{a:?} -> {b:?}");
            assert_eq!(edit_distance(b, a), d, "{b:?} -> {a:?}");
        }
    }
}
