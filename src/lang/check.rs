//! Static checks of a parsed model: declarations, name resolution, function arity and kinds.
//! Index ranges, circular lets and duplicate cases depend on the parameters' values and are
//! checked by expanding the model (see [`super::expand`]).

use std::collections::HashMap;

use super::ast::{
    BinOp, Case, Expr, ExprKind, FamilyDecl, Ident, IndexPat, Item, Kind, Model, ParamDecl, Range,
    Relation, Role, Unit,
};
use super::diag::{Diagnostic, Source, Span};

/// Dimension of a scalar.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// Radians.
    Angle,
    /// Metres.
    Length,
    /// A unitless literal: adapts to the other operand.
    Num,
    /// A derived quantity whose dimension is not tracked (products, trig values, scalars).
    Other,
}

/// The type of an expression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    /// A real scalar.
    Scalar(Dim),
    /// A 2-D point or vector.
    Point,
    /// An integer (index arithmetic only).
    Int,
    /// Not known yet (a let whose type is being inferred); unifies with anything.
    Unknown,
}

impl Ty {
    fn of_kind(k: Kind) -> Ty {
        match k {
            Kind::Angle => Ty::Scalar(Dim::Angle),
            Kind::Length => Ty::Scalar(Dim::Length),
            Kind::Scalar => Ty::Scalar(Dim::Other),
            Kind::Point => Ty::Point,
        }
    }

    /// How the type reads in a message.
    pub fn describe(self) -> &'static str {
        match self {
            Ty::Scalar(Dim::Angle) => "an angle",
            Ty::Scalar(Dim::Length) => "a length",
            Ty::Scalar(_) => "a scalar",
            Ty::Point => "a point",
            Ty::Int => "an integer index",
            Ty::Unknown => "a value",
        }
    }

    /// Number of scalar rows a value of this type has.
    pub fn rows(self) -> usize {
        if self == Ty::Point { 2 } else { 1 }
    }
}

/// A `let` family: all cases sharing one name.
#[derive(Debug, Clone)]
pub struct LetFamily {
    /// Name.
    pub name: String,
    /// Span of the first case's name.
    pub span: Span,
    /// Whether the cases carry an index.
    pub indexed: bool,
    /// Inferred type.
    pub ty: Ty,
    /// Cases in file order.
    pub cases: Vec<Case>,
}

/// A constraint family: all cases sharing one name.
#[derive(Debug, Clone)]
pub struct ConstraintFamily {
    /// Name.
    pub name: String,
    /// Span of the first case's name.
    pub span: Span,
    /// Whether the cases carry an index.
    pub indexed: bool,
    /// Rows per instance (1 scalar, 2 for a point equation).
    pub rows: usize,
    /// `=`, `<=` or `>=` (every case of a family has the same).
    pub rel: Relation,
    /// Cases in file order.
    pub cases: Vec<Case>,
}

/// A model that passed the static checks.
#[derive(Debug, Clone)]
pub struct CheckedModel {
    /// Its source.
    pub source: Source,
    /// Index parameters.
    pub params: Vec<ParamDecl>,
    /// Declared families (measured, free, fixed, data).
    pub families: Vec<FamilyDecl>,
    /// Let families.
    pub lets: Vec<LetFamily>,
    /// Constraint families.
    pub constraints: Vec<ConstraintFamily>,
    /// `families` by name, built on the first [`CheckedModel::family`] lookup.
    family_index: std::sync::OnceLock<HashMap<String, usize>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sym {
    Param(usize),
    Family(usize),
    Let(usize),
    Constraint(usize),
}

/// A built-in function: name, arity.
pub(crate) const FUNCTIONS: &[(&str, usize)] = &[
    ("sin", 1),
    ("cos", 1),
    ("tan", 1),
    ("atan2", 2),
    ("sqrt", 1),
    ("hypot", 2),
    ("dir", 1),
    ("rot", 2),
    ("dot", 2),
    ("cross", 2),
    ("norm", 1),
    ("wrap", 1),
];

/// Convert a literal's unit to SI.
pub(crate) fn unit_factor(unit: Option<Unit>) -> f64 {
    match unit {
        None | Some(Unit::Rad) | Some(Unit::M) => 1.0,
        Some(Unit::Deg) => std::f64::consts::PI / 180.0,
        Some(Unit::Cm) => 0.01,
        Some(Unit::Mm) => 0.001,
    }
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The candidate closest to `name` for "did you mean" hints: one differing only in case, else
/// the closest by edit distance (at most 2 edits, and fewer than the name's length; the first
/// of equally close candidates).
pub fn closest_name<'c>(
    name: &str,
    candidates: impl IntoIterator<Item = &'c str>,
) -> Option<&'c str> {
    let mut best: Option<(usize, &str)> = None;
    for cand in candidates {
        // A difference of case only (`n` for `N`) is the best hint, whatever the length.
        if cand != name && cand.eq_ignore_ascii_case(name) {
            return Some(cand);
        }
        let d = edit_distance(name, cand);
        if d <= 2 && d < name.len().max(1) && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, cand));
        }
    }
    best.map(|(_, c)| c)
}

