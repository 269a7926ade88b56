//! A number in a certificate together with what it is: a certified bound, an exact value, a
//! value the user gave, an empirical estimate — or no number, with the reason.
//!
//! Every gain `rpb certify` reports is a [`Quantity`], so that certificate.json and the
//! printout say for each number whether a conclusion may rest on it. A non-finite value never
//! becomes a number: it is turned into "not available" with the reason.

use serde::Serialize;

/// What a [`Quantity`]'s value is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// A certified upper bound computed by rpb (an LMI verified in f64, or a bound that holds
    /// by construction for any parameters).
    Bound,
    /// The exact value (hence also a bound), from a closed form.
    Exact,
    /// A value the user gave on the command line, used as a bound on their word.
    Given,
    /// Found by search or simulation: a lower estimate, never a bound.
    Estimate,
    /// No value (`how` says why).
    NotAvailable,
}

impl Kind {
    /// How the printout names it.
    pub fn label(self) -> &'static str {
        match self {
            Kind::Bound => "bound",
            Kind::Exact => "exact",
            Kind::Given => "given",
            Kind::Estimate => "estimate",
            Kind::NotAvailable => "not available",
        }
    }
}

/// A number with its [`Kind`] and how it was obtained (or why there is none).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Quantity {
    /// `null` when not available.
    pub value: Option<f64>,
    pub kind: Kind,
    /// How the value was obtained, or why there is none.
    pub how: String,
}

impl Quantity {
    /// A value of `kind`; a non-finite `value` gives "not available" instead.
    pub fn new(value: f64, kind: Kind, how: impl Into<String>) -> Self {
        let how = how.into();
        if value.is_finite() {
            Self {
                value: Some(value),
                kind,
                how,
            }
        } else {
            Self::not_available(format!("the value is not finite ({value}): {how}"))
        }
    }

    pub fn bound(value: f64, how: impl Into<String>) -> Self {
        Self::new(value, Kind::Bound, how)
    }

    pub fn exact(value: f64, how: impl Into<String>) -> Self {
        Self::new(value, Kind::Exact, how)
    }

    pub fn given(value: f64, how: impl Into<String>) -> Self {
        Self::new(value, Kind::Given, how)
    }

    pub fn estimate(value: f64, how: impl Into<String>) -> Self {
        Self::new(value, Kind::Estimate, how)
    }

    pub fn not_available(why: impl Into<String>) -> Self {
        Self {
            value: None,
            kind: Kind::NotAvailable,
            how: why.into(),
        }
    }

    /// Whether a conclusion may rest on the value: it exists and is a bound (certified,
    /// exact or given).
    pub fn is_bound(&self) -> bool {
        self.value.is_some() && matches!(self.kind, Kind::Bound | Kind::Exact | Kind::Given)
    }

    /// One printout cell: the value and its kind.
    pub fn cell(&self) -> String {
        match self.value {
            Some(v) => format!("{v:.6}  {}", self.kind.label()),
            None => "not available".to_string(),
        }
    }
}

/// A constant for a message: plain, or in exponent form when very large or very small.
pub(crate) fn short_number(v: f64) -> String {
    if v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_values_are_never_numbers() {
        for v in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            for q in [
                Quantity::bound(v, "x"),
                Quantity::exact(v, "x"),
                Quantity::given(v, "x"),
                Quantity::estimate(v, "x"),
            ] {
                assert_eq!(q.value, None);
                assert_eq!(q.kind, Kind::NotAvailable);
                assert!(q.how.contains("not finite"), "{}", q.how);
                assert!(!q.is_bound());
            }
        }
        assert!(Quantity::bound(1.0, "x").is_bound());
        assert!(Quantity::given(1.0, "x").is_bound());
        assert!(!Quantity::estimate(1.0, "x").is_bound());
        let json = serde_json::to_string(&Quantity::estimate(2.5, "search")).unwrap();
        assert_eq!(json, r#"{"value":2.5,"kind":"estimate","how":"search"}"#);
    }
}
