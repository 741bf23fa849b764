//! Recursive-descent parser with recovery: a syntax error is reported and the parser skips to
//! the next statement keyword, so one run reports every syntax error in the file.

use super::ast::{
    BinOp, Case, Expr, ExprKind, FamilyDecl, FnDecl, HoldDecl, Ident, IndexPat, Item, Kind, Model,
    ParamDecl, Range, Relation, Role, Unit,
};
use super::diag::{Diagnostic, Span};
use super::lexer::{Tok, Token, lex};

/// Statement keywords: where recovery resumes.
const KEYWORDS: &[&str] = &[
    "param",
    "measured",
    "free",
    "fixed",
    "data",
    "let",
    "constraint",
    "fn",
];

/// Deepest expression nesting accepted (guards the stack against hostile input).
const MAX_DEPTH: usize = 256;

/// A `+`/`-` chain of at least this many terms is grouped as a balanced tree.
const BALANCE_FROM: usize = 32;

/// `first op1 t1 op2 t2 ...` as a balanced tree of the same value: each node carries the sign
/// its group has in the whole sum, and two neighbouring groups combine with `+` when their
/// signs agree and `-` when they differ (`-x + y = -(x - y)`, `-x - y = -(x + y)`). The first
/// group's sign is `+`, so the root is the sum itself.
fn balanced_sum(first: Expr, terms: Vec<(BinOp, Expr)>) -> Expr {
    let mut level: Vec<(bool, Expr)> = std::iter::once((true, first))
        .chain(terms.into_iter().map(|(op, e)| (op == BinOp::Add, e)))
        .collect();
    while level.len() > 1 {
        let mut next = Vec::with_capacity(level.len().div_ceil(2));
        let mut it = level.into_iter();
        while let Some((sa, a)) = it.next() {
            match it.next() {
                Some((sb, b)) => {
                    let op = if sa == sb { BinOp::Add } else { BinOp::Sub };
                    let span = a.span.join(b.span);
                    next.push((
                        sa,
                        Expr {
                            kind: ExprKind::Bin(op, Box::new(a), Box::new(b)),
                            span,
                        },
                    ));
                }
                None => next.push((sa, a)),
            }
        }
        level = next;
    }
    // Exactly one group is left (the level starts with `first`, and pairing never empties
    // it), whose sign is the first term's, `+`: the sum itself.
    level.swap_remove(0).1
}

/// Parse a model file. Returns the statements that parsed and every diagnostic found.
pub fn parse(src: &str) -> (Model, Vec<Diagnostic>) {
    let mut diags = Vec::new();
    let tokens = lex(src, &mut diags);
    let mut p = Parser {
        tokens,
        pos: 0,
        diags,
        depth: 0,
    };
    let mut model = Model::default();
    while !p.at_eof() {
        if p.eat(&Tok::Semi) {
            continue;
        }
        let start = p.pos;
        match p.statement(&mut model) {
            Ok(()) => {}
            Err(d) => {
                p.diags.push(*d);
                if let (true, Tok::Ident(name)) = (
                    Parser::is_keyword(&p.tokens[start].tok),
                    &p.tokens[(start + 1).min(p.tokens.len() - 1)].tok,
                ) && !KEYWORDS.contains(&name.as_str())
                {
                    model.failed.push(Ident {
                        name: name.clone(),
                        span: p.tokens[start + 1].span,
                    });
                }
                p.recover(start);
            }
        }
    }
    (model, p.diags)
}

type PResult<T> = Result<T, Box<Diagnostic>>;

/// An item inside a declaration's brackets.
enum DimItem {
    Range(Range),
    At(Expr),
}

struct Parser {
    tokens: Vec<Token>,
    pos: usize,
    diags: Vec<Diagnostic>,
    depth: usize,
}