pub(crate) struct Checker<'a> {
    pub(crate) symbols: HashMap<String, Sym>,
    pub(crate) model: &'a CheckedModel,
    /// Report errors (false during the type-inference passes over lets).
    report: bool,
    pub(crate) diags: Vec<Diagnostic>,
    let_tys: Vec<Ty>,
    /// Names of statements that failed to parse.
    failed: &'a [Ident],
}

fn kind_error(message: String, span: Span, label: String) -> Diagnostic {
    Diagnostic::new("olivar::lang::kind", message, span, label)
}

impl Checker<'_> {
    fn err(&mut self, d: Diagnostic) {
        if self.report {
            self.diags.push(d);
        }
    }

    fn suggest(&self, name: &str) -> Option<String> {
        // Sorted, so that a tie between equally close names resolves the same way every run.
        let mut names: Vec<&str> = self
            .symbols
            .keys()
            .map(String::as_str)
            .chain(FUNCTIONS.iter().map(|f| f.0))
            .chain(["pi"])
            .collect();
        names.sort_unstable();
        closest_name(name, names).map(|c| format!("did you mean `{c}`?"))
    }

    fn unknown_name(&mut self, id: &Ident) {
        // Declared by a statement that failed to parse: that statement's error says enough.
        if self.failed.iter().any(|f| f.name == id.name) {
            return;
        }
        let help = self
            .suggest(&id.name)
            .unwrap_or_else(|| "declare it with param, measured, free, fixed, data or let".into());
        self.err(
            Diagnostic::new(
                "olivar::lang::unknown-name",
                format!("unknown name `{}`", id.name),
                id.span,
                "not declared",
            )
            .with_help(help),
        );
    }

    /// Check an integer (index) expression.
    pub(crate) fn int_expr(&mut self, e: &Expr, scope: Option<&str>) {
        match &e.kind {
            ExprKind::Num {
                integer: true,
                unit: None,
                ..
            } => {}
            ExprKind::Name(id) if Some(id.name.as_str()) == scope => {}
            ExprKind::Name(id) => match self.symbols.get(&id.name) {
                Some(Sym::Param(_)) => {}
                None => self.unknown_name(id),
                Some(_) => self.err(
                    kind_error(
                        format!("`{}` is not an integer: an index is made of parameters, the index variable and integer literals", id.name),
                        id.span,
                        "not an index".into(),
                    )
                    .with_help("write indices like n, n-1, N or 0"),
                ),
            },
            ExprKind::Neg(a) => self.int_expr(a, scope),
            ExprKind::Bin(op, a, b) if *op != BinOp::Div => {
                self.int_expr(a, scope);
                self.int_expr(b, scope);
            }
            _ => self.err(
                kind_error(
                    "an index must be an integer expression".into(),
                    e.span,
                    "not an integer".into(),
                )
                .with_help("indices use parameters, the index variable, integer literals, + - and *"),
            ),
        }
    }

    fn range(&mut self, r: &Range) {
        self.int_expr(&r.lo, None);
        self.int_expr(&r.hi, None);
    }

    fn unify_add(&mut self, a: Ty, b: Ty, span: Span, op: &str) -> Ty {
        match (a, b) {
            (Ty::Unknown, t) | (t, Ty::Unknown) => t,
            (Ty::Point, Ty::Point) => Ty::Point,
            (Ty::Scalar(x), Ty::Scalar(y)) => match (x, y) {
                _ if x == y => Ty::Scalar(x),
                (Dim::Num, d) | (d, Dim::Num) => Ty::Scalar(d),
                (Dim::Other, _) | (_, Dim::Other) => Ty::Scalar(Dim::Other),
                _ => {
                    self.err(
                        kind_error(
                            format!("kind mismatch: {} {op} {}", a.describe(), b.describe()),
                            span,
                            format!("{} and {}", a.describe(), b.describe()),
                        )
                        .with_help("both sides must be of the same kind; write units on literals (e.g. 90 deg, 4 m)"),
                    );
                    Ty::Scalar(Dim::Other)
                }
            },
            _ => {
                self.err(
                    kind_error(
                        format!("kind mismatch: {} {op} {}", a.describe(), b.describe()),
                        span,
                        format!("{} and {}", a.describe(), b.describe()),
                    )
                    .with_help(
                        "a point and a scalar cannot be added or compared; use .x, .y, norm or dot",
                    ),
                );
                if a == Ty::Point || b == Ty::Point {
                    Ty::Point
                } else {
                    Ty::Unknown
                }
            }
        }
    }

    fn want_scalar(&mut self, t: Ty, e: &Expr, what: &str) -> Ty {
        match t {
            Ty::Scalar(_) | Ty::Unknown => t,
            Ty::Int => Ty::Scalar(Dim::Num),
            Ty::Point => {
                self.err(
                    kind_error(
                        format!("{what} needs a scalar, but this is a point"),
                        e.span,
                        "a point".into(),
                    )
                    .with_help("take a component (.x, .y), norm, dot or cross"),
                );
                Ty::Unknown
            }
        }
    }

    fn want_point(&mut self, t: Ty, e: &Expr, what: &str) {
        if matches!(t, Ty::Scalar(_) | Ty::Int) {
            self.err(
                kind_error(
                    format!("{what} needs a point, but this is {}", t.describe()),
                    e.span,
                    t.describe().into(),
                )
                .with_help("build a point with (x, y) or dir(angle)"),
            );
        }
    }

    fn want_angle(&mut self, t: Ty, e: &Expr, what: &str) {
        let t = self.want_scalar(t, e, what);
        if t == Ty::Scalar(Dim::Length) {
            self.err(
                kind_error(
                    format!("{what} needs an angle, but this is a length"),
                    e.span,
                    "a length".into(),
                )
                .with_help("pass an angle (an angle family, or a literal with deg or rad)"),
            );
        }
    }

    /// Type of an expression; `scope` names the case's index variable.
    pub(crate) fn ty(&mut self, e: &Expr, scope: Option<&str>) -> Ty {
        match &e.kind {
            ExprKind::Num { unit, .. } => match unit {
                None => Ty::Scalar(Dim::Num),
                Some(Unit::Deg | Unit::Rad) => Ty::Scalar(Dim::Angle),
                Some(_) => Ty::Scalar(Dim::Length),
            },
            ExprKind::Name(id) => {
                if Some(id.name.as_str()) == scope {
                    return Ty::Int;
                }
                if id.name == "pi" && !self.symbols.contains_key("pi") {
                    return Ty::Scalar(Dim::Num);
                }
                match self.symbols.get(&id.name).copied() {
                    None => {
                        if FUNCTIONS.iter().any(|f| f.0 == id.name) {
                            self.err(
                                Diagnostic::new(
                                    "olivar::lang::arity",
                                    format!("`{}` is a function: call it with arguments", id.name),
                                    id.span,
                                    "a function",
                                )
                                .with_help(format!("write {}(...)", id.name)),
                            );
                        } else {
                            self.unknown_name(id);
                        }
                        Ty::Unknown
                    }
                    Some(Sym::Param(_)) => Ty::Int,
                    Some(Sym::Family(f)) => {
                        let fam = &self.model.families[f];
                        if let Some(r) = &fam.range {
                            let d = Diagnostic::new(
                                "olivar::lang::index",
                                format!("`{}` is indexed and needs an index", id.name),
                                id.span,
                                "missing index",
                            )
                            .with_label(r.span, "declared with this range")
                            .with_help(format!("write {}[n]", id.name));
                            self.err(d);
                        }
                        Ty::of_kind(fam.kind)
                    }
                    Some(Sym::Let(l)) => {
                        if self.model.lets[l].indexed {
                            self.err(
                                Diagnostic::new(
                                    "olivar::lang::index",
                                    format!("`{}` is indexed and needs an index", id.name),
                                    id.span,
                                    "missing index",
                                )
                                .with_help(format!("write {}[n]", id.name)),
                            );
                        }
                        self.let_tys[l]
                    }
                    Some(Sym::Constraint(_)) => {
                        self.err(
                            Diagnostic::new(
                                "olivar::lang::unknown-name",
                                format!("`{}` is a constraint, not a value", id.name),
                                id.span,
                                "a constraint",
                            )
                            .with_help(
                                "a constraint cannot be read; define the value with a let and use the let in both places",
                            ),
                        );
                        Ty::Unknown
                    }
                }
            }
            ExprKind::Index(id, idx) => {
                self.int_expr(idx, scope);
                match self.symbols.get(&id.name).copied() {
                    None => {
                        self.unknown_name(id);
                        Ty::Unknown
                    }
                    Some(Sym::Family(f)) => {
                        let fam = &self.model.families[f];
                        if fam.range.is_none() {
                            let d = Diagnostic::new(
                                "olivar::lang::index",
                                format!("`{}` is not indexed", id.name),
                                idx.span,
                                "unexpected index",
                            )
                            .with_label(fam.name.span, "declared without a range")
                            .with_help(format!("write plain `{}`", id.name));
                            self.err(d);
                        }
                        Ty::of_kind(fam.kind)
                    }
                    Some(Sym::Let(l)) => {
                        if !self.model.lets[l].indexed {
                            self.err(
                                Diagnostic::new(
                                    "olivar::lang::index",
                                    format!("`{}` is not indexed", id.name),
                                    idx.span,
                                    "unexpected index",
                                )
                                .with_help(format!("write plain `{}`", id.name)),
                            );
                        }
                        self.let_tys[l]
                    }
                    Some(sym) => {
                        let help = match sym {
                            Sym::Param(_) => format!(
                                "`{}` is a parameter, an integer: write it without an index (e.g. x[{}]); only families and lets take an index",
                                id.name, id.name
                            ),
                            _ => format!(
                                "`{}` is a constraint and cannot be read; define the value with a let and index the let",
                                id.name
                            ),
                        };
                        self.err(
                            Diagnostic::new(
                                "olivar::lang::index",
                                format!("`{}` cannot be indexed", id.name),
                                id.span,
                                "not a family or let",
                            )
                            .with_help(help),
                        );
                        Ty::Unknown
                    }
                }
            }
            ExprKind::Call(f, args) => self.call(e, f, args, scope),
            ExprKind::Tuple(a, b) => {
                let ta = self.ty(a, scope);
                let tb = self.ty(b, scope);
                self.want_scalar(ta, a, "a point's component");
                self.want_scalar(tb, b, "a point's component");
                Ty::Point
            }
            ExprKind::Neg(a) => {
                let t = self.ty(a, scope);
                if t == Ty::Int {
                    Ty::Scalar(Dim::Num)
                } else {
                    t
                }
            }
            ExprKind::Component(a, _) => {
                let t = self.ty(a, scope);
                self.want_point(t, a, "`.x` / `.y`");
                Ty::Scalar(Dim::Length)
            }
            ExprKind::Bin(op, a, b) => {
                let mut ta = self.ty(a, scope);
                let mut tb = self.ty(b, scope);
                if ta == Ty::Int {
                    ta = Ty::Scalar(Dim::Num);
                }
                if tb == Ty::Int {
                    tb = Ty::Scalar(Dim::Num);
                }
                match op {
                    BinOp::Add => self.unify_add(ta, tb, e.span, "+"),
                    BinOp::Sub => self.unify_add(ta, tb, e.span, "-"),
                    BinOp::Mul => match (ta, tb) {
                        (Ty::Point, Ty::Point) => {
                            self.err(
                                kind_error(
                                    "two points cannot be multiplied".into(),
                                    e.span,
                                    "point * point".into(),
                                )
                                .with_help("use dot(a, b) or cross(a, b)"),
                            );
                            Ty::Unknown
                        }
                        (Ty::Point, _) | (_, Ty::Point) => Ty::Point,
                        (Ty::Unknown, _) | (_, Ty::Unknown) => Ty::Unknown,
                        (Ty::Scalar(Dim::Num), t) | (t, Ty::Scalar(Dim::Num)) => t,
                        _ => Ty::Scalar(Dim::Other),
                    },
                    BinOp::Div => match (ta, tb) {
                        (_, Ty::Point) => {
                            self.err(
                                kind_error(
                                    "cannot divide by a point".into(),
                                    b.span,
                                    "a point".into(),
                                )
                                .with_help("divide by a scalar such as norm(v)"),
                            );
                            Ty::Unknown
                        }
                        (Ty::Point, _) => Ty::Point,
                        (Ty::Unknown, _) | (_, Ty::Unknown) => Ty::Unknown,
                        (t, Ty::Scalar(Dim::Num)) => t,
                        _ => Ty::Scalar(Dim::Other),
                    },
                }
            }
        }
    }

    fn call(&mut self, e: &Expr, f: &Ident, args: &[Expr], scope: Option<&str>) -> Ty {
        let Some(&(_, arity)) = FUNCTIONS.iter().find(|x| x.0 == f.name) else {
            for a in args {
                self.ty(a, scope);
            }
            let help = self.suggest(&f.name).unwrap_or_else(|| {
                "the functions are sin, cos, tan, atan2, sqrt, hypot, dir, rot, dot, cross, norm, wrap"
                    .into()
            });
            let msg = if self.symbols.contains_key(&f.name) {
                format!("`{}` is not a function", f.name)
            } else {
                format!("unknown function `{}`", f.name)
            };
            self.err(
                Diagnostic::new("olivar::lang::unknown-name", msg, f.span, "not a function")
                    .with_help(help),
            );
            return Ty::Unknown;
        };
        let tys: Vec<Ty> = args.iter().map(|a| self.ty(a, scope)).collect();
        if args.len() != arity {
            self.err(
                Diagnostic::new(
                    "olivar::lang::arity",
                    format!(
                        "`{}` takes {arity} argument{}, but {} {} given",
                        f.name,
                        if arity == 1 { "" } else { "s" },
                        args.len(),
                        if args.len() == 1 { "was" } else { "were" }
                    ),
                    e.span,
                    format!(
                        "{} argument{}",
                        args.len(),
                        if args.len() == 1 { "" } else { "s" }
                    ),
                )
                .with_help(signature(&f.name)),
            );
            return match f.name.as_str() {
                "dir" | "rot" => Ty::Point,
                "atan2" | "wrap" => Ty::Scalar(Dim::Angle),
                "norm" => Ty::Scalar(Dim::Length),
                _ => Ty::Scalar(Dim::Other),
            };
        }
        let what = format!("`{}`", f.name);
        match f.name.as_str() {
            "sin" | "cos" | "tan" => {
                self.want_angle(tys[0], &args[0], &what);
                Ty::Scalar(Dim::Other)
            }
            "wrap" => {
                self.want_angle(tys[0], &args[0], &what);
                Ty::Scalar(Dim::Angle)
            }
            "dir" => {
                self.want_angle(tys[0], &args[0], &what);
                Ty::Point
            }
            "rot" => {
                self.want_angle(tys[0], &args[0], &what);
                self.want_point(tys[1], &args[1], &what);
                Ty::Point
            }
            "atan2" => {
                let a = self.want_scalar(tys[0], &args[0], &what);
                let b = self.want_scalar(tys[1], &args[1], &what);
                self.unify_add(a, b, e.span, ",");
                Ty::Scalar(Dim::Angle)
            }
            "hypot" => {
                let a = self.want_scalar(tys[0], &args[0], &what);
                let b = self.want_scalar(tys[1], &args[1], &what);
                self.unify_add(a, b, e.span, ",")
            }
            "sqrt" => {
                self.want_scalar(tys[0], &args[0], &what);
                Ty::Scalar(Dim::Other)
            }
            "norm" => {
                self.want_point(tys[0], &args[0], &what);
                Ty::Scalar(Dim::Length)
            }
            _ => {
                // dot, cross
                self.want_point(tys[0], &args[0], &what);
                self.want_point(tys[1], &args[1], &what);
                Ty::Scalar(Dim::Other)
            }
        }
    }
}

