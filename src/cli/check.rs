//! `olivar check`: validate a model file, render its diagnostics, or summarise it.

use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use miette::GraphicalTheme;
use olivar::lang::{self, Source};
use olivar::model;

/// Arguments of `olivar check`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {
    /// The model file (`models/*.lsq`).
    pub file: PathBuf,
    /// Parameter values, e.g. `--param N=30` (repeatable). Each parameter not given is at
    /// max(10, its minimum). Without any, the model is also test-expanded at each
    /// parameter's minimum and a few values above.
    #[arg(long = "param", value_parser = parse_param)]
    pub params: Vec<(String, i64)>,
}

/// Parse `NAME=VALUE`.
pub fn parse_param(s: &str) -> Result<(String, i64), String> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| format!("expected NAME=VALUE, found `{s}`"))?;
    let v: i64 = v
        .trim()
        .parse()
        .map_err(|_| format!("`{v}` is not an integer"))?;
    Ok((k.trim().to_string(), v))
}

/// Fail on a `--param` name the model does not declare (names of statements that failed to
/// parse are let through: their own error is reported).
pub fn check_param_names(
    source: &Source,
    declared: &[&lang::ParamDecl],
    failed: &[lang::Ident],
    given: &HashMap<String, i64>,
) -> anyhow::Result<()> {
    let mut names: Vec<&String> = given.keys().collect();
    names.sort();
    for name in names {
        if declared.iter().any(|p| p.name.name == *name) || failed.iter().any(|f| f.name == *name) {
            continue;
        }
        return Err(model::Error::UnknownParamGiven {
            name: name.clone(),
            file: source.name.clone(),
            suggestion: lang::closest_name(name, declared.iter().map(|p| p.name.name.as_str()))
                .map(str::to_string),
        }
        .into());
    }
    Ok(())
}

/// Render language diagnostics for the terminal (colour only on a terminal).
pub fn render(diags: &[lang::Diagnostic]) -> String {
    let theme = if std::io::stderr().is_terminal() {
        GraphicalTheme::unicode()
    } else {
        GraphicalTheme::unicode_nocolor()
    };
    lang::render_with(diags, theme)
}

/// Read a model file into a source.
pub fn read_source(path: &PathBuf) -> anyhow::Result<Source> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read model file {}", path.display()))?;
    Ok(Source::new(path.display().to_string(), text))
}

/// Run `olivar check`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let source = read_source(&args.file)?;
    let given: HashMap<String, i64> = args.params.iter().cloned().collect();
    // The declared parameters, to reject unknown names and to default the missing ones
    // before expanding with the given values.
    let (parsed, _) = lang::parse(&source.text);
    let declared: Vec<&lang::ParamDecl> = parsed
        .items
        .iter()
        .filter_map(|i| match i {
            lang::Item::Param(p) => Some(p),
            _ => None,
        })
        .collect();
    check_param_names(&source, &declared, &parsed.failed, &given)?;
    let mut filled = given.clone();
    for p in &declared {
        filled.entry(p.name.name.clone()).or_insert(p.min.max(10));
    }
    let checked = match lang::load(&source, (!given.is_empty()).then_some(&filled)) {
        Ok(c) => c,
        Err(lang::Error::Diagnostics { file, diagnostics }) => {
            eprint!("{}", render(&diagnostics));
            eprintln!(
                "{file}: {} error{}",
                diagnostics.len(),
                if diagnostics.len() == 1 { "" } else { "s" }
            );
            return Ok(ExitCode::FAILURE);
        }
    };
    let mut params = given.clone();
    for p in &checked.params {
        params.entry(p.name.name.clone()).or_insert(p.min.max(10));
    }
    match model::summary(&checked, &params) {
        Ok(s) => {
            let ptext = s
                .params
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            println!("{}: ok", source.name);
            if !ptext.is_empty() {
                println!("for {ptext}:");
            }
            println!(
                "  {:<16} {:<11} {:<7} {:>9} {:>8}",
                "family", "role", "kind", "instances", "scalars"
            );
            for f in &s.families {
                println!(
                    "  {:<16} {:<11} {:<7} {:>9} {:>8}",
                    f.name, f.what, f.kind, f.instances, f.scalars
                );
            }
            println!(
                "  inline: {} unknowns ({} measured), {} constraint rows",
                s.inline.0, s.inline.2, s.inline.1
            );
            println!(
                "  lifted: {} unknowns ({} measured), {} constraint rows",
                s.lifted.0, s.lifted.2, s.lifted.1
            );
            Ok(ExitCode::SUCCESS)
        }
        Err(model::Error::Lang(lang::Error::Diagnostics { file, diagnostics })) => {
            eprint!("{}", render(&diagnostics));
            eprintln!("{file}: {} error(s)", diagnostics.len());
            Ok(ExitCode::FAILURE)
        }
        Err(e) => Err(e.into()),
    }
}
