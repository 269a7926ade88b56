//! Config diagnostics: every problem found in a file, each with its place (file:line:column
//! of the offending value), the key, what was expected and how to fix it, rendered with the
//! offending line. [`Checker`] collects them while the sections are validated, so that all
//! problems come out at once.

use std::fmt;
use std::ops::Range;
use toml::Spanned;

/// A config value with its place in the file (`None`: the key is absent).
pub type S<T> = Option<Spanned<T>>;

/// Fills an absent key with its default (a zero span: "not in the file").
pub fn dflt<T>(v: &mut S<T>, value: T) {
    if v.is_none() {
        *v = Some(Spanned::new(0..0, value));
    }
}

/// `[x, y]` from a two-element list.
pub fn pair(v: &[f64]) -> Option<[f64; 2]> {
    (v.len() == 2).then(|| [v[0], v[1]])
}

/// One problem in a config: where, which key, what, and how to fix it.
#[derive(Clone, Debug, PartialEq)]
pub struct Issue {
    pub span: Option<Range<usize>>,
    pub key: String,
    pub message: String,
    pub help: Option<String>,
}

/// All problems found in one config file.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    pub source: String,
    pub text: String,
    pub issues: Vec<Issue>,
}

impl std::error::Error for ConfigError {}

/// 1-based (line, column) of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(before.chars().count(), |nl| {
        before[nl + 1..].chars().count()
    }) + 1;
    (line, col)
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.issues.len();
        writeln!(
            f,
            "{}: {} problem{} in the config",
            self.source,
            n,
            if n == 1 { "" } else { "s" }
        )?;
        for is in &self.issues {
            let loc = match &is.span {
                Some(sp) if sp.end > 0 || sp.start > 0 => {
                    let (l, c) = line_col(&self.text, sp.start);
                    format!("{}:{l}:{c}", self.source)
                }
                _ => self.source.clone(),
            };
            let key = if is.key.is_empty() {
                String::new()
            } else {
                format!("{}: ", is.key)
            };
            writeln!(f, "  {loc}: {key}{}", is.message)?;
            if let Some(sp) = &is.span
                && (sp.end > 0 || sp.start > 0)
            {
                let (l, c) = line_col(&self.text, sp.start);
                if let Some(line) = self.text.lines().nth(l - 1) {
                    let (shown, c) = window(line, c);
                    let width = (sp.end.saturating_sub(sp.start))
                        .clamp(1, shown.chars().count().saturating_sub(c - 1).max(1));
                    writeln!(f, "      | {shown}")?;
                    writeln!(f, "      | {}{}", " ".repeat(c - 1), "^".repeat(width))?;
                }
            }
            if let Some(h) = &is.help {
                writeln!(f, "      help: {h}")?;
            }
        }
        Ok(())
    }
}

/// The longest source line shown whole under a problem (characters); a longer one is shown
/// as [`WINDOW`] characters around the problem's column, cut ends marked `…`.
const LONGEST_LINE: usize = 160;
const WINDOW: usize = 120;

/// The part of `line` shown for a problem at 1-based column `col`, and the column in it.
fn window(line: &str, col: usize) -> (String, usize) {
    let n = line.chars().count();
    if n <= LONGEST_LINE {
        return (line.to_string(), col);
    }
    let start = col
        .saturating_sub(1 + WINDOW / 3)
        .min(n.saturating_sub(WINDOW));
    let end = (start + WINDOW).min(n);
    let mut shown: String = line.chars().skip(start).take(end - start).collect();
    let mut col = col - start;
    if start > 0 {
        shown.insert(0, '…');
        col += 1;
    }
    if end < n {
        shown.push('…');
    }
    (shown, col)
}

pub(crate) struct Checker {
    pub issues: Vec<Issue>,
    /// The config's text (what the spans point into), for places inside string values.
    pub text: String,
    /// The keys of entries the structural pass could not read (blanked out), whose absence
    /// the semantic checks must not report again as something else.
    pub unread: Vec<String>,
}

