//! Text for messages: numbers at a readable precision and input bytes
//! escaped, so an error about a hostile file is one readable line.

use std::fmt::Write as _;

/// `x` with at most 6 significant digits; scientific notation outside
/// `[1e-4, 1e6)` (so `1e300` prints as `1e300`, not 301 digits).
pub fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if !(1e-4..1e6).contains(&a) {
        let s = format!("{x:.5e}");
        // Trim trailing zeros of the mantissa: 1.50000e3 -> 1.5e3.
        return match s.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => s,
        };
    }
    let digits = (5 - a.log10().floor() as i32).clamp(0, 10) as usize;
    let s = format!("{x:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Numbers of a slice through [`num`], as `[a, b, c]`.
pub fn nums(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|&x| num(x)).collect();
    format!("[{}]", parts.join(", "))
}

/// Longest stretch of input echoed in a message, in characters.
pub const MAX_ECHO: usize = 80;

/// `s` safe to print: control characters (including ESC of terminal
/// sequences) become `\n`, `\x1b`, `\u{..}` escapes, and anything longer
/// than [`MAX_ECHO`] characters is cut with `...`.
pub fn escape(s: &str) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i == MAX_ECHO {
            out.push_str("...");
            break;
        }
        push_escaped(&mut out, c);
    }
    out
}

/// A whole message made safe to print: like [`escape`] but never cut.
pub fn escape_message(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        push_escaped(&mut out, c);
    }
    out
}

fn push_escaped(out: &mut String, c: char) {
    match c {
        '\n' => out.push_str("\\n"),
        '\r' => out.push_str("\\r"),
        '\t' => out.push_str("\\t"),
        c if (c as u32) < 0x20 || c as u32 == 0x7f => {
            let _ = write!(out, "\\x{:02x}", c as u32);
        }
        // C1 controls, bidirectional overrides and zero-width characters.
        c if (0x80..0xa0).contains(&(c as u32))
            || ('\u{200b}'..='\u{200f}').contains(&c)
            || ('\u{202a}'..='\u{202e}').contains(&c)
            || ('\u{2066}'..='\u{2069}').contains(&c) =>
        {
            let _ = write!(out, "\\u{{{:x}}}", c as u32);
        }
        c => out.push(c),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_short() {
        assert_eq!(num(1e300), "1e300");
        assert_eq!(num(-2.5e-300), "-2.5e-300");
        assert_eq!(num(20.0), "20");
        assert_eq!(num(0.1 + 0.2), "0.3");
        assert_eq!(num(123456.7), "123457");
        assert_eq!(num(1.23456789), "1.23457");
        assert_eq!(num(0.00012345678), "0.000123457");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(num(f64::NEG_INFINITY), "-inf");
        assert!(num(f64::MAX).len() < 16);
        assert_eq!(nums(&[1.0, 1e-9]), "[1, 1e-9]");
    }

    #[test]
    fn control_bytes_are_escaped() {
        assert_eq!(escape("a\x1b[31mb\n"), "a\\x1b[31mb\\n");
        assert_eq!(escape("évite\u{202e}"), "évite\\u{202e}");
        let long = "x".repeat(500);
        assert_eq!(escape(&long).len(), MAX_ECHO + 3);
        assert_eq!(escape_message(&long).len(), 500);
    }
}