/// A syntax error with its help line (what to write instead).
fn syntax(
    message: impl Into<String>,
    span: Span,
    label: impl Into<String>,
    help: impl Into<String>,
) -> Box<Diagnostic> {
    Box::new(Diagnostic::new("olivar::lang::syntax", message, span, label).with_help(help))
}

const TOO_DEEP_HELP: &str =
    "split the expression into lets (e.g. `let part = ...`) and combine them";

impl Parser {
    fn peek(&self) -> &Token {
        let last = self.tokens.len() - 1;
        &self.tokens[self.pos.min(last)]
    }

    fn peek_at(&self, k: usize) -> &Token {
        let last = self.tokens.len() - 1;
        &self.tokens[(self.pos + k).min(last)]
    }

    fn at_eof(&self) -> bool {
        self.peek().tok == Tok::Eof
    }

    fn bump(&mut self) -> Token {
        let t = self.peek().clone();
        if t.tok != Tok::Eof {
            self.pos += 1;
        }
        t
    }

    fn eat(&mut self, t: &Tok) -> bool {
        if &self.peek().tok == t {
            self.bump();
            true
        } else {
            false
        }
    }

    fn prev_end(&self) -> Span {
        if self.pos == 0 {
            return Span::new(0, 0);
        }
        let t = &self.tokens[self.pos - 1];
        Span::new(t.span.offset + t.span.len, 0)
    }

    fn expect(&mut self, t: Tok, what: &str, help: &str) -> PResult<Span> {
        if self.peek().tok == t {
            Ok(self.bump().span)
        } else {
            let found = self.peek().clone();
            Err(syntax(
                format!(
                    "expected {} {what}, found {}",
                    t.describe(),
                    found.tok.describe()
                ),
                found.span,
                format!("expected {}", t.describe()),
                help,
            ))
        }
    }

    fn is_keyword(t: &Tok) -> bool {
        matches!(t, Tok::Ident(s) if KEYWORDS.contains(&s.as_str()))
    }

    /// Skip to the next statement keyword after the failed statement's start.
    fn recover(&mut self, start: usize) {
        if self.pos <= start {
            self.pos = start + 1;
        }
        while !self.at_eof() && !Self::is_keyword(&self.peek().tok) {
            self.pos += 1;
        }
    }

    fn ident(&mut self, what: &str) -> PResult<Ident> {
        let t = self.peek().clone();
        match t.tok {
            Tok::Ident(ref s) if !KEYWORDS.contains(&s.as_str()) => {
                self.bump();
                Ok(Ident {
                    name: s.clone(),
                    span: t.span,
                })
            }
            Tok::Ident(ref s) => Err(Box::new(
                Diagnostic::new(
                    "olivar::lang::syntax",
                    format!("expected {what}, found the keyword `{s}`"),
                    t.span,
                    "a keyword cannot be a name",
                )
                .with_help(
                    "rename it; keywords are param, measured, free, fixed, data, let, constraint, fn",
                ),
            )),
            _ => Err(syntax(
                format!("expected {what}, found {}", t.tok.describe()),
                t.span,
                format!("expected {what}"),
                "names start with a letter or `_` and go on with letters, digits and `_`, e.g. alpha, d1, p_0",
            )),
        }
    }

    fn statement(&mut self, model: &mut Model) -> PResult<()> {
        let t = self.peek().clone();
        let kw = match &t.tok {
            Tok::Ident(s) if KEYWORDS.contains(&s.as_str()) => s.clone(),
            _ => {
                return Err(Box::new(
                    Diagnostic::new(
                        "olivar::lang::syntax",
                        format!("expected a statement, found {}", t.tok.describe()),
                        t.span,
                        "a statement starts here",
                    )
                    .with_help(
                        "statements start with param, measured, free, fixed, data, let, constraint or fn",
                    ),
                ));
            }
        };
        self.bump();
        match kw.as_str() {
            "param" => self.param(model, t.span),
            "measured" => self.families(model, Role::Measured, t.span),
            "free" => self.families(model, Role::Free, t.span),
            "fixed" => self.families(model, Role::Fixed, t.span),
            "data" => self.families(model, Role::Data, t.span),
            "fn" => self.function(model, t.span),
            "let" => {
                let case = self.case(t.span, false)?;
                model.items.push(Item::Let(case));
                Ok(())
            }
            _ => {
                let case = self.case(t.span, true)?;
                model.items.push(Item::Constraint(case));
                Ok(())
            }
        }
    }