fn signature(name: &str) -> String {
    let s = match name {
        "sin" | "cos" | "tan" => "(angle) -> scalar",
        "atan2" => "(y, x) -> angle",
        "sqrt" => "(scalar) -> scalar",
        "hypot" => "(a, b) -> sqrt(a^2 + b^2)",
        "dir" => "(angle) -> unit point (cos a, sin a)",
        "rot" => "(angle, point) -> point rotated counter-clockwise",
        "dot" => "(point, point) -> scalar",
        "cross" => "(point, point) -> scalar a.x b.y - a.y b.x",
        "norm" => "(point) -> length",
        _ => "(angle) -> angle wrapped to (-pi, pi]",
    };
    format!("usage: {name}{s}")
}

/// Run the static checks. Returns the checked model (usable for expansion when the
/// diagnostics are empty) and every diagnostic found.
pub fn check(model: &Model, source: &Source) -> (CheckedModel, Vec<Diagnostic>) {
    let mut diags = Vec::new();
    let mut out = CheckedModel {
        source: source.clone(),
        params: Vec::new(),
        families: Vec::new(),
        lets: Vec::new(),
        constraints: Vec::new(),
        family_index: std::sync::OnceLock::new(),
    };
    // Let and constraint families by name (cases of one family may be spread over the file).
    let mut let_at: HashMap<String, usize> = HashMap::new();
    let mut constraint_at: HashMap<String, usize> = HashMap::new();
    let mut symbols: HashMap<String, (Sym, Span)> = HashMap::new();
    let mut declare = |name: &Ident, sym: Sym, diags: &mut Vec<Diagnostic>| -> bool {
        if FUNCTIONS.iter().any(|f| f.0 == name.name) || name.name == "pi" {
            diags.push(
                Diagnostic::new(
                    "olivar::lang::duplicate",
                    format!("`{}` is a built-in name", name.name),
                    name.span,
                    "reserved",
                )
                .with_help("choose another name"),
            );
            return false;
        }
        if let Some((_, first)) = symbols.get(&name.name) {
            diags.push(
                Diagnostic::new(
                    "olivar::lang::duplicate",
                    format!("`{}` is declared twice", name.name),
                    name.span,
                    "declared again here",
                )
                .with_label(*first, "first declared here")
                .with_help("every parameter, family, let and constraint needs its own name"),
            );
            return false;
        }
        symbols.insert(name.name.clone(), (sym, name.span));
        true
    };
    for item in &model.items {
        match item {
            Item::Param(p) => {
                if declare(&p.name, Sym::Param(out.params.len()), &mut diags) {
                    out.params.push(p.clone());
                }
            }
            Item::Family(f) => {
                if declare(&f.name, Sym::Family(out.families.len()), &mut diags) {
                    out.families.push(f.clone());
                }
            }
            Item::Let(c) => {
                let existing = let_at.get(&c.name.name).copied();
                match existing {
                    Some(i) => out.lets[i].cases.push(c.clone()),
                    None => {
                        if declare(&c.name, Sym::Let(out.lets.len()), &mut diags) {
                            let_at.insert(c.name.name.clone(), out.lets.len());
                            out.lets.push(LetFamily {
                                name: c.name.name.clone(),
                                span: c.name.span,
                                indexed: c.pat.is_some(),
                                ty: Ty::Unknown,
                                cases: vec![c.clone()],
                            });
                        }
                    }
                }
            }
            Item::Constraint(c) => {
                let existing = constraint_at.get(&c.name.name).copied();
                match existing {
                    Some(i) => {
                        let first = &out.constraints[i];
                        if first.rel != c.rel {
                            diags.push(
                                kind_error(
                                    format!(
                                        "constraint `{}` mixes `{}` and `{}` between its cases",
                                        c.name.name,
                                        first.rel.symbol(),
                                        c.rel.symbol()
                                    ),
                                    c.span,
                                    format!("`{}` here", c.rel.symbol()),
                                )
                                .with_label(first.cases[0].span, format!("`{}` here", first.rel.symbol()))
                                .with_help("every case of a constraint family is an equation, or every case the same inequality; give the other a name of its own"),
                            );
                        }
                        out.constraints[i].cases.push(c.clone())
                    }
                    None => {
                        if declare(&c.name, Sym::Constraint(out.constraints.len()), &mut diags) {
                            constraint_at.insert(c.name.name.clone(), out.constraints.len());
                            out.constraints.push(ConstraintFamily {
                                name: c.name.name.clone(),
                                span: c.name.span,
                                indexed: c.pat.is_some(),
                                rows: 1,
                                rel: c.rel,
                                cases: vec![c.clone()],
                            });
                        }
                    }
                }
            }
        }
    }
    // Indexed and unindexed cases may not mix.
    let mixed = |name: &str, first: Span, cases: &[Case], diags: &mut Vec<Diagnostic>| {
        let indexed = cases[0].pat.is_some();
        for c in &cases[1..] {
            if c.pat.is_some() != indexed {
                diags.push(
                    Diagnostic::new(
                        "olivar::lang::index",
                        format!("`{name}` mixes indexed and unindexed cases"),
                        c.name.span,
                        if indexed {
                            "missing index"
                        } else {
                            "unexpected index"
                        },
                    )
                    .with_label(first, "first case")
                    .with_help("give every case an index pattern, or none"),
                );
            }
        }
    };
    for l in &out.lets {
        mixed(&l.name, l.span, &l.cases, &mut diags);
    }
    for c in &out.constraints {
        mixed(&c.name, c.span, &c.cases, &mut diags);
    }
    let symbols: HashMap<String, Sym> = symbols.into_iter().map(|(k, v)| (k, v.0)).collect();
    let n_lets = out.lets.len();
    let mut ck = Checker {
        symbols,
        model: &out,
        report: false,
        diags: Vec::new(),
        let_tys: vec![Ty::Unknown; n_lets],
        failed: &model.failed,
    };
    // Infer let types: a few silent passes, then one that reports.
    for pass in 0..4 {
        ck.report = pass == 3;
        for (li, l) in out.lets.iter().enumerate() {
            let mut t = Ty::Unknown;
            for c in &l.cases {
                let scope = pattern(&mut ck, c);
                let tc = ck.ty(&c.rhs, scope);
                let tc = if tc == Ty::Int {
                    Ty::Scalar(Dim::Num)
                } else {
                    tc
                };
                t = match (t, tc) {
                    (Ty::Unknown, x) | (x, Ty::Unknown) => x,
                    (Ty::Point, Ty::Point) => Ty::Point,
                    (Ty::Scalar(a), Ty::Scalar(b)) if a == b => t,
                    (Ty::Scalar(Dim::Num), x @ Ty::Scalar(_))
                    | (x @ Ty::Scalar(_), Ty::Scalar(Dim::Num)) => x,
                    (Ty::Scalar(Dim::Other), Ty::Scalar(_))
                    | (Ty::Scalar(_), Ty::Scalar(Dim::Other)) => Ty::Scalar(Dim::Other),
                    _ => {
                        let d = kind_error(
                            format!(
                                "the cases of `{}` disagree: {} here, {} before",
                                l.name,
                                tc.describe(),
                                t.describe()
                            ),
                            c.rhs.span,
                            tc.describe().into(),
                        )
                        .with_label(l.span, "first case")
                        .with_help("every case of a let must give the same kind");
                        ck.err(d);
                        t
                    }
                };
            }
            ck.let_tys[li] = t;
        }
    }
    let mut rows = Vec::new();
    for c in &out.constraints {
        let mut r = 1;
        for case in &c.cases {
            let scope = pattern(&mut ck, case);
            let tl = case.lhs.as_ref().map_or(Ty::Unknown, |e| ck.ty(e, scope));
            let tr = ck.ty(&case.rhs, scope);
            let tl = if tl == Ty::Int {
                Ty::Scalar(Dim::Num)
            } else {
                tl
            };
            let tr = if tr == Ty::Int {
                Ty::Scalar(Dim::Num)
            } else {
                tr
            };
            let span = case
                .lhs
                .as_ref()
                .map_or(case.rhs.span, |l| l.span.join(case.rhs.span));
            let t = ck.unify_add(tl, tr, span, case.rel.symbol());
            if case.rel != Relation::Eq && t == Ty::Point {
                ck.err(
                    kind_error(
                        format!(
                            "inequality `{}` compares points: only scalars are ordered",
                            c.name
                        ),
                        span,
                        "point sides".into(),
                    )
                    .with_help("compare a scalar of the points instead, e.g. `norm(p - q) <= 1 m` or `p.x >= q.x`"),
                );
            }
            r = r.max(t.rows());
        }
        rows.push(r);
    }
    for f in &out.families {
        if let Some(r) = &f.range {
            ck.range(r);
        }
        if let Some((lower, upper)) = &f.bounds {
            let span = lower.span.join(upper.span);
            if !matches!(f.role, Role::Measured | Role::Free) {
                ck.err(
                    kind_error(
                        format!(
                            "{} family `{}` cannot be bounded: its values are known",
                            f.role.keyword(),
                            f.name.name
                        ),
                        span,
                        "bounds".into(),
                    )
                    .with_help("bound measured or free families; check known values in the data"),
                );
            } else if f.kind == Kind::Point {
                ck.err(
                    kind_error(
                        format!("point family `{}` cannot be bounded", f.name.name),
                        span,
                        "bounds".into(),
                    )
                    .with_help(
                        "bound a scalar family, or write inequalities on `.x`, `.y` or `norm`",
                    ),
                );
            } else {
                for e in [lower, upper] {
                    let t = ck.ty(e, None);
                    let t = if t == Ty::Int {
                        Ty::Scalar(Dim::Num)
                    } else {
                        t
                    };
                    ck.unify_add(Ty::of_kind(f.kind), t, e.span, "in");
                }
            }
        }
        if let Some(init) = &f.init {
            if f.range.is_some() {
                ck.err(
                    Diagnostic::new(
                        "olivar::lang::syntax",
                        format!("the indexed free family `{}` cannot take an initial-value expression", f.name.name),
                        init.span,
                        "initial value",
                    )
                    .with_help("give initial values of indexed free families in the data file's `free` section"),
                );
            } else {
                let t = ck.ty(init, None);
                let t = if t == Ty::Int {
                    Ty::Scalar(Dim::Num)
                } else {
                    t
                };
                ck.unify_add(Ty::of_kind(f.kind), t, init.span, "=");
            }
        }
    }
    let let_tys = ck.let_tys.clone();
    diags.append(&mut ck.diags);
    for (l, t) in out.lets.iter_mut().zip(let_tys) {
        l.ty = t;
    }
    for (c, r) in out.constraints.iter_mut().zip(rows) {
        c.rows = r;
    }
    diags.sort_by_key(|d| d.span().offset);
    (out, diags)
}

