//! The syntax tree of a model file.

use super::diag::Span;

/// A name with its span.
#[derive(Debug, Clone, PartialEq)]
pub struct Ident {
    /// The name.
    pub name: String,
    /// Where it is written.
    pub span: Span,
}

/// Kinds of quantity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    /// An angle (radians).
    Angle,
    /// A length (metres).
    Length,
    /// A dimensionless number.
    Scalar,
    /// A 2-D point or vector (metres).
    Point,
}

impl Kind {
    /// The keyword naming the kind.
    pub fn keyword(self) -> &'static str {
        match self {
            Kind::Angle => "angle",
            Kind::Length => "length",
            Kind::Scalar => "scalar",
            Kind::Point => "point",
        }
    }
}

/// The role of a declared family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// Observed with a variance, corrected by the adjustment.
    Measured,
    /// Unknown, no prior.
    Free,
    /// Known value, not adjusted.
    Fixed,
    /// An input value (e.g. a surveyed point).
    Data,
}

impl Role {
    /// The keyword declaring the role.
    pub fn keyword(self) -> &'static str {
        match self {
            Role::Measured => "measured",
            Role::Free => "free",
            Role::Fixed => "fixed",
            Role::Data => "data",
        }
    }
}

/// Units on a literal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// Degrees (converted to radians).
    Deg,
    /// Radians.
    Rad,
    /// Metres.
    M,
    /// Centimetres (converted to metres).
    Cm,
    /// Millimetres (converted to metres).
    Mm,
}

/// A binary operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
}

/// An expression with its span.
#[derive(Debug, Clone, PartialEq)]
pub struct Expr {
    /// What it is.
    pub kind: ExprKind,
    /// Where it is written.
    pub span: Span,
}

/// The forms of expression.
#[derive(Debug, Clone, PartialEq)]
pub enum ExprKind {
    /// A literal, with an optional unit.
    Num {
        /// Value as written (before unit conversion).
        value: f64,
        /// Written as an integer.
        integer: bool,
        /// Unit, if any.
        unit: Option<Unit>,
    },
    /// A plain name: parameter, index variable, unindexed family or let, or `pi`.
    Name(Ident),
    /// `name[i]` or `name[i, j]`: one index expression per dimension.
    Index(Ident, Vec<Expr>),
    /// `f(args)`.
    Call(Ident, Vec<Expr>),
    /// `(x, y)`.
    Tuple(Box<Expr>, Box<Expr>),
    /// `-e`.
    Neg(Box<Expr>),
    /// `a op b`.
    Bin(BinOp, Box<Expr>, Box<Expr>),
    /// `e.x` (0) or `e.y` (1).
    Component(Box<Expr>, u8),
}

/// `lo..=hi` or `lo..hi`.
#[derive(Debug, Clone, PartialEq)]
pub struct Range {
    /// Lower bound.
    pub lo: Expr,
    /// Upper bound.
    pub hi: Expr,
    /// `..=` rather than `..`.
    pub inclusive: bool,
    /// Where it is written.
    pub span: Span,
}

/// One dimension of the index part of a `let` or `constraint` case (`[j in 0..R, 0]` has two).
#[derive(Debug, Clone, PartialEq)]
pub enum IndexPat {
    /// `[e]`: one index given by a constant expression (e.g. `[0]`, `[N]`).
    At(Expr),
    /// `[n in lo..=hi]`.
    Over {
        /// The index variable.
        var: Ident,
        /// Its range.
        range: Range,
    },
}

/// `param N >= 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDecl {
    /// Name.
    pub name: Ident,
    /// Smallest allowed value (default 1).
    pub min: i64,
}

/// One declared family, e.g. `alpha[1..=N]` in `measured alpha[1..=N] : angle`.
#[derive(Debug, Clone, PartialEq)]
pub struct FamilyDecl {
    /// Role.
    pub role: Role,
    /// Name.
    pub name: Ident,
    /// Index ranges, one per dimension (empty: not indexed).
    pub ranges: Vec<Range>,
    /// Kind.
    pub kind: Kind,
    /// Span of the kind keyword.
    pub kind_span: Span,
    /// Initial-value expression (only for `free`).
    pub init: Option<Expr>,
    /// Bounds `in [lower, upper]` on every member (measured and free scalar families).
    pub bounds: Option<(Expr, Expr)>,
    /// The whole declaration.
    pub span: Span,
}

/// How a constraint's two sides relate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Relation {
    /// `lhs = rhs`.
    #[default]
    Eq,
    /// `lhs <= rhs`.
    Le,
    /// `lhs >= rhs`.
    Ge,
}

impl Relation {
    /// The operator as written.
    pub fn symbol(self) -> &'static str {
        match self {
            Relation::Eq => "=",
            Relation::Le => "<=",
            Relation::Ge => ">=",
        }
    }
}

/// One case of a `let` (no `lhs`) or of a `constraint` (`lhs = rhs`, `lhs <= rhs`,
/// `lhs >= rhs`).
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    /// Family name.
    pub name: Ident,
    /// Index pattern, one entry per dimension (empty: not indexed).
    pub pat: Vec<IndexPat>,
    /// Left side of a constraint.
    pub lhs: Option<Expr>,
    /// Definition of a let, right side of a constraint.
    pub rhs: Expr,
    /// A constraint's relation (`Eq` for lets).
    pub rel: Relation,
    /// The whole statement.
    pub span: Span,
}

/// A statement.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// `param`.
    Param(ParamDecl),
    /// `measured` / `free` / `fixed` / `data`.
    Family(FamilyDecl),
    /// `let`.
    Let(Case),
    /// `constraint`.
    Constraint(Case),
    /// `fn name(a, b) = expr`.
    Function(FnDecl),
    /// `fixed x[0, 0], theta0`: members (or all) of free families held at their data value.
    Hold(Vec<HoldDecl>),
}

/// A user function: `fn ang(u) = atan2(u.y, u.x)`.
#[derive(Debug, Clone, PartialEq)]
pub struct FnDecl {
    /// Name.
    pub name: Ident,
    /// Parameter names.
    pub params: Vec<Ident>,
    /// Body.
    pub body: Expr,
    /// The whole statement.
    pub span: Span,
}

/// One member (or a whole family) named in a `fixed` override statement.
#[derive(Debug, Clone, PartialEq)]
pub struct HoldDecl {
    /// The free family.
    pub name: Ident,
    /// Index of the member, one expression per dimension (empty: every member).
    pub index: Vec<Expr>,
    /// Where the member is written.
    pub span: Span,
}

/// A parsed model file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Model {
    /// Statements in order.
    pub items: Vec<Item>,
    /// Names of the statements that failed to parse (the name after the keyword, where there
    /// is one), so that later phases neither call them unknown nor use their other cases.
    pub failed: Vec<Ident>,
}
