//! Parameters by name.
//!
//! Every parameter struct a caller tunes ([`crate::solver::NssParams`],
//! [`crate::sequence::SequenceParams`], [`crate::carve::CarveParams`],
//! [`crate::sequence::track::live::LiveOptions`]) has one table of its options: the
//! key, the values it accepts, a line of help, and how to read and set it.
//! The C ABI's `voxkin_*_set_option` / `_get_option`, the command line's
//! flags and the Python binding's keyword arguments all go through that
//! table, so each option is parsed, checked and documented in one place.
//!
//! Setting an option parses the value with the parameter type's
//! [`FromStr`](std::str::FromStr), applies it to a copy, checks the whole
//! struct (its `validate` rules) and only then commits: a rejected value
//! leaves the parameters as they were.

use std::fmt;

/// One entry of a parameter struct's option table.
pub struct OptionSpec<T> {
    /// The key (`snake_case`); the command line spells it `--kebab-case`.
    pub key: &'static str,
    /// The values accepted, for help texts (`"a whole number >= 1"`).
    pub values: &'static str,
    /// What the option does.
    pub help: &'static str,
    /// Also a flag of the command-line tools that take this table (false
    /// where a command has its own flag for it, e.g. `--fps`).
    pub cli: bool,
    /// The current value, in a form `set` accepts.
    pub get: fn(&T) -> String,
    /// Parses `value` and stores it.
    pub set: fn(&mut T, &str) -> Result<(), SetError>,
}

/// Why a value was refused by a table entry's `set`.
#[derive(Debug, Clone, PartialEq)]
pub enum SetError {
    /// The value is malformed or out of range.
    Invalid(String),
    /// The value names a file that cannot be read.
    Io(String),
}

impl From<String> for SetError {
    fn from(s: String) -> Self {
        SetError::Invalid(s)
    }
}

/// An option that could not be set or read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptionError {
    /// No option of that name in the table.
    #[error("unknown option '{key}' (the {table}'s options: {known})")]
    Unknown {
        /// The table searched.
        table: &'static str,
        /// The key asked for.
        key: String,
        /// The table's keys, comma-separated.
        known: String,
    },
    /// The value was refused.
    #[error("option {key}: {message}")]
    Invalid {
        /// The option.
        key: String,
        /// Why the value was refused.
        message: String,
    },
    /// The value names a file that cannot be read.
    #[error("option {key}: {message}")]
    Io {
        /// The option.
        key: String,
        /// The file and the system's error.
        message: String,
    },
}

/// A parameter struct with an option table.
pub trait Options: Clone + Default + Sized + 'static {
    /// The table's name: "solver", "sequence", "carver" or "tracker".
    const TABLE: &'static str;

    /// Every option, in the order help texts list them.
    fn table() -> &'static [OptionSpec<Self>];

    /// The struct's own consistency rules, checked after every change.
    fn check(&self) -> Result<(), String>;

    /// Sets one option by key: parsed, applied, checked, then committed;
    /// unchanged on error.
    fn set_option(&mut self, key: &str, value: &str) -> Result<(), OptionError> {
        let spec = find::<Self>(key)?;
        let mut next = self.clone();
        (spec.set)(&mut next, value.trim()).map_err(|e| match e {
            SetError::Invalid(message) => OptionError::Invalid {
                key: spec.key.into(),
                message,
            },
            SetError::Io(message) => OptionError::Io {
                key: spec.key.into(),
                message,
            },
        })?;
        next.check().map_err(|message| OptionError::Invalid {
            key: spec.key.into(),
            message,
        })?;
        *self = next;
        Ok(())
    }

    /// The current value of one option, in a form `set_option` accepts.
    fn get_option(&self, key: &str) -> Result<String, OptionError> {
        Ok((find::<Self>(key)?.get)(self))
    }

    /// Applies `(key, value)` pairs in order, stopping at the first error.
    fn apply<'a>(
        &mut self,
        pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<(), OptionError> {
        for (k, v) in pairs {
            self.set_option(k, v)?;
        }
        Ok(())
    }
}