impl Checker {
    /// Records a problem; every problem says how to fix it (`help`). A problem of a key the
    /// structural pass already reported is not recorded: it is the blanked entry's echo.
    pub fn push(
        &mut self,
        span: Option<Range<usize>>,
        key: &str,
        message: impl Into<String>,
        help: Option<&str>,
    ) {
        if self.was_unread(key) {
            return;
        }
        let help = help.map_or_else(
            || format!("see `{key}` in configs/example.toml (every key, its meaning and default)"),
            str::to_string,
        );
        self.issues.push(Issue {
            span,
            key: key.to_string(),
            message: message.into(),
            help: Some(help),
        });
    }

    /// A key that belongs to other plant kinds than `kind` (`kinds`: those it belongs to).
    pub(crate) fn foreign_key(
        &mut self,
        span: Range<usize>,
        key: &str,
        kinds: &[&str],
        kind: &str,
    ) {
        let owners = if kinds.is_empty() {
            "of no plant kind".to_string()
        } else {
            format!("a key of kind {}", kinds.join(" and "))
        };
        let help = match kinds.first() {
            Some(k) => format!("remove it, or set [plant] kind = \"{k}\""),
            None => "remove it".into(),
        };
        self.issues.push(Issue {
            span: Some(span),
            key: key.to_string(),
            message: format!("is {owners}, not of kind {kind} (this config's plant)"),
            help: Some(help),
        });
    }

    /// A required value (always present after `resolve`).
    pub fn get<'a, T>(&mut self, v: &'a S<T>, key: &str) -> Option<&'a Spanned<T>> {
        if v.is_none() {
            self.push(None, key, "missing", Some("add this key"));
        }
        v.as_ref()
    }

    /// Whether `key` (or an entry of it, `key[i]`) was reported by the structural pass: it is
    /// missing because it was blanked out, not because it was left out.
    fn was_unread(&self, key: &str) -> bool {
        self.unread
            .iter()
            .any(|u| u == key || u.strip_prefix(key).is_some_and(|r| r.starts_with('[')))
    }

    /// A required key of a table written at `table` (reported there when missing).
    pub(crate) fn get_in<'a, T>(
        &mut self,
        v: &'a S<T>,
        key: &str,
        table: Range<usize>,
    ) -> Option<&'a Spanned<T>> {
        if v.is_none() {
            let name = key.rsplit('.').next().unwrap_or(key);
            self.push(
                Some(table),
                key,
                format!("missing: this table has no `{name}`"),
                Some(&format!(
                    "add `{name} = …` to it (see configs/example.toml)"
                )),
            );
        }
        v.as_ref()
    }

    pub(crate) fn float(
        &mut self,
        v: &S<f64>,
        key: &str,
        ok: impl Fn(f64) -> bool,
        expect: &str,
    ) -> f64 {
        let Some(s) = self.get(v, key) else {
            return f64::NAN;
        };
        let x = *s.get_ref();
        if !x.is_finite() || !ok(x) {
            let help = if x.is_finite() {
                format!("set {key} to {expect}, or remove it for its default")
            } else {
                format!("nan and inf are not values: set {key} to {expect}")
            };
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected {expect}"),
                Some(&help),
            );
        }
        x
    }

    /// An optional key that, when given, must be a positive finite number.
    pub(crate) fn optional_positive(
        &mut self,
        v: &S<f64>,
        key: &str,
        expect: &str,
        hint: &str,
    ) -> Option<f64> {
        let s = v.as_ref()?;
        let x = *s.get_ref();
        if !(x.is_finite() && x > 0.0) {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected {expect}"),
                Some(hint),
            );
        }
        Some(x)
    }

    pub fn count(&mut self, v: &S<usize>, key: &str, min: usize) -> usize {
        let Some(s) = self.get(v, key) else {
            return min;
        };
        let x = *s.get_ref();
        if x < min {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected at least {min}"),
                Some(&format!("set {key} to a whole number ≥ {min}")),
            );
        }
        x
    }
}