    fn param(&mut self, model: &mut Model, _kw: Span) -> PResult<()> {
        loop {
            let name = self.ident("a parameter name")?;
            let mut min = 1;
            if self.eat(&Tok::Ge) {
                let t = self.bump();
                match t.tok {
                    Tok::Number {
                        value,
                        integer: true,
                    } if value <= 1e9 => min = value as i64,
                    _ => {
                        return Err(syntax(
                            format!(
                                "expected an integer lower bound for `{}`, found {}",
                                name.name,
                                t.tok.describe()
                            ),
                            t.span,
                            "expected an integer",
                            format!(
                                "write a whole number from 0 to 10^9, e.g. `param {} >= 1`",
                                name.name
                            ),
                        ));
                    }
                }
            }
            model.items.push(Item::Param(ParamDecl { name, min }));
            if !self.eat(&Tok::Comma) {
                return Ok(());
            }
        }
    }

    fn families(&mut self, model: &mut Model, role: Role, kw: Span) -> PResult<()> {
        // Each entry: name, its bracket items (a range, or a member's index expression) and
        // the span of the whole entry.
        let mut entries: Vec<(Ident, Vec<DimItem>, Span)> = Vec::new();
        loop {
            let name = self.ident("a family name")?;
            let mut items = Vec::new();
            if self.eat(&Tok::LBracket) {
                loop {
                    items.push(self.dim_item()?);
                    if !self.eat(&Tok::Comma) {
                        break;
                    }
                }
                self.expect(
                    Tok::RBracket,
                    "after the index range",
                    "close the range with `]`, e.g. `measured alpha[1..=N] : angle` or `free x[0..R, 0..T] : point`",
                )?;
            }
            let span = name.span.join(self.prev_end());
            entries.push((name, items, span));
            if !self.eat(&Tok::Comma) {
                break;
            }
        }
        if role == Role::Fixed && self.peek().tok != Tok::Colon {
            return self.holds(model, entries);
        }
        self.expect(
            Tok::Colon,
            "before the kind",
            "write the kind after a colon, e.g. `measured alpha[1..=N] : angle`",
        )?;
        let mut decls = Vec::new();
        for (name, items, _) in entries {
            let mut ranges = Vec::new();
            for it in items {
                match it {
                    DimItem::Range(r) => ranges.push(r),
                    DimItem::At(e) => {
                        return Err(syntax(
                            format!(
                                "expected an index range in the declaration of `{}`, found a single index",
                                name.name
                            ),
                            e.span,
                            "not a range",
                            "declare every dimension with a range, e.g. `x[0..R, 0..T]`; to hold members of a free family fixed, write `fixed x[0, 0]` without a kind",
                        ));
                    }
                }
            }
            decls.push((name, ranges));
        }
        let kt = self.bump();
        let kind = match &kt.tok {
            Tok::Ident(s) if s == "angle" => Kind::Angle,
            Tok::Ident(s) if s == "length" => Kind::Length,
            Tok::Ident(s) if s == "scalar" => Kind::Scalar,
            Tok::Ident(s) if s == "point" => Kind::Point,
            other => {
                return Err(Box::new(
                    Diagnostic::new(
                        "olivar::lang::syntax",
                        format!("expected a kind, found {}", other.describe()),
                        kt.span,
                        "not a kind",
                    )
                    .with_help("the kinds are angle, length, scalar and point"),
                ));
            }
        };
        let bounds = if matches!(&self.peek().tok, Tok::Ident(s) if s == "in") {
            self.bump();
            let help = "write bounds as `in [lower, upper]`, e.g. `free s[k in 1..=N] : length in [0.5 m, 3 m]`";
            self.expect(Tok::LBracket, "after `in`", help)?;
            let lower = self.expr()?;
            self.expect(Tok::Comma, "between the bounds", help)?;
            let upper = self.expr()?;
            self.expect(Tok::RBracket, "after the bounds", help)?;
            Some((lower, upper))
        } else {
            None
        };
        let init = if self.eat(&Tok::Eq) {
            let e = self.expr()?;
            if role != Role::Free {
                return Err(Box::new(
                    Diagnostic::new(
                        "olivar::lang::syntax",
                        format!(
                            "only free families take an initial value, not {} ones",
                            role.keyword()
                        ),
                        e.span,
                        "initial value",
                    )
                    .with_help("measured, fixed and data values come from the data file"),
                ));
            }
            Some(e)
        } else {
            None
        };
        let end = self.prev_end();
        for (name, ranges) in decls {
            model.items.push(Item::Family(FamilyDecl {
                role,
                name,
                ranges,
                kind,
                kind_span: kt.span,
                init: init.clone(),
                bounds: bounds.clone(),
                span: kw.join(end),
            }));
        }
        Ok(())
    }

