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
                    let width = (sp.end.saturating_sub(sp.start))
                        .clamp(1, line.chars().count().saturating_sub(c - 1).max(1));
                    writeln!(f, "      | {line}")?;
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

pub struct Checker {
    pub issues: Vec<Issue>,
}

impl Checker {
    pub fn push(
        &mut self,
        span: Option<Range<usize>>,
        key: &str,
        message: impl Into<String>,
        help: Option<&str>,
    ) {
        self.issues.push(Issue {
            span,
            key: key.to_string(),
            message: message.into(),
            help: help.map(str::to_string),
        });
    }

    /// A key that belongs to other plant kinds than `kind` (`kinds`: those it belongs to).
    pub fn foreign_key(&mut self, span: Range<usize>, key: &str, kinds: &[&str], kind: &str) {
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

    pub fn float(&mut self, v: &S<f64>, key: &str, ok: impl Fn(f64) -> bool, expect: &str) -> f64 {
        let Some(s) = self.get(v, key) else {
            return f64::NAN;
        };
        let x = *s.get_ref();
        if !x.is_finite() || !ok(x) {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected {expect}"),
                None,
            );
        }
        x
    }

    /// An optional key that, when given, must be a positive finite number.
    pub fn optional_positive(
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
                None,
            );
        }
        x
    }
}