/// Every structural problem of a config at once: TOML syntax (the first one; the parser
/// cannot go on after it), unknown keys and values of the wrong type (all of them). `parse`
/// is tried on the text; after each schema error the offending entry is blanked out (bytes
/// replaced by spaces, so that every other offset stays valid) and the parse is tried again.
/// Returns the value parsed from the remaining text (if it parses) with every issue found.
pub(crate) fn parse_all<T: serde::de::DeserializeOwned>(text: &str) -> (Option<T>, Vec<Issue>) {
    if let Err(e) = text.parse::<toml::Table>() {
        let message = e.message().trim().to_string();
        let help = if message.contains("too large") || message.contains("too small") {
            "TOML integers are 64-bit: write a number between -9223372036854775808 and \
             9223372036854775807 (configs/example.toml gives each key's range)"
        } else {
            "fix the TOML syntax (strings in quotes, lists in [ ], one key = value per line)"
        };
        let issue = Issue {
            span: e.span(),
            key: String::new(),
            message,
            help: Some(help.into()),
        };
        return (None, vec![issue]);
    }
    let mut work = text.to_string();
    let mut issues = Vec::new();
    for _ in 0..200 {
        match toml::from_str::<T>(&work) {
            Ok(v) => return (Some(v), issues),
            Err(e) => {
                let Some(span) = e.span() else {
                    issues.push(schema_issue(text, None, e.message()));
                    return (None, issues);
                };
                issues.push(schema_issue(text, Some(span.clone()), e.message()));
                let before = work.clone();
                blank_entry(&mut work, span);
                if work == before || work.parse::<toml::Table>().is_err() {
                    return (None, issues);
                }
            }
        }
    }
    (None, issues)
}

/// The dotted key at byte `offset`: the table header above it and the key on its line.
pub(crate) fn key_path_at(text: &str, offset: usize) -> String {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    let table = text[..line_start]
        .lines()
        .rev()
        .find_map(header_of_line)
        .map(str::to_string);
    let trimmed = line.trim();
    if let Some(header) = header_of_line(trimmed) {
        return header.to_string();
    }
    // An entry of a list written over several lines: the key is on the line that opens it.
    let key_line = if key_of_line(trimmed).is_some() {
        Some(trimmed)
    } else {
        text[..line_start]
            .lines()
            .rev()
            .map(str::trim)
            .take_while(|l| header_of_line(l).is_none())
            .find(|l| key_of_line(l).is_some())
    };
    let key = key_line.and_then(key_of_line).unwrap_or("");
    match table {
        Some(t) if !key.is_empty() => format!("{t}.{key}"),
        Some(t) => t,
        None => key.to_string(),
    }
}

/// Whether `c` may be in a dotted key as written (bare keys, dots, spaces, quotes).
fn key_char(c: char) -> bool {
    c.is_alphanumeric() || matches!(c, '_' | '-' | '.' | ' ' | '"' | '\'')
}

/// The name of a table header line, `[name]` or `[[name]]` (`None` for anything else, such as
/// a row of a matrix written over several lines).
fn header_of_line(line: &str) -> Option<&str> {
    let line = line.trim();
    let inner = line.strip_prefix("[[").or_else(|| line.strip_prefix('['))?;
    let close = inner.find(']')?;
    let name = inner[..close].trim();
    let rest = inner[close..].trim_start_matches(']').trim();
    (!name.is_empty() && name.chars().all(key_char) && (rest.is_empty() || rest.starts_with('#')))
        .then_some(name)
}

/// The key of a `key = value` line (`None` for a line that continues a value: a list entry,
/// a string with `=` in it).
fn key_of_line(line: &str) -> Option<&str> {
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    let bare = |k: &str| {
        !k.is_empty()
            && k.chars()
                .all(|c| c.is_alphanumeric() || matches!(c, '_' | '-' | '.' | ' '))
    };
    let unquoted = key.trim_matches('"');
    (bare(key) || (key.starts_with('"') && key.ends_with('"') && bare(unquoted)))
        .then_some(unquoted)
}

