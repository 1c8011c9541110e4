//! Command-line flags made from a parameter struct's option table
//! ([`voxkin::options`]): `--kebab-case-key VALUE` for every entry marked
//! `cli`, with the table's help, accepted values and default. The C ABI's
//! `_set_option` and the Python binding read the same table, so a flag and
//! an option never disagree on a name, a value or a rule.

use super::CliError;
use clap::{Arg, ArgAction, ArgMatches, Args, Command, FromArgMatches};
use std::marker::PhantomData;
use voxkin::options::Options;

/// The table-driven flags given on one command line, in the order given.
#[derive(Debug, Clone)]
pub struct OptionFlags<T> {
    given: Vec<(&'static str, String)>,
    _table: PhantomData<T>,
}

/// `min_views` -> `min-views`.
fn flag(key: &str) -> String {
    key.replace('_', "-")
}

/// Older spellings kept working.
fn aliases(key: &str) -> &'static [&'static str] {
    match key {
        "cutoff_hz" => &["cutoff"],
        _ => &[],
    }
}

impl<T: Options> OptionFlags<T> {
    /// `base` with every given flag applied (parsed and checked by the
    /// table); the error names the flag.
    pub fn apply(&self, mut base: T) -> Result<T, CliError> {
        for (k, v) in &self.given {
            base.set_option(k, v).map_err(|e| match e {
                voxkin::options::OptionError::Invalid { message, .. }
                | voxkin::options::OptionError::Io { message, .. } => {
                    format!("--{}: {message}", flag(k))
                }
                other => other.to_string(),
            })?;
        }
        Ok(base)
    }
}

impl<T: Options> FromArgMatches for OptionFlags<T> {
    fn from_arg_matches(m: &ArgMatches) -> Result<Self, clap::Error> {
        let mut given: Vec<(usize, &'static str, String)> = Vec::new();
        for s in T::table().iter().filter(|s| s.cli) {
            if m.value_source(s.key) != Some(clap::parser::ValueSource::CommandLine) {
                continue;
            }
            let at = m.index_of(s.key).unwrap_or(usize::MAX);
            if let Some(v) = m.get_one::<String>(s.key) {
                given.push((at, s.key, v.clone()));
            }
        }
        given.sort_by_key(|g| g.0);
        Ok(OptionFlags {
            given: given.into_iter().map(|(_, k, v)| (k, v)).collect(),
            _table: PhantomData,
        })
    }

    fn update_from_arg_matches(&mut self, m: &ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(m)?;
        Ok(())
    }
}

impl<T: Options> Args for OptionFlags<T> {
    fn augment_args(cmd: Command) -> Command {
        let defaults = T::default();
        T::table().iter().filter(|s| s.cli).fold(cmd, |cmd, s| {
            // Clap keeps flag names for the program's life; the table's
            // few dozen short strings are leaked once.
            let long: &'static str = Box::leak(flag(s.key).into_boxed_str());
            let mut arg = Arg::new(s.key)
                .long(long)
                .value_name("VALUE")
                .action(ArgAction::Set)
                .allow_hyphen_values(true)
                .help(format!(
                    "{} ({}) [default: {}]",
                    capitalised(s.help),
                    s.values,
                    (s.get)(&defaults)
                ));
            for a in aliases(s.key) {
                arg = arg.visible_alias(*a);
            }
            if s.values == "on | off" {
                // A bare `--exhaustive` means on.
                arg = arg.num_args(0..=1).default_missing_value("on");
            }
            cmd.arg(arg)
        })
    }

    fn augment_args_for_update(cmd: Command) -> Command {
        Self::augment_args(cmd)
    }
}

/// `voxkin options [TABLE] [--json]`.
#[derive(Args)]
pub struct OptionsArgs {
    /// One table: solver, sequence, carver or tracker [default: all].
    table: Option<String>,
    /// Print JSON (what `voxkin_options_describe` gives).
    #[arg(long)]
    json: bool,
}

pub fn run(args: OptionsArgs) -> Result<(), CliError> {
    let tables: Vec<&str> = match &args.table {
        Some(t) => vec![t.as_str()],
        None => voxkin::options::TABLES.to_vec(),
    };
    let mut all = serde_json::Map::new();
    for t in tables {
        let rows = voxkin::options::describe_table(t).ok_or_else(|| {
            format!(
                "no option table '{t}' (tables: {})",
                voxkin::options::TABLES.join(", ")
            )
        })?;
        if args.json {
            all.insert(t.into(), serde_json::to_value(&rows)?);
            continue;
        }
        println!("{t}:");
        for r in rows {
            println!("  {:<24} {:<12} {}", r.key, r.default, r.values);
            println!("  {:<24} {}", "", r.help);
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    }
    Ok(())
}

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use voxkin::solver::NssParams;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        solver: OptionFlags<NssParams>,
        #[command(flatten)]
        carve: OptionFlags<voxkin::carve::CarveParams>,
    }

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        use clap::Parser;
        Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied()))
    }

    #[test]
    fn flags_come_from_the_table_and_apply_through_it() {
        let c = parse(&["--shells", "30", "--neighbours", "knn:8", "--exhaustive"]).unwrap();
        let p = c.solver.apply(NssParams::default()).unwrap();
        assert_eq!(p.shells, 30);
        assert_eq!(p.connectivity, voxkin::graph::Connectivity::Nearest(8));
        let k = c.carve.apply(Default::default()).unwrap();
        assert!(!k.coarse_to_fine);
        assert_eq!(k.min_seen, 2, "a flag not given keeps the default");
    }

    #[test]
    fn a_bad_value_names_the_flag() {
        let c = parse(&["--shells", "1"]).unwrap();
        let e = c
            .solver
            .apply(NssParams::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--shells: ") && e.contains("shells must be in 2..=1000, got 1"),
            "{e}"
        );
        let c = parse(&["--landmarks", "lots"]).unwrap();
        let e = c
            .solver
            .apply(NssParams::default())
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "--landmarks: 'lots' is not auto, exact or a landmark count"
        );
    }

    #[test]
    fn help_shows_the_tables_defaults() {
        use clap::CommandFactory;
        let h = Cli::command().render_help().to_string();
        assert!(h.contains("--min-branch-voxels"), "{h}");
        assert!(
            h.contains("[default: 25]") && h.contains("[default: all]"),
            "{h}"
        );
    }
}