fn find<T: Options>(key: &str) -> Result<&'static OptionSpec<T>, OptionError> {
    let key = key.trim();
    T::table()
        .iter()
        .find(|s| s.key == key)
        .ok_or_else(|| OptionError::Unknown {
            table: T::TABLE,
            key: key.into(),
            known: T::table()
                .iter()
                .map(|s| s.key)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// One option as plain data (what `voxkin_options_describe` lists).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OptionInfo {
    /// The key.
    pub key: &'static str,
    /// The values accepted.
    pub values: &'static str,
    /// The default value.
    pub default: String,
    /// What the option does.
    pub help: &'static str,
}

/// The table of `T`, with each option's default value.
pub fn describe<T: Options>() -> Vec<OptionInfo> {
    let d = T::default();
    T::table()
        .iter()
        .map(|s| OptionInfo {
            key: s.key,
            values: s.values,
            default: (s.get)(&d),
            help: s.help,
        })
        .collect()
}

/// The table named `table` ("solver", "sequence", "carver", "tracker").
pub fn describe_table(table: &str) -> Option<Vec<OptionInfo>> {
    match table {
        "solver" => Some(describe::<crate::solver::NssParams>()),
        "sequence" => Some(describe::<crate::sequence::SequenceParams>()),
        "carver" => Some(describe::<crate::carve::CarveParams>()),
        "tracker" => Some(describe::<crate::sequence::track::live::LiveOptions>()),
        _ => None,
    }
}

/// The tables' names, for error messages and listings.
pub const TABLES: [&str; 4] = ["solver", "sequence", "carver", "tracker"];

// ---- value parsers shared by the tables ------------------------------------

/// A whole number `>= min`.
pub fn whole(v: &str, min: usize) -> Result<usize, SetError> {
    match v.parse::<usize>() {
        Ok(n) if n >= min => Ok(n),
        _ => Err(SetError::Invalid(format!(
            "'{v}' is not a whole number >= {min}"
        ))),
    }
}

/// A finite number.
pub fn number(v: &str) -> Result<f64, SetError> {
    match v.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(SetError::Invalid(format!("'{v}' is not a finite number"))),
    }
}

/// `on`/`off` (also `true`/`false`, `1`/`0`).
pub fn switch(v: &str) -> Result<bool, SetError> {
    match v.to_ascii_lowercase().as_str() {
        "on" | "true" | "1" | "yes" => Ok(true),
        "off" | "false" | "0" | "no" => Ok(false),
        _ => Err(SetError::Invalid(format!("'{v}' is not on or off"))),
    }
}

/// How a switch prints.
pub fn on_off(b: bool) -> String {
    if b { "on" } else { "off" }.into()
}

/// Any `FromStr` value whose error is a message.
pub fn parsed<T: std::str::FromStr<Err = String>>(v: &str) -> Result<T, SetError> {
    v.parse::<T>().map_err(SetError::Invalid)
}

/// A number in its shortest exact form (`6`, `0.35`).
pub fn show(x: f64) -> String {
    crate::text::num(x)
}

impl fmt::Display for OptionInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} ({}): {}",
            self.key, self.default, self.values, self.help
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::NssParams;

    #[test]
    fn set_then_get_round_trips_every_option_of_every_table() {
        fn round_trip<T: Options>() {
            let mut p = T::default();
            for s in T::table() {
                let v = (s.get)(&p);
                p.set_option(s.key, &v)
                    .unwrap_or_else(|e| panic!("{} {}: {v}: {e}", T::TABLE, s.key));
                assert_eq!(p.get_option(s.key).unwrap(), v, "{} {}", T::TABLE, s.key);
            }
        }
        round_trip::<NssParams>();
        round_trip::<crate::sequence::SequenceParams>();
        round_trip::<crate::carve::CarveParams>();
        round_trip::<crate::sequence::track::live::LiveOptions>();
    }

    #[test]
    fn a_rejected_value_leaves_the_parameters_unchanged() {
        let mut p = NssParams::default();
        p.set_option("shells", "30").unwrap();
        let e = p.set_option("shells", "1").unwrap_err();
        assert!(e.to_string().contains("shells"), "{e}");
        assert_eq!(p.shells, 30);
        let e = p.set_option("shells", "many").unwrap_err();
        assert_eq!(
            e.to_string(),
            "option shells: 'many' is not a whole number >= 1"
        );
        let e = p.set_option("shels", "3").unwrap_err();
        assert!(
            matches!(&e, OptionError::Unknown { known, .. } if known.contains("shells")),
            "{e}"
        );
        assert_eq!(p.shells, 30);
    }

    #[test]
    fn keys_are_unique_and_documented() {
        for t in TABLES {
            let d = describe_table(t).unwrap();
            assert!(!d.is_empty());
            for (i, a) in d.iter().enumerate() {
                assert!(!a.help.is_empty() && !a.values.is_empty(), "{t} {}", a.key);
                assert!(
                    d[i + 1..].iter().all(|b| b.key != a.key),
                    "{t}: {} twice",
                    a.key
                );
            }
        }
        assert!(describe_table("nope").is_none());
    }

    #[test]
    fn whole_number_and_switch_parsers() {
        assert_eq!(whole("3", 1), Ok(3));
        assert!(whole("-3", 0).is_err() && whole("2.5", 0).is_err() && whole("0", 1).is_err());
        assert_eq!(number("0.5"), Ok(0.5));
        assert!(number("NaN").is_err() && number("inf").is_err());
        assert_eq!(switch("ON"), Ok(true));
        assert_eq!(switch("0"), Ok(false));
        assert!(switch("maybe").is_err());
    }
}
