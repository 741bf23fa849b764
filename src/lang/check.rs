//! Static checks of a parsed model: declarations, name resolution, function arity and kinds.
//! Index ranges, circular lets and duplicate cases depend on the parameters' values and are
//! checked by expanding the model (see [`super::expand`]).

use std::collections::HashMap;

use super::ast::{
    BinOp, Case, Expr, ExprKind, FamilyDecl, FnDecl, HoldDecl, Ident, IndexPat, Item, Kind, Model,
    ParamDecl, Range, Relation, Role, Unit,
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
    /// Number of index dimensions (0 when not indexed).
    pub dims: usize,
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
    /// Number of index dimensions (0 when not indexed).
    pub dims: usize,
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
    /// User functions.
    pub functions: Vec<FnDecl>,
    /// Members of free families held fixed (`fixed x[0, 0]`).
    pub holds: Vec<HoldDecl>,
    /// `families` by name, built on the first [`CheckedModel::family`] lookup.
    family_index: std::sync::OnceLock<HashMap<String, usize>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sym {
    Param(usize),
    Family(usize),
    Let(usize),
    Constraint(usize),
    Function(usize),
}

/// What names mean inside an expression besides the model's declarations: the case's index
/// variables (integers) and, inside a function's body, its parameters (values of a type).
#[derive(Debug, Clone, Default)]
pub(crate) struct Scope<'s> {
    pub(crate) ints: Vec<&'s str>,
    pub(crate) vals: Vec<(&'s str, Ty)>,
}

impl Scope<'_> {
    fn is_int(&self, name: &str) -> bool {
        self.ints.contains(&name)
    }

    fn val(&self, name: &str) -> Option<Ty> {
        self.vals.iter().find(|v| v.0 == name).map(|v| v.1)
    }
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
    ("obs", 1),
    ("sigma", 1),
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
    /// User functions being checked (innermost last): a call to one of them is recursion.
    calls: Vec<usize>,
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
    pub(crate) fn int_expr(&mut self, e: &Expr, scope: &Scope<'_>) {
        match &e.kind {
            ExprKind::Num {
                integer: true,
                unit: None,
                ..
            } => {}
            ExprKind::Name(id) if scope.is_int(&id.name) => {}
            // A function parameter: an index when the argument is one (checked at the call).
            ExprKind::Name(id) if scope.val(&id.name).is_some() => {
                if let Some(t @ (Ty::Scalar(_) | Ty::Point)) = scope.val(&id.name) {
                    self.err(
                        kind_error(
                            format!("`{}` is used as an index, but this call passes {}", id.name, t.describe()),
                            id.span,
                            "not an index".into(),
                        )
                        .with_help("pass an integer expression (an index variable, a parameter, a literal) for this parameter"),
                    );
                }
            }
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

    /// Check a subscript: index arithmetic that may also read a member of a scalar data
    /// family (`x[gnss_row[g], gnss_pos[g]]`; its value must be an integer, checked when the
    /// model is expanded).
    fn subscript(&mut self, e: &Expr, scope: &Scope<'_>) {
        match &e.kind {
            ExprKind::Index(id, idx) => {
                let fam = match self.symbols.get(&id.name) {
                    Some(Sym::Family(f)) => Some(*f),
                    _ => None,
                }
                .map(|f| &self.model.families[f]);
                match fam {
                    Some(f) if f.role == Role::Data && f.kind == Kind::Scalar => {
                        if f.ranges.len() != idx.len() {
                            let (want, decl) = (f.ranges.len(), f.name.span);
                            self.err(dims_error(&id.name, want, idx.len(), id.span, Some(decl)));
                        }
                        for i in idx {
                            self.subscript(i, scope);
                        }
                    }
                    None if !self.symbols.contains_key(&id.name) && scope.val(&id.name).is_none() => {
                        self.unknown_name(id)
                    }
                    _ => self.err(
                        kind_error(
                            format!("`{}` cannot be read inside an index: only members of `data` families of kind `scalar` can", id.name),
                            e.span,
                            "not an index".into(),
                        )
                        .with_help("indices use parameters, the index variable, integer literals, + - * and members of scalar data families (e.g. x[row[g], pos[g]])"),
                    ),
                }
            }
            ExprKind::Neg(a) => self.subscript(a, scope),
            ExprKind::Bin(op, a, b) if *op != BinOp::Div => {
                self.subscript(a, scope);
                self.subscript(b, scope);
            }
            _ => self.int_expr(e, scope),
        }
    }

    fn range(&mut self, r: &Range) {
        self.int_expr(&r.lo, &Scope::default());
        self.int_expr(&r.hi, &Scope::default());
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

    /// Type of an expression; `scope` names the case's index variables and a function's
    /// parameters.
    pub(crate) fn ty(&mut self, e: &Expr, scope: &Scope<'_>) -> Ty {
        match &e.kind {
            ExprKind::Num { unit, .. } => match unit {
                None => Ty::Scalar(Dim::Num),
                Some(Unit::Deg | Unit::Rad) => Ty::Scalar(Dim::Angle),
                Some(_) => Ty::Scalar(Dim::Length),
            },
            ExprKind::Name(id) => self.name_ty(id, scope),
            ExprKind::Index(id, idx) => self.index_ty(id, idx, scope),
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
            ExprKind::Bin(op, a, b) => self.bin_ty(e, *op, a, b, scope),
        }
    }

    /// Type of a plain name: an index variable, a function parameter, a parameter, an
    /// unindexed family or let.
    fn name_ty(&mut self, id: &Ident, scope: &Scope<'_>) -> Ty {
        if scope.is_int(&id.name) {
            return Ty::Int;
        }
        if let Some(t) = scope.val(&id.name) {
            return t;
        }
        if id.name == "pi" && !self.symbols.contains_key("pi") {
            return Ty::Scalar(Dim::Num);
        }
        match self.symbols.get(&id.name).copied() {
            None if !FUNCTIONS.iter().any(|f| f.0 == id.name) => {
                self.unknown_name(id);
                Ty::Unknown
            }
            // A built-in or user function named without a call.
            None | Some(Sym::Function(_)) => {
                self.err(
                    Diagnostic::new(
                        "olivar::lang::arity",
                        format!("`{}` is a function: call it with arguments", id.name),
                        id.span,
                        "a function",
                    )
                    .with_help(format!("write {}(...)", id.name)),
                );
                Ty::Unknown
            }
            Some(Sym::Param(_)) => Ty::Int,
            Some(Sym::Family(f)) => {
                let fam = &self.model.families[f];
                if let Some(r) = fam.ranges.first() {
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

    /// Type of `id[idx]`: an indexed family or let, with as many subscripts as it has
    /// dimensions.
    fn index_ty(&mut self, id: &Ident, idx: &[Expr], scope: &Scope<'_>) -> Ty {
        for i in idx {
            self.subscript(i, scope);
        }
        let idx_span = match (idx.first(), idx.last()) {
            (Some(a), Some(b)) => a.span.join(b.span),
            _ => id.span,
        };
        if scope.val(&id.name).is_some() {
            self.err(
                Diagnostic::new(
                    "olivar::lang::index",
                    format!("the function parameter `{}` cannot be indexed", id.name),
                    id.span,
                    "a function parameter",
                )
                .with_help("pass the member itself as the argument, e.g. f(x[j, n])"),
            );
            return Ty::Unknown;
        }
        match self.symbols.get(&id.name).copied() {
            None => {
                self.unknown_name(id);
                Ty::Unknown
            }
            Some(Sym::Family(f)) => {
                let fam = &self.model.families[f];
                if fam.ranges.is_empty() {
                    let d = Diagnostic::new(
                        "olivar::lang::index",
                        format!("`{}` is not indexed", id.name),
                        idx_span,
                        "unexpected index",
                    )
                    .with_label(fam.name.span, "declared without a range")
                    .with_help(format!("write plain `{}`", id.name));
                    self.err(d);
                } else if fam.ranges.len() != idx.len() {
                    let (want, decl) = (fam.ranges.len(), fam.name.span);
                    self.err(dims_error(&id.name, want, idx.len(), idx_span, Some(decl)));
                }
                Ty::of_kind(fam.kind)
            }
            Some(Sym::Let(l)) => {
                let lf = &self.model.lets[l];
                if !lf.indexed {
                    self.err(
                        Diagnostic::new(
                            "olivar::lang::index",
                            format!("`{}` is not indexed", id.name),
                            idx_span,
                            "unexpected index",
                        )
                        .with_help(format!("write plain `{}`", id.name)),
                    );
                } else if lf.dims != idx.len() {
                    let (want, decl) = (lf.dims, lf.span);
                    self.err(dims_error(&id.name, want, idx.len(), idx_span, Some(decl)));
                }
                self.let_tys[l]
            }
            Some(sym) => {
                let help = match sym {
                    Sym::Param(_) => format!(
                        "`{}` is a parameter, an integer: write it without an index (e.g. x[{}]); only families and lets take an index",
                        id.name, id.name
                    ),
                    Sym::Function(_) => format!(
                        "`{}` is a function: call it with parentheses, {}(...)",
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

    /// Type of `a op b` (integers count as numbers).
    fn bin_ty(&mut self, e: &Expr, op: BinOp, a: &Expr, b: &Expr, scope: &Scope<'_>) -> Ty {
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
                        kind_error("cannot divide by a point".into(), b.span, "a point".into())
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

    fn call(&mut self, e: &Expr, f: &Ident, args: &[Expr], scope: &Scope<'_>) -> Ty {
        if let Some(Sym::Function(fi)) = self.symbols.get(&f.name).copied() {
            return self.user_call(e, f, fi, args, scope);
        }
        if f.name == "obs" || f.name == "sigma" {
            return self.observation_call(e, f, args, scope);
        }
        let Some(&(_, arity)) = FUNCTIONS.iter().find(|x| x.0 == f.name) else {
            for a in args {
                self.ty(a, scope);
            }
            let help = self.suggest(&f.name).unwrap_or_else(|| {
                "the functions are sin, cos, tan, atan2, sqrt, hypot, dir, rot, dot, cross, norm, wrap, obs, sigma"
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
            self.err(arity_error(&f.name, arity, args.len(), e.span).with_help(signature(&f.name)));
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

impl Checker<'_> {
    /// `obs(m)` / `sigma(m)`: the observation / standard deviation of a measured member, a
    /// constant of the member's kind. The argument must name a measured family (a member
    /// `m[i, j]`, or an unindexed family); `sigma` takes scalar families only.
    fn observation_call(&mut self, e: &Expr, f: &Ident, args: &[Expr], scope: &Scope<'_>) -> Ty {
        let tys: Vec<Ty> = args.iter().map(|a| self.ty(a, scope)).collect();
        if args.len() != 1 {
            self.err(
                Diagnostic::new(
                    "olivar::lang::arity",
                    format!(
                        "`{}` takes 1 argument, but {} {} given",
                        f.name,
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
            return Ty::Unknown;
        }
        let a = &args[0];
        let measured = match &a.kind {
            ExprKind::Name(id) | ExprKind::Index(id, _) => {
                scope.val(&id.name).is_none()
                    && !scope.is_int(&id.name)
                    && matches!(
                        self.symbols.get(&id.name),
                        Some(Sym::Family(fi)) if self.model.families[*fi].role == Role::Measured
                    )
            }
            _ => false,
        };
        if !measured {
            self.err(
                Diagnostic::new(
                    "olivar::lang::observation",
                    format!(
                        "`{}` reads a measured quantity's data, but its argument is not a member of a measured family",
                        f.name
                    ),
                    a.span,
                    "not a measured member",
                )
                .with_help(format!(
                    "write {}(name[index]) with `name` declared `measured`: the observation and its variance come from the data file",
                    f.name
                )),
            );
            return Ty::Unknown;
        }
        if f.name == "sigma" && tys[0] == Ty::Point {
            self.err(
                kind_error(
                    "`sigma` of a point: its two components have a standard deviation each".into(),
                    a.span,
                    "a point".into(),
                )
                .with_help("sigma takes a scalar measured member (angle, length or scalar)"),
            );
            return Ty::Unknown;
        }
        tys[0]
    }

    /// A call of user function `fi`: arity, recursion, and the body's type with the
    /// parameters bound to the arguments' types.
    fn user_call(
        &mut self,
        e: &Expr,
        f: &Ident,
        fi: usize,
        args: &[Expr],
        scope: &Scope<'_>,
    ) -> Ty {
        let tys: Vec<Ty> = args
            .iter()
            .map(|a| {
                let t = self.ty(a, scope);
                if int_like(a, &|n| {
                    scope.is_int(n)
                        || matches!(scope.val(n), Some(Ty::Int))
                        || matches!(self.symbols.get(n), Some(Sym::Param(_)))
                }) {
                    Ty::Int
                } else {
                    t
                }
            })
            .collect();
        let model = self.model;
        let decl = &model.functions[fi];
        if args.len() != decl.params.len() {
            let arity = decl.params.len();
            let names: Vec<&str> = decl.params.iter().map(|p| p.name.as_str()).collect();
            self.err(
                arity_error(&f.name, arity, args.len(), e.span)
                    .with_label(decl.name.span, "defined here")
                    .with_help(format!("usage: {}({})", f.name, names.join(", "))),
            );
            return Ty::Unknown;
        }
        if let Some(pos) = self.calls.iter().position(|&c| c == fi) {
            let chain: Vec<String> = self.calls[pos..]
                .iter()
                .map(|&c| format!("`{}`", model.functions[c].name.name))
                .chain([format!("`{}`", f.name)])
                .collect();
            self.err(
                Diagnostic::new(
                    "olivar::lang::recursion",
                    format!("recursive function: {}", chain.join(" calls ")),
                    f.span,
                    "called again while being evaluated",
                )
                .with_label(decl.name.span, "defined here")
                .with_help("functions may not call themselves, directly or through others; write a recursion over an index as a `let` (e.g. `let s[n in 1..=N] = s[n-1] + x[n]`)"),
            );
            return Ty::Unknown;
        }
        let inner = Scope {
            ints: Vec::new(),
            vals: decl
                .params
                .iter()
                .map(|p| p.name.as_str())
                .zip(tys.iter().copied())
                .collect(),
        };
        self.calls.push(fi);
        let t = self.ty(&decl.body, &inner);
        self.calls.pop();
        t
    }
}

/// Whether an expression is integer index arithmetic: integer literals without a unit and
/// names that `is_int` accepts, combined with `+ - *`.
pub(crate) fn int_like(e: &Expr, is_int: &dyn Fn(&str) -> bool) -> bool {
    match &e.kind {
        ExprKind::Num {
            integer: true,
            unit: None,
            ..
        } => true,
        ExprKind::Name(id) => is_int(&id.name),
        ExprKind::Neg(a) => int_like(a, is_int),
        ExprKind::Bin(op, a, b) if *op != BinOp::Div => int_like(a, is_int) && int_like(b, is_int),
        _ => false,
    }
}

fn dims_error(name: &str, want: usize, found: usize, span: Span, decl: Option<Span>) -> Diagnostic {
    let mut d = Diagnostic::new(
        "olivar::lang::index",
        format!(
            "`{name}` has {want} index dimension{}, but {found} {} given",
            if want == 1 { "" } else { "s" },
            if found == 1 { "is" } else { "are" }
        ),
        span,
        format!("{found} ind{}", if found == 1 { "ex" } else { "ices" }),
    )
    .with_help(format!(
        "write one index per dimension, e.g. {name}[{}]",
        ["i", "j", "k", "l"][..want.min(4)].join(", ")
    ));
    if let Some(s) = decl {
        d = d.with_label(s, "declared here");
    }
    d
}

/// `name` called with `given` arguments where it takes `arity`.
fn arity_error(name: &str, arity: usize, given: usize, span: Span) -> Diagnostic {
    let plural = |n: usize| if n == 1 { "" } else { "s" };
    Diagnostic::new(
        "olivar::lang::arity",
        format!(
            "`{name}` takes {arity} argument{}, but {given} {} given",
            plural(arity),
            if given == 1 { "was" } else { "were" }
        ),
        span,
        format!("{given} argument{}", plural(given)),
    )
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
        "obs" => "(measured member) -> its observation (a constant of its kind)",
        "sigma" => "(measured scalar member) -> its standard deviation sqrt(V) (same kind)",
        _ => "(angle) -> angle wrapped to (-pi, pi]",
    };
    format!("usage: {name}{s}")
}

/// Run the static checks. Returns the checked model (usable for expansion when the
/// diagnostics are empty) and every diagnostic found.
pub fn check(model: &Model, source: &Source) -> (CheckedModel, Vec<Diagnostic>) {
    let Declarations {
        mut out,
        symbols,
        mut diags,
        ..
    } = declarations(model, source);
    case_shapes(&out, &mut diags);
    let mut ck = Checker {
        symbols,
        model: &out,
        report: false,
        diags: Vec::new(),
        let_tys: vec![Ty::Unknown; out.lets.len()],
        failed: &model.failed,
        calls: Vec::new(),
    };
    ck.infer_lets();
    let rows = ck.constraint_rows();
    ck.function_bodies();
    ck.holds();
    ck.family_decls();
    let let_tys = ck.let_tys.clone();
    diags.append(&mut ck.diags);
    for (l, t) in out.lets.iter_mut().zip(let_tys) {
        l.ty = t;
    }
    for (c, r) in out.constraints.iter_mut().zip(rows) {
        c.rows = r;
    }
    // A function body is checked at every call: report each of its errors once.
    let mut seen = std::collections::HashSet::new();
    diags.retain(|d| seen.insert((d.code_str(), d.span(), d.message().to_string())));
    diags.sort_by_key(|d| d.span().offset);
    (out, diags)
}

/// The model's items gathered by name: the first step of [`check`].
struct Declarations {
    /// The model so far (let and constraint types not yet inferred).
    out: CheckedModel,
    /// What each declared name means.
    symbols: HashMap<String, Sym>,
    /// Where each name was first declared.
    first: HashMap<String, Span>,
    /// Let families by name (cases of one family may be spread over the file).
    let_at: HashMap<String, usize>,
    /// Constraint families by name.
    constraint_at: HashMap<String, usize>,
    diags: Vec<Diagnostic>,
}

/// Declare every item: names must be unique and not built-in; the cases of a let or a
/// constraint are gathered into one family.
fn declarations(model: &Model, source: &Source) -> Declarations {
    let mut d = Declarations {
        out: CheckedModel {
            source: source.clone(),
            params: Vec::new(),
            families: Vec::new(),
            lets: Vec::new(),
            constraints: Vec::new(),
            functions: Vec::new(),
            holds: Vec::new(),
            family_index: std::sync::OnceLock::new(),
        },
        symbols: HashMap::new(),
        first: HashMap::new(),
        let_at: HashMap::new(),
        constraint_at: HashMap::new(),
        diags: Vec::new(),
    };
    for item in &model.items {
        match item {
            Item::Param(p) => {
                if d.declare(&p.name, Sym::Param(d.out.params.len())) {
                    d.out.params.push(p.clone());
                }
            }
            Item::Family(f) => {
                if d.declare(&f.name, Sym::Family(d.out.families.len())) {
                    d.out.families.push(f.clone());
                }
            }
            Item::Let(c) => d.let_case(c),
            Item::Constraint(c) => d.constraint_case(c),
            Item::Function(f) => {
                if d.declare(&f.name, Sym::Function(d.out.functions.len())) {
                    d.out.functions.push(f.clone());
                }
            }
            Item::Hold(h) => d.out.holds.extend(h.iter().cloned()),
        }
    }
    d
}

impl Declarations {
    /// Record `name` as `sym`; false (with a diagnostic) when it is built-in or taken.
    fn declare(&mut self, name: &Ident, sym: Sym) -> bool {
        if FUNCTIONS.iter().any(|f| f.0 == name.name) || name.name == "pi" {
            self.diags.push(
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
        if let Some(first) = self.first.get(&name.name) {
            self.diags.push(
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
        self.symbols.insert(name.name.clone(), sym);
        self.first.insert(name.name.clone(), name.span);
        true
    }

    /// Add a let case to its family, declaring the family at its first case.
    fn let_case(&mut self, c: &Case) {
        if let Some(&i) = self.let_at.get(&c.name.name) {
            self.out.lets[i].cases.push(c.clone());
        } else if self.declare(&c.name, Sym::Let(self.out.lets.len())) {
            self.let_at.insert(c.name.name.clone(), self.out.lets.len());
            self.out.lets.push(LetFamily {
                name: c.name.name.clone(),
                span: c.name.span,
                indexed: !c.pat.is_empty(),
                dims: c.pat.len(),
                ty: Ty::Unknown,
                cases: vec![c.clone()],
            });
        }
    }

    /// Add a constraint case to its family, declaring the family at its first case; every
    /// case of a family has the same relation.
    fn constraint_case(&mut self, c: &Case) {
        let Some(&i) = self.constraint_at.get(&c.name.name) else {
            if self.declare(&c.name, Sym::Constraint(self.out.constraints.len())) {
                self.constraint_at
                    .insert(c.name.name.clone(), self.out.constraints.len());
                self.out.constraints.push(ConstraintFamily {
                    name: c.name.name.clone(),
                    span: c.name.span,
                    indexed: !c.pat.is_empty(),
                    dims: c.pat.len(),
                    rows: 1,
                    rel: c.rel,
                    cases: vec![c.clone()],
                });
            }
            return;
        };
        let first = &self.out.constraints[i];
        if first.rel != c.rel {
            self.diags.push(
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
        self.out.constraints[i].cases.push(c.clone());
    }
}

/// The cases of each let and constraint family agree on being indexed and on the number of
/// index dimensions.
fn case_shapes(out: &CheckedModel, diags: &mut Vec<Diagnostic>) {
    let families = (out.lets.iter().map(|l| (&l.name, l.span, &l.cases)))
        .chain(out.constraints.iter().map(|c| (&c.name, c.span, &c.cases)));
    for (name, first, cases) in families {
        let indexed = !cases[0].pat.is_empty();
        for c in &cases[1..] {
            if indexed && !c.pat.is_empty() && c.pat.len() != cases[0].pat.len() {
                diags.push(
                    Diagnostic::new(
                        "olivar::lang::index",
                        format!(
                            "the cases of `{name}` disagree on the number of index dimensions: {} here, {} in the first",
                            c.pat.len(),
                            cases[0].pat.len()
                        ),
                        c.name.span,
                        format!("{} dimension{}", c.pat.len(), if c.pat.len() == 1 { "" } else { "s" }),
                    )
                    .with_label(first, "first case")
                    .with_help("give every case one index (or index range) per dimension"),
                );
            }
            if c.pat.is_empty() == indexed {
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
    }
}

/// An integer where a scalar is wanted reads as a unitless number.
fn int_as_num(t: Ty) -> Ty {
    if t == Ty::Int {
        Ty::Scalar(Dim::Num)
    } else {
        t
    }
}

impl Checker<'_> {
    /// Infer let types: a few silent passes (a let may use one defined later), then one that
    /// reports.
    fn infer_lets(&mut self) {
        let model = self.model;
        for pass in 0..4 {
            self.report = pass == 3;
            for (li, l) in model.lets.iter().enumerate() {
                let mut t = Ty::Unknown;
                for c in &l.cases {
                    let scope = pattern(self, c);
                    let tc = int_as_num(self.ty(&c.rhs, &scope));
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
                            self.err(d);
                            t
                        }
                    };
                }
                self.let_tys[li] = t;
            }
        }
    }

    /// Check each constraint case's sides; returns the rows per instance of each family.
    fn constraint_rows(&mut self) -> Vec<usize> {
        let model = self.model;
        let mut rows = Vec::new();
        for c in &model.constraints {
            let mut r = 1;
            for case in &c.cases {
                let scope = pattern(self, case);
                let tl = case
                    .lhs
                    .as_ref()
                    .map_or(Ty::Unknown, |e| self.ty(e, &scope));
                let tl = int_as_num(tl);
                let tr = int_as_num(self.ty(&case.rhs, &scope));
                let span = case
                    .lhs
                    .as_ref()
                    .map_or(case.rhs.span, |l| l.span.join(case.rhs.span));
                let t = self.unify_add(tl, tr, span, case.rel.symbol());
                if case.rel != Relation::Eq && t == Ty::Point {
                    self.err(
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
        rows
    }

    /// Function bodies on their own (parameters of unknown type), so that errors in a function
    /// that is never called are reported too.
    fn function_bodies(&mut self) {
        let model = self.model;
        for (fi, f) in model.functions.iter().enumerate() {
            let mut seen: Vec<&str> = Vec::new();
            for p in &f.params {
                if seen.contains(&p.name.as_str()) {
                    self.err(
                        Diagnostic::new(
                            "olivar::lang::duplicate",
                            format!("`{}` names two parameters of `{}`", p.name, f.name.name),
                            p.span,
                            "second parameter of this name",
                        )
                        .with_help("give every parameter its own name"),
                    );
                }
                seen.push(&p.name);
            }
            let scope = Scope {
                ints: Vec::new(),
                vals: f
                    .params
                    .iter()
                    .map(|p| (p.name.as_str(), Ty::Unknown))
                    .collect(),
            };
            self.calls.push(fi);
            self.ty(&f.body, &scope);
            self.calls.pop();
        }
    }

    /// `fixed x[i, j]` holds name a member of a free family, with one index per dimension.
    fn holds(&mut self) {
        let model = self.model;
        for h in &model.holds {
            for i in &h.index {
                self.int_expr(i, &Scope::default());
            }
            match self.symbols.get(&h.name.name).copied() {
                Some(Sym::Family(fi)) => {
                    let fam = &model.families[fi];
                    if fam.role != Role::Free {
                        self.err(
                            Diagnostic::new(
                                "olivar::lang::hold",
                                format!(
                                    "only members of free families can be held fixed, but `{}` is {}",
                                    h.name.name,
                                    fam.role.keyword()
                                ),
                                h.span,
                                "not free",
                            )
                            .with_label(fam.name.span, "declared here")
                            .with_help("declare a known value with `fixed name : kind`; `fixed name[i]` without a kind holds a member of a free family"),
                        );
                    } else if !h.index.is_empty() && h.index.len() != fam.ranges.len() {
                        let d = dims_error(
                            &h.name.name,
                            fam.ranges.len(),
                            h.index.len(),
                            h.span,
                            Some(fam.name.span),
                        );
                        self.err(d);
                    }
                }
                None if !self.failed.iter().any(|f| f.name == h.name.name) => {
                    let help = self.suggest(&h.name.name).unwrap_or_else(|| {
                        "declare the family with `free name[...] : kind` first".into()
                    });
                    self.err(
                        Diagnostic::new(
                            "olivar::lang::unknown-name",
                            format!("unknown family `{}`", h.name.name),
                            h.name.span,
                            "not declared",
                        )
                        .with_help(help),
                    );
                }
                None => {}
                Some(_) => self.err(
                    Diagnostic::new(
                        "olivar::lang::hold",
                        format!(
                            "`{}` is not a family: only members of free families can be held fixed",
                            h.name.name
                        ),
                        h.name.span,
                        "not a family",
                    )
                    .with_help("write `fixed x[0, 0]` for a member of `free x[...] : point`"),
                ),
            }
        }
    }

    /// Each family's index ranges, bounds and initial value.
    fn family_decls(&mut self) {
        let model = self.model;
        for f in &model.families {
            for r in &f.ranges {
                self.range(r);
            }
            if let Some((lower, upper)) = &f.bounds {
                self.family_bounds(f, lower, upper);
            }
            if let Some(init) = &f.init {
                if !f.ranges.is_empty() {
                    self.err(
                        Diagnostic::new(
                            "olivar::lang::syntax",
                            format!("the indexed free family `{}` cannot take an initial-value expression", f.name.name),
                            init.span,
                            "initial value",
                        )
                        .with_help("give initial values of indexed free families in the data file's `free` section"),
                    );
                } else {
                    let t = int_as_num(self.ty(init, &Scope::default()));
                    self.unify_add(Ty::of_kind(f.kind), t, init.span, "=");
                }
            }
        }
    }

    /// `x : length in [lower, upper]`: only unknown scalar families are bounded, by values of
    /// their kind.
    fn family_bounds(&mut self, f: &FamilyDecl, lower: &Expr, upper: &Expr) {
        let span = lower.span.join(upper.span);
        if !matches!(f.role, Role::Measured | Role::Free) {
            self.err(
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
            self.err(
                kind_error(
                    format!("point family `{}` cannot be bounded", f.name.name),
                    span,
                    "bounds".into(),
                )
                .with_help("bound a scalar family, or write inequalities on `.x`, `.y` or `norm`"),
            );
        } else {
            for e in [lower, upper] {
                let t = int_as_num(self.ty(e, &Scope::default()));
                self.unify_add(Ty::of_kind(f.kind), t, e.span, "in");
            }
        }
    }
}

/// Check a case's index pattern; returns its index variables.
fn pattern<'c>(ck: &mut Checker<'_>, c: &'c Case) -> Scope<'c> {
    let mut scope = Scope::default();
    for p in &c.pat {
        match p {
            IndexPat::At(e) => ck.int_expr(e, &Scope::default()),
            IndexPat::Over { var, range } => {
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
                } else if scope.is_int(&var.name) {
                    ck.err(
                        Diagnostic::new(
                            "olivar::lang::duplicate",
                            format!("the index variable `{}` is used for two dimensions", var.name),
                            var.span,
                            "used again here",
                        )
                        .with_help("give each dimension its own index variable, e.g. [j in 0..R, n in 0..T]"),
                    );
                }
                scope.ints.push(var.name.as_str());
            }
        }
    }
    scope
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