    /// `fixed x[0, 0], theta0` (no kind): members of free families held fixed.
    fn holds(
        &mut self,
        model: &mut Model,
        entries: Vec<(Ident, Vec<DimItem>, Span)>,
    ) -> PResult<()> {
        let mut out = Vec::new();
        for (name, items, span) in entries {
            let mut index = Vec::new();
            for it in items {
                match it {
                    DimItem::At(e) => index.push(e),
                    DimItem::Range(r) => {
                        let found = self.peek().clone();
                        return Err(syntax(
                            format!(
                                "expected `:` and a kind after the declaration of `{}`, found {}",
                                name.name,
                                found.tok.describe()
                            ),
                            found.span,
                            "expected `:`",
                            format!(
                                "declare a fixed family with its kind, e.g. `fixed {}[{}] : length`; to hold members of a free family, give single indices, e.g. `fixed x[0, 0]`",
                                name.name,
                                if r.inclusive { "1..=N" } else { "0..N" }
                            ),
                        ));
                    }
                }
            }
            out.push(HoldDecl { name, index, span });
        }
        model.items.push(Item::Hold(out));
        Ok(())
    }

    /// One item inside a declaration's brackets: `lo..hi`, `r in lo..hi` (the name documents
    /// the dimension) or a single index expression.
    fn dim_item(&mut self) -> PResult<DimItem> {
        if matches!(&self.peek().tok, Tok::Ident(_))
            && matches!(&self.peek_at(1).tok, Tok::Ident(s) if s == "in")
        {
            self.bump();
            self.bump();
            return Ok(DimItem::Range(self.range()?));
        }
        let lo = self.expr()?;
        if matches!(self.peek().tok, Tok::DotDot | Tok::DotDotEq) {
            Ok(DimItem::Range(self.range_from(lo)?))
        } else {
            Ok(DimItem::At(lo))
        }
    }

    /// `fn name(a, b) = expr`.
    fn function(&mut self, model: &mut Model, kw: Span) -> PResult<()> {
        let name = self.ident("a function name")?;
        self.expect(
            Tok::LParen,
            "after the function's name",
            "write a function as `fn name(a, b) = expr`",
        )?;
        let mut params = Vec::new();
        if !self.eat(&Tok::RParen) {
            loop {
                params.push(self.ident("a parameter name")?);
                if self.eat(&Tok::Comma) {
                    continue;
                }
                self.expect(
                    Tok::RParen,
                    "after the function's parameters",
                    "separate the parameters with `,` and close the list with `)`, e.g. fn ang(u, v) = ...",
                )?;
                break;
            }
        }
        self.expect(
            Tok::Eq,
            "before the function's body",
            "write a function as `fn name(a, b) = expr`",
        )?;
        let body = self.expr()?;
        let span = kw.join(self.prev_end());
        model.items.push(Item::Function(FnDecl {
            name,
            params,
            body,
            span,
        }));
        Ok(())
    }