/// Check a case's index pattern; returns the name of its index variable.
fn pattern<'c>(ck: &mut Checker<'_>, c: &'c Case) -> Option<&'c str> {
    match &c.pat {
        None => None,
        Some(IndexPat::At(e)) => {
            ck.int_expr(e, None);
            None
        }
        Some(IndexPat::Over { var, range }) => {
            ck.range(range);
            if ck.symbols.contains_key(&var.name) {
                ck.err(
                    Diagnostic::new(
                        "olivar::lang::duplicate",
                        format!("the index variable `{}` shadows a declared name", var.name),
                        var.span,
                        "shadows a declaration",
                    )
                    .with_help("use another letter for the index, e.g. n, i or k"),
                );
            }
            Some(var.name.as_str())
        }
    }
}

impl CheckedModel {
    /// Look a family up by name (a hash lookup: models may declare 10^5 families).
    pub fn family(&self, name: &str) -> Option<&FamilyDecl> {
        let index = self.family_index.get_or_init(|| {
            let mut m = HashMap::with_capacity(self.families.len());
            for (i, f) in self.families.iter().enumerate() {
                m.entry(f.name.name.clone()).or_insert(i);
            }
            m
        });
        match index.get(name).and_then(|&i| self.families.get(i)) {
            Some(f) if f.name.name == name => Some(f),
            // `families` was changed after the index was built: look it up the slow way.
            _ => self.families.iter().find(|f| f.name.name == name),
        }
    }

    /// Forget the name index (after `families` was edited).
    pub(crate) fn reset_index(&mut self) {
        self.family_index = std::sync::OnceLock::new();
    }

    /// Families of one role.
    pub fn families_of(&self, role: Role) -> impl Iterator<Item = &FamilyDecl> {
        self.families.iter().filter(move |f| f.role == role)
    }
}
