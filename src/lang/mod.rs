//! The model language: constraint families declared in `models/*.lsq` files.
//!
//! Pipeline: [`parse`] (lexer + recursive-descent parser with recovery) -> [`check`] (names,
//! arity, kinds) -> [`expand`] (concrete parameters: index ranges, circular lets, one scalar
//! expression [`Graph`] with one residual list per constraint instance). [`load`] runs the
//! first two and, without data, test-expands the model for a few parameter values so that
//! range errors are found at check time. The language knows nothing of the engine: the
//! `model` module compiles a [`Program`] onto it.
//!
//! The syntax is documented in `models/README.md`.

mod ast;
mod check;
mod diag;
mod expand;
mod graph;
mod lexer;
mod parser;

pub use ast::{
    BinOp, Case, Expr, ExprKind, FamilyDecl, Ident, IndexPat, Item, Kind, Model, ParamDecl, Range,
    Role, Unit,
};
pub use check::{CheckedModel, ConstraintFamily, Dim, LetFamily, Ty, check, closest_name};
pub use diag::{Diagnostic, Source, Span, render_plain, render_with};
pub use expand::{
    FamilyValues, Formulation, Inputs, Instance, MAX_INSTANCES, Output, OutputRole,
    ProgConstraintFamily, ProgVar, Program, VarRole, expand,
};
pub use graph::{Graph, Node, Op, apply, is_binary, wrap_offset};
pub use lexer::{Tok, Token, lex};
pub use parser::parse;

use std::collections::HashMap;

/// Errors of the language front end.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The model has diagnostics (each carries its source and spans).
    #[error("{} has {} error{}", .file, .diagnostics.len(), if .diagnostics.len() == 1 { "" } else { "s" })]
    Diagnostics {
        /// The model file's name.
        file: String,
        /// The diagnostics, in source order, with their source attached.
        diagnostics: Vec<Diagnostic>,
    },
}

fn attach(source: &Source, diags: Vec<Diagnostic>) -> Error {
    Error::Diagnostics {
        file: source.name.clone(),
        diagnostics: diags.into_iter().map(|d| d.with_source(source)).collect(),
    }
}

/// Parse and check a model. With `params`, it is also expanded for those values (with
/// placeholder data); without, for each parameter at its minimum and a few values above, so
/// that index-range errors, undefined lets and circular lets are reported at check time.
pub fn load(source: &Source, params: Option<&HashMap<String, i64>>) -> Result<CheckedModel, Error> {
    let (model, mut diags) = parse(&source.text);
    let (checked, cdiags) = check(&model, source);
    diags.extend(cdiags);
    if !diags.is_empty() {
        diags.sort_by_key(|d| d.span().offset);
        return Err(attach(source, diags));
    }
    let samples: Vec<HashMap<String, i64>> = match params {
        Some(p) => vec![p.clone()],
        None => [0i64, 1, 2, 5]
            .iter()
            .map(|k| {
                checked
                    .params
                    .iter()
                    .map(|p| (p.name.name.clone(), p.min.saturating_add(*k)))
                    .collect()
            })
            .collect(),
    };
    for p in samples {
        let inputs = Inputs {
            params: p,
            families: HashMap::new(),
        };
        if let Err(d) = expand(&checked, &inputs, Formulation::Inline, true) {
            return Err(attach(source, d));
        }
    }
    Ok(checked)
}