    fn range(&mut self) -> PResult<Range> {
        let lo = self.expr()?;
        self.range_from(lo)
    }

    fn range_from(&mut self, lo: Expr) -> PResult<Range> {
        let inclusive = if self.eat(&Tok::DotDotEq) {
            true
        } else if self.eat(&Tok::DotDot) {
            false
        } else {
            let t = self.peek().clone();
            return Err(Box::new(
                Diagnostic::new(
                    "olivar::lang::syntax",
                    format!(
                        "expected `..=` or `..` in an index range, found {}",
                        t.tok.describe()
                    ),
                    t.span,
                    "expected a range",
                )
                .with_help("write ranges as 1..=N (inclusive) or 0..N (exclusive)"),
            ));
        };
        let hi = self.expr()?;
        let span = lo.span.join(hi.span);
        Ok(Range {
            lo,
            hi,
            inclusive,
            span,
        })
    }

    /// A diagnostic when the next token is a comparison (`<=`, `>=`, `=`) that does not belong.
    fn no_comparison(&mut self, message: &str, help: &str) -> PResult<()> {
        let t = self.peek().clone();
        if matches!(t.tok, Tok::Le | Tok::Ge | Tok::Eq) {
            return Err(syntax(
                format!("{message}: unexpected {}", t.tok.describe()),
                t.span,
                "comparison here",
                help,
            ));
        }
        Ok(())
    }

    fn case(&mut self, kw: Span, constraint: bool) -> PResult<Case> {
        let mut rel = Relation::Eq;
        let name = self.ident(if constraint {
            "a constraint name"
        } else {
            "a let name"
        })?;
        let mut pat = Vec::new();
        if self.eat(&Tok::LBracket) {
            loop {
                let is_over = matches!(&self.peek().tok, Tok::Ident(_))
                    && matches!(&self.peek_at(1).tok, Tok::Ident(s) if s == "in");
                pat.push(if is_over {
                    let var = self.ident("an index variable")?;
                    self.bump();
                    IndexPat::Over {
                        var,
                        range: self.range()?,
                    }
                } else {
                    IndexPat::At(self.expr()?)
                });
                if !self.eat(&Tok::Comma) {
                    break;
                }
            }
            self.expect(
                Tok::RBracket,
                "after the index",
                "close the index with `]`, e.g. `let p[n in 1..=N] = ...`, `let p[0] = ...` or `constraint c[j in 0..R, n in 1..T]: ...`",
            )?;
        }
        let (lhs, rhs) = if constraint {
            self.expect(
                Tok::Colon,
                "after the constraint's name",
                "write a constraint as `constraint name[n in 1..=N]: lhs = rhs`",
            )?;
            let lhs = self.expr()?;
            rel = if self.eat(&Tok::Le) {
                Relation::Le
            } else if self.eat(&Tok::Ge) {
                Relation::Ge
            } else {
                self.expect(
                    Tok::Eq,
                    "between the two sides of the constraint",
                    "a constraint is an equation `lhs = rhs` or an inequality `lhs <= rhs`, `lhs >= rhs`",
                )?;
                Relation::Eq
            };
            let rhs = self.expr()?;
            self.no_comparison(
                "a constraint compares two sides once",
                "write `a <= b` and `b <= c` as two constraints (or bounds on the family: `in [lo, hi]`)",
            )?;
            (Some(lhs), rhs)
        } else {
            self.expect(
                Tok::Eq,
                "after the let's name",
                "write a let as `let name = expr` or `let name[n in 1..=N] = expr`",
            )?;
            let rhs = self.expr()?;
            self.no_comparison(
                "an inequality cannot stand inside a let",
                "a let defines a value; state the inequality as `constraint name: lhs <= rhs`",
            )?;
            (None, rhs)
        };
        let span = kw.join(self.prev_end());
        Ok(Case {
            name,
            pat,
            lhs,
            rhs,
            rel,
            span,
        })
    }