/// Replaces the entry at `span` by spaces: its whole line(s), or a whole table when the span
/// is on a table header.
fn blank_entry(work: &mut String, span: Range<usize>) {
    let bytes = work.as_bytes();
    let start = work[..span.start.min(work.len())]
        .rfind('\n')
        .map_or(0, |i| i + 1);
    let mut end = work[span.end.min(work.len())..]
        .find('\n')
        .map_or(work.len(), |i| span.end + i);
    if header_of_line(work[start..].lines().next().unwrap_or("")).is_some() {
        // The table's keys go with its header: blank up to the next header.
        let mut pos = end;
        while pos < work.len() {
            let next = work[pos + 1..]
                .find('\n')
                .map_or(work.len(), |i| pos + 1 + i);
            if header_of_line(&work[pos + 1..next]).is_some() {
                break;
            }
            pos = next;
        }
        end = pos;
    }
    let blanked: Vec<u8> = bytes
        .iter()
        .enumerate()
        .map(|(i, &b)| {
            if i >= start && i < end && b != b'\n' {
                b' '
            } else {
                b
            }
        })
        .collect();
    *work = String::from_utf8(blanked).unwrap_or_default();
}

/// An issue from a serde/toml schema error, rephrased for a user, with a help line.
fn schema_issue(text: &str, span: Option<Range<usize>>, message: &str) -> Issue {
    let message = message.trim();
    let key = span
        .as_ref()
        .map(|s| key_path_at(text, s.start))
        .unwrap_or_default();
    let names = |m: &str| -> Vec<String> {
        m.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    if let Some(rest) = message.strip_prefix("unknown field") {
        let found = names(rest);
        let (unknown, expected) = found
            .split_first()
            .map_or((String::new(), Vec::new()), |(u, e)| {
                (u.clone(), e.to_vec())
            });
        let section = key
            .rsplit_once('.')
            .map_or(String::new(), |(t, _)| t.to_string());
        let help = match closest(&unknown, &expected) {
            Some(best) => format!(
                "did you mean `{best}`? (the keys here: {})",
                expected.join(", ")
            ),
            None => format!(
                "the keys {}are: {}",
                if section.is_empty() {
                    String::new()
                } else {
                    format!("of [{section}] ")
                },
                expected.join(", ")
            ),
        };
        return Issue {
            span,
            key,
            message: format!("unknown key `{unknown}`"),
            help: Some(help),
        };
    }
    if let Some(rest) = message.strip_prefix("unknown variant") {
        let found = names(rest);
        let (unknown, expected) = found
            .split_first()
            .map_or((String::new(), Vec::new()), |(u, e)| {
                (u.clone(), e.to_vec())
            });
        let help = match closest(&unknown, &expected) {
            Some(best) => format!("did you mean \"{best}\"? (one of {})", quoted(&expected)),
            None => format!("one of {}", quoted(&expected)),
        };
        return Issue {
            span,
            key,
            message: format!("\"{unknown}\" is not a known value"),
            help: Some(help),
        };
    }
    let help = if message.contains("expected usize") || message.contains("expected u64") {
        "write a whole number ≥ 0 without quotes, e.g. 100".to_string()
    } else if message.contains("expected f64") {
        "write a number without quotes, e.g. 0.5 (nan and inf are refused later)".to_string()
    } else if message.contains("expected a boolean") || message.contains("expected bool") {
        "write true or false".to_string()
    } else if message.contains("expected a sequence") {
        "write a list in brackets, e.g. [1.0, 2.0]".to_string()
    } else if message.contains("expected a string") {
        "write a string in quotes".to_string()
    } else {
        "see configs/example.toml for every key, its type and its default".to_string()
    };
    Issue {
        span,
        key,
        message: message.to_string(),
        help: Some(help),
    }
}

fn quoted(names: &[String]) -> String {
    names
        .iter()
        .map(|n| format!("\"{n}\""))
        .collect::<Vec<_>>()
        .join(", ")
}

pub(crate) use crate::core::names::closest;

/// Issues in file order; those without a position (derived values) last.
pub(crate) fn sort_issues(issues: &mut [Issue]) {
    issues.sort_by_key(|is| {
        is.span
            .as_ref()
            .filter(|sp| sp.end > 0)
            .map_or(usize::MAX, |sp| sp.start)
    });
}
