//! Names a user types (config keys, symbols of an equations plant): the known name closest
//! to a misspelt one, for "did you mean" in an error.

/// The candidate closest to `word`, if it is close (at most 2 edits, or a shared prefix).
pub(crate) fn closest<'a>(word: &str, candidates: &'a [String]) -> Option<&'a String> {
    candidates
        .iter()
        .map(|c| (strsim::damerau_levenshtein(word, c), c))
        .filter(|(d, c)| *d <= 2.max(c.len() / 4) && *d < c.len().max(word.len()))
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}