    fn expr(&mut self) -> PResult<Expr> {
        self.depth += 1;
        let r = if self.depth > MAX_DEPTH {
            let t = self.peek().clone();
            Err(syntax(
                "expression nested too deeply",
                t.span,
                format!("more than {MAX_DEPTH} levels"),
                TOO_DEEP_HELP,
            ))
        } else {
            self.additive()
        };
        self.depth -= 1;
        r
    }

    fn additive(&mut self) -> PResult<Expr> {
        let first = self.multiplicative()?;
        let base = self.depth;
        // The terms of a flat `a + b - c ...`, each parsed one level down. A chain is one
        // level of nesting, not one per `+`: a long one is regrouped into a balanced tree
        // (depth log2 of its length), so the passes that recurse over the tree stay shallow.
        self.depth += 1;
        let mut terms: Vec<(BinOp, Expr)> = Vec::new();
        let r = loop {
            let op = match self.peek().tok {
                Tok::Plus => BinOp::Add,
                Tok::Minus => BinOp::Sub,
                _ => break Ok(()),
            };
            let at = self.bump().span;
            if self.depth > MAX_DEPTH {
                break Err(syntax(
                    "expression nested too deeply",
                    at,
                    format!("more than {MAX_DEPTH} levels"),
                    TOO_DEEP_HELP,
                ));
            }
            match self.multiplicative() {
                Ok(rhs) => terms.push((op, rhs)),
                Err(e) => break Err(e),
            }
        };
        self.depth = base;
        r?;
        if terms.len() < BALANCE_FROM {
            // Short chains keep the usual left-to-right grouping.
            let mut lhs = first;
            for (op, rhs) in terms {
                let span = lhs.span.join(rhs.span);
                lhs = Expr {
                    kind: ExprKind::Bin(op, Box::new(lhs), Box::new(rhs)),
                    span,
                };
            }
            return Ok(lhs);
        }
        Ok(balanced_sum(first, terms))
    }

    fn multiplicative(&mut self) -> PResult<Expr> {
        let mut lhs = self.unary()?;
        let base = self.depth;
        let r = loop {
            let op = match self.peek().tok {
                Tok::Star => BinOp::Mul,
                Tok::Slash => BinOp::Div,
                _ => break Ok(lhs),
            };
            let at = self.bump().span;
            self.depth += 1;
            if self.depth > MAX_DEPTH {
                break Err(syntax(
                    "expression nested too deeply",
                    at,
                    format!("more than {MAX_DEPTH} levels"),
                    TOO_DEEP_HELP,
                ));
            }
            let rhs = match self.unary() {
                Ok(r) => r,
                Err(e) => break Err(e),
            };
            let span = lhs.span.join(rhs.span);
            lhs = Expr {
                kind: ExprKind::Bin(op, Box::new(lhs), Box::new(rhs)),
                span,
            };
        };
        self.depth = base;
        r
    }

