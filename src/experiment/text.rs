//! How rpb writes numbers and messages, wherever they go: [`num`] formats a float for a CSV
//! cell or a TOML value; [`note`] and [`progress`] print a line on stderr. Nothing here
//! touches the filesystem (that is [`crate::experiment::io`]'s).

use std::io::Write;

/// Formats a float for CSV and TOML: the shortest representation that round-trips, in
/// scientific notation when tiny or huge (|x| < 10⁻⁴ or ≥ 10¹⁶: `1e-20`, not twenty zeros).
pub fn num(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && a.is_finite() && !(1e-4..1e16).contains(&a) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// A note on stderr (a failure to write it is not an error of the command).
pub fn note(line: &str) {
    let _ = writeln!(std::io::stderr(), "note: {line}");
}

/// A progress line on stderr (a failure to write it is not an error of the command).
pub fn progress(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_round_trip_and_tiny_ones_are_scientific() {
        for (x, s) in [
            (0.0, "0"),
            (1.5, "1.5"),
            (-0.0001, "-0.0001"),
            (2.5e-5, "2.5e-5"),
            (1e-20, "1e-20"),
            (123456.0, "123456"),
            (2e16, "2e16"),
            (f64::NAN, "NaN"),
        ] {
            assert_eq!(num(x), s);
        }
        for x in [1.0 / 3.0, 7.123456789e-9, -4.2e200, 5e-324] {
            assert_eq!(num(x).parse::<f64>().unwrap(), x);
        }
    }
}