    fn unary(&mut self) -> PResult<Expr> {
        if self.peek().tok == Tok::Minus {
            let start = self.bump().span;
            self.depth += 1;
            let inner = if self.depth > MAX_DEPTH {
                Err(syntax(
                    "expression nested too deeply",
                    start,
                    format!("more than {MAX_DEPTH} levels"),
                    TOO_DEEP_HELP,
                ))
            } else {
                self.unary()
            };
            self.depth -= 1;
            let inner = inner?;
            let span = start.join(inner.span);
            return Ok(Expr {
                kind: ExprKind::Neg(Box::new(inner)),
                span,
            });
        }
        let mut e = self.primary()?;
        while self.peek().tok == Tok::Dot {
            self.bump();
            let t = self.bump();
            let comp = match &t.tok {
                Tok::Ident(s) if s == "x" => 0,
                Tok::Ident(s) if s == "y" => 1,
                other => {
                    return Err(Box::new(
                        Diagnostic::new(
                            "olivar::lang::syntax",
                            format!("expected `x` or `y` after `.`, found {}", other.describe()),
                            t.span,
                            "not a component",
                        )
                        .with_help("a point's components are `.x` and `.y`"),
                    ));
                }
            };
            let span = e.span.join(t.span);
            e = Expr {
                kind: ExprKind::Component(Box::new(e), comp),
                span,
            };
        }
        Ok(e)
    }

    fn primary(&mut self) -> PResult<Expr> {
        let t = self.peek().clone();
        match t.tok {
            Tok::Number { value, integer } => {
                self.bump();
                let unit = match &self.peek().tok {
                    Tok::Ident(s) => match s.as_str() {
                        "deg" => Some(Unit::Deg),
                        "rad" => Some(Unit::Rad),
                        "m" => Some(Unit::M),
                        "cm" => Some(Unit::Cm),
                        "mm" => Some(Unit::Mm),
                        _ => None,
                    },
                    _ => None,
                };
                let mut span = t.span;
                if unit.is_some() {
                    span = span.join(self.bump().span);
                }
                Ok(Expr {
                    kind: ExprKind::Num {
                        value,
                        integer,
                        unit,
                    },
                    span,
                })
            }
            Tok::Ident(_) => {
                let name = self.ident("a name")?;
                if self.eat(&Tok::LParen) {
                    let mut args = Vec::new();
                    if !self.eat(&Tok::RParen) {
                        loop {
                            args.push(self.expr()?);
                            if self.eat(&Tok::Comma) {
                                continue;
                            }
                            self.expect(
                                Tok::RParen,
                                "after the function's arguments",
                                "separate the arguments with `,` and close the call with `)`, e.g. atan2(y, x)",
                            )?;
                            break;
                        }
                    }
                    let span = name.span.join(self.prev_end());
                    Ok(Expr {
                        kind: ExprKind::Call(name, args),
                        span,
                    })
                } else if self.eat(&Tok::LBracket) {
                    let mut idx = vec![self.expr()?];
                    while self.eat(&Tok::Comma) {
                        idx.push(self.expr()?);
                    }
                    self.expect(
                        Tok::RBracket,
                        "after the index",
                        "close the index with `]`, e.g. alpha[n-1]",
                    )?;
                    let span = name.span.join(self.prev_end());
                    Ok(Expr {
                        kind: ExprKind::Index(name, idx),
                        span,
                    })
                } else {
                    let span = name.span;
                    Ok(Expr {
                        kind: ExprKind::Name(name),
                        span,
                    })
                }
            }
            Tok::LParen => {
                self.bump();
                let a = self.expr()?;
                if self.eat(&Tok::Comma) {
                    let b = self.expr()?;
                    self.expect(
                        Tok::RParen,
                        "to close the point",
                        "a point is written `(x, y)`",
                    )?;
                    let span = t.span.join(self.prev_end());
                    Ok(Expr {
                        kind: ExprKind::Tuple(Box::new(a), Box::new(b)),
                        span,
                    })
                } else {
                    self.expect(
                        Tok::RParen,
                        "to close the parenthesis",
                        "close it with `)`, or write a point as `(x, y)`",
                    )?;
                    let span = t.span.join(self.prev_end());
                    Ok(Expr { kind: a.kind, span })
                }
            }
            ref other => Err(syntax(
                format!("expected an expression, found {}", other.describe()),
                t.span,
                "expected an expression",
                "write an operand here: a number with its unit (e.g. 0 rad, 4 m), a name, \
                 name[i], a call such as sin(a), or a point (x, y)",
            )),
        }
    }
}
